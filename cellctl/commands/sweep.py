"""``cellctl sweep``: one dual-ramp sweep end to end on a cell; ``cellctl sweep-tune``: tune the PIDs.

Heavy imports (simulator, adapters, asammdf) happen inside the command functions.
"""

from __future__ import annotations

import math
from datetime import datetime, timezone
from pathlib import Path
from typing import Optional

import typer

from cellctl.cli_app import app, bench_app
from cellctl.errors import UserError
from cellctl.commands.profile_option import PROFILE_HELP, parse_profile
from cellctl.sweep_range import default_p_max_pa


def _positive(name: str, value: float, most: float | None = None, unit: str = "") -> float:
    if not (math.isfinite(value) and value > 0):
        raise UserError(f"--{name} must be a positive number, not {value}")
    if most is not None and value > most:
        raise UserError(f"--{name} {value:g} {unit} is beyond what a test cell does (at most {most:g} {unit})")
    return value


#: magnitude units per channel unit (factor to the channel's SI unit)
_MAGNITUDE_UNITS = {"Pa": {"Pa": 1.0, "kPa": 1e3, "hPa": 1e2, "mbar": 1e2, "bar": 1e5},
                    "K": {"K": 1.0}, "rpm": {"rpm": 1.0}, "kg/s": {"kg/s": 1.0, "g/s": 1e-3},
                    "deg": {"deg": 1.0}, "degCA": {"deg": 1.0, "degCA": 1.0}, "1": {"": 1.0}}
FAULT_SYNTAX = ("KIND[:CHANNEL]@START_S[:MAGNITUDE], e.g. wastegate_stuck_closed@30, "
                "dropout:t_em_k@25, stuck_actuator:throttle_deg@25, spike:p_im_pa@20:+60kPa, "
                "drift:p_im_pa@10:500Pa/s")


def _magnitude(kind: str, channel: str, text: str) -> float:
    """``+60kPa`` (spike) / ``500Pa/s`` (drift) -> the channel's SI unit (per second for drift)."""
    import re

    from sweeps import schema

    unit = schema.CHANNELS[channel].unit if channel in schema.CHANNELS else None
    if unit is None:
        raise ValueError(f"unknown sensor channel {channel!r}")
    m = re.fullmatch(r"\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([A-Za-z/%]*)\s*", text)
    if not m:
        raise ValueError(f"magnitude {text!r} is not a number with a unit")
    value, given = float(m.group(1)), m.group(2)
    if kind == "drift":
        if given and not given.endswith("/s"):
            raise ValueError(f"a drift is a rate: give {unit}/s, e.g. 500Pa/s")
        given = given.removesuffix("/s")
    units = _MAGNITUDE_UNITS.get(unit, {unit: 1.0})
    if given not in units and not (given == "" and "" not in units):
        raise ValueError(f"unit {given!r} does not fit {channel} ({unit}); use one of "
                         f"{', '.join(u for u in units if u) or 'no unit'}")
    value *= units.get(given, 1.0)
    if not math.isfinite(value) or value == 0.0:
        raise ValueError(f"magnitude must be a finite, non-zero number, not {text!r}")
    return value


def _fault_spec(text: str):
    """``KIND[:CHANNEL]@START_S[:MAGNITUDE]`` -> simulator.FaultSpec (sim adapter only).

    ``spike`` and ``drift`` need a magnitude with its unit (a spike lasts one 10 ms
    sample; a drift grows at the given rate from START_S); the other kinds take none.
    """
    from simulator import FaultSpec

    try:
        head, _, tail = text.partition("@")
        kind, _, channel = head.partition(":")
        start, _, magnitude = (tail or "0").partition(":")
        start_s = float(start)
        if not (math.isfinite(start_s) and start_s >= 0):
            raise ValueError(f"start {start!r} must be a time >= 0 s")
        kw = {"kind": kind, "start_s": start_s}
        if channel:
            kw["channel"] = channel
        if kind in ("spike", "drift"):
            if not magnitude:
                raise ValueError(f"{kind} needs a magnitude, e.g. "
                                 + ("spike:p_im_pa@20:+60kPa" if kind == "spike" else "drift:p_im_pa@10:500Pa/s"))
            kw["magnitude"] = _magnitude(kind, channel, magnitude)
        elif magnitude:
            raise ValueError(f"{kind} takes no magnitude")
        return FaultSpec(**kw)
    except Exception as exc:  # noqa: BLE001 - any parse problem is the user's
        raise UserError(f"--fault {text!r}: {exc} (expected {FAULT_SYNTAX})") from None


