"""Dual-ramp MAP sweep schedules: definition, breakpoints, smoothed target, boost target.

A sweep holds ``p_min`` for ``t_low``, ramps up to ``p_max`` over ``t_ramp``, holds
``p_max`` for ``t_high``, ramps down over ``t_ramp`` (or ``t_ramp_down``) and holds
``p_min`` for ``t_low`` again (method.md 4.1, thesis (6.4)-(6.6)). The corners are
rounded by a centred moving average (6.7)-(6.9); the ramp breakpoints are first moved
inwards (6.10)-(6.16) so the smoothed ramps start and end exactly at t1, t3, t4, t6.

Everything here is a pure function of a :class:`DualRampSweep`. The target can be
evaluated on the sweep's own sample grid (:func:`dual_ramp_target`) or at any time
(:func:`target_at`), which is what a control loop running at its own rate needs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from functools import cached_property
from typing import Any, NamedTuple

import numpy as np
from scipy.optimize import brentq

from sweeps.errors import SweepDefinitionError

P_STANDARD_AMBIENT_PA = 101325.0
MAX_PHASE_S = 1e5  # longest hold or ramp [s]: beyond it the sample counts overflow
MIN_SAMPLE_TIME_S = 1e-5


@dataclass(frozen=True)
class DualRampSweep:
    """One dual-ramp MAP sweep at constant speed and cam timing.

    Parameters
    ----------
    p_min_pa, p_max_pa : float
        Manifold pressure of the low and high holds [Pa, absolute]; ``p_min < p_max``.
    t_ramp_s : float
        Up-ramp time [s] (and down-ramp time unless ``t_ramp_down_s`` is set).
    speed_rpm : float
        Engine speed held during the sweep [rpm].
    t_low_s, t_high_s : float
        Hold times at ``p_min`` (at both ends) and at ``p_max`` [s], >= 0.
    t_ramp_down_s : float or None
        Down-ramp time [s]; ``None`` means symmetric (= ``t_ramp_s``). DRA assumes
        symmetric ramps; asymmetric ones are for studying hysteresis.
    smoothing : float
        Smoothing factor f in [0, 1] of (6.8): 0 no smoothing, 1 no linear part left.
    sample_time_s : float
        Sample interval Ts of the target signal and of the moving average (6.9) [s].
    p_ambient_pa : float
        Ambient pressure [Pa]; separates throttled from boosted operation (t2, t5, (6.22)).
    dp_th_pa : float
        Throttle pressure reserve of the ECU strategy (6.21) [Pa].
    ivo_deg, evc_deg : float or None
        Cam timing [deg crank]; ``None`` means the engine's default timing.

    Raises
    ------
    SweepDefinitionError
        For any invalid value; the message names the parameter and the value.
    """

    p_min_pa: float
    p_max_pa: float
    t_ramp_s: float
    speed_rpm: float
    t_low_s: float = 10.0
    t_high_s: float = 10.0
    t_ramp_down_s: float | None = None
    smoothing: float = 0.2
    sample_time_s: float = 0.01
    p_ambient_pa: float = P_STANDARD_AMBIENT_PA
    dp_th_pa: float = 10e3
    ivo_deg: float | None = None
    evc_deg: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            optional = f.name in ("t_ramp_down_s", "ivo_deg", "evc_deg")
            if value is None and optional:
                continue
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise SweepDefinitionError(
                    f"sweep parameter {f.name}={value!r} is not a number") from None
            if not math.isfinite(value):
                raise SweepDefinitionError(f"sweep parameter {f.name}={value!r} must be finite")
            object.__setattr__(self, f.name, value)
        self._validate()

    def _validate(self) -> None:
        def bad(name: str, rule: str) -> SweepDefinitionError:
            return SweepDefinitionError(f"sweep parameter {name}={getattr(self, name)!r} {rule}")

        if self.p_min_pa <= 0:
            raise bad("p_min_pa", "must be > 0 (absolute pressure)")
        if self.p_min_pa >= self.p_max_pa:
            raise bad("p_min_pa", f"must be below p_max_pa={self.p_max_pa!r}")
        if self.sample_time_s <= 0:
            raise bad("sample_time_s", "must be > 0")
        if not 0.0 <= self.smoothing <= 1.0:
            raise bad("smoothing", "must be in [0, 1]")
        if self.speed_rpm <= 0:
            raise bad("speed_rpm", "must be > 0")
        if self.p_ambient_pa <= 0:
            raise bad("p_ambient_pa", "must be > 0 (absolute pressure)")
        if self.dp_th_pa < 0:
            raise bad("dp_th_pa", "must be >= 0")
        for name in ("t_low_s", "t_high_s"):
            if getattr(self, name) < 0:
                raise bad(name, "must be >= 0")
        for name in ("t_low_s", "t_high_s", "t_ramp_s", "t_ramp_down_s"):
            value = getattr(self, name)
            if value is not None and value > MAX_PHASE_S:
                raise bad(name, f"must be <= {MAX_PHASE_S:g} s (a sweep is not days long)")
        if self.sample_time_s < MIN_SAMPLE_TIME_S:
            raise bad("sample_time_s", f"must be >= {MIN_SAMPLE_TIME_S:g} s")
        for name in ("t_ramp_s", "t_ramp_down_s"):
            t_ramp = getattr(self, name)
            if t_ramp is None:
                continue
            if t_ramp <= 0:
                raise bad(name, "must be > 0")
            # The ramp must hold the 2N+1-sample window of (6.7) and keep a linear part
            # of at least one sample after the breakpoints move inwards (6.10)-(6.13).
            window_s = (2 * smoothing_half_width(t_ramp, self.smoothing, self.sample_time_s) + 1) \
                * self.sample_time_s
            if t_ramp < window_s + self.sample_time_s:
                raise bad(name, f"is shorter than the smoothing window ({window_s:g} s) "
                                f"plus one sample at sample_time_s={self.sample_time_s!r}")

    @cached_property
    def _smoothing_params(self) -> tuple[float, float, float, float, int, int]:
        # (t1s, t3s, t4s, t6s, N_up, N_down): derived once; target_at runs per control step
        ts = self.sample_time_s
        return (*shifted_breakpoints(self), smoothing_half_width(self.t_ramp_s, self.smoothing, ts),
                smoothing_half_width(self.t_down_s, self.smoothing, ts))

    @property
    def t_down_s(self) -> float:
        """Down-ramp time [s] (``t_ramp_down_s`` or, if unset, ``t_ramp_s``)."""
        return self.t_ramp_s if self.t_ramp_down_s is None else self.t_ramp_down_s

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict, as stored in the recording metadata ``sweep``."""
        d = asdict(self)
        d["breakpoints_s"] = breakpoints(self).as_dict()
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DualRampSweep:
        """Inverse of :meth:`to_dict`; unknown keys raise (``breakpoints_s`` is derived, ignored)."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names - {"breakpoints_s"})
        if unknown:
            raise SweepDefinitionError(f"unknown sweep parameter {unknown[0]!r}")
        missing = [n for n in ("p_min_pa", "p_max_pa", "t_ramp_s", "speed_rpm") if n not in d]
        if missing:
            raise SweepDefinitionError(f"sweep parameter {missing[0]} is missing")
        return cls(**{k: v for k, v in d.items() if k in names})


class Breakpoints(NamedTuple):
    """Time breakpoints of a sweep [s] (Fig. 6.4), ``t2``/``t5`` ``None`` if not crossed."""

    t0: float
    t1: float
    t2: float | None
    t3: float
    t4: float
    t5: float | None
    t6: float
    t7: float
    t_sweep: float

    def as_dict(self) -> dict[str, float | None]:
        return self._asdict()


def smoothing_window_s(t_ramp_s: float, smoothing: float) -> float:
    """Smoothing time window (6.8): ``t_smooth = f * t_ramp / 2`` [s]."""
    return smoothing * t_ramp_s / 2.0


def smoothing_half_width(t_ramp_s: float, smoothing: float, sample_time_s: float) -> int:
    """Neighbours N on each side of the moving average (6.9), rounded to an integer.

    .. math:: N = \\frac{1}{2}\\left(\\frac{t_{smooth}}{T_s} - 1\\right), \\; N \\ge 0
    """
    n = 0.5 * (smoothing_window_s(t_ramp_s, smoothing) / sample_time_s - 1.0)
    # round half up (not Python's half-to-even): 149.5 -> 150, 150.5 -> 151; the
    # 1e-9 absorbs binary noise in t_smooth/Ts so exact halves are not rounded down
    return max(0, int(math.floor(n + 0.5 + 1e-9)))


def sweep_time_s(t_low_s: float, t_high_s: float, t_ramp_s: float,
                 t_ramp_down_s: float | None = None) -> float:
    """Total sweep time (9.3): ``t_sweep = 2 t_low + t_high + 2 t_ramp`` [s].

    With an asymmetric sweep the two ramp times are added instead of ``2 t_ramp``.
    """
    t_down = t_ramp_s if t_ramp_down_s is None else t_ramp_down_s
    return 2.0 * t_low_s + t_high_s + t_ramp_s + t_down


def _linear_breakpoints(s: DualRampSweep) -> tuple[float, float, float, float, float, float]:
    t0 = 0.0
    t1 = t0 + s.t_low_s
    t3 = t1 + s.t_ramp_s
    t4 = t3 + s.t_high_s
    t6 = t4 + s.t_down_s
    t7 = t6 + s.t_low_s
    return t0, t1, t3, t4, t6, t7


def shifted_breakpoints(sweep: DualRampSweep) -> tuple[float, float, float, float]:
    """Ramp breakpoints moved inwards before smoothing (6.10)-(6.13).

    .. math:: t_{1s} = t_1 + \\tfrac{1}{2} t_{smooth},\\; t_{3s} = t_3 - \\tfrac{1}{2} t_{smooth},
              \\; t_{4s} = t_4 + \\tfrac{1}{2} t_{smooth},\\; t_{6s} = t_6 - \\tfrac{1}{2} t_{smooth}

    ``t_smooth/2`` is taken as the realised half-width ``N * Ts`` of the 2N+1-sample
    window (the window spans ``2 N Ts`` from its first to its last sample). With (6.9)
    exact this is ``t_smooth/2 - Ts/2``; the half sample is what makes the smoothed ramp
    leave ``p_min`` at the first sample after ``t1`` and reach ``p_max`` exactly at
    ``t3`` instead of half a sample late. Each ramp uses its own N (its own ramp time).
    """
    _, t1, t3, t4, t6, _ = _linear_breakpoints(sweep)
    h_up = smoothing_half_width(sweep.t_ramp_s, sweep.smoothing, sweep.sample_time_s) \
        * sweep.sample_time_s
    h_dn = smoothing_half_width(sweep.t_down_s, sweep.smoothing, sweep.sample_time_s) \
        * sweep.sample_time_s
    return t1 + h_up, t3 - h_up, t4 + h_dn, t6 - h_dn


def linear_target(sweep: DualRampSweep, t_s: np.ndarray | float,
                  shifted: bool = False) -> np.ndarray:
    """Unsmoothed target (6.4)-(6.6), or with ``shifted=True`` the pre-smoothing signal (6.14)-(6.16).

    .. math:: p(t) = p_{min} + (p_{max}-p_{min})\\,[r_{up}(t) - r_{down}(t)],\\quad
              r(t) = \\mathrm{clip}\\big((t - t_a)/(t_b - t_a), 0, 1\\big)

    with slopes (6.5)/(6.15) ``(p_max - p_min)/(t3 - t1)`` and (6.6)/(6.16)
    ``(p_min - p_max)/(t6 - t4)`` on the original or shifted breakpoints.
    """
    t = np.asarray(t_s, dtype=float)
    if shifted:
        t1, t3, t4, t6 = shifted_breakpoints(sweep)
    else:
        _, t1, t3, t4, t6, _ = _linear_breakpoints(sweep)
    dp = sweep.p_max_pa - sweep.p_min_pa
    up = np.clip((t - t1) / (t3 - t1), 0.0, 1.0)
    down = np.clip((t - t4) / (t6 - t4), 0.0, 1.0)
    return sweep.p_min_pa + dp * (up - down)


def _ramp_moving_average(t: np.ndarray, ta: float, tb: float, n: int, ts: float) -> np.ndarray:
    """Centred 2N+1-sample moving average (6.7) of r(t) = clip((t-ta)/(tb-ta), 0, 1).

    Evaluated in closed form at any t: the window samples are t + j*Ts, j = -N..N.
    Samples at or beyond tb contribute 1, those inside (ta, tb) contribute their
    linear value, the rest 0. Outside the sweep r is constant, which is exactly the
    'pad with the end values' edge rule, so there is no edge effect.
    """
    if n == 0:
        return np.clip((t - ta) / (tb - ta), 0.0, 1.0)
    length = tb - ta
    # first index with t + j Ts > ta, first index with t + j Ts >= tb (clamped to the window)
    j_a = np.clip(np.floor((ta - t) / ts) + 1.0, -n, n + 1)
    j_b = np.clip(np.ceil((tb - t) / ts), -n, n + 1)
    j_b = np.maximum(j_b, j_a)
    count_lin = j_b - j_a
    sum_j = count_lin * (j_a + j_b - 1.0) / 2.0
    linear = (count_lin * (t - ta) + ts * sum_j) / length
    ones = (n + 1) - j_b
    return np.clip((linear + ones) / (2 * n + 1), 0.0, 1.0)


def _ramp_moving_average_scalar(t: float, ta: float, tb: float, n: int, ts: float) -> float:
    """Scalar twin of :func:`_ramp_moving_average` (a control loop calls it per step)."""
    if n == 0:
        return min(1.0, max(0.0, (t - ta) / (tb - ta)))
    j_a = min(max(math.floor((ta - t) / ts) + 1, -n), n + 1)
    j_b = max(min(max(math.ceil((tb - t) / ts), -n), n + 1), j_a)
    count_lin = j_b - j_a
    linear = (count_lin * (t - ta) + ts * count_lin * (j_a + j_b - 1) / 2.0) / (tb - ta)
    return min(1.0, max(0.0, (linear + (n + 1) - j_b) / (2 * n + 1)))


def target_at(sweep: DualRampSweep, t_s: np.ndarray | float) -> np.ndarray | float:
    """Smoothed manifold pressure target at arbitrary times (6.7)-(6.16) [Pa].

    The signal (6.14) on the shifted breakpoints (6.10)-(6.13) with slopes
    (6.15)-(6.16) is averaged over 2N+1 samples spaced Ts, centred on t (6.7):

    .. math:: p_s(t) = \\frac{1}{2N+1}\\sum_{j=-N}^{N} p_{s,in}(t + j T_s)

    The moving average is linear, so each ramp is averaged separately with its own N
    (6.8)-(6.9). On the sweep's sample grid this equals (6.7) applied to the sampled
    (6.14) with the ends padded by the hold values. Times outside [t0, t7] give p_min.
    A scalar ``t_s`` returns a float (fast path, a few microseconds).
    """
    ts = sweep.sample_time_s
    t1s, t3s, t4s, t6s, n_up, n_dn = sweep._smoothing_params
    dp = sweep.p_max_pa - sweep.p_min_pa
    if isinstance(t_s, (int, float, np.floating)):
        t = float(t_s)
        p = sweep.p_min_pa + dp * (_ramp_moving_average_scalar(t, t1s, t3s, n_up, ts)
                                   - _ramp_moving_average_scalar(t, t4s, t6s, n_dn, ts))
        return min(max(p, sweep.p_min_pa), sweep.p_max_pa)
    t = np.asarray(t_s, dtype=float)
    up = _ramp_moving_average(t, t1s, t3s, n_up, ts)
    down = _ramp_moving_average(t, t4s, t6s, n_dn, ts)
    p = sweep.p_min_pa + dp * (up - down)
    # Rounding can leave p a few ulp outside the limits; the limits are hard.
    p = np.clip(p, sweep.p_min_pa, sweep.p_max_pa)
    return float(p) if p.ndim == 0 else p


def sample_times(sweep: DualRampSweep) -> np.ndarray:
    """Sample grid ``t0, t0 + Ts, ..., t7`` of the sweep [s] (last sample at t7, rounded)."""
    n = int(round(sweep_time_s(sweep.t_low_s, sweep.t_high_s, sweep.t_ramp_s, sweep.t_ramp_down_s)
                  / sweep.sample_time_s))
    return np.arange(n + 1) * sweep.sample_time_s


def dual_ramp_target(sweep: DualRampSweep) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed dual-ramp target on the sweep's sample grid, (6.4)-(6.16).

    Returns
    -------
    t_s : ndarray
        Sample times from t0 = 0 to t7 in steps of ``sample_time_s`` [s].
    p_im_target_pa : ndarray
        Target manifold pressure [Pa]; ``p_min`` up to t1, rising to ``p_max`` exactly at
        t3, ``p_max`` until t4, falling to ``p_min`` exactly at t6, ``p_min`` to t7.
    """
    t = sample_times(sweep)
    return t, np.asarray(target_at(sweep, t))


