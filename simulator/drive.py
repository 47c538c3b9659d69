"""A simple way to make p_im follow a dual ramp, without the closed-loop controller.

For tests and demonstrations that need sweep recordings before (or without) the
real air-path controller (cellctl's, method.md Sec. 4.4): a feed-forward from the
engine's own steady-state curve (throttle and wastegate positions interpolated at the
target p_im) plus a small PI trim, throttle on p_im and wastegate on p2.

``dual_ramp_profile`` is a small local version of the smoothed dual-ramp target
(6.4)-(6.16); the method library's ``sweeps.schedule.dual_ramp_target`` is the
reference implementation.
"""

from __future__ import annotations

import numpy as np

from simulator.engine_file import EngineDefinition
from simulator.engine_sim import Actuators
from simulator.steady import boost_target_pa, steady_curve


def dual_ramp_profile(p_min_pa: float, p_max_pa: float, t_ramp_s: float, t_low_s: float = 10.0,
                      t_high_s: float = 10.0, smoothing: float = 0.2, sample_time_s: float = 0.01
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed dual-ramp p_im target (6.4)-(6.16): times [s] and pressures [Pa].

    Hold p_min for t_low, ramp up over t_ramp, hold p_max for t_high, ramp down, hold
    p_min for t_low. The corners are rounded by a centred moving average over
    t_smooth = f t_ramp / 2 (6.8); the breakpoints are first moved inwards by
    t_smooth/2 so the smoothed ramps still start and end at t1, t3, t4, t6 (6.10)-(6.16).
    """
    t1 = t_low_s
    t3 = t1 + t_ramp_s
    t4 = t3 + t_high_s
    t6 = t4 + t_ramp_s
    t7 = t6 + t_low_s
    t = np.arange(int(round(t7 / sample_time_s)) + 1) * sample_time_s
    ts = smoothing * t_ramp_s / 2.0
    h = ts / 2.0
    p = np.interp(t, [0.0, t1 + h, t3 - h, t4 + h, t6 - h, t7],
                  [p_min_pa, p_min_pa, p_max_pa, p_max_pa, p_min_pa, p_min_pa])
    n_half = int(round((ts / sample_time_s - 1.0) / 2.0))
    if n_half >= 1:
        k = np.ones(2 * n_half + 1) / (2 * n_half + 1)
        p = np.convolve(np.pad(p, n_half, mode="edge"), k, mode="valid")
    return t, p


class FeedForwardDriver:
    """Controller for :func:`simulator.run_schedule`: p_im follows a target profile.

    Parameters
    ----------
    eng : engine definition (the feed-forward is its steady-state curve).
    speed_rpm : operating speed [rpm]; ivo_deg/evc_deg cams (None: defaults).
    t_s, p_im_target_pa : the target profile (e.g. from :func:`dual_ramp_profile`).
    dp_th_pa : throttle reserve (6.21) (None: the engine's default).
    trim : use the PI trims (False: pure feed-forward, open loop).
    n_grid : points of the feed-forward steady curve.

    The ``targets`` attribute holds the current p_im and boost targets (recorded by
    ``run_schedule``); ``sweep`` describes the profile for the recording metadata.
    """

    def __init__(self, eng: EngineDefinition, speed_rpm: float, t_s, p_im_target_pa,
                 ivo_deg: float | None = None, evc_deg: float | None = None,
                 dp_th_pa: float | None = None, trim: bool = True, n_grid: int = 40,
                 gains: tuple[float, float, float, float] = (20.0, 40.0, 1.0, 3.0),
                 wastegate_lead_s: float = 0.3):
        self.t_s = np.asarray(t_s, dtype=float)
        self.p_tgt = np.asarray(p_im_target_pa, dtype=float)
        self.speed_rpm = float(speed_rpm)
        self.ivo = eng.cams.ivo_default_deg if ivo_deg is None else float(ivo_deg)
        self.evc = eng.cams.evc_default_deg if evc_deg is None else float(evc_deg)
        self.dp_th = eng.control.dp_th_default_pa if dp_th_pa is None else float(dp_th_pa)
        self.p_amb = eng.ambient.p_amb_pa
        grid = np.linspace(self.p_tgt.min(), self.p_tgt.max(), n_grid)
        # The steady strategy (6.21)-(6.22) has a kink where p_im + dp_th reaches ambient:
        # wastegate wide open below, boost control above (steep at first). Without grid
        # points there, interpolation would close the wastegate up to a grid cell early,
        # a boost strategy the steady-state reference does not have (p_em and eta_v off).
        knee = self.p_amb - self.dp_th
        extra = knee + np.array([0.0, 250.0, 1000.0, 2500.0])
        extra = extra[(extra > grid[0]) & (extra < grid[-1])]
        grid = np.unique(np.concatenate([grid, extra]))
        curve = steady_curve(eng, speed_rpm, grid, self.ivo, self.evc, self.dp_th)
        ok = curve["reached"].to_numpy()
        if ok.sum() < 2:
            raise ValueError("FeedForwardDriver: the target range is not reachable at this speed")
        self.ff_p = curve["p_im_pa"].to_numpy()[ok]
        self.ff_th = curve["throttle_deg"].to_numpy()[ok]
        self.ff_wg = curve["wastegate"].to_numpy()[ok]
        self.trim = trim
        self.gains = gains
        self.lead = wastegate_lead_s
        self._i_th = 0.0
        self._i_wg = 0.0
        self._t_last = None
        self.targets: dict[str, float] = {}
        self.sweep = {"speed_rpm": self.speed_rpm, "ivo_deg": self.ivo, "evc_deg": self.evc,
                      "p_min_pa": float(self.p_tgt.min()), "p_max_pa": float(self.p_tgt.max()),
                      "dp_th_pa": self.dp_th, "driver": "simulator.drive.FeedForwardDriver"}
        self.curve = curve
        # feed-forward sampled on the profile's own time base once, so a call is O(1)
        self._th_ff = np.interp(self.p_tgt, self.ff_p, self.ff_th).tolist()
        lead_tgt = np.interp(self.t_s + wastegate_lead_s, self.t_s, self.p_tgt)
        self._wg_ff = np.interp(lead_tgt, self.ff_p, self.ff_wg).tolist()
        self._p_list = self.p_tgt.tolist()
        self._t0 = float(self.t_s[0])
        self._ts = float(self.t_s[1] - self.t_s[0]) if len(self.t_s) > 1 else 1.0
        self._uniform = bool(len(self.t_s) < 3 or np.allclose(np.diff(self.t_s), self._ts))

    def _at(self, values: list, t: float) -> float:
        """Linear interpolation in a per-sample list on the profile's time base."""
        if not self._uniform:
            return float(np.interp(t, self.t_s, values))
        u = (t - self._t0) / self._ts
        if u <= 0.0:
            return values[0]
        k = int(u)
        if k >= len(values) - 1:
            return values[-1]
        f = u - k
        return values[k] + f * (values[k + 1] - values[k])

    def target_at(self, t: float) -> float:
        """The p_im target at time t [Pa]."""
        return self._at(self._p_list, t)

    def __call__(self, t: float, s: dict) -> Actuators:
        p_t = self.target_at(t)
        p2_t = boost_target_pa(p_t, self.dp_th, self.p_amb)
        self.targets = {"p_im_target_pa": p_t, "p_boost_target_pa": p2_t}
        th = self._at(self._th_ff, t)
        # the turbo lags: the wastegate feed-forward looks ahead by `lead`
        wg = self._at(self._wg_ff, t)
        dt = 0.0 if self._t_last is None else t - self._t_last
        self._t_last = t
        if self.trim:
            kp_th, ki_th, kp_wg, ki_wg = self.gains
            e_im = (p_t - s["p_im_pa"]) / 1e5
            # no wind-up while the throttle cannot help (boost-limited or saturated)
            limited = e_im > 0 and (s["p2_pa"] - s["p_im_pa"] < 0.3 * self.dp_th or th >= 90.0)
            if not limited:
                self._i_th = min(max(self._i_th + dt * ki_th * e_im, -15.0), 15.0)
            th += kp_th * e_im + self._i_th
            if p2_t > self.p_amb:
                e2 = (s["p2_pa"] - p2_t) / 1e5
                self._i_wg = min(max(self._i_wg + dt * ki_wg * e2, -0.5), 0.5)
                wg += kp_wg * e2 + self._i_wg
        return Actuators(throttle_deg=min(max(th, 0.0), 90.0),
                         wastegate=min(max(wg, 0.0), 1.0),
                         speed_demand_rpm=self.speed_rpm, ivo_deg=self.ivo, evc_deg=self.evc)


def dual_ramp_driver(eng: EngineDefinition, speed_rpm: float, p_min_pa: float, p_max_pa: float,
                     t_ramp_s: float, t_low_s: float = 10.0, t_high_s: float = 10.0,
                     smoothing: float = 0.2, **kw) -> tuple[FeedForwardDriver, float]:
    """A :class:`FeedForwardDriver` on :func:`dual_ramp_profile`; returns (driver, duration_s)."""
    t, p = dual_ramp_profile(p_min_pa, p_max_pa, t_ramp_s, t_low_s, t_high_s, smoothing)
    drv = FeedForwardDriver(eng, speed_rpm, t, p, **kw)
    t1 = t_low_s
    t3 = t1 + t_ramp_s
    t4 = t3 + t_high_s
    t6 = t4 + t_ramp_s
    p_amb = eng.ambient.p_amb_pa
    above = np.flatnonzero(p >= p_amb)
    t2 = float(t[above[0]]) if len(above) else None  # ambient crossings (throttled <-> boosted)
    t5 = float(t[above[-1]]) if len(above) else None
    drv.sweep.update({"p_min_pa": float(p_min_pa), "p_max_pa": float(p_max_pa), "t_ramp_s": t_ramp_s, "t_low_s": t_low_s, "t_high_s": t_high_s,
                      "smoothing": smoothing,
                      "breakpoints_s": {"t0": 0.0, "t1": t1, "t2": t2, "t3": t3, "t4": t4, "t5": t5,
                                        "t6": t6, "t7": float(t[-1]), "t_sweep": float(t[-1])}})
    return drv, float(t[-1])
