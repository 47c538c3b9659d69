"""Opening zenoh sessions the safe way: peer mode, no multicast scouting, explicit endpoints.

There is no zenoh router on the machines we target; peers talk directly. A process
that *serves* (the daemon's status, a simulated-ECU gateway) listens on explicit
endpoints; a process that *connects* (the CLI, a worker, an adapter) connects to
them and listens nowhere (``listen/endpoints = []``), because zenoh otherwise
listens on every interface. The defaults bind to loopback only.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

DEFAULT_CELL_ENDPOINT = "tcp/127.0.0.1:7447"  # daemon: status, events, commands, sweep hand-off
DEFAULT_GATEWAY_ENDPOINT = "tcp/127.0.0.1:7448"  # simulated engine served over zenoh


def make_config(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    mode: str = "peer",
):
    """A ``zenoh.Config`` that listens and connects exactly where told, and nowhere else."""
    import zenoh

    if mode not in ("peer", "client", "router"):
        raise ValueError(f"zenoh mode must be peer, client or router, not {mode!r}")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def open_session(listen: Sequence[str] = (), connect: Sequence[str] = (), mode: str = "peer"):
    """Open a zenoh session with :func:`make_config`."""
    import zenoh

    return zenoh.open(make_config(listen=listen, connect=connect, mode=mode))
