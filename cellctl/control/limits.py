"""The limit monitor: protects the engine every control period, whatever the plan says.

A :class:`LimitConfig` lists, per limit, up to three graded thresholds:

``warn``
    reported once on entry, again only after it cleared (2 % below the threshold, so
    sensor noise at the threshold cannot flood the log); the daemon's suspenders may pause
    the campaign on it; the sweep goes on.
``abort_sweep``
    the runner puts the cell into the safe state in the same control period and marks
    the sweep failed with the reason.
``stop_campaign``
    as abort, and the daemon stops the whole campaign.

Each limit also has a **persistence** ``persist_s``: a grade reacts only once the value
has been beyond that grade's threshold for ``persist_s`` in total within the last
``2 * persist_s`` (a count over a window, so a chattering exceedance reacts as well as a
steady one, and a single-sample sensor glitch does not). Beyond ``immediate`` a limit
reacts at once, without persistence, with the worst grade the value exceeds (at least
``abort_sweep``): for values that are dangerous at once.

:class:`LimitMonitor` is built from the configuration alone: it never sees the sweep
plan, so no target and no schedule can loosen a limit. Trips of the two severe grades
are latched until :meth:`LimitMonitor.reset` (the start of the next attempt).

Limits: manifold pressure, boost pressure (p2), turbo speed, exhaust temperature (all
maxima), speed deviation ``|speed - speed demand|`` (armed only once the demand has
been constant for ``speed_deviation_arm_s``, so a commanded speed change is no fault),
actuator response (``|demand - measured position|`` of throttle and wastegate: a stuck
or disconnected actuator), tracking (``|p_im - target|`` in % of the sweep's range, given
by the runner for closed-loop sweeps), sensor staleness (time since a channel last
delivered an ``ok``, finite value: covers dropped sensors and dead links) and frozen
sensors (a noisy channel repeating exactly the same value: a stuck transducer or a
gateway re-sending its last frame).

**A limit's own channel is always watched.** The staleness and freeze checks cover the
configured ``stale_channels`` / ``frozen_channels`` *and* the channel of every enabled
limit (:meth:`LimitConfig.stale_watch` / :meth:`LimitConfig.frozen_watch`), so a dead
exhaust thermocouple or turbo-speed pickup (NaN, a stale flag, a missing channel or a
frozen value) fails the attempt instead of switching its limit off. To run without a
sensor, disable its limit explicitly (all thresholds ``None``). docs/limits.md has the
table of every limit.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass
from enum import Enum
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

# Booleans are not numbers and a limit is never NaN or infinite.
LimitValue = Annotated[float, Field(strict=True, allow_inf_nan=False)]


class Reaction(str, Enum):
    WARN = "warn"
    ABORT_SWEEP = "abort_sweep"
    STOP_CAMPAIGN = "stop_campaign"


WARN_HYSTERESIS = 0.02  # a warning clears 2 % below its threshold
_GRADES = (Reaction.STOP_CAMPAIGN, Reaction.ABORT_SWEEP, Reaction.WARN)  # worst first
SEVERITY = {Reaction.WARN: 1, Reaction.ABORT_SWEEP: 2, Reaction.STOP_CAMPAIGN: 3}


class Threshold(BaseModel):
    """Graded thresholds of one limit (any may be ``None``: that grade is off).

    ``persist_s``: how long the value must be beyond a grade's threshold (in total within
    the last ``2 * persist_s``) before that grade reacts; 0 reacts on the first sample.
    ``immediate``: beyond this value the limit reacts at once (no persistence).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    warn: LimitValue | None = None
    abort_sweep: LimitValue | None = None
    stop_campaign: LimitValue | None = None
    persist_s: LimitValue = Field(0.0, ge=0.0, le=60.0)
    immediate: LimitValue | None = None

    @model_validator(mode="after")
    def _ordered(self):
        given = [(g, v) for g, v in (("warn", self.warn), ("abort_sweep", self.abort_sweep),
                                     ("stop_campaign", self.stop_campaign)) if v is not None]
        for (g1, v1), (g2, v2) in zip(given, given[1:]):
            if v2 < v1:
                raise ValueError(f"threshold {g2} ({v2}) must not be below {g1} ({v1})")
        if self.immediate is not None:
            if self.abort_sweep is None and self.stop_campaign is None:
                raise ValueError("immediate needs an abort_sweep or stop_campaign threshold")
            lowest = self.abort_sweep if self.abort_sweep is not None else self.stop_campaign
            if self.immediate < lowest:
                raise ValueError(f"immediate ({self.immediate}) must not be below the abort "
                                 f"threshold ({lowest})")
        return self

    @property
    def enabled(self) -> bool:
        return any(v is not None for v in (self.warn, self.abort_sweep, self.stop_campaign))

    def grade(self, value: float) -> tuple[Reaction, float] | None:
        """The worst grade ``value`` exceeds, with its threshold (persistence aside)."""
        for r in _GRADES:
            thr = getattr(self, r.value)
            if thr is not None and value > thr:
                return r, thr
        return None


