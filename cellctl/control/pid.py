"""A scalar PID controller for the 100 Hz air-path loop (method.md 4.4, thesis Sec. 6.5.2).

Per period ``dt`` with set point ``r``, measurement ``y`` and feed-forward ``u_ff``::

    e      = r - y
    d_f   <- d_f + dt/(tau_d + dt) * (-(y - y_prev)/dt - d_f)    # derivative on measurement,
                                                                # first-order filtered
    v      = u_ff + s * (kp*e + I + kd*d_f)                      # s = +1 or -1 (direction)
    u      = clamp(v, u_min, u_max)                              # actuator limits
    I     <- I + dt * (ki*e + kb * s * (u - v))                  # back-calculation anti-windup

The derivative acts on the measurement, not the error, so a step of the set point does
not kick the actuator (the smoothed sweep target is continuous, but the move to the
operating point is not). Back-calculation (Astrom & Hagglund; the thesis's choice, its
ref. [154]) bleeds the integrator whenever the clamped output differs from the
unclamped one, with the tracking gain ``kb`` (default ``ki/kp``, the usual ``1/T_t``
with ``T_t = T_i``), so the loop recovers at once when the actuator leaves its stop.

Plain Python floats on purpose: one update is a dozen float operations, which numpy
would only slow down at this size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PidGains:
    """Gains of one loop, in the loop's own units (e.g. deg per kPa of error).

    Attributes
    ----------
    kp, ki, kd : float
        Proportional [u/e], integral [u/(e s)] and derivative [u s/e] gains.
    kb : float or None
        Back-calculation (tracking) gain [1/s]; ``None`` -> ``ki/kp`` (``10`` when
        ``kp`` or ``ki`` is zero).
    tau_d_s : float
        Time constant of the first-order filter on the derivative [s].
    """

    kp: float
    ki: float
    kd: float = 0.0
    kb: float | None = None
    tau_d_s: float = 0.05

    def tracking_gain(self) -> float:
        if self.kb is not None:
            return self.kb
        if self.kp > 0.0 and self.ki > 0.0:
            return self.ki / self.kp
        return 10.0

    def as_dict(self) -> dict:
        return {"kp": self.kp, "ki": self.ki, "kd": self.kd, "kb": self.kb, "tau_d_s": self.tau_d_s}


class Pid:
    """PID with feed-forward input, output clamping and back-calculation anti-windup.

    Parameters
    ----------
    gains : PidGains
    u_min, u_max : float
        Actuator limits the output is clamped to.
    direction : {+1, -1}
        +1 when a larger output raises the measurement (throttle opening raises p_im),
        -1 when it lowers it (wastegate opening lowers boost).
    """

    __slots__ = ("gains", "u_min", "u_max", "direction", "integral", "_d_filt", "_y_prev",
                 "_kb", "last_u", "last_unclamped")

    def __init__(self, gains: PidGains, u_min: float, u_max: float, direction: int = 1):
        if not u_max > u_min:
            raise ValueError(f"PID output limits need u_max > u_min, got {u_min}..{u_max}")
        if direction not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {direction}")
        self.gains = gains
        self.u_min = float(u_min)
        self.u_max = float(u_max)
        self.direction = direction
        self._kb = gains.tracking_gain()
        self.reset()

    def reset(self, integral: float = 0.0) -> None:
        """Forget the history (integrator, derivative filter)."""
        self.integral = float(integral)
        self._d_filt = 0.0
        self._y_prev = math.nan
        self.last_u = math.nan
        self.last_unclamped = math.nan

    def update(self, setpoint: float, measurement: float, dt: float, feedforward: float = 0.0) -> float:
        """One control period: the clamped actuator output.

        A non-finite measurement (a dropped sensor) holds the integrator and returns the
        feed-forward plus the integral part alone, so a single lost sample cannot throw
        the actuator; the limit monitor decides whether the sweep may go on.
        """
        g = self.gains
        s = self.direction
        if not math.isfinite(measurement):
            v = feedforward + s * self.integral
            u = min(max(v, self.u_min), self.u_max)
            self.last_u, self.last_unclamped = u, v
            return u
        e = setpoint - measurement
        if g.kd != 0.0 and self._y_prev == self._y_prev:  # not NaN: have a previous sample
            raw = -(measurement - self._y_prev) / dt
            self._d_filt += dt / (g.tau_d_s + dt) * (raw - self._d_filt)
        self._y_prev = measurement
        v = feedforward + s * (g.kp * e + self.integral + g.kd * self._d_filt)
        u = min(max(v, self.u_min), self.u_max)
        self.integral += dt * (g.ki * e + self._kb * s * (u - v))
        self.last_u, self.last_unclamped = u, v
        return u
