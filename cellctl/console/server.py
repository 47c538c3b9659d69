"""Running the console: bind check, the zenoh link and uvicorn in one object.

:class:`ConsoleServer` is what ``cellctl console``, ``cellctl demo --console``, the
tests and the latency bench start: it binds the HTTP socket itself (so a taken port or a
non-loopback address without the opt-in is one clear error before anything runs), opens
the client zenoh session, starts :class:`~cellctl.console.cell_link.CellLink` and serves
the application with uvicorn in a thread of its own.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import socket
import threading
import time
from pathlib import Path

from cellctl.campaign import _is_loopback
from cellctl.errors import UserError

DEFAULT_BIND = "127.0.0.1:8447"
log = logging.getLogger("cellctl.console")


def parse_bind(bind: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[v6]:PORT``) -> (host, port); UserError naming the option otherwise."""
    text = bind.strip()
    if text.startswith("["):
        host, _, port = text[1:].partition("]:")
    else:
        host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise UserError(f"--bind: {bind!r} is not like 127.0.0.1:8447")
    return host, int(port)


def check_bind(host: str, allow_remote: bool) -> None:
    """Loopback unless opted in, as the daemon's operator endpoints (campaign ``allow_remote``)."""
    if not allow_remote and not _is_loopback(host):
        raise UserError(f"--bind: {host} is not loopback; add --allow-remote to serve the console to "
                        "other machines (commands then carry the credential: use --tls-cert/--tls-key)")


def machine_names() -> set[str]:
    """This machine's own host names (Host headers the console accepts besides IP literals)."""
    names = {socket.gethostname().lower()}
    try:
        names.add(socket.getfqdn().lower())
    except OSError:  # pragma: no cover
        pass
    return names


class ConsoleServer:
    """The console for one cell, served on ``host:port``.

    Parameters
    ----------
    cell_id : str
    connect : str
        The cell's zenoh endpoint (the console connects, never listens).
    bind : str
        ``HOST:PORT`` of the web server (port 0: any free one).
    state_dir : Path, optional
        A daemon's state directory on this machine: the cell key is pinned from it.
    allow_remote : bool
        Allow a non-loopback ``bind``.
    allowed_hosts : list of str
        Further host names the page may be opened by (behind a name of your own).
    tls : adapters.zenoh_session.TlsFiles, optional
        Client TLS files for a tls/ zenoh endpoint.
    tls_cert, tls_key : Path, optional
        Serve HTTPS with this certificate and key.
    timeout_s : float
        zenoh query timeout.
    pin : bool
        Pin a key learnt on first use in the known-cells file (as ``cellctl status``).
    """

    def __init__(self, cell_id: str, connect: str, bind: str = DEFAULT_BIND, *, state_dir: Path | None = None,
                 allow_remote: bool = False, allowed_hosts: list[str] | None = None, tls=None,
                 tls_cert: Path | None = None, tls_key: Path | None = None, timeout_s: float = 5.0,
                 pin: bool = True):
        self.host, port = parse_bind(bind)
        check_bind(self.host, allow_remote)
        if (tls_cert is None) != (tls_key is None):
            raise UserError("--tls-cert and --tls-key go together")
        self.cell_id = cell_id
        self.connect = connect
        self.state_dir = state_dir
        self.tls = tls
        self.tls_cert, self.tls_key = tls_cert, tls_key
        self.timeout_s = timeout_s
        self.pin = pin
        self.allowed_names = machine_names() | {h.lower() for h in (allowed_hosts or [])}
        self.token = secrets.token_urlsafe(24)
        self._sock = self._bind(self.host, port)
        self.port = self._sock.getsockname()[1]
        self.session = self.link = self._server = self._thread = None

    @staticmethod
    def _bind(host: str, port: int) -> socket.socket:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError as exc:
            sock.close()
            raise UserError(f"--bind: cannot listen on {host}:{port}: {exc.strerror}") from None
        sock.listen(64)
        sock.setblocking(False)
        return sock

    @property
    def url(self) -> str:
        scheme = "https" if self.tls_cert else "http"
        host = "127.0.0.1" if self.host in ("0.0.0.0", "localhost") else self.host
        host = f"[{host}]" if ":" in host else host
        return f"{scheme}://{host}:{self.port}/"

    def start(self, timeout_s: float = 10.0) -> "ConsoleServer":
        """Open the zenoh session, start the link and the web server; returns when it serves."""
        import uvicorn

        from adapters.zenoh_session import open_session
        from cellctl.console.app import create_app
        from cellctl.console.cell_link import CellLink

        try:
            self.session = open_session(connect=[self.connect], tls=self.tls)
        except Exception as exc:
            self._sock.close()
            raise UserError(f"--connect: cannot use endpoint {self.connect}: {exc}") from None
        self.link = CellLink(self.session, self.cell_id, self.state_dir, self.timeout_s, pin=self.pin).start()
        app = create_app(self.link, self.token, self.allowed_names)
        config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off",
                                timeout_graceful_shutdown=1,
                                ssl_certfile=str(self.tls_cert) if self.tls_cert else None,
                                ssl_keyfile=str(self.tls_key) if self.tls_key else None)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._serve, name="console-http", daemon=True)
        self._thread.start()
        end = time.monotonic() + timeout_s
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > end:
                self.stop()
                raise UserError(f"--bind: the console did not start on {self.host}:{self.port}")
            time.sleep(0.02)
        return self

    def _serve(self) -> None:
        asyncio.run(self._server.serve(sockets=[self._sock]))

    def stop(self) -> None:
        if self.link is not None:
            self.link.stop()  # ends every page's event stream first
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self.session is not None:
            try:
                self.session.close()
            except Exception:
                pass
            self.session = None
        try:
            self._sock.close()
        except OSError:
            pass

    def __enter__(self) -> "ConsoleServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