def engine_threshold(limit: str, value: float, stop_factor: float | None = None) -> Threshold:
    """The graded threshold of a limit from one engine limit ``value``.

    Abort at the limit, warn 4 % below it, stop-campaign ``stop_factor`` above it, with
    the default persistence and immediate level of that limit (:data:`PERSISTENCE`).
    """
    persist_s, immediate_factor = PERSISTENCE.get(limit, (0.0, None))
    return Threshold(warn=0.96 * value, abort_sweep=value,
                     stop_campaign=None if stop_factor is None else stop_factor * value,
                     persist_s=persist_s,
                     immediate=None if immediate_factor is None else immediate_factor * value)


#: limit -> (persistence [s], immediate level as a factor of the abort limit or None).
#: Pressures: 50 ms (5 samples at 100 Hz) filters a single transducer glitch while a real
#: overboost (at most a few kPa per 10 ms) moves little further; 25 % over the limit is
#: beyond any control overshoot and reacts at once. Turbo speed: the rotor cannot change
#: speed in 100 ms by much, so a longer debounce costs nothing; 10 % over is burst
#: territory. Exhaust temperature: a thermocouple lags by seconds anyway and damage takes
#: longer; no immediate level. Actuator response / tracking: a stuck actuator shows as a
#: difference that lasts; normal lag lasts < 0.2 s (throttle, wastegate) and < 0.7 s beyond
#: 20 % (tracking of 3 s ramps at 1500 rpm), see docs/limits.md.
PERSISTENCE: dict[str, tuple[float, float | None]] = {
    "p_im_max_pa": (0.05, 1.25), "p_boost_max_pa": (0.05, 1.25), "n_tc_max_rpm": (0.1, 1.1),
    "t_em_max_k": (0.5, None), "speed_deviation_rpm": (0.2, None),
    "throttle_follow_deg": (0.5, None), "wastegate_follow": (0.5, None),
    "tracking_error_pct": (2.0, None),
}