def _non_finite_paths(obj, path: str = "") -> list[str]:
    """Dotted paths of the NaN / infinite floats in a JSON-like tree."""
    if isinstance(obj, dict):
        return [p for k, v in obj.items() for p in _non_finite_paths(v, f"{path}.{k}" if path else str(k))]
    if isinstance(obj, (list, tuple)):
        return [p for i, v in enumerate(obj) for p in _non_finite_paths(v, f"{path}[{i}]")]
    if isinstance(obj, float) and not math.isfinite(obj):
        return [path]
    return []


def _strict_json(doc: dict) -> str:
    """Strict JSON (RFC 8259 has no NaN): undefined figures are ``null``, and ``null_fields``
    says which ones and why, so a strict parser reads the outcome and a reader is not left
    guessing whether ``null`` means zero."""
    import json

    from sweeps.sweep_result import jsonable

    missing = _non_finite_paths(doc)
    out = jsonable(doc)
    if missing:
        out["null_fields"] = {p: "not a finite number: undefined for this sweep (e.g. no sample "
                                 "in the window it is computed over, or the sweep ended early)"
                              for p in missing}
    return json.dumps(out, indent=1, default=str, allow_nan=False)


def _open_adapter(kind: str, engine_path: Optional[Path], pace: str, seed: int, speed_rpm: float,
                  p_im_pa: float, faults: tuple, options: dict, profile: str = "cell"):
    """(adapter, closer) for ``--adapter KIND`` with ``--adapter-opt`` options.

    Which context a back end gets is decided by its capabilities, never by its name: a
    :class:`~adapters.capabilities.SimulatedCell` runs the engine file itself; a
    :class:`~adapters.capabilities.LoopbackSimulation` serves the simulated engine behind
    its own link in this process unless its options name a real cell; any other back
    end gets the sweep's start point (``reset``) and the engine's metadata (``metadata``),
    a real cell cannot send, when its constructor takes them. ``profile``: realism of a
    simulated engine run here (``--profile``).
    """
    from adapters.base import accepts_option, adapter_class, make_adapter
    from adapters.capabilities import LoopbackSimulation, SimulatedCell

    cls = adapter_class(kind)
    opts = dict(options)
    engine = None if engine_path is None else str(engine_path)
    if issubclass(cls, SimulatedCell):
        for key, value in (("engine", engine), ("pace", pace), ("seed", seed), ("speed_rpm", speed_rpm),
                           ("p_im_pa", p_im_pa), ("faults", faults)):
            opts.setdefault(key, value)
        if accepts_option(cls, "profile"):
            opts.setdefault("profile", profile)
        return make_adapter(kind, **opts), None
    if faults:
        raise UserError(f"--fault works with a simulated cell only (--adapter sim), not {kind!r}: "
                        "inject faults at the gateway")
    from adapters.sim import build_simulator, simulator_metadata

    eng, sim = build_simulator(engine, seed, profile)
    md = simulator_metadata(sim, eng)
    if issubclass(cls, LoopbackSimulation):  # the recording is of the simulated engine (ground truth valid)
        sim.reset(speed_rpm=speed_rpm, p_im_pa=p_im_pa)
        served = cls.serve_simulator(sim, {"pace": pace, **opts}, md)
        if served is not None:
            opts, stop = served
            try:
                return make_adapter(kind, **opts), stop
            except BaseException:
                stop()
                raise
    if accepts_option(cls, "reset"):  # a remote simulated cell (zenoh gateway) serving its own engine
        opts.setdefault("reset", {"speed_rpm": speed_rpm, "p_im_pa": p_im_pa})
        opts.setdefault("pace", pace)
    elif accepts_option(cls, "metadata"):  # a real cell: the engine's geometry its link does not carry
        opts.setdefault("metadata", {**md, "producer": kind})
    return make_adapter(kind, **opts), None


