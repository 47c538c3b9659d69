"""Suspenders: conditions that pause a campaign by themselves and resume it once cleared.

As in bluesky, a suspender is separate from the plan. Each watches one condition of
the cell (a sensor gone stale, a value near its limit, the adapter's link, an
operator's lock file). The executor feeds every observation to a
:class:`SuspenderSet`; while any suspender is tripped the campaign is *paused*
(reported as a pause, never as a failure). It resumes only after every condition
has cleared past its hysteresis and stayed clear for ``settle_s``.

Lessons taken from bluesky users' bug reports: conditions are checked when the set
is installed (a condition that arose before the run started is not missed) and at
every checkpoint, not only on change; every transition is published.

Time is the adapter's clock (``Observation.time_s``), so a simulated cell running
faster than real time settles in simulated seconds.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol


@dataclass
class Observation:
    """What the suspenders look at: one measurement plus the adapter's link health."""

    time_s: float
    values: dict[str, float] = field(default_factory=dict)
    quality: dict[str, str] = field(default_factory=dict)  # channel -> ok | stale | out_of_range
    link_ok: bool = True


class Suspender(Protocol):
    name: str

    def check(self, obs: Observation, active: bool) -> str | None:
        """Reason while tripped, else None. ``active``: already tripped (apply hysteresis)."""


@dataclass
class SensorStale:
    """Trips while any watched channel's quality is ``stale`` (all channels if none given)."""

    channels: Sequence[str] | None = None
    name: str = "sensor_stale"

    def check(self, obs: Observation, active: bool) -> str | None:
        names = self.channels if self.channels is not None else list(obs.quality)
        stale = [c for c in names if str(obs.quality.get(c, "ok")).lower().endswith("stale")]
        return f"sensor stale: {', '.join(sorted(stale))}" if stale else None


@dataclass
class AdapterLinkLost:
    """Trips while the adapter reports its link to the cell as down."""

    name: str = "adapter_link"

    def check(self, obs: Observation, active: bool) -> str | None:
        return None if obs.link_ok else "adapter link lost"


@dataclass
class LimitWarning:
    """Trips when ``channel`` exceeds ``warn_fraction * limit``; clears below
    ``(warn_fraction - hysteresis_fraction) * limit``: a value hovering at the
    threshold does not toggle the campaign."""

    channel: str
    limit: float
    warn_fraction: float = 0.95
    hysteresis_fraction: float = 0.03

    @property
    def name(self) -> str:
        return f"limit_warning:{self.channel}"

    def check(self, obs: Observation, active: bool) -> str | None:
        v = obs.values.get(self.channel)
        if v is None:
            return None
        frac = self.warn_fraction - (self.hysteresis_fraction if active else 0.0)
        if v > frac * self.limit:
            return (f"{self.channel} {v:.6g} above {self.warn_fraction:.0%} of its limit "
                    f"{self.limit:.6g}")
        return None


@dataclass
class OperatorLock:
    """Trips while a lock file exists (an operator is working in the cell)."""

    path: Path
    name: str = "operator_lock"

    def check(self, obs: Observation, active: bool) -> str | None:
        p = Path(self.path)
        if not p.exists():
            return None
        try:
            who = p.read_text().strip()[:80]
        except OSError:
            who = ""
        return f"operator lock {p.name}" + (f" ({who})" if who else "")


Publish = Callable[[str, str, dict], None]  # (kind, message, data)


class SuspenderSet:
    """All suspenders of a campaign and the pause/resume decision with settle time.

    Parameters
    ----------
    suspenders : iterable of Suspender
    settle_s : float
        How long [s, adapter clock] every condition must stay clear before resuming.
    publish : callable(kind, message, data)
        Called on every transition (kind ``"suspender"``).
    """

    def __init__(self, suspenders: Iterable[Suspender], settle_s: float = 5.0,
                 publish: Publish | None = None):
        self.suspenders = list(suspenders)
        self.settle_s = float(settle_s)
        self._publish = publish or (lambda kind, msg, data: None)
        self.active: dict[str, str] = {}  # name -> reason, while tripped
        self.suspended = False
        self._clear_since: float | None = None

    @property
    def reasons(self) -> list[str]:
        return list(self.active.values())

    def _emit(self, transition: str, message: str, **data) -> None:
        self._publish("suspender", message, {"transition": transition, **data})

    def update(self, obs: Observation) -> bool:
        """Feed one observation; returns True while the campaign must stay suspended."""
        for s in self.suspenders:
            was = s.name in self.active
            reason = s.check(obs, was)
            if reason is not None and not was:
                self.active[s.name] = reason
                self._emit("tripped", f"suspender {s.name} tripped: {reason}", name=s.name,
                           reason=reason, time_s=obs.time_s)
            elif reason is None and was:
                del self.active[s.name]
                self._emit("cleared", f"suspender {s.name} cleared", name=s.name, time_s=obs.time_s)
        if self.active:
            if not self.suspended:
                self.suspended = True
                self._emit("suspended", "campaign suspended: " + "; ".join(self.reasons),
                           reasons=self.reasons, time_s=obs.time_s)
            self._clear_since = None
        elif self.suspended:
            if self._clear_since is None:
                self._clear_since = obs.time_s
                self._emit("settling", f"all conditions clear; resuming after {self.settle_s:g} s "
                           "settle time", time_s=obs.time_s)
            elif obs.time_s - self._clear_since >= self.settle_s:
                self.suspended = False
                self._clear_since = None
                self._emit("released", "suspenders released: campaign may resume", time_s=obs.time_s)
        return self.suspended


def suspenders_for(campaign, limits: dict[str, float], state_dir: Path) -> list[Suspender]:
    """The suspenders a campaign's ``[suspenders]`` table asks for.

    ``limits`` maps a channel to its upper limit (from the limit monitor's
    configuration); a warning suspender trips near each one.
    """
    cfg = campaign.suspenders
    out: list[Suspender] = []
    if cfg.sensor_stale:
        out.append(SensorStale())
    if cfg.adapter_link:
        out.append(AdapterLinkLost())
    if cfg.operator_lock:
        out.append(OperatorLock(Path(state_dir) / "operator.lock"))
    if cfg.limit_warning_fraction is not None:
        for ch, lim in sorted(limits.items()):
            out.append(LimitWarning(ch, lim, cfg.limit_warning_fraction, cfg.hysteresis_fraction))
    return out
