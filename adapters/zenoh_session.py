"""Opening zenoh sessions the safe way: peer mode, no scouting, explicit endpoints.

There is no zenoh router on the machines we target; peers talk directly. A process
that *serves* (the daemon's status, a simulated-ECU gateway) listens on explicit
endpoints; a process that *connects* (the CLI, a worker, an adapter) connects to
them and listens nowhere (``listen/endpoints = []``), because zenoh otherwise
listens on every interface. The defaults bind to loopback only.

Scouting is off entirely, multicast *and gossip*: with gossip on, a peer that
connects to the daemon and listens on a port of its own is announced to every other
client of the daemon, which then connects to it and sends it its queries (issue 12).
A session talks only to the endpoints it is given.

``tls`` (a :class:`TlsFiles`) switches on TLS for ``tls/...`` endpoints, with mutual
authentication (each side presents a certificate of the same CA) unless
``mtls=False``. See docs/security.md for generating the certificates.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

DEFAULT_CELL_ENDPOINT = "tcp/127.0.0.1:7447"  # daemon: status, events, commands, sweep hand-off
DEFAULT_GATEWAY_ENDPOINT = "tcp/127.0.0.1:7448"  # simulated engine served over zenoh


@dataclass(frozen=True)
class TlsFiles:
    """PEM files of one side of a TLS link: the CA that signs both sides, own certificate and key."""

    root_ca_certificate: Path
    certificate: Path
    private_key: Path
    mtls: bool = True

    @classmethod
    def from_dir(cls, directory: str | Path, role: str, mtls: bool = True) -> "TlsFiles":
        """``ca.pem``, ``<role>.pem`` and ``<role>.key`` of a directory (``cellctl certs`` makes them)."""
        d = Path(directory)
        files = cls(d / "ca.pem", d / f"{role}.pem", d / f"{role}.key", mtls)
        for f in (files.root_ca_certificate, files.certificate, files.private_key):
            if not f.is_file():
                raise FileNotFoundError(f"{f}: TLS file missing (make it with `cellctl certs {d}`)")
        return files


def make_config(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    mode: str = "peer",
    tls: TlsFiles | None = None,
):
    """A ``zenoh.Config`` that listens and connects exactly where told, and nowhere else."""
    import zenoh

    if mode not in ("peer", "client", "router"):
        raise ValueError(f"zenoh mode must be peer, client or router, not {mode!r}")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if tls is not None:
        t = "transport/link/tls"
        conf.insert_json5(f"{t}/root_ca_certificate", json.dumps(str(tls.root_ca_certificate)))
        for side in ("listen", "connect"):
            conf.insert_json5(f"{t}/{side}_certificate", json.dumps(str(tls.certificate)))
            conf.insert_json5(f"{t}/{side}_private_key", json.dumps(str(tls.private_key)))
        conf.insert_json5(f"{t}/enable_mtls", json.dumps(bool(tls.mtls)))
    return conf


def open_session(listen: Sequence[str] = (), connect: Sequence[str] = (), mode: str = "peer",
                 tls: TlsFiles | None = None):
    """Open a zenoh session with :func:`make_config`."""
    import zenoh

    return zenoh.open(make_config(listen=listen, connect=connect, mode=mode, tls=tls))