def _legacy_adapter_options(endpoint: Optional[str], can_interface: Optional[str],
                            can_channel: Optional[str]) -> dict:
    """The shorthand flags --endpoint, --can-interface, --can-channel as adapter options."""
    out: dict = {}
    if endpoint:
        out["endpoint"] = endpoint
    if can_interface:
        out["interface"] = can_interface
    if can_channel:
        out["channel"] = can_channel
    return out


def _preflight(sweep, limits) -> None:
    """Refuse a sweep whose own targets cross an abort limit: it could only trip."""
    from sweeps.schedule import boost_target

    p_boost = float(boost_target(sweep.p_max_pa, sweep.dp_th_pa, sweep.p_ambient_pa))
    for name, value, what in (("p_im_max_pa", sweep.p_max_pa, "p_max"),
                              ("p_boost_max_pa", p_boost, "the boost target at p_max")):
        thr = getattr(limits, name).abort_sweep
        if thr is not None and value >= thr:
            raise UserError(f"{what} {value / 1e3:.0f} kPa is at or above the {name} abort limit "
                            f"{thr / 1e3:.0f} kPa: lower --p-max/--dp-th or raise the limit (--limits)")


def _load_limits(path: Optional[Path], eng):
    """The engine's limits, with the fields of a TOML/JSON file on top (one-line errors)."""
    import json
    import tomllib

    from pydantic import ValidationError

    from cellctl.control.limits import LimitConfig

    if path is None:
        return LimitConfig.for_engine(eng)
    try:
        text = path.read_text()
        data = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (OSError, ValueError) as exc:
        raise UserError(f"--limits {path}: {exc}") from None
    if not isinstance(data, dict):
        raise UserError(f"--limits {path}: expected a table of limit fields")
    try:
        base = LimitConfig.for_engine(eng).model_dump()
        base.update(data)
        return LimitConfig.model_validate(base)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(x) for x in err["loc"])
        raise UserError(f"--limits {path}: {where}: {err['msg']}") from None


def open_can_cell(engine_path, seed, speed_rpm, p_im_pa, pace, channel=None, profile: str = "cell"):
    """A CAN cell on python-can's in-process ``virtual`` bus, served by the simulated-ECU
    gateway (adapters.can.CanGateway) in this process: the whole CAN path end to end.
    ``profile``: realism of the simulated engine behind the gateway."""
    options = {"interface": "virtual", **({"channel": channel} if channel else {})}
    return _open_adapter("can", engine_path, pace, seed, speed_rpm, p_im_pa, (), options, profile=profile)