class LimitConfig(BaseModel):
    """Limits of the cell (defaults suit the shipped 1.0 l GTDI engine).

    Pressures absolute [Pa], speeds [rpm], temperatures [K], times [s].
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    p_im_max_pa: Threshold = Threshold(warn=2.40e5, abort_sweep=2.50e5, stop_campaign=2.80e5,
                                       persist_s=0.05, immediate=3.125e5)
    p_boost_max_pa: Threshold = Threshold(warn=2.55e5, abort_sweep=2.65e5, stop_campaign=3.00e5,
                                          persist_s=0.05, immediate=3.3125e5)
    n_tc_max_rpm: Threshold = Threshold(warn=2.2e5, abort_sweep=2.4e5, persist_s=0.1, immediate=2.64e5)
    t_em_max_k: Threshold = Threshold(warn=1250.0, abort_sweep=1300.0, persist_s=0.5)
    speed_deviation_rpm: Threshold = Threshold(warn=100.0, abort_sweep=300.0, persist_s=0.2)
    speed_deviation_arm_s: LimitValue = Field(3.0, ge=0.0, le=600.0)
    throttle_follow_deg: Threshold = Threshold(abort_sweep=3.0, persist_s=0.5)
    wastegate_follow: Threshold = Threshold(abort_sweep=0.1, persist_s=0.5)
    tracking_error_pct: Threshold = Threshold(abort_sweep=25.0, persist_s=2.0)
    stale_s: Threshold = Threshold(warn=0.05, abort_sweep=0.25)
    stale_channels: tuple[str, ...] = ("speed_rpm", "mdot_maf_kg_s", "p_amb_pa", "p1_pa",
                                       "t1_k", "p2_pa", "t2_k", "p_im_pa", "t_im_k")
    frozen_s: Threshold = Threshold(abort_sweep=0.5)
    frozen_channels: tuple[str, ...] = ("p_im_pa", "p2_pa", "mdot_maf_kg_s")
    frozen_slow_s: Threshold = Threshold(abort_sweep=2.0)
    frozen_slow_channels: tuple[str, ...] = ("t_em_k",)

    def limit_channels(self) -> dict[str, str]:
        """Channel -> the enabled value limit that needs it (what must never go dark)."""
        out = {ch: limit for limit, ch, _, _ in _VALUE_LIMITS if getattr(self, limit).enabled}
        if self.speed_deviation_rpm.enabled:
            out.setdefault("speed_rpm", "speed_deviation_rpm")
        return out

    def stale_watch(self) -> tuple[str, ...]:
        """Channels the staleness check covers: the configured ones plus every limit's
        (and the speed demand the speed-deviation limit compares with: constant, so it is
        not freeze-checked, but a NaN demand must not disarm the limit)."""
        extra = ("speed_demand_rpm",) if self.speed_deviation_rpm.enabled else ()
        return tuple(dict.fromkeys((*self.stale_channels, *self.limit_channels(), *extra)))

    def frozen_watch(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """(fast, slow) channels of the freeze checks, each limit channel in one of them."""
        slow = tuple(dict.fromkeys(self.frozen_slow_channels))
        fast = tuple(ch for ch in dict.fromkeys((*self.frozen_channels, *self.limit_channels()))
                     if ch not in slow)
        return fast, slow

    @classmethod
    def for_engine(cls, engine, **overrides) -> "LimitConfig":
        """Pressure, turbo-speed and exhaust-temperature limits from an engine definition.

        Reads ``engine.limits`` where it has the fields (``p_im_max_pa``,
        ``boost_max_pa``, ``turbo_speed_max_rpm``, ``t_exhaust_max_k`` of the engine
        file): the abort limit is the engine's limit, the warning 4 % below it, for the
        pressures a stop-campaign limit 12 % above it, persistence and immediate level as
        :data:`PERSISTENCE`; anything else keeps the default. Keyword overrides win.
        """
        lim = getattr(engine, "limits", None)
        fields: dict = {}

        def pick(*names):
            for n in names:
                v = getattr(lim, n, None)
                if v is not None:
                    return float(v)
            return None

        for key, names, stop in (("p_im_max_pa", ("p_im_max_pa",), 1.12),
                                 ("p_boost_max_pa", ("boost_max_pa", "p_boost_max_pa", "p2_max_pa"), 1.12),
                                 ("n_tc_max_rpm", ("turbo_speed_max_rpm", "n_tc_max_rpm"), None),
                                 ("t_em_max_k", ("t_exhaust_max_k", "t_em_max_k"), None)):
            v = pick(*names) if lim is not None else None
            if v is not None:
                fields[key] = engine_threshold(key, v, stop)
        fields.update(overrides)
        return cls(**fields)


@dataclass(frozen=True)
class LimitEvent:
    """One limit crossing: what, when, how bad, and why in words."""

    time_s: float
    limit: str
    channel: str
    value: float
    threshold: float
    reaction: Reaction
    reason: str

    def to_dict(self) -> dict:
        d = asdict(self)
        d["reaction"] = self.reaction.value
        return d


def _quality_name(q) -> str:
    return str(getattr(q, "value", q))


_VALUE_LIMITS = (("p_im_max_pa", "p_im_pa", 1e-3, "kPa"), ("p_boost_max_pa", "p2_pa", 1e-3, "kPa"),
                 ("n_tc_max_rpm", "n_tc_rpm", 1.0, "rpm"), ("t_em_max_k", "t_em_k", 1.0, "K"))
#: actuator-response limits: limit, measured position channel, physical range of the demand
_FOLLOW_LIMITS = (("throttle_follow_deg", "throttle_deg", 0.0, 90.0, " deg"),
                  ("wastegate_follow", "wastegate", 0.0, 1.0, ""))


class _Persistence:
    """Time beyond each grade's threshold within the last ``2 * persist_s`` (running sums).

    Only samples beyond the lowest threshold are kept (a period in range adds nothing),
    so a quiet limit costs one comparison per period.
    """

    def __init__(self, thr: Threshold):
        self.thr = thr
        self.window_s = 2.0 * thr.persist_s
        # (reaction, threshold) of the grades that are set, worst first
        self.levels = [(r, getattr(thr, r.value)) for r in _GRADES if getattr(thr, r.value) is not None]
        self.lowest = min((v for _, v in self.levels), default=math.inf)
        self.samples: deque[tuple[float, float, float]] = deque()  # (t, dt, value) beyond `lowest`
        self.over = [0.0] * len(self.levels)
        self.t_prev: float | None = None

    def update(self, t: float, value: float) -> tuple[Reaction, float, float] | None:
        """Add a sample; the worst grade that reacts now, its threshold and time beyond."""
        thr = self.thr
        dt = 0.0 if self.t_prev is None else min(max(t - self.t_prev, 0.0), thr.persist_s)
        self.t_prev = t
        samples = self.samples
        while samples and samples[0][0] < t - self.window_s:
            _, dt0, v0 = samples.popleft()
            for i, (_, level) in enumerate(self.levels):
                if v0 > level:
                    self.over[i] -= dt0
        if value <= self.lowest:
            return None  # in range now: nothing reacts on this sample
        if thr.immediate is not None and value > thr.immediate:
            hit = thr.grade(value)
            reaction = hit[0] if hit and SEVERITY[hit[0]] >= 2 else Reaction.ABORT_SWEEP
            limit = getattr(thr, reaction.value)
            return reaction, limit if limit is not None else thr.immediate, 0.0
        if thr.persist_s <= 0.0:
            hit = thr.grade(value)
            return None if hit is None else (hit[0], hit[1], 0.0)
        samples.append((t, dt, value))
        for i, (_, level) in enumerate(self.levels):
            if value > level:
                self.over[i] += dt
        for i, (reaction, level) in enumerate(self.levels):
            if self.over[i] >= thr.persist_s - 1e-9:
                return reaction, level, self.over[i]
        return None


class LimitMonitor:
    """Checks every measurement against a :class:`LimitConfig`.

    Call :meth:`check` once per control period with the adapter's measurement (an
    object with ``time_s``, ``values`` and ``quality``). It returns the *new* events of
    this period; :attr:`tripped` holds the latched severe event (``None`` while clear).
    """

    def __init__(self, config: LimitConfig):
        self.config = config
        self._stale_watch = config.stale_watch()
        self._frozen_fast, self._frozen_slow = config.frozen_watch()
        self._needs = config.limit_channels()
        self._value_limits = [x for x in _VALUE_LIMITS if getattr(config, x[0]).enabled]
        self.reset()

    def reset(self) -> None:
        self.tripped: LimitEvent | None = None
        self.stop_campaign = False
        self.events: list[LimitEvent] = []
        self._active: dict[str, float] = {}  # limit -> warn threshold, while warned
        self._last_fresh: dict[str, float] = {}
        self._last_value: dict[str, float] = {}
        self._last_change: dict[str, float] = {}
        self._demand: float | None = None
        self._demand_since: float = -math.inf
        self._persist = {name: _Persistence(getattr(self.config, name)) for name in PERSISTENCE}

    # ------------------------------------------------------------------ helpers
    def _emit(self, out: list, t: float, limit: str, channel: str, value: float,
              hit: tuple[Reaction, float] | None, text: str) -> None:
        if hit is None:
            thr = self._active.get(limit)
            if thr is not None and value < thr - WARN_HYSTERESIS * abs(thr):
                del self._active[limit]  # cleared with hysteresis: noise cannot chatter
            return
        reaction, thr = hit
        if reaction is Reaction.WARN:
            if limit in self._active:
                return  # already warned; report again only after it cleared
            self._active[limit] = thr
        elif self.tripped is not None and SEVERITY[reaction] <= SEVERITY[self.tripped.reaction]:
            return  # latched already at this grade
        ev = LimitEvent(t, limit, channel, float(value), float(thr), reaction,
                        f"{limit} {reaction.value}: {text}")
        out.append(ev)
        self.events.append(ev)
        if reaction is not Reaction.WARN:
            self.tripped = ev
            self.stop_campaign = self.stop_campaign or reaction is Reaction.STOP_CAMPAIGN

    def _graded(self, out: list, t: float, limit: str, channel: str, value: float,
                describe, hint: str = "") -> None:
        """Persistence-graded check of one value; ``describe(threshold)`` words the event,
        ``hint`` (the likely cause) follows the persistence."""
        p = self._persist[limit]
        hit = p.update(t, value)
        if hit is None:
            self._emit(out, t, limit, channel, value, None, "")
            return
        reaction, thr, over_s = hit
        text = describe(thr)
        if p.thr.immediate is not None and value > p.thr.immediate:
            text += f" (beyond the immediate level {p.thr.immediate:g}: no persistence)"
        elif over_s > 0.0:
            text += f" for {over_s:.2f} s within {p.window_s:.2f} s"
        self._emit(out, t, limit, channel, value, (reaction, thr), text + hint)

    # ------------------------------------------------------------------ check
    def check(self, measurement, demand: dict | None = None,
              p_im_target_pa: float | None = None, p_range_pa: float | None = None) -> list[LimitEvent]:
        """Check one measurement; returns the new events.

        Parameters
        ----------
        measurement : object with ``time_s``, ``values`` and ``quality`` (adapters.base.Measurement).
        demand : the actuator demands in force while it was measured (``throttle_deg``,
            ``wastegate``), for the actuator-response limits; None: not checked.
        p_im_target_pa, p_range_pa : the manifold pressure target at this time and the
            sweep's range ``p_max - p_min``, for the tracking limit (closed-loop sweeps);
            None: not checked.
        """
        cfg = self.config
        t = float(measurement.time_s)
        values = measurement.values
        quality = getattr(measurement, "quality", {}) or {}
        out: list[LimitEvent] = []

        for limit, ch, scale, unit in self._value_limits:
            v = values.get(ch)
            if v is None or not math.isfinite(v):
                continue  # no value to judge: the staleness check (which covers ch) reacts
            self._graded(out, t, limit, ch, v, lambda thr, ch=ch, v=v, s=scale, u=unit:
                         f"{ch} {v * s:.1f} {u} > {thr * s:.1f} {u}")

        speed, sdemand = values.get("speed_rpm"), values.get("speed_demand_rpm")
        if sdemand is not None and math.isfinite(sdemand):
            if self._demand is None or abs(sdemand - self._demand) > 1e-6:
                self._demand, self._demand_since = sdemand, t
            if speed is not None and math.isfinite(speed) and t - self._demand_since >= cfg.speed_deviation_arm_s:
                dev = abs(speed - sdemand)
                self._graded(out, t, "speed_deviation_rpm", "speed_rpm", dev, lambda thr:
                             f"|speed - demand| {dev:.0f} rpm > {thr:.0f} rpm")

        if demand:
            for limit, ch, lo, hi, unit in _FOLLOW_LIMITS:
                d, pos = demand.get(ch), values.get(ch)
                if d is None or pos is None or not (math.isfinite(d) and math.isfinite(pos)):
                    continue  # no position feedback: the tracking limit still sees the effect
                err = abs(min(max(d, lo), hi) - pos)
                self._graded(out, t, limit, ch, err, lambda thr, ch=ch, d=d, pos=pos, err=err, u=unit:
                             f"{ch} at {pos:.3g}{u} does not follow its demand {d:.3g}{u}: "
                             f"|error| {err:.3g} > {thr:.3g}{u}", ": actuator stuck or not responding")

        if p_im_target_pa is not None and p_range_pa and math.isfinite(p_im_target_pa):
            p = values.get("p_im_pa")
            if p is not None and math.isfinite(p):
                err = abs(p - p_im_target_pa) / p_range_pa * 100.0
                self._graded(out, t, "tracking_error_pct", "p_im_pa", err, lambda thr:
                             f"p_im {p / 1e3:.1f} kPa vs target {p_im_target_pa / 1e3:.1f} kPa, "
                             f"error {err:.1f} % > {thr:.1f} % of the range",
                             ": the air path does not follow its target (stuck actuator?)")

        worst_age, worst_ch = 0.0, ""
        for ch in self._stale_watch:
            v = values.get(ch)
            q = quality.get(ch, "ok")
            # adapters.base.Quality is a str enum: == "ok" holds for Quality.OK too
            fresh = v is not None and math.isfinite(v) and (q == "ok" or _quality_name(q) == "ok")
            if fresh or ch not in self._last_fresh:
                self._last_fresh[ch] = t
            age = t - self._last_fresh[ch]
            if age > worst_age:
                worst_age, worst_ch = age, ch
        hit = cfg.stale_s.grade(worst_age)
        self._emit(out, t, "stale_s", worst_ch, worst_age, hit,
                   f"{worst_ch} without fresh data for {worst_age:.3f} s > {hit[1]:.3f} s"
                   + self._judged(worst_ch) if hit else "")

        for limit, channels in (("frozen_s", self._frozen_fast), ("frozen_slow_s", self._frozen_slow)):
            worst_age, worst_ch = 0.0, ""
            for ch in channels:
                v = values.get(ch)
                if v is None or not math.isfinite(v):
                    continue
                if self._last_value.get(ch) != v:
                    self._last_value[ch], self._last_change[ch] = v, t
                age = t - self._last_change[ch]
                if age > worst_age:
                    worst_age, worst_ch = age, ch
            hit = getattr(cfg, limit).grade(worst_age)
            self._emit(out, t, limit, worst_ch, worst_age, hit,
                       f"{worst_ch} frozen at one value for {worst_age:.3f} s > {hit[1]:.3f} s"
                       + self._judged(worst_ch) if hit else "")
        return out

    def _judged(self, channel: str) -> str:
        limit = self._needs.get(channel) or ("speed_deviation_rpm" if channel == "speed_demand_rpm" else None)
        return f" ({limit} cannot be judged without it)" if limit else ""
