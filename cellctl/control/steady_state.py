"""Is the cell at steady state? Drift criteria on the measured air charge and manifold temperature.

:mod:`cellctl.control.stability` decides when the *operating point* (speed, p_im, cams)
has been reached: seconds. The *thermal* state takes much longer: after a sweep the
port and chamber walls are still hot from the high-load part, the charge they heat is
lighter, and the air flow at the same p_im creeps up for minutes as they cool (on the
simulated cell's ``cell`` profile, 10.8 % low right after a 1000 rpm sweep, 0.8 % low
60 s later, 0.15 % after ~95 s; at 6000 rpm settled within 5 s). A steady-state test
cell waits for such drifts to end before it averages a point (CyFlex's "stable" flag is a
slope test of the same kind); so does cellctl, before a ramp (``[control] settle =
"steady"``) and at a steady-state check point (``[sweeps.auto_ramp] check_points``).

The drift of a channel is the least-squares slope of its samples over the last
``window_s``. The air charge is judged on ``q = mdot_maf * T_im / p_im``: at a fixed speed
and steady state it is proportional to eta_v (5.13), and dividing by p_im keeps the small
pressure wander of the controller out of it. Only sensor channels are read.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Mapping

import numpy as np


@dataclass(frozen=True)
class SteadyStateCriteria:
    """When the thermal state counts as steady (all over the last ``window_s``).

    Attributes
    ----------
    window_s : float
        Sliding window of the slope fits [s].
    max_charge_drift_pct_per_min : float
        Largest |slope| of ``q = mdot_maf T_im / p_im`` [% of its mean per minute]. With a
        wall time constant tau the remaining offset is slope x tau: 0.6 %/min leaves
        0.24 % at tau = 24 s (the 1000 rpm port walls of the simulated cell).
    max_t_im_drift_k_per_min : float or None
        Largest |slope| of ``t_im_k`` [K/min]; None: not judged (the manifold wall lags
        the cylinder's and would hold the cell long after eta_v has settled).
    min_s, max_s : float
        Never steady before ``min_s``; after ``max_s`` the caller stops waiting (and says
        so: a point that never settles is reported, not silently averaged).
    """

    window_s: float = 20.0
    max_charge_drift_pct_per_min: float = 0.6
    max_t_im_drift_k_per_min: float | None = None
    min_s: float = 0.0
    max_s: float = 180.0


def drift_per_min(t_s: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(slope, standard error of the slope) of ``y`` over ``t_s`` by least squares, per minute.

    ``slope = sum((t - t_mean)(y - y_mean)) / sum((t - t_mean)^2)``; its standard error is
    the residual standard deviation over ``sqrt(sum((t - t_mean)^2))``. NaN when fewer than
    three finite samples or no spread in time.
    """
    t, y = np.asarray(t_s, float), np.asarray(y, float)
    ok = np.isfinite(t) & np.isfinite(y)
    t, y = t[ok], y[ok]
    if t.size < 3:
        return math.nan, math.nan
    tc = t - t.mean()
    sxx = float(np.dot(tc, tc))
    if sxx <= 0.0:
        return math.nan, math.nan
    slope = float(np.dot(tc, y - y.mean()) / sxx)
    resid = y - y.mean() - slope * tc
    se = float(math.sqrt(float(np.dot(resid, resid)) / (t.size - 2) / sxx))
    return 60.0 * slope, 60.0 * se


class SteadyStateWindow:
    """Sliding window of the sensor channels; :meth:`steady` applies the criteria.

    Fed one measurement (a mapping of channel values) per control period with its time.
    ``last`` holds the figures of the last judgement (they go into the recording's
    metadata), :meth:`means` the window's means of the channels a steady point reports.
    """

    CHANNELS = ("speed_rpm", "p_im_pa", "t_im_k", "mdot_maf_kg_s", "p_em_pa", "t_em_k")

    def __init__(self, crit: SteadyStateCriteria, dt: float):
        self.c = crit
        n = max(3, int(round(crit.window_s / dt)))
        self.t: deque[float] = deque(maxlen=n)
        self.v: dict[str, deque] = {k: deque(maxlen=n) for k in self.CHANNELS}
        self.last: dict = {}

    def clear(self) -> None:
        self.t.clear()
        for d in self.v.values():
            d.clear()

    def add(self, t_s: float, values: Mapping[str, float]) -> None:
        self.t.append(float(t_s))
        for k, d in self.v.items():
            d.append(float(values.get(k, math.nan)))

    def full(self) -> bool:
        return len(self.t) == self.t.maxlen

    def charge(self) -> np.ndarray:
        """``q = mdot_maf T_im / p_im`` of the window's samples [kg K / (s Pa)]."""
        m, t, p = (np.asarray(self.v[k], float) for k in ("mdot_maf_kg_s", "t_im_k", "p_im_pa"))
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(p > 0, m * t / p, np.nan)

    def steady(self) -> bool:
        """Whether every judged drift is within its limit over a full window."""
        if not self.full():
            return False
        t = np.asarray(self.t, float)
        q = self.charge()
        q_mean = float(np.nanmean(q)) if np.isfinite(q).any() else math.nan
        slope, se = drift_per_min(t, q)
        d = {"window_s": float(t[-1] - t[0]),
             "charge_drift_pct_per_min": 100.0 * slope / q_mean if q_mean > 0 else math.nan,
             "charge_drift_se_pct_per_min": 100.0 * se / q_mean if q_mean > 0 else math.nan}
        ok = math.isfinite(d["charge_drift_pct_per_min"]) and \
            abs(d["charge_drift_pct_per_min"]) <= self.c.max_charge_drift_pct_per_min
        if self.c.max_t_im_drift_k_per_min is not None:
            s_t, _ = drift_per_min(t, np.asarray(self.v["t_im_k"], float))
            d["t_im_drift_k_per_min"] = s_t
            ok = ok and math.isfinite(s_t) and abs(s_t) <= self.c.max_t_im_drift_k_per_min
        self.last = d
        return bool(ok)

    def means(self) -> dict[str, float]:
        """Mean of each channel over the window, the sample count and the standard error
        of the air flow's mean (``std / sqrt(n)``, white noise assumed) [channel units]."""
        out: dict[str, float] = {}
        for k, d in self.v.items():
            a = np.asarray(d, float)
            out[k] = float(np.nanmean(a)) if np.isfinite(a).any() else math.nan
        m = np.asarray(self.v["mdot_maf_kg_s"], float)
        m = m[np.isfinite(m)]
        out["n_samples"] = float(m.size)
        out["mdot_maf_se_kg_s"] = float(m.std(ddof=1) / math.sqrt(m.size)) if m.size > 1 else math.nan
        return out