@app.command("sweep")
def sweep_command(
    speed: float = typer.Option(3000.0, "--speed", help="engine speed, rpm"),
    ramp: float = typer.Option(30.0, "--ramp", help="ramp time, s (up and down)"),
    smoothing: float = typer.Option(0.2, "--smoothing", help="smoothing factor f, 0..1 (6.8)"),
    out: Path = typer.Option(Path("recordings"), "--out", help="output directory of the MDF4 file"),
    adapter: str = typer.Option("sim", "--adapter", help="cell back end: sim, can, zenoh, xcp or any "
                                "installed one (an unknown name lists them all)"),
    adapter_opt: list[str] = typer.Option([], "--adapter-opt", help="back-end option KEY=VALUE, repeatable "
                                          "(the adapter's constructor keywords, e.g. channel=can0 bitrate=500000)"),
    controller: str = typer.Option("closed", "--controller", help="closed (PID + feed-forward) | open (6.17)-(6.20)"),
    engine: Optional[Path] = typer.Option(None, "--engine", help="engine TOML (default: the shipped 1.0 l GTDI)"),
    pace: str = typer.Option("max", "--pace", help="max | realtime | xN (simulated cells)"),
    p_min_kpa: str = typer.Option("30", "--p-min", help="low manifold pressure, kPa abs, or with a unit (40kPa, 0.4bar)"),
    p_max_kpa: Optional[str] = typer.Option(None, "--p-max", help="high manifold pressure, kPa abs, or with a unit (default: engine limit rule)"),
    dp_th_kpa: str = typer.Option("10", "--dp-th", help="throttle pressure reserve, kPa, or with a unit (6.21)"),
    hold: float = typer.Option(10.0, "--hold", help="hold time at p_min and p_max, s"),
    ivo: Optional[float] = typer.Option(None, "--ivo", help="IVO, deg (default: engine default)"),
    evc: Optional[float] = typer.Option(None, "--evc", help="EVC, deg (default: engine default)"),
    gains: Optional[Path] = typer.Option(None, "--gains", help="PID gains JSON (default: the tuned gains)"),
    limits_file: Optional[Path] = typer.Option(None, "--limits", help="limit overrides, TOML or JSON "
                                               "(LimitConfig fields, e.g. p_boost_max_pa = {abort_sweep = 2.4e5})"),
    feedforward: Optional[Path] = typer.Option(None, "--ff", help="feed-forward: a map JSON, or an earlier recording .mf4 to learn it from (default: the engine's steady state)"),
    fault: list[str] = typer.Option([], "--fault", help="sim only: inject a fault, KIND[:CHANNEL]@START_S[:MAGNITUDE]: "
                                 "wastegate_stuck_closed@30, dropout:t_em_k@25, freeze:p2_pa@20, "
                                 "stuck_actuator:throttle_deg@25, spike:p_im_pa@20:+60kPa (one 10 ms "
                                 "sample), drift:p_im_pa@10:500Pa/s (START_S: simulator time, s)"),
    seed: int = typer.Option(0, "--seed", help="sensor-noise seed (sim)"),
    profile: str = typer.Option("cell", "--profile", help=PROFILE_HELP),
    endpoint: Optional[str] = typer.Option(None, "--endpoint", help="zenoh: gateway endpoint (default tcp/127.0.0.1:7448); "
                                           "shorthand for --adapter-opt endpoint=..."),
    can_interface: Optional[str] = typer.Option(None, "--can-interface", help="can: python-can interface; virtual "
                                      "(default) runs the simulated ECU on an in-process bus, anything else "
                                      "(socketcan, pcan, vector, kvaser...) talks to a real cell"),
    can_channel: Optional[str] = typer.Option(None, "--can-channel", help="can: python-can channel (e.g. can0); "
                                              "shorthand for --adapter-opt channel=..."),
    json_out: bool = typer.Option(False, "--json", help="print the outcome as JSON instead of the table"),
) -> None:
    """Run one smoothed dual-ramp MAP sweep under control, record it to MDF4, print the tracking."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from cellctl.control.limits import LimitConfig
    from cellctl.sweep_runner import run_sweep
    from sweeps.errors import SweepDefinitionError
    from sweeps.schedule import DualRampSweep

    console = Console(stderr=True)
    if controller not in ("closed", "open"):
        raise UserError(f"--controller must be open or closed, not {controller!r}")
    from adapters.base import AdapterError, adapter_class, parse_adapter_options, parse_pace

    try:
        adapter_class(adapter)
        options = {**_legacy_adapter_options(endpoint, can_interface, can_channel),
                   **parse_adapter_options(adapter_opt)}
    except AdapterError as exc:
        raise UserError(f"--adapter {adapter}: {exc}") from None
    _positive("speed", speed, 20000.0, "rpm")
    _positive("ramp", ramp, 3600.0, "s")
    from cellctl.units import check_manifold_pressure_pa, parse_pressure_pa

    p_min_pa = check_manifold_pressure_pa(parse_pressure_pa(p_min_kpa, "--p-min"), "--p-min")
    dp_th_pa = parse_pressure_pa(dp_th_kpa, "--dp-th")
    if not 0.0 <= dp_th_pa <= 100e3:
        raise UserError(f"--dp-th: {dp_th_pa / 1e3:g} kPa is outside 0 .. 100 kPa")
    if not (math.isfinite(hold) and 0 <= hold <= 3600.0):
        raise UserError(f"--hold must be 0 .. 3600 s, not {hold}")
    if engine is not None and not engine.is_file():
        raise UserError(f"--engine {engine}: no such file")
    try:
        parse_pace(pace)
    except AdapterError as exc:
        raise UserError(f"--pace: {exc}") from None

    from simulator import load_engine

    profile = parse_profile(profile)
    eng = load_engine(None if engine is None else engine, profile=profile)
    lim = getattr(eng, "limits", None)
    speed_max = getattr(lim, "speed_max_rpm", None)
    speed_min = getattr(lim, "speed_min_rpm", None)
    if speed_max is not None and speed > speed_max:
        raise UserError(f"--speed {speed:g} rpm exceeds the engine limit {speed_max:g} rpm")
    if speed_min is not None and speed < speed_min:
        raise UserError(f"--speed {speed:g} rpm is below the engine's lowest sweep speed {speed_min:g} rpm")
    cams = getattr(eng, "cams", None)
    for name, value in (("ivo", ivo), ("evc", evc)):
        lo, hi = (getattr(cams, f"{name}_min_deg", None), getattr(cams, f"{name}_max_deg", None))
        if value is not None and lo is not None and hi is not None and not lo <= value <= hi:
            raise UserError(f"--{name} {value:g} deg is outside the engine's phaser range [{lo:g}, {hi:g}] deg")
    p_amb_pa = float(getattr(getattr(eng, "ambient", None), "p_amb_pa", 101325.0))
    limits = _load_limits(limits_file, eng)
    if p_max_kpa is None:
        p_max_pa = default_p_max_pa(eng, speed, limits, dp_th_pa, ivo, evc)
    else:
        p_max_pa = check_manifold_pressure_pa(parse_pressure_pa(p_max_kpa, "--p-max"), "--p-max")
    try:
        sweep = DualRampSweep(p_min_pa=p_min_pa, p_max_pa=p_max_pa, t_ramp_s=ramp,
                              speed_rpm=speed, t_low_s=hold, t_high_s=hold, smoothing=smoothing,
                              dp_th_pa=dp_th_pa, ivo_deg=ivo, evc_deg=evc, p_ambient_pa=p_amb_pa)
    except SweepDefinitionError as exc:
        raise UserError(str(exc)) from None
    _preflight(sweep, limits)
    faults = tuple(_fault_spec(f) for f in fault)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out: cannot create {out}: {exc.strerror or exc}") from None
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    out_path = out / f"sweep_{speed:.0f}rpm_{ramp:g}s_{controller}_{adapter}_{stamp}.mf4"

    try:
        cell, closer = _open_adapter(adapter, engine, pace, seed, speed, sweep.p_min_pa, faults, options,
                                     profile=profile)
    except AdapterError as exc:
        raise UserError(str(exc)) from None
    try:
        with cell, Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                            TextColumn("{task.percentage:>5.1f} %"), TimeElapsedColumn(),
                            console=console, transient=True) as bar:
            task = bar.add_task("approach", total=1.0)

            def on_document(doc) -> None:
                if doc.kind == "progress":
                    bar.update(task, completed=doc.fraction, description=doc.phase)

            try:
                outcome = run_sweep(cell, sweep, controller=controller, limits=limits, out_path=out_path,
                                    metadata={"command": "cellctl sweep"}, emit=on_document,
                                    feedforward=feedforward, gains=gains, engine=eng)
            except ValueError as exc:
                raise UserError(str(exc)) from None
    except AdapterError as exc:
        raise UserError(str(exc)) from None
    finally:
        if closer is not None:
            closer()

    if json_out:
        print(_strict_json(outcome.to_dict()))
        if outcome.status != "recorded":
            raise typer.Exit(1)
        return
    tr = outcome.tracking
    table = Table(title=f"sweep {speed:.0f} rpm, {ramp:g} s ramps, f={smoothing:g}, {controller} loop, {adapter}")
    table.add_column("figure")
    table.add_column("value", justify="right")

    def fmt(key: str, scale: float = 1.0, unit: str = "", digits: int = 2) -> str:
        v = tr.get(key)
        return "-" if v is None or not math.isfinite(v) else f"{v * scale:.{digits}f}{unit}"

    from rich.markup import escape

    def row(label: str, value: str) -> None:
        table.add_row(escape(label), escape(value))  # rich would eat the [units] as markup
    row("status", outcome.status + (f": {outcome.reason}" if outcome.reason else ""))
    row("p_im range [kPa]", f"{sweep.p_min_pa / 1e3:.0f} .. {sweep.p_max_pa / 1e3:.0f}")
    row("RMS tracking error [% of range]", fmt("rms_error_pct"))
    row("max tracking error [% of range]", fmt("max_error_pct"))
    row("up-ramp rate [kPa/s] (target)", f"{fmt('rate_up_pa_s', 1e-3)} ({fmt('target_rate_up_pa_s', 1e-3)})")
    row("down-ramp rate [kPa/s] (target)", f"{fmt('rate_down_pa_s', 1e-3)} ({fmt('target_rate_down_pa_s', 1e-3)})")
    row("up/down rate asymmetry [%]", fmt("rate_asymmetry_pct"))
    row("throttled->boosted stall [% of sweep time]", fmt("transition_time_frac", 100.0, digits=1))
    if outcome.stability:
        row("stable after [s]", f"{outcome.stability.get('after_s', float('nan')):.1f}")
    row("limit events", str(len(outcome.trips)) + "".join(
        f"\n{e.reaction.value} at {e.time_s:.2f} s: {e.reason}" for e in outcome.trips[:5]))
    Console(width=max(Console().width, 100)).print(table)
    print(outcome.recording_path if outcome.recording_path else "no recording written")
    if outcome.status != "recorded":
        raise typer.Exit(1)


def _bench_sweep(eng, speed: float, ramp: float, controller: str, hold: float, seed: int = 0,
                 feedforward=None) -> dict:
    import tempfile

    from adapters.base import make_adapter
    from cellctl.control.limits import LimitConfig
    from cellctl.sweep_runner import run_sweep
    from sweeps.schedule import DualRampSweep

    limits = LimitConfig.for_engine(eng)
    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=default_p_max_pa(eng, speed, limits), t_ramp_s=ramp,
                          speed_rpm=speed, t_low_s=hold, t_high_s=hold, smoothing=0.2,
                          dp_th_pa=float(eng.control.dp_th_default_pa),
                          p_ambient_pa=float(eng.ambient.p_amb_pa))
    with tempfile.TemporaryDirectory() as tmp:
        with make_adapter("sim", engine=eng, pace="max", seed=seed, speed_rpm=speed,
                          p_im_pa=sweep.p_min_pa) as cell:
            out = run_sweep(cell, sweep, controller=controller, limits=limits,
                            out_path=Path(tmp) / "b.mf4", metadata={}, engine=eng, feedforward=feedforward)
    if feedforward is False:
        controller = "PID only"
    elif feedforward is not None:
        controller = "FF from rec."
    return {"speed": speed, "ramp": ramp, "controller": controller, "status": out.status,
            "reason": out.reason, "p_max_pa": sweep.p_max_pa, **out.tracking}


def _learnt_feedforward(eng, speed: float):
    """Feed-forward maps learnt from a recorded 60 s-ramp closed-loop sweep (the real-cell path)."""
    import tempfile

    from adapters.base import make_adapter
    from cellctl.control.feedforward import maps_from_recording
    from cellctl.control.limits import LimitConfig
    from cellctl.sweep_runner import run_sweep
    from sweeps.recording_io import read_recording
    from sweeps.schedule import DualRampSweep

    limits = LimitConfig.for_engine(eng)
    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=default_p_max_pa(eng, speed, limits), t_ramp_s=60.0,
                          speed_rpm=speed, t_low_s=2.0, t_high_s=2.0, smoothing=0.2,
                          dp_th_pa=float(eng.control.dp_th_default_pa), p_ambient_pa=float(eng.ambient.p_amb_pa))
    with tempfile.TemporaryDirectory() as tmp:
        with make_adapter("sim", engine=eng, pace="max", seed=1, speed_rpm=speed, p_im_pa=sweep.p_min_pa) as cell:
            out = run_sweep(cell, sweep, limits=limits, out_path=Path(tmp) / "learn.mf4", metadata={}, engine=eng)
        df, _ = read_recording(out.recording_path)
    return maps_from_recording(df, source=f"60 s sweep at {speed:.0f} rpm")


@bench_app.command("control")
def bench_control(
    engine: Optional[Path] = typer.Option(None, "--engine", help="engine TOML (default: the shipped 1.0 l GTDI)"),
    speeds: str = typer.Option("2000,4000", "--speeds", help="comma-separated speeds, rpm"),
    ramps: str = typer.Option("30,3", "--ramps", help="comma-separated ramp times, s"),
    open_loop: bool = typer.Option(True, "--open-loop/--no-open-loop", help="also run the open-loop law at each speed (30 s ramps)"),
    pid_only: bool = typer.Option(False, "--pid-only", help="also run the closed loop without feed-forward"),
    recorded_ff: bool = typer.Option(False, "--recorded-ff", help="also run the closed loop with maps learnt "
                                     "from a recorded 60 s-ramp sweep at each speed"),
    json_out: bool = typer.Option(False, "--json", help="print JSON instead of a table"),
) -> None:
    """Air-path controller figures on the simulated engine: tracking error, ramp symmetry, transition stall."""
    import json as _json

    from rich.console import Console
    from rich.table import Table

    from simulator import load_engine

    try:
        sp = [float(s) for s in speeds.split(",") if s.strip()]
        rp = [float(r) for r in ramps.split(",") if r.strip()]
    except ValueError:
        raise UserError(f"--speeds/--ramps must be comma-separated numbers, not {speeds!r} / {ramps!r}") from None
    if not sp or not rp or min(sp) <= 0 or min(rp) <= 0:
        raise UserError("--speeds and --ramps need at least one positive value each")
    if engine is not None and not engine.is_file():
        raise UserError(f"--engine {engine}: no such file")
    eng = load_engine(engine)
    runs = [(s, r, "closed") for s in sp for r in rp]
    if pid_only:
        runs += [(s, r, "pid") for s in sp for r in rp]
    if recorded_ff:
        runs += [(s, r, "rec") for s in sp for r in rp]
    if open_loop:  # the thesis evaluated the open-loop law at 3000 rpm (Sec. 7.3.1)
        runs += [(s, 30.0, "open") for s in sorted(set(sp) | {3000.0})]
    console = Console(stderr=True)
    rows = []
    with console.status("running sweeps on the simulated engine") as st:
        for i, (s, r, c) in enumerate(runs):
            st.update(f"sweep {i + 1}/{len(runs)}: {s:.0f} rpm, {r:g} s ramps, {c} loop")
            ff = {"pid": False, "rec": _learnt_feedforward(eng, s) if c == "rec" else None}.get(c)
            rows.append(_bench_sweep(eng, s, r, "closed" if c in ("pid", "rec") else c,
                                     hold=min(10.0, max(2.0, r / 3)), feedforward=ff))
    if json_out:
        from sweeps.sweep_result import jsonable

        print(_json.dumps(jsonable(rows), indent=1, allow_nan=False))  # strict JSON: NaN -> null
        return
    t = Table(title=f"air-path control on {eng.name}: smoothing 0.2, p_im 30 kPa .. reachable full load, pace max")
    for col in ("rpm", "ramp s", "loop", "status", "RMS err %rng", "max err %rng",
                "up kPa/s", "down kPa/s", "asym %", "stall %"):
        t.add_column(col, justify="right", no_wrap=True)

    def f(v, scale=1.0, d=2):
        return "-" if v is None or not math.isfinite(v) else f"{v * scale:.{d}f}"

    for r in rows:
        t.add_row(f"{r['speed']:.0f}", f"{r['ramp']:g}", r["controller"], r["status"],
                  f(r.get("rms_error_pct")), f(r.get("max_error_pct")), f(r.get("rate_up_pa_s"), 1e-3, 1),
                  f(r.get("rate_down_pa_s"), 1e-3, 1), f(r.get("rate_asymmetry_pct")),
                  f(r.get("transition_time_frac"), 100.0, 1))
    Console(width=max(Console().width, 120)).print(t)
    print("RMS/max err: p_im - target in % of (p_max - p_min); asym: (|up| - |down|)/mean of the 20-80 % ramp "
          "slopes; stall: time p_im is stuck near ambient while the target ramps, % of sweep time")


@app.command("sweep-tune")
def sweep_tune(
    engine: Optional[Path] = typer.Option(None, "--engine", help="engine TOML (default: the shipped 1.0 l GTDI)"),
    speeds: str = typer.Option("2000,4000", "--speeds", help="comma-separated tuning speeds, rpm"),
    ramp: float = typer.Option(3.0, "--ramp", help="ramp time of the tuning sweeps, s"),
    budget: int = typer.Option(30, "--budget", help="maximum number of gain evaluations"),
    out: Optional[Path] = typer.Option(None, "--out", help="gains JSON to write (default: the controller's gains file)"),
) -> None:
    """Tune the air-path PID gains on the simulated engine (pattern search) and save them."""
    from rich.console import Console

    from adapters.base import make_adapter
    from cellctl.control.airpath import GAINS_FILE
    from cellctl.control.limits import LimitConfig
    from cellctl.control.tuning import default_tuning_sweeps, save_gains, tune_gains
    from simulator import load_engine

    if budget < 1:
        raise UserError(f"--budget must be >= 1, not {budget}")
    _positive("ramp", ramp)
    try:
        sp = [float(s) for s in speeds.split(",") if s.strip()]
    except ValueError:
        raise UserError(f"--speeds must be comma-separated numbers, not {speeds!r}") from None
    if engine is not None and not engine.is_file():
        raise UserError(f"--engine {engine}: no such file")
    eng = load_engine(engine)
    sweeps = default_tuning_sweeps(eng, sp, ramp)
    console = Console(stderr=True)

    def make_cell(sw):
        return make_adapter("sim", engine=eng, pace="max", seed=0, speed_rpm=sw.speed_rpm, p_im_pa=sw.p_min_pa)

    def progress(n, cost, g):
        console.print(f"eval {n:3d}: cost {cost:.3f}  throttle kp {g.throttle.kp:.4g} ki {g.throttle.ki:.4g}"
                      f"  wastegate kp {g.wastegate.kp:.4g} ki {g.wastegate.ki:.4g}")

    res = tune_gains(make_cell, sweeps, limits=LimitConfig.for_engine(eng), engine=eng, budget=budget,
                     progress=progress)
    path = save_gains(res, out or GAINS_FILE, provenance={
        "tuned_on": {"engine": eng.name, "speeds_rpm": sp, "t_ramp_s": ramp, "budget": budget},
        "command": f"cellctl sweep-tune --speeds {speeds} --ramp {ramp:g} --budget {budget}"})
    console.print(f"cost {res.start_cost:.3f} -> {res.cost:.3f} in {res.evaluations} evaluations")
    print(path)
