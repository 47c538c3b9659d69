"""What a cell knows of its engine before the night: measured geometry, learned
feed-forward, identified sensor calibration.

A real cell does not know its engine's steady state, its thermocouples' lag or the exact
volumes its observer should use; it measures or learns them on the engine (thesis
Sec. 5.4, 6.3, 6.5). The simulated cell does the same, so a dry run plans from what a
real night would have:

* :func:`measured_geometry`: volumes as the engine file gives them (a user's CAD or
  water-fill figures) and the hot part of the boost volume from the pipe lengths the
  engine file gives (compressor -> cooler over the whole boost path, equal cross
  sections assumed: the user's first guess; the volume tuning refines it), never the
  simulator's own cell split.
* :func:`learned_feedforward`: the feed-forward maps learnt from a slow first sweep run
  on the PIDs alone (``maps_from_recording``), instead of the simulator's exact
  steady state.
* :func:`calibrate_on_cell`: one fast calibration sweep, then
  :func:`sweeps.calibration.identify_calibration` (thermocouple lag, optionally tuned
  volumes).

Heavy imports stay inside the functions so ``cellctl --help`` is fast.
"""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

#: feed-forward choices of ``validate`` / ``sweep``: learned from a first slow sweep,
#: the simulator's exact steady state, or none (PID alone)
FEEDFORWARD_CHOICES = ("learned", "exact", "none")
#: ramp time of the slow first sweep the feed-forward is learnt from [s]
LEARN_RAMP_S = 60.0
#: ramp time and preferred speed of the calibration sweep
CALIBRATION_RAMP_S = 10.0
CALIBRATION_SPEED_RPM = 3000.0


def measured_geometry(engine) -> tuple[tuple[float, float, float], float]:
    """(V1, V2, V3) and the hot part of V2 [m^3] as a user has them from the engine file.

    The hot part is V2 times the compressor-to-cooler pipe's share of the boost path's
    length (``[gas_dynamics]`` pipe lengths); 0 when the file gives no lengths.
    """
    vols = tuple(float(v) for v in engine.volumes_m3)
    gd = getattr(engine, "gas_dynamics", None)
    try:
        l_hot = float(gd.boost_pipe1_length_m)
        l_all = l_hot + float(gd.cooler_length_m) + float(gd.boost_pipe2_length_m)
    except (AttributeError, TypeError, ValueError):
        return vols, 0.0
    if not (l_hot > 0 and l_all > l_hot):
        return vols, 0.0
    return vols, vols[1] * l_hot / l_all


def calibration_speed_rpm(engine) -> float:
    """Speed of the calibration sweep: 3000 rpm inside the engine's sweep range."""
    lim = engine.limits
    return float(min(max(CALIBRATION_SPEED_RPM, lim.speed_min_rpm), lim.speed_max_rpm))


def _run(engine, sweep, limits, out_path: Path, *, seed: int, feedforward, command: str,
         sim_options: tuple = ()):
    from adapters.base import make_adapter
    from cellctl.sweep_runner import run_sweep

    with make_adapter("sim", engine=engine, pace="max", seed=seed, speed_rpm=sweep.speed_rpm,
                      p_im_pa=sweep.p_min_pa, control_period_s=sweep.sample_time_s,
                      **dict(sim_options)) as cell:
        return run_sweep(cell, sweep, controller="closed", limits=limits, out_path=out_path,
                         metadata={"command": command}, engine=engine, feedforward=feedforward)


_LEARNED: dict = {}
_CALIBRATED: dict = {}


def _learned(engine, sweep, limits, seed: int, sim_options: tuple):
    from cellctl.control.feedforward import maps_from_recording
    from sweeps.recording_io import read_recording

    sweep = replace(sweep, t_ramp_s=LEARN_RAMP_S, t_ramp_down_s=None, smoothing=0.2)
    with tempfile.TemporaryDirectory(prefix="cellctl-learn-") as tmp:
        out = _run(engine, sweep, limits, Path(tmp) / "learn.mf4", seed=seed + 1, feedforward=False,
                   command="feed-forward learning sweep (PID alone)", sim_options=sim_options)
        if out.status != "recorded":
            raise RuntimeError(f"feed-forward learning sweep {out.status}: {out.reason}")
        df, _ = read_recording(out.recording_path)
    maps = maps_from_recording(df, source=f"learned from a {LEARN_RAMP_S:g} s sweep on the PIDs alone")
    maps.info["learning_tracking"] = {k: out.tracking.get(k) for k in ("rms_error_pct", "rate_asymmetry_pct")}
    return maps


