"""Automatic tuning of the air-path PID gains on the simulated engine (beyond the thesis).

The thesis set its gains ad hoc and listed automatic tuning as further work (Sec. 7.3.2,
method.md 7). Here the gains are found by a derivative-free **pattern search in log
space** over the four gains that matter (throttle kp, ki; wastegate kp, ki), each
candidate scored by running real sweeps through :func:`cellctl.sweep_runner.run_sweep`
on a :class:`adapters.sim.SimAdapter`, i.e. exactly the loop that will use the gains.
The default tuning sweeps are 3 s ramps (the hard case: where the thesis's PID-only
loop failed) at 2000 and 4000 rpm.

Cost of a candidate, averaged over the tuning sweeps (short ramps at a low and a high
speed, where the air path is slowest and fastest)::

    J = rms_error_pct + 0.5 * max_error_pct + 0.2 * |rate_asymmetry_pct| + 2 * chatter

``chatter`` is the throttle's total variation beyond what the feed-forward demands
(sum |d throttle| / sum |d throttle_ff| - 1, floored at 0): it penalises gains that
amplify sensor noise into the actuator, which excites the gas dynamics the observer
cannot model (the thesis's warning against high gains). A failed sweep (limit trip,
instability) costs 1000.

The feed-forward preview times of :class:`~cellctl.control.airpath.AirPathGains` are
searched the same way (the turbo lag the wastegate feed-forward must lead by).

The search: start from the current gains (the gains file, so running the tuner again
continues from where the last run stopped; ``start_gains`` in the file records it), try each gain x and / by ``step`` (2 at first),
keep any improvement, shrink the step to its square root when no move helps, stop at
``min_step`` or after ``budget`` evaluations. Deterministic (fixed sensor seed).
The result is written as JSON (:data:`cellctl.control.airpath.GAINS_FILE` by default),
with its provenance, and loaded by the controller.
"""

from __future__ import annotations

import json
import math
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from cellctl.control.airpath import GAINS_FILE, AirPathGains, load_gains
from cellctl.control.feedforward import max_steady_p_im_pa
from cellctl.control.pid import PidGains

FAILED_COST = 1000.0
TUNED = (("throttle", "kp"), ("throttle", "ki"), ("wastegate", "kp"), ("wastegate", "ki"),
         ("preview", "wastegate"), ("preview", "throttle"))
PREVIEW_START_S = {"throttle": 0.05, "wastegate": 0.3}
# The search box. The integral gains have floors so the loops keep correcting a
# feed-forward map that is wrong (a real engine's, from recorded data) within a few
# seconds, even though on the simulator the map is nearly perfect and the search would
# otherwise let them decay; preview beyond 1 s is no longer a lag compensation.
BOUNDS = {("throttle", "kp"): (0.01, 3.0), ("throttle", "ki"): (0.3, 30.0),
          ("wastegate", "kp"): (0.001, 0.1), ("wastegate", "ki"): (0.005, 0.5),
          ("preview", "wastegate"): (0.0, 1.0), ("preview", "throttle"): (0.0, 0.5)}


@dataclass
class TuningResult:
    gains: AirPathGains
    cost: float
    start_cost: float
    evaluations: int
    history: list[dict] = field(default_factory=list)
    per_sweep: list[dict] = field(default_factory=list)
    start: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = self.gains.to_dict()
        d.update(cost=self.cost, start_cost=self.start_cost, evaluations=self.evaluations,
                 start_gains=self.start, per_sweep=self.per_sweep, history=self.history)
        return d


def _get(g: AirPathGains, loop: str, name: str) -> float:
    if loop == "preview":
        return getattr(g, f"preview_{name}_s")
    return getattr(getattr(g, loop), name)


def _with(g: AirPathGains, loop: str, name: str, value: float) -> AirPathGains:
    if loop == "preview":
        return replace(g, **{f"preview_{name}_s": value})
    pid = getattr(g, loop)
    return replace(g, **{loop: replace(pid, **{name: value})})


def _chatter(df, ff_col: str = "throttle_ff") -> float:
    th = df["throttle_deg"].to_numpy(float)
    tv = float(np.nansum(np.abs(np.diff(th))))
    ref = float(np.nansum(np.abs(np.diff(df[ff_col].to_numpy(float))))) if ff_col in df else 0.0
    if ref <= 0:
        ref = 2.0 * (np.nanmax(th) - np.nanmin(th)) + 1e-9
    return max(tv / ref - 1.0, 0.0)


def sweep_cost(outcome, df=None) -> tuple[float, dict]:
    """Cost of one sweep outcome (see the module docstring) and its figures."""
    if outcome.status != "recorded":
        return FAILED_COST, {"status": outcome.status, "reason": outcome.reason}
    tr = outcome.tracking
    chatter = 0.0
    if df is not None:
        chatter = _chatter(df)
    parts = {"rms_error_pct": tr["rms_error_pct"], "max_error_pct": tr["max_error_pct"],
             "rate_asymmetry_pct": tr["rate_asymmetry_pct"], "chatter": chatter}
    j = (tr["rms_error_pct"] + 0.5 * tr["max_error_pct"] + 0.2 * abs(tr["rate_asymmetry_pct"])
         + 2.0 * chatter)
    if not math.isfinite(j):
        return FAILED_COST, parts
    return float(j), parts


