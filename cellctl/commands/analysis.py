"""``cellctl analyze RECORDING.mf4``: analyse one recorded sweep; ``cellctl bench analysis``.

``analyze`` runs :func:`sweeps.analysis.analyze_sweep` on one MDF4 recording and prints
the eta_v errors per method and ramp. When the recording came from the simulated
engine (metadata ``producer`` names the simulator), the simulator's own steady-state
curve at the recording's speed and cams is the reference, as in the thesis's
simulation study (Sec. 8.1.1) (:mod:`cellctl.sim_reference`).

``bench analysis`` times ``analyze_sweep`` on a 1 kHz recording of a sweep with two
120 s ramps and 10 s holds, and the same manifold AEKF written plainly with filterpy.
Heavy imports stay inside the functions so ``cellctl --help`` is fast.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from cellctl.cli_app import app, bench_app
from cellctl.errors import UserError
from cellctl.sim_reference import recording_engine, simulator_reference, simulator_sensor_config

METHOD_LABELS = {"observer": "observer (AEKF)", "observer_tlc": "observer + thermal-lag corr.",
                 "observer_uie": "observer (UIE)", "maf": "MAF-based",
                 "actual": "actual (truth)"}


# --------------------------------------------------------------------------- reference
def is_simulated(meta: dict) -> bool:
    """Did the simulated engine produce this recording (metadata ``producer``)?"""
    prod = str(meta.get("producer", "")).lower()
    return "simulator" in prod or prod.startswith("sim")


# --------------------------------------------------------------------------- output
def result_json(result) -> dict:
    """The JSON of ``cellctl analyze --json``: errors, curves, coverage, quality, sweep, and
    the analysis settings as used (``config``, the reference left out: it is ``reference``)."""
    d = result.to_dict()
    return {
        "sweep": {"sweep_id": d["sweep_id"], "speed_rpm": d["speed_rpm"], "ivo_deg": d["ivo_deg"],
                  "evc_deg": d["evc_deg"], "producer": result.metadata.get("producer")},
        "errors": d["errors"],
        "curves": {"p_im_pa": d["p_im_pa"], **d["curves"]},
        "coverage": d["coverage"],
        "reference": d["reference"],
        "reference_coverage": _clean(result.reference_coverage),
        "quality": d["quality"],
        "config": {k: v for k, v in d["config"].items() if k != "reference"},
    }


def _clean(v: float) -> float | None:
    import math

    return v if v is not None and math.isfinite(v) else None


def coverage_text(coverage: float) -> str:
    """One line on how much of the swept grid the reference covers (issue 13, item 2)."""
    from sweeps.metrics import covers_sweep

    if covers_sweep(coverage):
        return f"reference covers the whole swept p_im grid ({100 * coverage:.0f} %)"
    return (f"reference covers only {100 * coverage:.0f} % of the swept p_im grid: errors are over "
            "that part only, so no case is called a pass")


def _fmt(v: float, spec: str = ".2f") -> str:
    import math

    return "-" if v is None or not math.isfinite(v) else format(v, spec)


def print_result(result, path: Path, note: str = "") -> None:
    from rich.console import Console
    from rich.table import Table

    from sweeps.metrics import covers_sweep, meets_success

    con = Console()
    q = result.quality
    con.print(f"[bold]{path.name}[/bold]: {result.speed_rpm:.0f} rpm, IVO {result.ivo_deg:.1f} deg, "
              f"EVC {result.evc_deg:.1f} deg, p_im {q.p_im_min_pa / 1e3:.1f}-{q.p_im_max_pa / 1e3:.1f} kPa, "
              f"{q.duration_s:.1f} s, split at {q.t_split_s:.1f} s")
    if result.errors:
        t = Table(title=f"eta_v error against {result.reference.label}")
        t.add_column("method")
        t.add_column("ramp")
        t.add_column("RMSE \\[%]", justify="right")
        t.add_column("MAE \\[%]", justify="right")
        t.add_column("RMSE<1, MAE<2", justify="center")
        t.add_column("ref. covers \\[%]", justify="right")
        cov = result.reference_coverage
        partial = not covers_sweep(cov)
        for m in result.methods:
            for r in ("up", "down", "dra"):
                e = result.errors[m][r]
                ok = meets_success(e["rmse_pct"], e["mae_pct"], reference_coverage=cov)
                verdict = "[green]yes[/green]" if ok else (
                    "[red]no: partial reference[/red]" if partial else "[red]no[/red]")
                t.add_row(METHOD_LABELS.get(m, m) if r == "up" else "", r, _fmt(e["rmse_pct"]), _fmt(e["mae_pct"]),
                          verdict, _fmt(100 * cov, ".0f"), end_section=(r == "dra"))
        con.print(t)
        con.print(coverage_text(cov), style="red" if partial else None, markup=False)
        con.print("MAE is the maximum absolute error (8.7); dra = dual-ramp average (Sec. 6.7)")
    else:
        con.print("no reference: errors not computed (pass a simulator recording, or use the API "
                  "with AnalysisConfig.reference)")
    t = Table(title="quality")
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_row("hysteresis after observer, RMS / max \\[%]", f"{_fmt(q.hysteresis_rms_pct)} / {_fmt(q.hysteresis_max_pct)}")
    t.add_row("hysteresis UIE / MAF-based, RMS \\[%]", f"{_fmt(q.hysteresis_uie_rms_pct)} / {_fmt(q.hysteresis_maf_rms_pct)}")
    t.add_row("DRA coverage of the grid", f"{_fmt(100 * q.dra_coverage_fraction, '.0f')} %")
    hot = result.config.get("boost_hot_volume_m3") or 0.0
    t.add_row("boost volume", f"two zones, {hot * 1e3:.2f} l at t_c_out_k" if hot > 0 else "one zone (T2)")
    t.add_row("pre-filter cut-off", f"{_fmt(result.config.get('filter_cutoff_hz'), 'g')} Hz")
    tl = result.quality.thermal_lag or {}
    if tl:
        t.add_row("thermal-lag correction", (
            f"tau {tl['tau_s']:.1f} s, hysteresis {tl['hysteresis_rms_pct']:.2f} -> "
            f"{tl['hysteresis_after_rms_pct']:.2f} % RMS" if tl.get("applied")
            else f"not applied: {tl.get('reason') or '?'}"))
    for name, s in q.innovations.items():
        t.add_row(f"AEKF {name}: innovation z mean / var / lag-1",
                  f"{_fmt(s.mean, '.3f')} / {_fmt(s.variance, '.2f')} / {_fmt(s.lag1_autocorr, '.2f')}")
    con.print(t)
    if note:
        con.print(f"[yellow]note:[/yellow] {note}")


# --------------------------------------------------------------------------- commands
@app.command("analyze")
def analyze(
    recording: Path = typer.Argument(..., help="Recorded sweep, MDF4 (.mf4)."),
    json_out: bool = typer.Option(False, "--json", help="Print errors, curves and quality as JSON."),
    engine: Optional[Path] = typer.Option(None, "--engine", help="Engine TOML of a simulated recording (default: the definition the recording carries; an older recording: the shipped engine). Must be the recorded engine (same hash) unless --engine-mismatch-ok."),
    engine_mismatch_ok: bool = typer.Option(False, "--engine-mismatch-ok", help="Score against --engine (or the shipped engine) even though the recording was made on another engine."),
    cutoff_hz: Optional[float] = typer.Option(None, "--cutoff-hz", help="Zero-phase low-pass cut-off (6.23)-(6.25) [Hz] (default: the analysis default, 2 Hz)."),
    grid_step_kpa: float = typer.Option(5.0, "--grid-step-kpa", help="p_im grid step for DRA [kPa]."),
    displacement_m3: Optional[float] = typer.Option(None, "--displacement-m3", help="Swept volume V_d [m^3] (default: recording metadata)."),
    volumes_m3: Optional[str] = typer.Option(None, "--volumes-m3", help="V1,V2,V3: intake pipe, boost volume, manifold [m^3] (default: metadata)."),
    boost_hot_volume_m3: Optional[float] = typer.Option(None, "--boost-hot-volume-m3", help="Part of V2 from compressor outlet to intercooler, counted at t_c_out_k [m^3] (default: metadata; 0: one temperature for V2)."),
) -> None:
    """Analyse one recorded sweep: filter, observe, dual-ramp average, eta_v errors per method."""
    from sweeps.analysis import AnalysisConfig, analyze_sweep, with_reference

    if cutoff_hz is not None and not cutoff_hz > 0:
        raise UserError(f"--cutoff-hz: {cutoff_hz:g} must be > 0")
    if not grid_step_kpa > 0:
        raise UserError(f"--grid-step-kpa: {grid_step_kpa:g} must be > 0")
    if engine is not None and not engine.is_file():
        raise UserError(f"--engine: {engine}: no such file")
    from sweeps.recording_io import read_recording

    vols = None
    if volumes_m3 is not None:
        try:
            vols = tuple(float(v) for v in volumes_m3.split(","))
        except ValueError:
            raise UserError(f"--volumes-m3: {volumes_m3!r} is not three numbers V1,V2,V3") from None
        if len(vols) != 3 or not all(v > 0 for v in vols):
            raise UserError(f"--volumes-m3: {volumes_m3!r} must be three positive volumes V1,V2,V3 [m^3]")
    if displacement_m3 is not None and not displacement_m3 > 0:
        raise UserError(f"--displacement-m3: {displacement_m3:g} must be > 0")
    if boost_hot_volume_m3 is not None and not boost_hot_volume_m3 >= 0:
        raise UserError(f"--boost-hot-volume-m3: {boost_hot_volume_m3:g} must be >= 0")
    cutoff = {} if cutoff_hz is None else {"filter_cutoff_hz": cutoff_hz}
    cfg = AnalysisConfig(**cutoff, p_grid_step_pa=grid_step_kpa * 1e3,
                         displacement_m3=displacement_m3, volumes_m3=vols,
                         boost_hot_volume_m3=boost_hot_volume_m3)
    df, meta = read_recording(recording)  # RecordingError -> one line, exit 2 (cli.main)
    simulated = is_simulated(meta)
    note = ""
    if simulated:
        eng, note = recording_engine(meta, engine, engine_mismatch_ok)
        cfg = simulator_sensor_config(cfg, eng)
    result = analyze_sweep(df, cfg)
    if simulated:
        from rich.console import Console

        with Console(stderr=True).status("steady-state reference from the simulator ..."):
            ref, ref_note = simulator_reference(result.metadata, result.speed_rpm, result.ivo_deg,
                                                result.evc_deg, result.p_im_pa, eng)
        if note:  # recording_engine already said the engine is not the recorded one
            ref_note = "; ".join(n for n in ref_note.split("; ") if "hash mismatch" not in n)
        note = "; ".join(n for n in (note, ref_note) if n)
        if ref is not None:
            result = with_reference(result, ref)
    if json_out:
        d = result_json(result)
        if note:
            d["note"] = note
        typer.echo(json.dumps(d, indent=1))
    else:
        print_result(result, recording, note)


@bench_app.command("analysis")
def bench_analysis_cmd(
    json_out: bool = typer.Option(False, "--json", help="Print the figures as JSON."),
    repeats: int = typer.Option(5, "--repeats", help="Timed runs after the warm-up (median reported)."),
    ramp_s: float = typer.Option(120.0, "--ramp-s", help="Ramp time of the benchmark sweep [s]."),
    source: str = typer.Option("simulator", "--source", help="Recording: 'simulator' (cached after the first run) or 'lumped'."),
) -> None:
    """Wall time of analyze_sweep on a 1 kHz sweep (2 x 120 s ramps, 10 s holds) vs real time; filterpy reference."""
    from rich.console import Console

    if repeats < 1:
        raise UserError(f"--repeats: {repeats} must be >= 1")
    if not 1.0 <= ramp_s <= 3600.0:
        raise UserError(f"--ramp-s: {ramp_s:g} must be within 1..3600 s")
    if source not in ("simulator", "lumped"):
        raise UserError(f"--source: {source!r} is not 'simulator' or 'lumped'")
    from cellctl.analysis_bench import bench_analysis

    console = Console(stderr=True)
    with console.status("bench analysis: building the recording ...") as status:
        res = bench_analysis(repeats=repeats, ramp_s=ramp_s, on_progress=status.update, source=source)
    if json_out:
        from sweeps.sweep_result import jsonable

        typer.echo(json.dumps(jsonable(res), indent=1))  # NaN (no filterpy) -> null
        return
    from rich.table import Table

    t = Table(title=f"analyze_sweep on a {res['duration_s']:.0f} s, {res['sample_rate_hz']:.0f} Hz recording "
                    f"({res['n_samples']} samples x {res['n_channels']} channels, {res['recording_source']})")
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_row("analyze_sweep wall time, median \\[s]", f"{res['analyze_s_median']:.3f}")
    t.add_row("  min / max \\[s]", f"{res['analyze_s_min']:.3f} / {res['analyze_s_max']:.3f}")
    t.add_row("real-time factor (sweep duration / wall time)", f"{res['realtime_factor']:.0f}x")
    t.add_row("target >= 1000x (<= 0.25 s per sweep)", "[green]met[/green]" if res["meets_target"] else "[red]missed[/red]")
    t.add_row("analyze_sweep CPU time of this process, median \\[s]", f"{res['analyze_cpu_s_median']:.3f}")
    t.add_row("real-time factor on CPU time", f"{res['realtime_factor_cpu']:.0f}x")
    t.add_row("machine load average (1 min) / cores", f"{res['load_average_1min']:.1f} / {res['cpu_count']}")
    t.add_row("MDF4 read of the same recording \\[s]", f"{res['mdf_read_s']:.3f}")
    for k, v in res["stages_s"].items():
        t.add_row(f"  stage: {k} \\[s]", f"{v:.4f}")
    t.add_row("manifold AEKF, numba \\[us/sample]", f"{res['manifold_numba_us_per_sample']:.3f}")
    import math

    if math.isfinite(res["manifold_filterpy_us_per_sample"]):
        t.add_row("manifold AEKF, plain filterpy \\[us/sample]", f"{res['manifold_filterpy_us_per_sample']:.1f}")
        t.add_row("speed-up over filterpy", f"{res['filterpy_ratio']:.0f}x")
        t.add_row("max |eta_v numba - eta_v filterpy|", f"{res['filterpy_max_abs_diff']:.2e}")
    else:
        t.add_row("filterpy reference", "not installed (pip install -e '.[dev]')")
    Console().print(t)
    print(f"command: cellctl bench analysis --repeats {repeats} --ramp-s {ramp_s:g} --source {source}", file=sys.stderr)
