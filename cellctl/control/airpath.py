"""Air-path controllers for a dual-ramp sweep: open loop (6.17)-(6.20) and closed loop (Sec. 6.5.2).

Both turn the schedule's targets into throttle and wastegate demands once per control
period, through one method::

    throttle_deg, wastegate = ctrl.step(p_im_target_pa, p_boost_target_pa, speed_rpm, values, dt_s)

:class:`OpenLoopController`
    the thesis's open-loop law: actuators linear in the manifold-pressure target,
    measurements ignored. Simple, but p_im responds very nonlinearly and no throttle
    reserve can be set (thesis Sec. 7.3.1).
:class:`ClosedLoopController`
    throttle PID on ``p_im -> p_im_target`` and wastegate PID on ``p2 -> p_boost_target``
    (6.22), each around a feed-forward 2-D map (throttle vs (n, p_im), wastegate vs
    (n, p_boost)), outputs clamped to the actuator limits with back-calculation
    anti-windup. The map does the work on fast ramps; the PIDs correct its error.

Gains are in the loops' own units: throttle [deg per kPa of p_im error], wastegate
[opening fraction per kPa of p2 error] (integral gains per kPa s). The default gains
come from ``airpath_gains.json`` beside this module, written by
:mod:`cellctl.control.tuning` (``cellctl sweep-tune``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from cellctl.control.feedforward import FeedForwardMaps, OpenLoopLaw, open_loop_actuators
from cellctl.control.pid import Pid, PidGains

GAINS_FILE = Path(__file__).with_name("airpath_gains.json")

# Used only when the gains file is missing (e.g. a wheel built without package data),
# and the tuner's starting point: hand-set on the simulator (3000 rpm, 30 s ramps).
FALLBACK_GAINS = {"throttle": {"kp": 0.3, "ki": 3.0, "kd": 0.0},
                  "wastegate": {"kp": 0.005, "ki": 0.02, "kd": 0.0},
                  "preview_s": {"throttle": 0.05, "wastegate": 0.3}}

THROTTLE_MIN_DEG = 0.0
THROTTLE_MAX_DEG = 90.0


@dataclass(frozen=True)
class AirPathGains:
    """Gains of the two loops (see the module docstring for units).

    ``preview_throttle_s`` / ``preview_wastegate_s``: how far ahead on the schedule the
    feed-forward maps are read [s]. The sweep target is known in advance (the plan is
    data), so the feed-forward can lead by the air path's lag: the turbocharger needs a
    few tenths of a second to spool, and without the lead the boost lags on fast ramps
    and then overshoots. The PIDs always regulate to the *current* target.
    """

    throttle: PidGains
    wastegate: PidGains
    source: str = ""
    preview_throttle_s: float = 0.0
    preview_wastegate_s: float = 0.0

    @classmethod
    def from_dict(cls, d: dict, source: str = "") -> "AirPathGains":
        try:
            pv = d.get("preview_s", {}) or {}
            return cls(PidGains(**d["throttle"]), PidGains(**d["wastegate"]), source or d.get("source", ""),
                       float(pv.get("throttle", 0.0)), float(pv.get("wastegate", 0.0)))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ValueError(f"air-path gains {source or ''}: need throttle and wastegate "
                             f"with kp, ki[, kd, kb, tau_d_s] and optional preview_s: {exc}") from None

    def to_dict(self) -> dict:
        return {"throttle": self.throttle.as_dict(), "wastegate": self.wastegate.as_dict(),
                "preview_s": {"throttle": self.preview_throttle_s, "wastegate": self.preview_wastegate_s},
                "source": self.source}


def load_gains(path: str | Path | None = None) -> AirPathGains:
    """Gains from a JSON file (default: the tuned ``airpath_gains.json``).

    The file holds ``{"throttle": {...}, "wastegate": {...}}`` plus free provenance keys
    (``tuned_on``, ``cost``...). A missing default file falls back to
    :data:`FALLBACK_GAINS`; a missing or bad *given* file is an error.
    """
    p = Path(path) if path is not None else GAINS_FILE
    try:
        d = json.loads(p.read_text())
    except FileNotFoundError:
        if path is None:
            return AirPathGains.from_dict(FALLBACK_GAINS, source="fallback (no gains file)")
        raise ValueError(f"gains file {p} not found") from None
    except (OSError, ValueError) as exc:
        raise ValueError(f"gains file {p}: {exc}") from None
    return AirPathGains.from_dict(d, source=str(p))


class OpenLoopController:
    """The open-loop law (6.17)-(6.20); ignores the measurements."""

    name = "open"

    def __init__(self, law: OpenLoopLaw):
        self.law = law

    def reset(self) -> None:
        pass

    def step(self, p_im_target_pa: float, p_boost_target_pa: float, speed_rpm: float,
             values, dt_s: float, t_s: float | None = None) -> tuple[float, float]:
        return open_loop_actuators(p_im_target_pa, self.law)

    def describe(self) -> dict:
        return {"controller": "open", "law": self.law.__dict__}


class ClosedLoopController:
    """Throttle PID on p_im and wastegate PID on p2, each with a feed-forward map.

    Parameters
    ----------
    gains : AirPathGains
    feedforward : FeedForwardMaps or None
        None: PID alone (the thesis's first closed-loop variant); the feed-forward
        terms are then a fixed mid-range throttle and a fully open wastegate.
    throttle_limits_deg : (min, max)
        Clamp of the throttle output [deg].
    wastegate_limits : (min, max)
        Clamp of the wastegate opening [-].
    p_ambient_pa : float
        Ambient pressure [Pa]: where the boost target (6.22) is floored, the wastegate
        loop idles at its feed-forward (open) and its integrator is held at zero. The
        sweep runner sets it to the measured ambient.
    """

    name = "closed"

    def __init__(self, gains: AirPathGains, feedforward: FeedForwardMaps | None = None,
                 throttle_limits_deg: tuple[float, float] = (THROTTLE_MIN_DEG, THROTTLE_MAX_DEG),
                 wastegate_limits: tuple[float, float] = (0.0, 1.0), p_ambient_pa: float = 101325.0):
        self.gains = gains
        self.p_ambient_pa = float(p_ambient_pa)
        self.floor_band_pa = 1.0
        self.schedule = None  # t_s -> (p_im_target_pa, p_boost_target_pa), for the preview
        self.feedforward = feedforward
        self.throttle_pid = Pid(gains.throttle, *throttle_limits_deg, direction=+1)
        self.wastegate_pid = Pid(gains.wastegate, *wastegate_limits, direction=-1)

    def reset(self) -> None:
        self.throttle_pid.reset()
        self.wastegate_pid.reset()

    def set_schedule(self, schedule) -> None:
        """Give the controller the sweep's future: ``schedule(t_s) -> (p_im_tgt, p_boost_tgt)``."""
        self.schedule = schedule

    def step(self, p_im_target_pa: float, p_boost_target_pa: float, speed_rpm: float,
             values, dt_s: float, t_s: float | None = None) -> tuple[float, float]:
        ff = self.feedforward
        if ff is not None:
            p_th_ff, p_wg_ff = p_im_target_pa, p_boost_target_pa
            g = self.gains
            if self.schedule is not None and t_s is not None:
                if g.preview_throttle_s > 0:
                    p_th_ff = self.schedule(t_s + g.preview_throttle_s)[0]
                if g.preview_wastegate_s > 0:
                    p_wg_ff = self.schedule(t_s + g.preview_wastegate_s)[1]
            th_ff = ff.throttle(speed_rpm, p_th_ff)
            wg_ff = ff.wastegate_opening(speed_rpm, p_wg_ff)
        else:
            th_ff, wg_ff = 0.5 * (self.throttle_pid.u_min + self.throttle_pid.u_max), 1.0
        p_im = values.get("p_im_pa", math.nan)
        p2 = values.get("p2_pa", math.nan)
        # pressures in kPa: gains of order one, readable in the gains file
        th = self.throttle_pid.update(1e-3 * p_im_target_pa, 1e-3 * p_im, dt_s, th_ff)
        if max(p_boost_target_pa, p_wg_ff if ff is not None else 0.0) <= self.p_ambient_pa + self.floor_band_pa:
            # Throttled: (6.22) floors the boost target at ambient, which the compressor
            # gives with the wastegate open (Fig. 6.11). Regulating p2 onto that floor
            # would only integrate the filter's pressure drop and sensor noise into a
            # closing wastegate, which then overboosts when the target leaves the floor.
            self.wastegate_pid.reset()
            return th, min(max(wg_ff, self.wastegate_pid.u_min), self.wastegate_pid.u_max)
        wg = self.wastegate_pid.update(1e-3 * p_boost_target_pa, 1e-3 * p2, dt_s, wg_ff)
        return th, wg

    def describe(self) -> dict:
        return {"controller": "closed", "gains": self.gains.to_dict(),
                "feedforward": None if self.feedforward is None else self.feedforward.source}


def open_loop_law_for(sweep, feedforward: FeedForwardMaps, p_ambient_pa: float,
                      throttle_max_deg: float = THROTTLE_MAX_DEG) -> OpenLoopLaw:
    """The open-loop law's end points for one sweep, from steady-state (feed-forward) data.

    ``throttle_min`` is the steady throttle angle at ``p_min``; ``wastegate_min`` the
    steady wastegate opening that gives ``p_max`` at wide-open throttle; in between the
    law is linear, as in the thesis. The end points are right, the path between is not:
    that is the point of the comparison.
    """
    n = sweep.speed_rpm
    return OpenLoopLaw(p_min_pa=sweep.p_min_pa, p_max_pa=sweep.p_max_pa, p_ambient_pa=p_ambient_pa,
                       throttle_min_deg=feedforward.throttle(n, sweep.p_min_pa),
                       throttle_max_deg=throttle_max_deg, wastegate_max=1.0,
                       wastegate_min=min(max(feedforward.wastegate_opening(n, sweep.p_max_pa), 0.0), 1.0))
