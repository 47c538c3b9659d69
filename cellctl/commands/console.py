"""``cellctl console``: the operator's live web page of a cell (code in :mod:`cellctl.console`)."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from cellctl.cli_app import app
from cellctl.commands.daemon import (CellOpt, ConnectOpt, StateDirClientOpt, TimeoutOpt, TlsDirOpt, _target,
                                     _tls)
from cellctl.errors import UserError

BindOpt = typer.Option("127.0.0.1:8447", "--bind", help="HOST:PORT of the web page (port 0: any free one)")
AllowRemoteOpt = typer.Option(False, "--allow-remote", help="allow a --bind address other machines reach "
                              "(as the daemon's operator.allow_remote)")


@app.command("console")
def console_cmd(state_dir: Path = StateDirClientOpt, cell: str = CellOpt, connect: str = ConnectOpt,
                bind: str = BindOpt, allow_remote: bool = AllowRemoteOpt,
                allowed_host: list[str] = typer.Option(None, "--allowed-host", help="a host name the page is "
                                                       "opened by besides this machine's own (repeatable)"),
                tls_cert: Path = typer.Option(None, "--tls-cert", help="serve HTTPS with this certificate (PEM)"),
                tls_key: Path = typer.Option(None, "--tls-key", help="... and this private key (PEM)"),
                duration: float = typer.Option(None, "--duration", help="exit after this many seconds "
                                               "(default: until Ctrl-C)"),
                timeout: float = TimeoutOpt, tls_dir: Path = TlsDirOpt) -> None:
    """A live web page of the cell: campaign, current sweep with the live eta_v, map, results, commands.

    Joins the cell's zenoh network as a client (like `cellctl status`; every message is
    checked against the pinned cell key) and serves one self-updating page on --bind.
    The pause / resume / skip / abort buttons ask for the cell's credential and send the
    command signed, exactly as `cellctl pause` does.
    """
    from cellctl.console import ConsoleServer

    cell_id, endpoint, sd = _target(state_dir, cell, connect)
    if not cell_id:
        raise UserError(f"--state-dir: no daemon is running on {state_dir}; give --cell and --connect "
                        "to wait for one")
    from cellctl.commands.daemon import _check_listen

    _check_listen([endpoint], "--connect")
    server = ConsoleServer(cell_id, endpoint, bind, state_dir=sd, allow_remote=allow_remote,
                           allowed_hosts=allowed_host or [], tls=_tls(tls_dir), tls_cert=tls_cert,
                           tls_key=tls_key, timeout_s=timeout)
    server.start()
    until = "until Ctrl-C" if duration is None else f"for {duration:g} s (or until Ctrl-C)"
    print(f"console of cell {cell_id} (zenoh {endpoint}): {server.url}  [serving {until}]", flush=True)
    if not server.tls_cert and not _loopback_host(server.host):
        print("cellctl: warning: plain HTTP beyond loopback: the credential of a command crosses the "
              "network in clear; use --tls-cert/--tls-key", flush=True)
    try:
        end = None if duration is None else time.monotonic() + duration
        while end is None or time.monotonic() < end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()


def _loopback_host(host: str) -> bool:
    from cellctl.campaign import _is_loopback

    return _is_loopback(host)
