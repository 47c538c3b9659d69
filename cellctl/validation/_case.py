"""One validation case on the simulated engine, exactly as a campaign would run it.

The sweep goes through the same code as ``cellctl sweep`` and the daemon: the
SimAdapter (pace ``max``), :func:`cellctl.sweep_runner.run_sweep` with the closed-loop
controller and the engine's limit monitor, an MDF4 recording, then
:func:`sweeps.analysis.analyze_sweep`. Controller and analysis get only what a real
cell has (:mod:`cellctl.calibration`): the feed-forward learnt from a first slow sweep
(``case.feedforward``), the thermocouple lag identified on one fast calibration sweep
of the same cell, the volumes of the engine file (optionally tuned on that sweep).
The result is scored against the simulator's steady-state eta_v at the same speed,
cams and throttle reserve (:func:`cellctl.sim_reference.simulator_reference`).
"""

from __future__ import annotations

import functools
import tempfile
import time
from pathlib import Path

from cellctl.validation.study import T_HIGH_S, T_LOW_S, CaseResult, StudyCase, plan_cases

#: low manifold pressure of every sweep [Pa] (as ``cellctl sweep``'s default)
P_MIN_PA = 30e3
#: control period = recording sample time [s] (100 Hz, as the daemon)
CONTROL_PERIOD_S = 0.01


@functools.lru_cache(maxsize=8)
def _engine(engine_path: str | None, profile: str = "cell"):
    from simulator import load_engine

    return load_engine(engine_path, profile=profile)


def build_sweep(case: StudyCase):
    """The case's DualRampSweep: p_min 30 kPa up to the engine's full-load p_im at this
    speed (the rule of ``cellctl sweep``), the engine's default cams and throttle reserve."""
    from cellctl.sweep_range import default_p_max_pa
    from cellctl.control.limits import LimitConfig
    from sweeps.schedule import DualRampSweep

    eng = _engine(case.engine_path, case.profile)
    limits = LimitConfig.for_engine(eng)
    sweep = DualRampSweep(
        p_min_pa=P_MIN_PA, p_max_pa=default_p_max_pa(eng, case.speed_rpm, limits),
        t_ramp_s=case.ramp_s, t_ramp_down_s=case.ramp_down_s, speed_rpm=case.speed_rpm,
        t_low_s=T_LOW_S, t_high_s=T_HIGH_S, smoothing=case.smoothing,
        sample_time_s=CONTROL_PERIOD_S, dp_th_pa=float(eng.control.dp_th_default_pa),
        p_ambient_pa=float(eng.ambient.p_amb_pa))
    return eng, limits, sweep


