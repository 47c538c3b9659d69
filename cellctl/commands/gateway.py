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

from cellctl.cli_app import app, bench_app
from cellctl.errors import UserError
from cellctl.commands.profile_option import PROFILE_HELP, parse_profile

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
    profile: str = typer.Option("cell", "--profile", help=PROFILE_HELP),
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
                    announce=lambda text: print(text, flush=True), profile=parse_profile(profile))
    except zenoh.ZError as exc:
        raise UserError(f"cannot serve on {listen}: {str(exc).split(' at /')[0]}") from None


@bench_app.command("adapters")
def bench_adapters(
    periods: int = typer.Option(2000, "--periods", help="control periods (10 ms) per adapter"),
    adapters: str = typer.Option("sim,can,zenoh,xcp-udp,xcp-can", "--adapters", help="comma-separated back ends that have a "
                                 "bench set-up (adapters.bench.BENCH_CELLS: sim, can, zenoh, xcp-udp, xcp-can...)"),
    engine: Optional[Path] = typer.Option(None, "--engine", help="engine TOML (default: the shipped one)"),
) -> None:
    """Control-loop speed of each adapter on the simulated engine (pace max), as a table."""
    from adapters.bench import BENCH_CELLS

    kinds = [k.strip() for k in adapters.split(",") if k.strip()]
    bad = [k for k in kinds if k not in BENCH_CELLS]
    if bad or not kinds:
        raise UserError(f"--adapters: choose from {', '.join(BENCH_CELLS)} (got {adapters!r})")
    if not 10 <= periods <= 1_000_000:
        raise UserError(f"--periods must be between 10 and 1000000, not {periods}")
    if engine is not None and not engine.is_file():
        raise UserError(f"--engine: no such file {engine}")
    from rich.console import Console
    from rich.table import Table

    from adapters.base import AdapterError
    from adapters.bench import bench_adapter

    table = Table(title=f"adapter control loop, {periods} periods of 10 ms, pace max")
    for col in ("adapter", "mean ms/period", "p99 ms/period", "x real time", "frame errors + timeouts"):
        table.add_column(col, justify="right")
    console = Console()
    for kind in kinds:
        with console.status(f"{kind} ..."):
            try:
                row = bench_adapter(kind, periods, None if engine is None else str(engine))
            except AdapterError as exc:
                raise UserError(f"bench {kind}: {exc}") from None
        table.add_row(row.adapter, f"{row.mean_ms:.3f}", f"{row.p99_ms:.3f}", f"{row.x_realtime:.1f}",
                      str(row.frame_errors))
    console.print(table)


@app.command("sim-can-gateway")
def sim_can_gateway(
    interface: str = typer.Option(..., "--interface", help="python-can interface: socketcan, pcan, vector, kvaser..."),
    channel: str = typer.Option(..., "--channel", help="python-can channel, e.g. can0, PCAN_USBBUS1, 0"),
    bitrate: Optional[int] = typer.Option(None, "--bitrate", help="bit rate [bit/s], e.g. 500000"),
    engine: Optional[Path] = typer.Option(None, "--engine", help="engine TOML (default: the shipped gtdi_1l0)"),
    dt: float = typer.Option(0.01, "--dt", help="simulated time per received command frame [s]"),
    seed: int = typer.Option(0, "--seed", help="sensor-noise seed"),
    speed: float = typer.Option(2000.0, "--speed", help="initial operating point: speed [rpm]"),
    p_im_kpa: float = typer.Option(50.0, "--p-im-kpa", help="initial operating point: manifold pressure [kPa]"),
    profile: str = typer.Option("cell", "--profile", help=PROFILE_HELP),
) -> None:
    """Serve the simulated engine as an ECU on a CAN bus (adapters/cellctl.dbc) until Ctrl-C / SIGTERM.

    Hardware in the loop: one simulated period per CELLCTL_CMD_ACT frame, so with the host's
    CanAdapter at pace realtime the engine runs at real time.
    """
    if not (0.0005 <= dt <= 1.0):
        raise UserError(f"--dt must be between 0.0005 and 1 s, not {dt:g}")
    if engine is not None and not engine.is_file():
        raise UserError(f"--engine: no such file {engine}")
    import signal
    import threading

    from adapters.base import AdapterError
    from adapters.can import CanGateway
    from adapters.sim import build_simulator

    _, sim = build_simulator(None if engine is None else str(engine), seed, parse_profile(profile))
    sim.reset(speed_rpm=speed, p_im_pa=p_im_kpa * 1e3)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    signal.signal(signal.SIGINT, lambda *a: stop.set())
    try:
        gateway = CanGateway(sim, interface=interface, channel=channel, bitrate=bitrate, control_period_s=dt).start()
    except AdapterError as exc:
        raise UserError(str(exc)) from None
    print(f"cellctl sim-can-gateway: simulated ECU on {interface}:{channel}; ready", flush=True)
    try:
        while not stop.wait(1.0):
            pass
    finally:
        gateway.stop()
        print(f"cellctl sim-can-gateway: stopped after {gateway.counters['steps']} steps; "
              f"frame errors {sum(gateway.counters[k] for k in ('unknown', 'malformed', 'checksum', 'out_of_range'))}",
              flush=True)
