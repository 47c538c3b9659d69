"""CLI: `cellctl certs` generates the TLS certificates of a secure deployment (docs/security.md)."""

from __future__ import annotations

from pathlib import Path

import typer

from cellctl.cli_app import app
from cellctl.errors import UserError


@app.command("certs")
def certs_cmd(directory: Path = typer.Argument(..., help="where to write ca/cell/client .pem and .key"),
              host: list[str] = typer.Option(None, "--host", help="IP or DNS name clients use to reach "
                                             "the cell (repeat; default 127.0.0.1 and localhost)"),
              days: int = typer.Option(825, "--days", min=1, max=3650, help="validity in days")) -> None:
    """Make a CA, the cell's certificate and a client certificate for zenoh (mutual) TLS."""
    from cellctl.certs import make_certificates

    hosts = list(host) if host else ["127.0.0.1", "localhost"]
    try:
        files = make_certificates(directory, hosts, days=days)
    except OSError as exc:
        raise UserError(f"{directory}: cannot write certificates: {exc.strerror}") from None
    for f in files:
        print(f)
    print(f"copy ca.pem + client.pem + client.key to operator and worker machines (--tls-dir); "
          f"keep ca.key offline; the cell serves on tls/{hosts[0]}:7447 with operator.tls_dir")
