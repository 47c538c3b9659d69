"""``cellctl sim steady`` and ``cellctl bench sim``: the simulated engine from the shell.

Heavy imports (numba, the simulator) happen inside the command functions so that
``cellctl --help`` stays fast.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from cellctl.cli_app import bench_app, sim_app
from cellctl.errors import UserError
from cellctl.commands.profile_option import PROFILE_HELP, parse_profile


def parse_p_im_targets_pa(text: str) -> list[float]:
    """``--p-im``: ``start:stop:step`` or a list, kPa unless a unit is given -> pressures [Pa]."""
    from cellctl.units import check_manifold_pressure_pa, parse_pressure_axis_pa

    out = parse_pressure_axis_pa(text, "--p-im")
    for p in out:
        check_manifold_pressure_pa(p, "--p-im", lo_pa=5e3, hi_pa=5e5)
    return out


def _stderr_console():
    from rich.console import Console

    return Console(stderr=True)


@sim_app.command("steady")
def sim_steady(
    engine: Optional[Path] = typer.Option(None, "--engine", help="engine TOML (default: gtdi_1l0)"),
    speed: float = typer.Option(3000.0, "--speed", help="engine speed [rpm]"),
    p_im: str = typer.Option("30:200:10", "--p-im", help="manifold pressures [kPa], start:stop:step or a,b,c; a unit may be given (0.3:2.0:0.1bar)"),
    ivo: Optional[float] = typer.Option(None, "--ivo", help="IVO [deg crank BTDC] (default: engine file)"),
    evc: Optional[float] = typer.Option(None, "--evc", help="EVC [deg crank ATDC] (default: engine file)"),
    dp_th: Optional[str] = typer.Option(None, "--dp-th", help="throttle reserve [kPa], or with a unit (default: engine file)"),
    as_json: bool = typer.Option(False, "--json", help="print a JSON list of points"),
    profile: str = typer.Option("cell", "--profile", help=PROFILE_HELP),
) -> None:
    """Steady-state reference curve eta_v(p_im) at one speed and cam point."""
    from simulator import load_engine, steady_curve

    eng = load_engine(engine, profile=parse_profile(profile))
    lim = eng.limits
    if not (lim.speed_min_rpm * 0.5 <= speed <= lim.speed_max_rpm):
        raise UserError(f"--speed: {speed:g} rpm is outside the engine's range "
                        f"{lim.speed_min_rpm * 0.5:g} .. {lim.speed_max_rpm:g} rpm")
    c = eng.cams
    if ivo is not None and not (c.ivo_min_deg <= ivo <= c.ivo_max_deg):
        raise UserError(f"--ivo: {ivo:g} deg is outside {c.ivo_min_deg:g} .. {c.ivo_max_deg:g}")
    if evc is not None and not (c.evc_min_deg <= evc <= c.evc_max_deg):
        raise UserError(f"--evc: {evc:g} deg is outside {c.evc_min_deg:g} .. {c.evc_max_deg:g}")
    dp_th_pa = None
    if dp_th is not None:
        from cellctl.units import parse_pressure_pa

        dp_th_pa = parse_pressure_pa(dp_th, "--dp-th")
        if not 0.0 <= dp_th_pa <= 100e3:
            raise UserError(f"--dp-th: {dp_th_pa / 1e3:g} kPa is outside 0 .. 100 kPa")
    targets = parse_p_im_targets_pa(p_im)
    from rich.progress import Progress

    with Progress(transient=True, console=_stderr_console(), disable=len(targets) < 50) as bar:
        task = bar.add_task("settling steady-state points", total=len(targets))
        df = steady_curve(eng, speed, targets, ivo, evc, dp_th_pa,
                          progress=lambda done, total: bar.update(task, completed=done))
    if "eta_v" in df and len(df) and not df["eta_v"].notna().any():
        # a table of NaN is no answer: the engine cannot settle anywhere on this curve
        raise UserError(f"{Path(eng.path).name or 'engine'}: no steady state found at {speed:g} rpm for any "
                        f"p_im of {p_im} bar: the engine file describes an engine that cannot "
                        f"run there (check its reference flows, areas and maps)")
    if as_json:
        typer.echo(json.dumps(json.loads(df.to_json(orient="records")), indent=1))
        return
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    tab = Table(title=f"{eng.name}: steady state at {speed:g} rpm, IVO {df.ivo_deg.iloc[0]:g}, "
                      f"EVC {df.evc_deg.iloc[0]:g} deg, dp_th {df.dp_th_pa.iloc[0] / 1e3:g} kPa")
    for name in ("p_im\n[kPa]", "eta_v\n[-]", "cyl\n[g/s]", "MAF\n[g/s]", "throttle\n[deg]",
                 "wastegate\n[0-1]", "p2\n[kPa]", "p_em\n[kPa]", "T_im\n[K]", "T_em\n[K]",
                 "turbo\n[krpm]", "ok"):
        tab.add_column(escape(name), justify="right")
    for r in df.itertuples():
        tab.add_row(f"{r.p_im_pa / 1e3:.1f}", f"{r.eta_v:.4f}", f"{r.mdot_cyl_kg_s * 1e3:.2f}",
                    f"{r.mdot_maf_kg_s * 1e3:.2f}", f"{r.throttle_deg:.2f}", f"{r.wastegate:.3f}",
                    f"{r.p2_pa / 1e3:.1f}", f"{r.p_em_pa / 1e3:.1f}", f"{r.t_im_k:.1f}",
                    f"{r.t_em_k:.0f}", f"{r.n_tc_rpm / 1e3:.1f}", "yes" if r.reached else "NO")
    # wide enough for every column even when piped (rich falls back to 80 columns)
    Console(width=max(Console().width, 140)).print(tab)
    if not df.reached.all():
        typer.echo(f"{int((~df.reached).sum())} point(s) not reachable at this speed "
                   "(ok = NO: the closest settled state is shown)")


@bench_app.command("sim")
def bench_sim(
    engine: Optional[Path] = typer.Option(None, "--engine", help="engine TOML (default: gtdi_1l0)"),
    speed: float = typer.Option(3000.0, "--speed", help="engine speed [rpm]"),
    t_ramp: float = typer.Option(30.0, "--t-ramp", help="ramp time [s]"),
    as_json: bool = typer.Option(False, "--json", help="print the figures as JSON"),
    profile: str = typer.Option("cell", "--profile", help=PROFILE_HELP),
) -> None:
    """Simulated seconds per wall-clock second: a dual-ramp sweep, 100 Hz Python loop."""
    from simulator.bench import run_bench

    if not (1.0 <= t_ramp <= 600.0):
        raise UserError(f"--t-ramp: {t_ramp:g} s is outside 1 .. 600 s")
    res = run_bench(engine, speed, t_ramp, profile=parse_profile(profile))
    if as_json:
        typer.echo(json.dumps(res, indent=1))
        return
    from rich.console import Console
    from rich.table import Table

    tab = Table(title=f"simulator speed (simulated s per wall-clock s), {res['profile']} profile")
    tab.add_column("what")
    tab.add_column("value", justify="right")
    from rich.markup import escape

    for key, label in (("warmup_s", "numba warm-up / cache load [s]"),
                       ("setup_s", "feed-forward curve + reset [s]"),
                       ("sweep_sim_s", "sweep length, simulated [s]"),
                       ("loop_wall_s", "100 Hz loop, wall clock [s]"),
                       ("realtime_factor", "real-time factor, 100 Hz loop, wall clock (x)"),
                       ("realtime_factor_cpu", "real-time factor, 100 Hz loop, CPU time (x)"),
                       ("kernel_realtime_factor", "real-time factor, kernel only, wall clock (x)"),
                       ("kernel_realtime_factor_cpu", "real-time factor, kernel only, CPU time (x)"),
                       ("us_per_period", "wall time per 10 ms period [us]"),
                       ("internal_step_s", "internal step [s]")):
        v = res[key]
        tab.add_row(escape(label), f"{v:.4g}" if isinstance(v, float) else str(v))
    met = res["realtime_factor"] >= 300.0
    tab.add_row("target >= 300x real time, 100 Hz loop", "met" if met else
                "not met (is the machine busy? compare the CPU-time figure)")
    Console(width=max(Console().width, 100)).print(tab)


@sim_app.command("fidelity")
def sim_fidelity(
    engine: Optional[Path] = typer.Option(None, "--engine", help="engine TOML (default: gtdi_1l0)"),
    as_json: bool = typer.Option(False, "--json", help="print the figures as JSON"),
    profile: str = typer.Option("cell", "--profile", help=PROFILE_HELP),
) -> None:
    """What the simulated engine leaves to the observer: MAF, observer and DRA errors."""
    from rich.console import Console

    from simulator import load_engine
    from simulator.fidelity import fidelity_table

    eng = load_engine(engine, profile=parse_profile(profile))
    err = Console(stderr=True)
    with err.status("simulating dual-ramp sweeps...") as status:
        rows = fidelity_table(eng, progress=lambda text: status.update(f"simulating {text}..."))
    if as_json:
        typer.echo(json.dumps(rows, indent=1))
        return
    from rich.markup import escape
    from rich.table import Table

    tab = Table(title=f"{eng.name} ({eng.profile} profile): dual-ramp sweeps, noise-free instruments")
    for name in ("speed [rpm]", "p_im [kPa]", "ramp [s]", "MAF error [%]",
                 "mass observer error [%]", "DRA true eta_v vs steady [%]", "tracking [kPa]",
                 "reference covers [%]"):
        tab.add_column(escape(name), justify="right")
    for r in rows:
        tab.add_row(f"{r['speed_rpm']:g}", f"{r['p_min_pa'] / 1e3:g}-{r['p_max_pa'] / 1e3:g}",
                    f"{r['t_ramp_s']:g}", f"{100 * r['maf_error_peak']:.2f}",
                    f"{100 * r['mass_observer_error_peak']:.2f}",
                    f"{100 * r['dra_true_eta_v_error_max']:.3f}",
                    f"{r['p_im_tracking_error_max_pa'] / 1e3:.1f}",
                    f"{100 * r['reference_coverage']:.0f}")
    Console(width=max(Console().width, 120)).print(tab)
    partial = [r for r in rows if r["reference_coverage"] < 1.0]
    for r in partial:
        typer.echo(f"{r['speed_rpm']:g} rpm, {r['t_ramp_s']:g} s: the steady state settles on only "
                   f"{100 * r['reference_coverage']:.0f} % of the p_im grid; the eta_v figures of that "
                   "row describe that part only")