def learned_feedforward(engine, sweep, limits, seed: int = 0, sim_options: tuple = ()):
    """Feed-forward maps learnt from a slow (``LEARN_RAMP_S``, smoothing 0.2) first sweep
    over the same range, speed and cams run on the PIDs alone: what a real cell has after
    its first sweep. Cached per engine and operating point (any ramp time or smoothing of
    the sweep itself shares the one learning sweep). ``sim_options``: further SimAdapter
    options as ``(name, value)`` pairs (the simulated cell must be the one the sweeps run on)."""
    key = (id(engine), sweep.speed_rpm, sweep.ivo_deg, sweep.evc_deg, sweep.dp_th_pa, sweep.p_min_pa,
           sweep.p_max_pa, limits, seed, sim_options)
    if key not in _LEARNED:
        _LEARNED[key] = (engine, _learned(engine, sweep, limits, seed, sim_options))  # engine kept: id stays unique
    return _LEARNED[key][1]


def resolve_feedforward(choice: str, engine, sweep, limits, seed: int = 0, sim_options: tuple = ()):
    """``run_sweep``'s ``feedforward=`` for a choice of :data:`FEEDFORWARD_CHOICES`."""
    if choice == "learned":
        return learned_feedforward(engine, sweep, limits, seed, sim_options)
    if choice == "none":
        return False
    if choice == "exact":
        return None  # run_sweep builds the simulator's steady-state maps from engine=
    raise ValueError(f"feed-forward {choice!r} is not one of {', '.join(FEEDFORWARD_CHOICES)}")


def calibrate_on_cell(engine, limits, *, feedforward: str = "learned", tune_volumes: bool = False,
                      seed: int = 0, sim_options: tuple = (), geometry=None):
    """Run one fast calibration sweep on the simulated cell and identify its calibration.

    ``geometry``: ``((V1, V2, V3), hot part of V2)`` as the user has them; None:
    :func:`measured_geometry` of ``engine`` (``cellctl validate --perturb`` passes the
    engine file's while ``engine`` is the perturbed cell).
    Returns ``(CellCalibration, tracking dict of the calibration sweep)``; cached per
    engine object and options.
    """
    key = (id(engine), limits, feedforward, tune_volumes, seed, sim_options, geometry)
    if key not in _CALIBRATED:
        _CALIBRATED[key] = (engine, _calibrate(engine, limits, feedforward, tune_volumes, seed, sim_options,
                                               geometry))
    return _CALIBRATED[key][1]


def _calibrate(engine, limits, feedforward: str, tune_volumes: bool, seed: int, sim_options: tuple,
               geometry=None):
    from cellctl.sweep_range import default_p_max_pa
    from sweeps.calibration import identify_calibration
    from sweeps.schedule import DualRampSweep

    speed = calibration_speed_rpm(engine)
    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=default_p_max_pa(engine, speed, limits),
                          t_ramp_s=CALIBRATION_RAMP_S, speed_rpm=speed, t_low_s=10.0, t_high_s=10.0,
                          smoothing=0.2, sample_time_s=0.01, dp_th_pa=float(engine.control.dp_th_default_pa),
                          p_ambient_pa=float(engine.ambient.p_amb_pa))
    vols, hot = measured_geometry(engine) if geometry is None else geometry
    with tempfile.TemporaryDirectory(prefix="cellctl-calibrate-") as tmp:
        out = _run(engine, sweep, limits, Path(tmp) / "calibration.mf4", seed=seed + 2,
                   feedforward=resolve_feedforward(feedforward, engine, sweep, limits, seed, sim_options),
                   command="calibration sweep", sim_options=sim_options)
        if out.status != "recorded":
            raise RuntimeError(f"calibration sweep {out.status}: {out.reason}")
        cal = identify_calibration(out.recording_path, vols, hot, tune_volumes=tune_volumes)
    cal.source = f"calibration sweep {speed:g} rpm, {CALIBRATION_RAMP_S:g} s ramps (simulated cell)"
    return cal, dict(out.tracking)
