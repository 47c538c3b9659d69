"""Stability of the operating point before a sweep starts (CyFlex-style criteria).

A test-cell engineer expects a point to be declared stable by explicit, stored criteria
(range, deviation from target, standard deviation over a window, with a timeout), not by
a fixed wait. :class:`StabilityCriteria` holds them; :class:`StabilityWindow` is fed one
measurement per control period and judges the last ``window_s``. The figures of the
last judged window (``last``) go into the recording's metadata with the verdict.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StabilityCriteria:
    """When the operating point counts as stable (all over the last ``window_s``).

    Attributes
    ----------
    window_s : sliding window [s].
    speed_range_rpm : max - min of measured speed in the window.
    speed_tolerance_rpm : |mean speed - sweep speed|.
    p_im_tolerance_pct : |mean p_im - p_min| in % of the swept range (at least
        ``p_im_tolerance_min_pa``).
    p_im_std_pct : standard deviation of p_im in % of the swept range (at least
        ``p_im_std_min_pa``; sensor noise alone must pass).
    cam_tolerance_deg : |mean cam - demanded cam| for IVO and EVC.
    min_time_s : never declare stability earlier than this after the approach starts.
    timeout_s : give up (sweep failed) after this long [s of cell time].
    """

    window_s: float = 2.0
    speed_range_rpm: float = 15.0
    speed_tolerance_rpm: float = 25.0
    p_im_tolerance_pct: float = 1.0
    p_im_tolerance_min_pa: float = 800.0
    p_im_std_pct: float = 0.5
    p_im_std_min_pa: float = 500.0
    cam_tolerance_deg: float = 1.0
    min_time_s: float = 2.0
    timeout_s: float = 60.0



class StabilityWindow:
    """Sliding window of speed, p_im and cams; :meth:`stable` applies the criteria."""

    def __init__(self, crit: StabilityCriteria, sweep: DualRampSweep, dt: float):
        self.c, self.s = crit, sweep
        n = max(2, int(round(crit.window_s / dt)))
        self.speed, self.p_im = deque(maxlen=n), deque(maxlen=n)
        self.ivo, self.evc = deque(maxlen=n), deque(maxlen=n)
        rng = sweep.p_max_pa - sweep.p_min_pa
        self.p_tol = max(crit.p_im_tolerance_pct / 100 * rng, crit.p_im_tolerance_min_pa)
        self.p_std = max(crit.p_im_std_pct / 100 * rng, crit.p_im_std_min_pa)
        self.last: dict = {}

    def add(self, v) -> None:
        for dq, ch in ((self.speed, "speed_rpm"), (self.p_im, "p_im_pa"), (self.ivo, "ivo_deg"),
                       (self.evc, "evc_deg")):
            dq.append(v.get(ch, math.nan))

    def stable(self) -> bool:
        c, s = self.c, self.s
        if len(self.speed) < self.speed.maxlen:
            return False
        sp, p = np.asarray(self.speed), np.asarray(self.p_im)
        if not (np.isfinite(sp).all() and np.isfinite(p).all()):
            return False
        d = {"speed_range_rpm": float(sp.max() - sp.min()),
             "speed_error_rpm": float(abs(sp.mean() - s.speed_rpm)),
             "p_im_error_pa": float(abs(p.mean() - s.p_min_pa)), "p_im_std_pa": float(p.std())}
        ok = (d["speed_range_rpm"] <= c.speed_range_rpm and d["speed_error_rpm"] <= c.speed_tolerance_rpm
              and d["p_im_error_pa"] <= self.p_tol and d["p_im_std_pa"] <= self.p_std)
        for dq, want, key in ((self.ivo, s.ivo_deg, "ivo_error_deg"), (self.evc, s.evc_deg, "evc_error_deg")):
            if want is not None:
                err = float(abs(np.nanmean(np.asarray(dq)) - want))
                d[key] = err
                ok = ok and err <= c.cam_tolerance_deg
        self.last = d
        return ok
