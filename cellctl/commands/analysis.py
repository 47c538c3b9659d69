"""``cellctl analyze RECORDING.mf4``: analyse one recorded sweep; ``cellctl bench analysis``.

``analyze`` runs :func:`sweeps.analysis.analyze_sweep` on one MDF4 recording and prints
the eta_v errors per method and ramp. When the recording came from the simulated
engine (metadata ``producer`` names the simulator), the simulator's own steady-state
curve at the recording's speed and cams is the reference, as in the thesis's
simulation study (Sec. 8.1.1) (:mod:`cellctl.sim_reference`): the scoring, never an
input of the analysis, which takes the cell's calibration (``--calibration``, written
by ``cellctl calibrate``) and the recording's geometry, nothing of the simulator.
``analyze --volume-error`` shows what a wrong volume costs with and without the
thesis's volume tuning (Sec. 6.3.2).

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
from cellctl.sim_reference import recording_engine, simulator_reference

METHOD_LABELS = {"observer": "observer (AEKF)", "observer_tlc": "observer + thermal-lag corr.",
                 "observer_uie": "observer (UIE)", "maf": "MAF-based",
                 "actual": "actual (truth)"}


# --------------------------------------------------------------------------- reference
def is_simulated(meta: dict) -> bool:
    """Did the simulated engine produce this recording (metadata ``producer``)?"""
    prod = str(meta.get("producer", "")).lower()
    return "simulator" in prod or prod.startswith("sim")


def units_note(meta: dict) -> str:
    """What :func:`sweeps.recording_io.read_recording` converted (units) or resampled (rates)."""
    notes = []
    converted = meta.get("units_converted") or {}
    if converted:
        notes.append("channels converted to SI units as their MDF unit states: " + ", ".join(
            f"{name} {how}" for name, how in converted.items()))
    resampled = meta.get("channels_resampled") or {}
    if resampled:
        notes.append("channels logged at another rate, interpolated onto the p_im time base: " + ", ".join(
            f"{name} {how}" for name, how in resampled.items()))
    dropped = meta.get("channels_dropped") or {}
    if dropped:
        notes.append("channels left out (not used by the analysis): " + ", ".join(
            f"{name} {why}" for name, why in dropped.items()))
    return "; ".join(notes)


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
    taus = result.config.get("thermocouple_tau_s") or []
    if result.config.get("reconstruct_temperatures", True) and taus:
        t.add_row(f"thermocouple tau t1/t2/t_im at {_fmt(result.config.get('thermocouple_mdot_ref_kg_s'), 'g')} kg/s \\[s]",
                  "/".join(_fmt(v, "g") for v in taus))
    vols = result.config.get("volumes_m3") or []
    t.add_row("volumes V1/V2/V3 \\[l]", "/".join(_fmt(1e3 * v, ".3g") for v in vols))
    live = (result.metadata or {}).get("live_eta_v")
    if isinstance(live, dict) and "observer" in result.curves:
        from sweeps.online import agreement_with_offline

        for ramp, (rms, worst) in agreement_with_offline(live, result.p_im_pa, result.curves["observer"]).items():
            t.add_row(f"live eta_v {ramp} vs observer {ramp}, RMS / max \\[%]",
                      f"{_fmt(rms)} / {_fmt(worst)}")
    for name, s in q.innovations.items():
        t.add_row(f"AEKF {name}: innovation z mean / var / lag-1",
                  f"{_fmt(s.mean, '.3f')} / {_fmt(s.variance, '.2f')} / {_fmt(s.lag1_autocorr, '.2f')}")
    con.print(t)
    if note:
        con.print(f"[yellow]note:[/yellow] {note}")


def _percent_list(text: str) -> tuple[float, ...]:
    out = []
    for part in text.replace(" ", ",").split(","):
        if not part:
            continue
        try:
            v = float(part)
        except ValueError:
            raise UserError(f"--volume-error: {part!r} is not a number") from None
        if not 0 < abs(v) < 90:
            raise UserError(f"--volume-error: {v:g} % must be within (0, 90) in magnitude")
        out.append(abs(v))
    if not out:
        raise UserError("--volume-error: no values given")
    return tuple(dict.fromkeys(out))


def _volume_error_table(df, recording: Path, cal_path: Path, errors_pct, cfg, engine, json_out: bool) -> None:
    """What wrong volumes cost: the observer's RMSE with the volumes off by +-e (all three,
    and V2/V3 in opposite directions), untuned and tuned on the calibration sweep."""
    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from sweeps.analysis import analyze_sweep, with_reference
    from sweeps.calibration import apply_calibration, identify_calibration

    from cellctl.calibration import measured_geometry
    from simulator import load_engine

    measured = measured_geometry(load_engine(engine))  # what the user has, not the simulator's split
    vols = np.asarray(cfg.volumes_m3 if cfg.volumes_m3 is not None else measured[0], float)
    hot0 = cfg.boost_hot_volume_m3 if cfg.boost_hot_volume_m3 is not None else measured[1]
    cases = [("as measured", np.ones(3))]
    for e in errors_pct:
        cases += [(f"all +{e:g} %", np.full(3, 1 + e / 100)), (f"all -{e:g} %", np.full(3, 1 - e / 100)),
                  (f"V2 +{e:g} %, V3 -{e:g} %", np.array([1.0, 1 + e / 100, 1 - e / 100]))]
    rows, ref = [], None
    con = Console(stderr=True)
    with con.status("volume error study ...") as status:
        for label, factor in cases:
            v = vols * factor
            row = {"case": label, "volume_factors": factor.tolist()}
            for tuned in (False, True):
                status.update(f"volume error study: {label}, {'tuned' if tuned else 'untuned'}")
                c = identify_calibration(cal_path, v, hot0 * factor[1], tune_volumes=tuned, config=cfg)
                r = analyze_sweep(df, apply_calibration(cfg, c))
                if ref is None:
                    ref, _ = simulator_reference(r.metadata, r.speed_rpm, r.ivo_deg, r.evc_deg, r.p_im_pa, engine)
                    if ref is None:
                        raise UserError("no steady-state reference for this recording")
                r = with_reference(r, ref)
                key = "tuned" if tuned else "untuned"
                row[key] = {rr: r.errors["observer"][rr]["rmse_pct"] for rr in ("up", "down", "dra")}
                row[key]["volume_factors_vs_measured"] = [a / b for a, b in zip(c.volumes_m3, vols)]
                row[key]["thermocouple_tau_s"] = list(c.thermocouple_tau_s)
            rows.append(row)
    if json_out:
        typer.echo(json.dumps({"recording": str(recording), "calibration_sweep": str(cal_path), "rows": rows}, indent=1))
        return
    t = Table(title=f"Observer eta_v RMSE [%] of {recording.name} with wrong volumes, without and with the "
                    f"volume tuning on {cal_path.name} (thesis 6.3.2)")
    for col in ("volumes", "untuned\nup / down / DRA", "tuned\nup / down / DRA", "tuned V1/V2/V3\nx measured"):
        t.add_column(col, justify="right")
    for row in rows:
        u, tu = row["untuned"], row["tuned"]
        fmt = lambda d: " / ".join(_fmt(d[k]) for k in ("up", "down", "dra"))  # noqa: E731
        t.add_row(row["case"], fmt(u), fmt(tu), "/".join(f"{x:.2f}" for x in tu["volume_factors_vs_measured"]))
    Console().print(t)
    print(f"command: cellctl analyze {recording} --volume-error {','.join(f'{e:g}' for e in errors_pct)} "
          f"--calibration-sweep {cal_path}", file=sys.stderr)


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
    calibration: Optional[Path] = typer.Option(None, "--calibration", help="Cell calibration JSON from `cellctl calibrate` (thermocouple lag, volumes); overrides --volumes-m3 / --boost-hot-volume-m3."),
    volume_error: Optional[str] = typer.Option(None, "--volume-error", help="Percent, comma-separated (e.g. 10,20): table of the observer's error with the volumes that wrong, with and without volume tuning (simulated recordings)."),
    calibration_sweep: Optional[Path] = typer.Option(None, "--calibration-sweep", help="With --volume-error: the fast sweep the tuning runs on (default: RECORDING itself)."),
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
    errors_pct = _percent_list(volume_error) if volume_error is not None else None
    for name, path in (("--calibration", calibration), ("--calibration-sweep", calibration_sweep)):
        if path is not None and not path.is_file():
            raise UserError(f"{name}: {path}: no such file")
    if calibration_sweep is not None and errors_pct is None:
        raise UserError("--calibration-sweep needs --volume-error")
    df, meta = read_recording(recording)  # RecordingError -> one line, exit 2 (cli.main)
    simulated = is_simulated(meta)
    if errors_pct is not None:
        if not simulated:
            raise UserError("--volume-error needs a simulated recording (its steady state is the reference)")
        _volume_error_table(df, recording, calibration_sweep or recording, errors_pct, cfg, engine, json_out)
        return
    cal = None
    if calibration is not None:
        from sweeps.calibration import CellCalibration, apply_calibration

        cal = CellCalibration.load(calibration)
        cfg = apply_calibration(cfg, cal)
    note = units_note(meta)
    if simulated:  # the engine the recording carries is its reference, never its sensors' law
        eng, engine_note = recording_engine(meta, engine, engine_mismatch_ok)
        note = "; ".join(n for n in (note, engine_note) if n)
    result = analyze_sweep(df, cfg)
    if simulated:
        from rich.console import Console

        with Console(stderr=True).status("steady-state reference from the simulator ..."):
            ref, ref_note = simulator_reference(result.metadata, result.speed_rpm, result.ivo_deg,
                                                result.evc_deg, result.p_im_pa, eng)
        if engine_note:  # recording_engine already said the engine is not the recorded one
            ref_note = "; ".join(n for n in ref_note.split("; ") if "hash mismatch" not in n)
        note = "; ".join(n for n in (note, ref_note) if n)
        if ref is not None:
            result = with_reference(result, ref)
    if cal is None:
        why = "no --calibration: default thermocouple lag; identify the cell's with `cellctl calibrate`"
        note = f"{note}; {why}" if note else why
    if json_out:
        d = result_json(result)
        if note:
            d["note"] = note
        typer.echo(json.dumps(d, indent=1))
    else:
        print_result(result, recording, note)


@app.command("calibrate")
def calibrate(
    recording: Path = typer.Argument(..., help="A fast dual-ramp calibration sweep, MDF4 (e.g. `cellctl sweep --ramp 10`)."),
    out: Path = typer.Option(Path("cell_calibration.json"), "--out", help="Calibration file to write (JSON)."),
    engine: Optional[Path] = typer.Option(None, "--engine", help="Engine TOML: measured volumes and the boost pipes' lengths (default: the recording's metadata; a simulated recording: the shipped engine)."),
    volumes_m3: Optional[str] = typer.Option(None, "--volumes-m3", help="V1,V2,V3 as measured [m^3] (default: --engine, else metadata)."),
    boost_hot_volume_m3: Optional[float] = typer.Option(None, "--boost-hot-volume-m3", help="Measured part of V2 from compressor outlet to intercooler [m^3] (default: --engine's pipe lengths, else metadata)."),
    tune_volumes: bool = typer.Option(True, "--tune-volumes/--measured-volumes", help="Tune the volumes on this sweep (thesis 6.3.2) or keep the measured ones."),
    json_out: bool = typer.Option(False, "--json", help="Print the calibration as JSON."),
) -> None:
    """Identify the cell's thermocouple lag (and tune the observer volumes) from one fast sweep."""
    from sweeps.calibration import identify_calibration
    from sweeps.recording_io import read_recording

    if not recording.is_file():
        raise UserError(f"{recording}: no such file")
    if engine is not None and not engine.is_file():
        raise UserError(f"--engine: {engine}: no such file")
    if boost_hot_volume_m3 is not None and not boost_hot_volume_m3 >= 0:
        raise UserError(f"--boost-hot-volume-m3: {boost_hot_volume_m3:g} must be >= 0")
    df, meta = read_recording(recording)
    vols, hot = meta.get("volumes_m3"), meta.get("boost_hot_volume_m3") or 0.0
    if vols is not None and engine is None and volumes_m3 is None and not is_simulated(meta):
        from sweeps.recording_io import geometry_number, geometry_volumes

        vd = meta.get("displacement_m3")
        vd = None if vd is None else geometry_number("displacement_m3", vd, "recording metadata ")
        vols = geometry_volumes(vols, "recording metadata ", displacement_m3=vd)
    if boost_hot_volume_m3 is None and engine is None and not is_simulated(meta):
        try:
            hot = float(hot)
        except (TypeError, ValueError):
            raise UserError(f"recording metadata boost_hot_volume_m3={hot!r} is not a number [m^3]") from None
    if engine is not None or is_simulated(meta):  # a simulator's metadata split is not the user's
        from cellctl.calibration import measured_geometry
        from simulator import load_engine

        vols, hot = measured_geometry(load_engine(engine))
    if volumes_m3 is not None:
        try:
            vols = tuple(float(v) for v in volumes_m3.split(","))
        except ValueError:
            raise UserError(f"--volumes-m3: {volumes_m3!r} is not three numbers V1,V2,V3") from None
    if boost_hot_volume_m3 is not None:
        hot = boost_hot_volume_m3
    if vols is None:
        raise UserError("no volumes: the recording's metadata has none; give --engine or --volumes-m3")
    from sweeps.errors import RecordingError

    try:
        cal = identify_calibration(df, vols, float(hot), tune_volumes=tune_volumes)
    except RecordingError as exc:
        raise UserError(str(exc)) from None
    cal.source = str(recording)
    cal.save(out)
    if json_out:
        typer.echo(json.dumps(cal.to_dict(), indent=1))
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"Cell calibration from {recording.name} -> {out}")
    t.add_column("figure")
    t.add_column("value", justify="right")
    tau = cal.thermocouple_tau_s
    t.add_row(f"thermocouple tau t1 / t2 / t_c_out (air path) at {cal.thermocouple_mdot_ref_kg_s:g} kg/s \\[s]",
              f"{tau[0]:g} / {tau[1]:g} / {cal.thermocouple_tau_c_out_s:g}")
    t.add_row(f"thermocouple tau t_im at {cal.thermocouple_mdot_ref_kg_s:g} kg/s \\[s]", f"{tau[2]:g}")
    t.add_row("flow exponent of tau(mdot) (fixed)", f"{cal.thermocouple_flow_exponent:g}")
    t.add_row("volumes V1 / V2 / V3, measured \\[l]", " / ".join(f"{1e3 * v:.3g}" for v in cal.measured_volumes_m3))
    t.add_row("volumes V1 / V2 / V3, used \\[l]" + (" (tuned)" if cal.volumes_tuned else ""),
              " / ".join(f"{1e3 * v:.3g}" for v in cal.volumes_m3))
    t.add_row("hot part of V2, measured / used \\[l]",
              f"{1e3 * cal.measured_boost_hot_volume_m3:.3g} / {1e3 * cal.boost_hot_volume_m3:.3g}")
    t.add_row("eta_v up/down hysteresis, RMS: defaults -> calibrated \\[%]",
              f"{_fmt(cal.hysteresis_before_pct)} -> {_fmt(cal.hysteresis_after_pct)}")
    Console().print(t)
    edge = [name for name, e in zip(("air path", "manifold"), cal.info.get("tau_at_grid_edge", ())) if e]
    if edge:
        print(f"cellctl: note: the {' and '.join(edge)} time constant is at the end of the searched range: "
              "other up/down hysteresis of this sweep outweighs the lag (an effective value, not the sensor's)",
              file=sys.stderr)
    print(f"use it: cellctl analyze REC.mf4 --calibration {out}", file=sys.stderr)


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