def _crossing(sweep: DualRampSweep, ta: float, tb: float) -> float | None:
    p_amb = sweep.p_ambient_pa
    if not sweep.p_min_pa < p_amb < sweep.p_max_pa:
        return None

    def f(t: float) -> float:
        return float(target_at(sweep, t)) - p_amb

    return float(brentq(f, ta, tb, xtol=1e-9)) if f(ta) * f(tb) < 0 else None


def breakpoints(sweep: DualRampSweep) -> Breakpoints:
    """Breakpoints t0..t7 of Fig. 6.4 and the sweep time (9.3) [s].

    t0 start, t1 up-ramp starts, t3 up-ramp ends, t4 down-ramp starts, t6 down-ramp
    ends, t7 end. t2 / t5: where the smoothed target crosses ``p_ambient`` going up /
    down (throttled <-> boosted); ``None`` if the sweep never crosses ambient.
    """
    t0, t1, t3, t4, t6, t7 = _linear_breakpoints(sweep)
    t2 = _crossing(sweep, t1, t3)
    t5 = _crossing(sweep, t4, t6)
    t_sweep = sweep_time_s(sweep.t_low_s, sweep.t_high_s, sweep.t_ramp_s, sweep.t_ramp_down_s)
    return Breakpoints(t0, t1, t2, t3, t4, t5, t6, t7, t_sweep)


