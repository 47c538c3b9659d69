"""How well a recorded sweep followed its target: the controller figures of issue 4.

:func:`tracking_metrics` works on arrays (a recording's ``time_s``, ``p_im_pa`` and
``p_im_target_pa``) and the sweep definition:

``rms_error_pct``
    RMS of ``p_im - p_im_target`` over the whole sweep, in % of the swept range
    ``p_max - p_min`` (sensor noise included: it is what the observer sees).
``max_error_pct``
    the largest ``|p_im - p_im_target|``, same units.
``rate_up_pa_s``, ``rate_down_pa_s``, ``rate_asymmetry_pct``
    least-squares slope of p_im over the part of each ramp where p_im lies between
    20 % and 80 % of the range; asymmetry ``(|up| - |down|) / mean(|up|, |down|)`` in %
    (DRA wants it near zero). The target's own rates are given for reference.
``transition_time_s``, ``transition_time_frac``
    time the pressure sweep *stalls* in the throttled-to-boosted transition: inside the
    ramp windows [t1, t3] and [t4, t6], p_im (0.2 s moving average) moves at less than
    25 % of the target's linear ramp rate while it is within 15 % of the range of
    ambient. As a fraction of the total sweep time, which is how the thesis counts its
    ">30 % of test time wasted" for the open-loop law (Sec. 7.3.1). A tracking
    controller stalls only for the few samples where the target itself flattens.
"""

from __future__ import annotations

import numpy as np

from sweeps.schedule import breakpoints

RATE_BAND = (0.2, 0.8)
STALL_RATE_FRACTION = 0.25
STALL_AMBIENT_BAND = 0.15
SMOOTH_S = 0.2


def _slope(t: np.ndarray, p: np.ndarray) -> float:
    if t.size < 3:
        return float("nan")
    tc = t - t.mean()
    return float(np.dot(tc, p - p.mean()) / np.dot(tc, tc))


def _moving_average(y: np.ndarray, n: int) -> np.ndarray:
    if n <= 1 or y.size < n:
        return y.copy()
    k = np.ones(n) / n
    pad = n // 2
    yp = np.pad(y, (pad, n - 1 - pad), mode="edge")
    return np.convolve(yp, k, mode="valid")


def ramp_rates(t_s, p_pa, sweep) -> tuple[float, float]:
    """Up- and down-ramp rates [Pa/s] of a pressure trace (slope over the 20-80 % band)."""
    t = np.asarray(t_s, float)
    p = np.asarray(p_pa, float)
    bp = breakpoints(sweep)
    lo = sweep.p_min_pa + RATE_BAND[0] * (sweep.p_max_pa - sweep.p_min_pa)
    hi = sweep.p_min_pa + RATE_BAND[1] * (sweep.p_max_pa - sweep.p_min_pa)
    band = np.isfinite(p) & (p >= lo) & (p <= hi)
    up = band & (t >= bp.t1) & (t < bp.t4)
    down = band & (t >= bp.t4)
    return _slope(t[up], p[up]), _slope(t[down], p[down])


def tracking_metrics(t_s, p_im_pa, p_im_target_pa, sweep, p_ambient_pa: float | None = None) -> dict:
    """Tracking figures of one sweep (see the module docstring). Pressures [Pa], times [s]."""
    t = np.asarray(t_s, float)
    p = np.asarray(p_im_pa, float)
    tgt = np.asarray(p_im_target_pa, float)
    rng = sweep.p_max_pa - sweep.p_min_pa
    p_amb = sweep.p_ambient_pa if p_ambient_pa is None else float(p_ambient_pa)
    ok = np.isfinite(p) & np.isfinite(tgt)
    err = p[ok] - tgt[ok]
    out: dict = {"n_samples": int(t.size), "duration_s": float(t[-1] - t[0]) if t.size else 0.0}
    out["rms_error_pct"] = float(np.sqrt(np.mean(err ** 2)) / rng * 100) if err.size else float("nan")
    out["max_error_pct"] = float(np.max(np.abs(err)) / rng * 100) if err.size else float("nan")

    up, down = ramp_rates(t, p, sweep)
    tup, tdown = ramp_rates(t, tgt, sweep)
    out.update(rate_up_pa_s=up, rate_down_pa_s=down, target_rate_up_pa_s=tup,
               target_rate_down_pa_s=tdown)
    mean_rate = 0.5 * (abs(up) + abs(down))
    out["rate_asymmetry_pct"] = float((abs(up) - abs(down)) / mean_rate * 100) if mean_rate > 0 else float("nan")

    bp = breakpoints(sweep)
    dt = float(np.median(np.diff(t))) if t.size > 1 else sweep.sample_time_s
    ps = _moving_average(np.where(np.isfinite(p), p, np.nan), max(1, int(round(SMOOTH_S / dt))))
    rate = np.gradient(ps, t) if t.size > 2 else np.zeros_like(ps)
    nominal_up = rng / sweep.t_ramp_s
    nominal_down = rng / sweep.t_down_s
    in_up = (t >= bp.t1) & (t <= bp.t3)
    in_down = (t >= bp.t4) & (t <= bp.t6)
    near_amb = np.abs(ps - p_amb) < STALL_AMBIENT_BAND * rng
    stalled = near_amb & ((in_up & (rate < STALL_RATE_FRACTION * nominal_up))
                          | (in_down & (-rate < STALL_RATE_FRACTION * nominal_down)))
    out["transition_time_s"] = float(stalled.sum() * dt)
    out["transition_time_frac"] = float(stalled.sum() * dt / bp.t_sweep) if bp.t_sweep > 0 else float("nan")
    out["transition_p_im_mean_pa"] = float(np.mean(ps[stalled])) if stalled.any() else float("nan")
    out["p_ambient_pa"] = p_amb
    return out