def default_tuning_sweeps(engine, speeds_rpm: Sequence[float] = (2000.0, 4000.0), ramp_s: float = 3.0):
    """Short dual ramps across the throttled and boosted range at each speed."""
    import numpy as np

    from sweeps.schedule import DualRampSweep

    lim = engine.limits
    p_amb = float(engine.ambient.p_amb_pa)
    out = []
    for n in speeds_rpm:
        p_max = min(float(np.interp(n, lim.full_load.speed_rpm, lim.full_load.p_im_max_pa)),
                    lim.p_im_max_pa - 15e3)
        reach = max_steady_p_im_pa(engine, n, dp_th_pa=float(engine.control.dp_th_default_pa))
        p_max = min(p_max, 0.95 * reach, reach - 5e3)
        out.append(DualRampSweep(p_min_pa=35e3, p_max_pa=p_max, t_ramp_s=ramp_s, speed_rpm=n,
                                 t_low_s=1.5, t_high_s=1.5, smoothing=0.2, p_ambient_pa=p_amb,
                                 dp_th_pa=float(engine.control.dp_th_default_pa)))
    return out


def evaluate(gains: AirPathGains, sweeps, make_cell: Callable, *, limits, engine=None,
             feedforward=None, ff_dp_th_pa: float | None = None) -> tuple[float, list[dict]]:
    """Mean cost of ``gains`` over ``sweeps``, each on a fresh cell from ``make_cell(sweep)``.

    ``ff_dp_th_pa``: throttle reserve the feed-forward maps are built with (from
    ``engine``); None (default) the sweep's own, as :func:`run_sweep` does. 0 gives
    the thesis's deliberately wrong map (Sec. 7.3.2 b); on this simulator that makes
    3 s ramps untrackable for any gains and the search degenerates, so the default
    tunes on the production map and :data:`BOUNDS` keeps the integral gains up.
    """
    from cellctl.sweep_runner import StabilityCriteria, feedforward_for_sweep, run_sweep
    from sweeps.recording_io import read_recording

    costs, parts = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i, sw in enumerate(sweeps):
            ff_sweep = sw if ff_dp_th_pa is None else replace(sw, dp_th_pa=ff_dp_th_pa)
            ff = feedforward if feedforward is not None else (
                feedforward_for_sweep(engine, ff_sweep) if engine is not None else None)
            with make_cell(sw) as cell:
                out = run_sweep(cell, sw, controller="closed", limits=limits,
                                out_path=Path(tmp) / f"t{i}.mf4", metadata={}, gains=gains,
                                feedforward=ff, engine=engine,
                                stability=StabilityCriteria(timeout_s=30.0))
            df = None
            if out.status == "recorded":
                df, _ = read_recording(out.recording_path)
                if ff is not None:
                    df["throttle_ff"] = [ff.throttle(sw.speed_rpm, p) for p in df["p_im_target_pa"]]
            c, p = sweep_cost(out, df)
            costs.append(c)
            parts.append({"speed_rpm": sw.speed_rpm, "t_ramp_s": sw.t_ramp_s, "cost": c, **p})
    return float(np.mean(costs)), parts


def tune_gains(make_cell: Callable, sweeps, *, limits, start: AirPathGains | None = None,
               engine=None, feedforward=None, budget: int = 40, step: float = 2.0,
               min_step: float = 1.15, progress: Callable[[int, float, AirPathGains], None] | None = None,
               ff_dp_th_pa: float | None = None) -> TuningResult:
    """Pattern search over the PID gains (see the module docstring and :func:`evaluate`)."""
    g = start or load_gains()
    start_gains = g.to_dict()
    for name, v in PREVIEW_START_S.items():  # a multiplicative search cannot leave zero
        if _get(g, "preview", name) <= 0.0:
            g = _with(g, "preview", name, v)
    best, parts = evaluate(g, sweeps, make_cell, limits=limits, engine=engine, feedforward=feedforward,
                            ff_dp_th_pa=ff_dp_th_pa)
    start_cost = best
    n_eval = 1
    history = [{"eval": 0, "cost": best, "gains": g.to_dict()}]
    if progress:
        progress(n_eval, best, g)
    while step >= min_step and n_eval < budget:
        improved = False
        for loop, name in TUNED:
            for factor in (step, 1.0 / step):
                if n_eval >= budget:
                    break
                lo, hi = BOUNDS[(loop, name)]
                value = min(max(_get(g, loop, name) * factor, lo), hi)
                if value == _get(g, loop, name):
                    continue
                cand = _with(g, loop, name, value)
                c, p = evaluate(cand, sweeps, make_cell, limits=limits, engine=engine,
                                feedforward=feedforward, ff_dp_th_pa=ff_dp_th_pa)
                n_eval += 1
                history.append({"eval": n_eval - 1, "cost": c, "move": f"{loop}.{name} x{factor:.3g}"})
                if c < best - 1e-9:
                    best, g, parts, improved = c, cand, p, True
                    if progress:
                        progress(n_eval, best, g)
                    break  # keep going in this direction next round
        if not improved:
            step = math.sqrt(step)
    return TuningResult(gains=replace(g, source="tuned"), cost=best, start_cost=start_cost,
                        evaluations=n_eval, history=history, per_sweep=parts, start=start_gains)


def save_gains(result: TuningResult, path: str | Path = GAINS_FILE, provenance: dict | None = None) -> Path:
    """Write the tuned gains (and how they were found) where :func:`load_gains` reads them."""
    d = result.to_dict()
    d["source"] = "cellctl.control.tuning"
    d.update(provenance or {})
    path = Path(path)
    path.write_text(json.dumps(d, indent=1) + "\n")
    return path


__all__ = ["TuningResult", "tune_gains", "evaluate", "sweep_cost", "default_tuning_sweeps",
           "save_gains", "PidGains"]
