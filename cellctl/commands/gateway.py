"""``cellctl sim-gateway``: serve the simulated engine over zenoh as cell ``cell/<id>/io/...``.

A second process (``cellctl sweep --adapter zenoh``, a test, another machine's
cellctl) then drives it with the ZenohAdapter. Keys and payloads:
``adapters/zenoh_protocol.py`` and the adapters README. Heavy imports (zenoh, the
simulator) stay inside the command so ``cellctl --help`` is fast.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Optional

import typer

from cellctl.cli_app import app
from cellctl.errors import UserError

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-]+):(\d{1,5})$")


def check_endpoint(endpoint: str) -> str:
    """``tcp/HOST:PORT`` (or udp/tls/quic); UserError otherwise."""
    m = _ENDPOINT.match(endpoint)
    if not m or not 0 < int(m.group(3)) < 65536:
        raise UserError(f"--listen: expected a zenoh endpoint like tcp/127.0.0.1:7448, not {endpoint!r}")
    return endpoint


@app.command("sim-gateway")
def sim_gateway(
    engine: Optional[Path] = typer.Option(None, "--engine", help="engine TOML (default: the shipped gtdi_1l0)"),
    cell_id: str = typer.Option("sim", "--cell-id", help="serve as cell/<ID>/io/..."),
    listen: str = typer.Option("tcp/127.0.0.1:7448", "--listen", help="zenoh endpoint to listen on (loopback by default)"),
    pace: str = typer.Option("max", "--pace", help="max: one control period per command (lock-step); "
                             "realtime or x<N>: run on its own clock"),
    dt: float = typer.Option(0.01, "--dt", help="control period [s]"),
    seed: int = typer.Option(0, "--seed", help="sensor-noise seed"),
    speed: float = typer.Option(2000.0, "--speed", help="initial operating point: speed [rpm]"),
    p_im_kpa: float = typer.Option(50.0, "--p-im-kpa", help="initial operating point: manifold pressure [kPa]"),
) -> None:
    """Serve the simulated engine over zenoh until Ctrl-C / SIGTERM."""
    from adapters.base import AdapterConfigError, parse_pace
    from adapters.zenoh_protocol import check_cell_id

    check_endpoint(listen)
    try:
        check_cell_id(cell_id)
        parse_pace(pace)
    except (ValueError, AdapterConfigError) as exc:
        raise UserError(str(exc)) from None
    if not (0.0005 <= dt <= 1.0):
        raise UserError(f"--dt must be between 0.0005 and 1 s, not {dt:g}")
    if engine is not None and not engine.is_file():
        raise UserError(f"--engine: no such file {engine}")
    if not (0.0 < speed <= 12000.0) or not (5.0 <= p_im_kpa <= 500.0):
        raise UserError(f"initial point --speed {speed:g} rpm / --p-im-kpa {p_im_kpa:g} is out of range")

    import zenoh

    from adapters.zenoh_gateway import run_gateway

    try:
        run_gateway(engine=None if engine is None else str(engine), cell_id=cell_id, listen=listen, pace=pace,
                    control_period_s=dt, seed=seed, initial={"speed_rpm": speed, "p_im_pa": p_im_kpa * 1e3},
                    announce=lambda text: print(text, flush=True))
    except zenoh.ZError as exc:
        raise UserError(f"cannot serve on {listen}: {str(exc).split(' at /')[0]}") from None