def boost_target(p_im_target_pa: np.ndarray | float, dp_th_pa: float,
                 p_ambient_pa: float = P_STANDARD_AMBIENT_PA) -> np.ndarray | float:
    """Target boost (throttle inlet) pressure (6.21)-(6.22) [Pa], vectorised.

    .. math:: p_{boost,tgt} = \\begin{cases} p_{im,tgt} + \\Delta p_{th}
              & p_{im,tgt} + \\Delta p_{th} > p_{amb} \\\\ p_{amb} & \\text{otherwise}\\end{cases}

    The compressor outlet can never be below ambient, so below it the target is ambient.
    """
    p = np.asarray(p_im_target_pa, dtype=float) + dp_th_pa
    out = np.where(p > p_ambient_pa, p, p_ambient_pa)
    return float(out) if out.ndim == 0 else out


PerSpeed = float | Mapping[float, float] | Callable[[float], float] | Sequence[float]


def _per_speed(name: str, value: Any, speeds: Sequence[float], i: int) -> Any:
    speed = speeds[i]
    if value is None or isinstance(value, (int, float)):
        return value
    if isinstance(value, Mapping):
        for k, v in value.items():
            if math.isclose(float(k), speed, rel_tol=0, abs_tol=1e-6):
                return v
        raise SweepDefinitionError(f"campaign parameter {name} has no value for speed {speed:g} rpm")
    if callable(value):
        return value(speed)
    if isinstance(value, Sequence) and not isinstance(value, str):
        if len(value) != len(speeds):
            raise SweepDefinitionError(
                f"campaign parameter {name} has {len(value)} values for {len(speeds)} speeds")
        return value[i]
    raise SweepDefinitionError(f"campaign parameter {name}={value!r} is not a number, dict, "
                               "callable or sequence")