def speeds_for_engine(speeds_rpm, engine_path) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(kept, dropped): the default speeds an engine can run (its limits' sweep range)."""
    lim = _engine(engine_path).limits
    kept = tuple(n for n in speeds_rpm if lim.speed_min_rpm <= n <= lim.speed_max_rpm)
    return kept, tuple(n for n in speeds_rpm if n not in kept)


def preflight(config) -> None:
    """Load the engine and build every planned sweep in this process, before any work:
    a bad engine file or an impossible sweep is the user's mistake (one line, exit 2)."""
    from cellctl.errors import UserError

    eng = _engine(config.engine_path, getattr(config, "profile", "cell"))
    lim = eng.limits
    for n in config.speeds_rpm:
        if not lim.speed_min_rpm <= n <= lim.speed_max_rpm:
            raise UserError(f"--speeds: {n:g} rpm is outside the engine's sweep range "
                            f"{lim.speed_min_rpm:g} .. {lim.speed_max_rpm:g} rpm ({eng.name})")
    for case in plan_cases(config.speeds_rpm, config.ramps_s, config.smoothings,
                           engine_path=config.engine_path, smoothing_study=config.smoothing_study,
                           asymmetric=config.asymmetric):
        build_sweep(case)  # SweepDefinitionError -> one line, exit 2 (cli.main)


@functools.lru_cache(maxsize=32)
def _reference(engine_path, metadata_key, speed_rpm, ivo_deg, evc_deg, p_grid):
    """The steady-state reference curve (cached: the grid's cases share speeds)."""
    import json

    import numpy as np

    from cellctl.sim_reference import simulator_reference

    meta = json.loads(metadata_key)
    return simulator_reference(meta, speed_rpm, ivo_deg, evc_deg, np.asarray(p_grid),
                               None if engine_path is None else Path(engine_path))


def run_simulated_case(case: StudyCase) -> CaseResult:
    """Run, record, analyse and score one case (see the module docstring)."""
    import json

    from adapters.base import make_adapter
    from cellctl.calibration import calibrate_on_cell, measured_geometry, resolve_feedforward
    from cellctl.sweep_runner import run_sweep
    from sweeps.analysis import AnalysisConfig, analyze_sweep, with_reference
    from sweeps.calibration import apply_calibration

    t0 = time.perf_counter()
    eng, limits, sweep = build_sweep(case)
    plant = _plant(case, eng)
    try:  # learned and calibrated in the cell (the plant), with the engine file's volumes
        feedforward = resolve_feedforward(case.feedforward, plant, sweep, limits, case.seed)
        calibration, _ = calibrate_on_cell(plant, limits, feedforward=case.feedforward,
                                           tune_volumes=case.tune_volumes, seed=case.seed,
                                           geometry=measured_geometry(eng))
    except RuntimeError as exc:  # a learning or calibration sweep that did not record
        return CaseResult(case, wall_s=time.perf_counter() - t0, simulated_s=sweep_sim_s(sweep),
                          failure=str(exc))
    with tempfile.TemporaryDirectory(prefix="cellctl-validate-") as tmp:
        out_path = Path(tmp) / "case.mf4"
        with make_adapter("sim", engine=plant, pace="max", seed=case.seed, speed_rpm=case.speed_rpm,
                          p_im_pa=sweep.p_min_pa, control_period_s=CONTROL_PERIOD_S) as cell:
            outcome = run_sweep(cell, sweep, controller="closed", limits=limits, out_path=out_path,
                                metadata={"command": "cellctl validate"}, engine=eng,
                                feedforward=feedforward)
        t_sim = time.perf_counter() - t0
        if outcome.status != "recorded":
            return CaseResult(case, wall_s=time.perf_counter() - t0, simulated_s=sweep_sim_s(sweep),
                              extra={"tracking": outcome.tracking},
                              failure=f"sweep {outcome.status}: {outcome.reason}")
        result = analyze_sweep(outcome.recording_path, apply_calibration(AnalysisConfig(), calibration))
    sweep_md = result.metadata.get("sweep") or {}
    ref, note = _plant_reference(case, plant, result, sweep) if plant is not eng else _reference(
        case.engine_path, json.dumps({"engine_file_sha256": result.metadata.get(
        "engine_file_sha256"), "simulator_profile": result.metadata.get("simulator_profile"),
        "sweep": {"dp_th_pa": sweep_md.get("dp_th_pa", sweep.dp_th_pa)}}),
        float(case.speed_rpm), float(result.ivo_deg), float(result.evc_deg), tuple(result.p_im_pa))
    if ref is None:
        return CaseResult(case, wall_s=time.perf_counter() - t0, simulated_s=sweep_sim_s(sweep),
                          failure=note or "no steady-state reference")
    result = with_reference(result, ref)
    tr = outcome.tracking
    extra = {"p_max_pa": sweep.p_max_pa, "sweep_wall_s": t_sim,
             "tracking_rms_pct": tr.get("rms_error_pct"),
             "rate_asymmetry_pct": tr.get("rate_asymmetry_pct"),
             "rate_up_pa_s": tr.get("rate_up_pa_s"), "rate_down_pa_s": tr.get("rate_down_pa_s"),
             "dra_coverage": result.quality.dra_coverage_fraction,
             "reference_coverage": result.reference_coverage,
             "hysteresis_observer_rms_pct": result.quality.hysteresis_rms_pct,
             "hysteresis_maf_rms_pct": result.quality.hysteresis_maf_rms_pct,
             "feedforward": case.feedforward,
             "tc_tau_air_s": calibration.thermocouple_tau_s[1], "tc_tau_im_s": calibration.thermocouple_tau_s[2],
             "volume_factors": [v / m for v, m in zip(calibration.volumes_m3, calibration.measured_volumes_m3)],
             "boost_hot_volume_m3": calibration.boost_hot_volume_m3}
    if note:
        extra["note"] = note
    return CaseResult(case, errors=result.errors, wall_s=time.perf_counter() - t0,
                      simulated_s=sweep_sim_s(sweep), extra=_plain(extra))


def _plant(case: StudyCase, eng):
    """The engine in the cell: ``eng``, or its perturbation for the case's seed (``--perturb``).

    The perturbed engine is cached per seed, so the feed-forward learning and the
    calibration sweep (cached per engine object) run once per seed and process."""
    if not getattr(case, "perturb", 0.0):
        return eng
    return _perturbed(case.engine_path, case.profile, int(case.seed), float(case.perturb))


@functools.lru_cache(maxsize=16)
def _perturbed(engine_path, profile, seed: int, perturb: float):
    from cellctl.validation.perturb import perturbed_engine

    return perturbed_engine(_engine(engine_path, profile), seed, perturb)


def _plant_reference(case: StudyCase, plant, result, sweep):
    """Steady state of the perturbed plant itself (not cached: one engine per seed)."""
    from cellctl.sim_reference import simulator_reference

    sweep_md = result.metadata.get("sweep") or {}
    meta = {"simulator_profile": plant.profile,
            "sweep": {"dp_th_pa": sweep_md.get("dp_th_pa", sweep.dp_th_pa)}}
    return simulator_reference(meta, float(case.speed_rpm), float(result.ivo_deg),
                               float(result.evc_deg), result.p_im_pa, engine_path=plant)


def sweep_sim_s(sweep) -> float:
    from sweeps.schedule import breakpoints

    return float(breakpoints(sweep).t_sweep)


def _plain(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        try:
            v = float(v)
            out[k] = v if v == v else None
        except (TypeError, ValueError):
            out[k] = v
    return out
