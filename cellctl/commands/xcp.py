"""``cellctl sim-xcp-ecu``: the simulated engine as an ECU behind XCP, with its A2L."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from cellctl.cli_app import app
from cellctl.commands.profile_option import PROFILE_HELP, parse_profile
from cellctl.errors import UserError


@app.command("sim-xcp-ecu")
def sim_xcp_ecu(
    listen: str = typer.Option("udp/127.0.0.1:5555", "--listen", help="udp/HOST:PORT (XCP on Ethernet) or "
                               "can/INTERFACE:CHANNEL (XCP on CAN through python-can)"),
    a2l_out: Optional[Path] = typer.Option(None, "--a2l-out", help="write the ECU's A2L file here"),
    engine: Optional[Path] = typer.Option(None, "--engine", help="engine TOML (default: the shipped gtdi_1l0)"),
    pace: str = typer.Option("max", "--pace", help="max: one engine step per demand block (lock-step); "
                             "realtime | xN: the ECU's own clock"),
    dt: float = typer.Option(0.01, "--dt", help="engine time per step [s]"),
    seed: int = typer.Option(0, "--seed", help="sensor-noise seed"),
    speed: float = typer.Option(2000.0, "--speed", help="initial operating point: speed [rpm]"),
    p_im_kpa: float = typer.Option(50.0, "--p-im-kpa", help="initial operating point: manifold pressure [kPa]"),
    bypass_timeout: float = typer.Option(0.2, "--bypass-timeout", help="master silence [s] after which the ECU "
                                         "takes over with its own safe demands"),
    can_id_master: str = typer.Option("0x7E0", "--can-id-master", help="XCP on CAN: command id (0x8... = extended)"),
    can_id_slave: str = typer.Option("0x7E1", "--can-id-slave", help="XCP on CAN: response/DAQ id"),
    protect: bool = typer.Option(False, "--protect", help="protect calibration and DAQ by seed and key "
                                 "(secret from $CELLCTL_XCP_SECRET; the master's key function: "
                                 "adapters.xcp.seedkey:sim_ecu_key)"),
    profile: str = typer.Option("cell", "--profile", help=PROFILE_HELP),
) -> None:
    """Serve the simulated engine as an XCP slave until Ctrl-C / SIGTERM (pyxcp's xcp-info talks to it)."""
    import signal
    import threading

    from adapters.base import AdapterError, parse_pace
    from adapters.sim import build_simulator
    from adapters.xcp import a2l
    from adapters.xcp.serve import serve_simulated_ecu

    if not (0.0005 <= dt <= 1.0):
        raise UserError(f"--dt must be between 0.0005 and 1 s, not {dt:g}")
    if not (0.0 < bypass_timeout <= 60.0):
        raise UserError(f"--bypass-timeout must be in (0, 60] s, not {bypass_timeout:g}")
    if engine is not None and not engine.is_file():
        raise UserError(f"--engine: no such file {engine}")
    try:
        parse_pace(pace)
        ids = [int(v, 0) for v in (can_id_master, can_id_slave)]
    except AdapterError as exc:
        raise UserError(f"--pace: {exc}") from None
    except ValueError:
        raise UserError(f"--can-id-master/--can-id-slave: not integers ({can_id_master!r}, {can_id_slave!r})") from None
    import os

    from adapters.xcp.seedkey import SECRET_ENV

    secret = os.environ.get(SECRET_ENV, "").encode() if protect else None
    if protect and not secret:
        raise UserError(f"--protect needs the secret in ${SECRET_ENV}")
    if a2l_out is not None:
        try:
            a2l.write(a2l_out)
        except OSError as exc:
            raise UserError(f"--a2l-out {a2l_out}: {exc.strerror or exc}") from None
    _, sim = build_simulator(None if engine is None else str(engine), seed, parse_profile(profile))
    sim.reset(speed_rpm=speed, p_im_pa=p_im_kpa * 1e3)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    signal.signal(signal.SIGINT, lambda *a: stop.set())
    try:
        served = serve_simulated_ecu(sim, listen, control_period_s=dt, pace=pace, bypass_timeout_s=bypass_timeout,
                                     can_id_master=ids[0], can_id_slave=ids[1], key_secret=secret)
    except AdapterError as exc:
        raise UserError(str(exc)) from None
    print(f"cellctl sim-xcp-ecu: XCP slave on {served.endpoint}"
          + (f", A2L {a2l_out}" if a2l_out else "") + "; ready", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        served.stop()
        print(f"cellctl sim-xcp-ecu: stopped after {served.ecu.steps} steps, "
              f"{served.ecu.slave.counters['commands']} commands", flush=True)