def expand_campaign(speeds_rpm: Sequence[float], cam_points: Sequence[tuple[float, float]],
                    *, p_min_pa: PerSpeed, p_max_pa: PerSpeed, t_ramp_s: PerSpeed,
                    serpentine: bool = True, **common: Any) -> list[DualRampSweep]:
    """Expand a campaign grid (speeds x cam points) into an ordered list of sweeps.

    Parameters
    ----------
    speeds_rpm : sequence of float
        Engine speeds [rpm]; duplicates are an error.
    cam_points : sequence of (ivo_deg, evc_deg)
        Cam timings, run in the order given.
    p_min_pa, p_max_pa, t_ramp_s : float, dict, callable or sequence
        Per-speed values: a scalar for all speeds, a ``{speed: value}`` dict, a
        callable ``f(speed_rpm)`` or a sequence aligned with ``speeds_rpm``.
    serpentine : bool
        Order. Cams move slowest (one cam move per cam point: cam phasers settle slowly
        and are the last thing to change); within a cam point the speeds run ascending,
        and with ``serpentine`` the next cam point runs them descending, so the dyno
        never jumps from the highest speed back to the lowest.
    **common
        Any other :class:`DualRampSweep` field (``t_low_s``, ``smoothing``,
        ``t_ramp_down_s``, ...), also per speed.
    """
    speeds = [float(s) for s in speeds_rpm]
    if not speeds:
        raise SweepDefinitionError("campaign has no speeds (speeds_rpm is empty)")
    if len(set(speeds)) != len(speeds):
        raise SweepDefinitionError(f"campaign speeds_rpm has duplicates: {speeds_rpm!r}")
    if not cam_points:
        raise SweepDefinitionError("campaign has no cam points (cam_points is empty)")
    allowed = {f.name for f in fields(DualRampSweep)} - {"speed_rpm", "ivo_deg", "evc_deg"}
    for k in common:
        if k not in allowed:
            raise SweepDefinitionError(f"unknown campaign parameter {k!r}")
    per_speed = {"p_min_pa": p_min_pa, "p_max_pa": p_max_pa, "t_ramp_s": t_ramp_s, **common}
    order = sorted(range(len(speeds)), key=lambda i: speeds[i])
    sweeps: list[DualRampSweep] = []
    for c, cam in enumerate(cam_points):
        try:
            ivo, evc = cam
        except (TypeError, ValueError):
            raise SweepDefinitionError(f"cam point {cam!r} is not an (ivo_deg, evc_deg) pair") from None
        idx = order[::-1] if serpentine and c % 2 else order
        for i in idx:
            kw = {k: _per_speed(k, v, speeds, i) for k, v in per_speed.items()}
            sweeps.append(DualRampSweep(speed_rpm=speeds[i], ivo_deg=ivo, evc_deg=evc, **kw))
    return sweeps
