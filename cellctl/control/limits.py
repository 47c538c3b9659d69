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

:class:`LimitMonitor` is built from the configuration alone: it never sees the sweep
plan, so no target and no schedule can loosen a limit. Trips of the two severe grades
are latched until :meth:`LimitMonitor.reset` (the start of the next attempt).

Limits: manifold pressure, boost pressure (p2), turbo speed, exhaust temperature (all
maxima), speed deviation ``|speed - speed demand|`` (armed only once the demand has
been constant for ``speed_deviation_arm_s``, so a commanded speed change is no fault),
sensor staleness (time since a channel last delivered an ``ok``, finite value: covers
dropped sensors and dead links) and frozen sensors (a noisy channel repeating exactly
the same value: a stuck transducer or a gateway re-sending its last frame).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from enum import Enum

from pydantic import BaseModel, ConfigDict, Field, model_validator


class Reaction(str, Enum):
    WARN = "warn"
    ABORT_SWEEP = "abort_sweep"
    STOP_CAMPAIGN = "stop_campaign"


WARN_HYSTERESIS = 0.02  # a warning clears 2 % below its threshold
_GRADES = (Reaction.STOP_CAMPAIGN, Reaction.ABORT_SWEEP, Reaction.WARN)  # worst first
SEVERITY = {Reaction.WARN: 1, Reaction.ABORT_SWEEP: 2, Reaction.STOP_CAMPAIGN: 3}


class Threshold(BaseModel):
    """Graded thresholds of one limit (any may be ``None``: that grade is off)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    warn: float | None = None
    abort_sweep: float | None = None
    stop_campaign: float | None = None

    @model_validator(mode="after")
    def _ordered(self):
        given = [(g, v) for g, v in (("warn", self.warn), ("abort_sweep", self.abort_sweep),
                                     ("stop_campaign", self.stop_campaign)) if v is not None]
        for (g1, v1), (g2, v2) in zip(given, given[1:]):
            if v2 < v1:
                raise ValueError(f"threshold {g2} ({v2}) must not be below {g1} ({v1})")
        return self

    def grade(self, value: float) -> tuple[Reaction, float] | None:
        """The worst grade ``value`` exceeds, with its threshold."""
        for r in _GRADES:
            thr = getattr(self, r.value)
            if thr is not None and value > thr:
                return r, thr
        return None


class LimitConfig(BaseModel):
    """Limits of the cell (defaults suit the shipped 1.0 l GTDI engine).

    Pressures absolute [Pa], speeds [rpm], temperatures [K], times [s].
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    p_im_max_pa: Threshold = Threshold(warn=2.40e5, abort_sweep=2.50e5, stop_campaign=2.80e5)
    p_boost_max_pa: Threshold = Threshold(warn=2.55e5, abort_sweep=2.65e5, stop_campaign=3.00e5)
    n_tc_max_rpm: Threshold = Threshold(warn=2.2e5, abort_sweep=2.4e5)
    t_em_max_k: Threshold = Threshold(warn=1250.0, abort_sweep=1300.0)
    speed_deviation_rpm: Threshold = Threshold(warn=100.0, abort_sweep=300.0)
    speed_deviation_arm_s: float = Field(3.0, ge=0.0)
    stale_s: Threshold = Threshold(warn=0.05, abort_sweep=0.25)
    stale_channels: tuple[str, ...] = ("speed_rpm", "mdot_maf_kg_s", "p_amb_pa", "p1_pa",
                                       "t1_k", "p2_pa", "t2_k", "p_im_pa", "t_im_k")
    frozen_s: Threshold = Threshold(abort_sweep=0.5)
    frozen_channels: tuple[str, ...] = ("p_im_pa", "p2_pa", "mdot_maf_kg_s")

    @classmethod
    def for_engine(cls, engine, **overrides) -> "LimitConfig":
        """Pressure, turbo-speed and exhaust-temperature limits from an engine definition.

        Reads ``engine.limits`` where it has the fields (``p_im_max_pa``,
        ``boost_max_pa``, ``turbo_speed_max_rpm``, ``t_exhaust_max_k`` of the engine
        file): the abort limit is the engine's limit, the warning 4 % below it, for the
        pressures a stop-campaign limit 12 % above it; anything else keeps the default.
        Keyword overrides win.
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
                fields[key] = Threshold(warn=0.96 * v, abort_sweep=v,
                                        stop_campaign=None if stop is None else stop * v)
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


class LimitMonitor:
    """Checks every measurement against a :class:`LimitConfig`.

    Call :meth:`check` once per control period with the adapter's measurement (an
    object with ``time_s``, ``values`` and ``quality``). It returns the *new* events of
    this period; :attr:`tripped` holds the latched severe event (``None`` while clear).
    """

    def __init__(self, config: LimitConfig):
        self.config = config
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

    # ------------------------------------------------------------------ check
    def check(self, measurement) -> list[LimitEvent]:
        cfg = self.config
        t = float(measurement.time_s)
        values = measurement.values
        quality = getattr(measurement, "quality", {}) or {}
        out: list[LimitEvent] = []

        for limit, ch, scale, unit in _VALUE_LIMITS:
            v = values.get(ch)
            if v is None or not math.isfinite(v):
                continue  # no value to judge: the staleness check covers it
            thr: Threshold = getattr(cfg, limit)
            hit = thr.grade(v)
            self._emit(out, t, limit, ch, v, hit,
                       f"{ch} {v * scale:.1f} {unit} > {hit[1] * scale:.1f} {unit}" if hit else "")

        speed, demand = values.get("speed_rpm"), values.get("speed_demand_rpm")
        if demand is not None and math.isfinite(demand):
            if self._demand is None or abs(demand - self._demand) > 1e-6:
                self._demand, self._demand_since = demand, t
            if speed is not None and math.isfinite(speed) and t - self._demand_since >= cfg.speed_deviation_arm_s:
                dev = abs(speed - demand)
                hit = cfg.speed_deviation_rpm.grade(dev)
                self._emit(out, t, "speed_deviation_rpm", "speed_rpm", dev, hit,
                           f"|speed - demand| {dev:.0f} rpm > {hit[1]:.0f} rpm" if hit else "")

        worst_age, worst_ch = 0.0, ""
        for ch in cfg.stale_channels:
            v = values.get(ch)
            fresh = (v is not None and math.isfinite(v)
                     and _quality_name(quality.get(ch, "ok")) == "ok")
            if fresh or ch not in self._last_fresh:
                self._last_fresh[ch] = t
            age = t - self._last_fresh[ch]
            if age > worst_age:
                worst_age, worst_ch = age, ch
        hit = cfg.stale_s.grade(worst_age)
        self._emit(out, t, "stale_s", worst_ch, worst_age, hit,
                   f"{worst_ch} without fresh data for {worst_age:.3f} s > {hit[1]:.3f} s" if hit else "")

        worst_age, worst_ch = 0.0, ""
        for ch in cfg.frozen_channels:
            v = values.get(ch)
            if v is None or not math.isfinite(v):
                continue
            if self._last_value.get(ch) != v:
                self._last_value[ch], self._last_change[ch] = v, t
            age = t - self._last_change[ch]
            if age > worst_age:
                worst_age, worst_ch = age, ch
        hit = cfg.frozen_s.grade(worst_age)
        self._emit(out, t, "frozen_s", worst_ch, worst_age, hit,
                   f"{worst_ch} frozen at one value for {worst_age:.3f} s > {hit[1]:.3f} s" if hit else "")
        return out
