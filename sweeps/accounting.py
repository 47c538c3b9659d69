"""Test-time accounting (method.md 6, thesis Sec. 9.5, (9.1)-(9.6)).

How much test-cell time one dual-ramp MAP sweep saves against the reference ways of
collecting the same curve: conventional steady-state points (9.4), a dual slow ramp
(quasi steady state, SDS) (9.5) or a single slow ramp (9.6). All times in seconds.

Thesis case study (Sec. 9.5.1-9.5.2): 60 points x 120 s, t_low = t_high = 10 s,
t_ramp = 180 s, t_ramp,SDS = 20 min -> ~113 min (95 %), ~34 min (84 %), ~14 min (68 %).
The formulae give 113.5 min (94.6 %), 34.0 min (84.0 %) and 13.8 min (68.0 %); the
thesis prints them rounded (113.5 is printed as 113, i.e. truncated).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from sweeps.schedule import DualRampSweep, sweep_time_s

__all__ = [
    "time_saving_s", "time_saving_pct", "dual_ramp_sweep_time_s", "steady_state_time_s",
    "dual_slow_ramp_time_s", "single_slow_ramp_time_s", "TimeSaving", "compare_test_time",
    "campaign_time_s",
]


def time_saving_s(t_ref_s: float, t_sweep_s: float) -> float:
    """Time saved per MAP sweep (9.1): ``t_save = t_ref - t_sweep`` [s]."""
    return t_ref_s - t_sweep_s


def time_saving_pct(t_ref_s: float, t_sweep_s: float) -> float:
    """Time saved in percent of the reference (9.2): ``(t_ref - t_sweep) / t_ref * 100``."""
    if t_ref_s <= 0:
        raise ValueError(f"time_saving_pct: t_ref_s={t_ref_s!r} must be > 0")
    return (t_ref_s - t_sweep_s) / t_ref_s * 100.0


def dual_ramp_sweep_time_s(t_low_s: float, t_high_s: float, t_ramp_s: float,
                           t_ramp_down_s: float | None = None) -> float:
    """Dual-ramp MAP sweep time (9.3): ``t_DRS = 2 t_low + t_high + 2 t_ramp`` [s]."""
    return sweep_time_s(t_low_s, t_high_s, t_ramp_s, t_ramp_down_s)


def steady_state_time_s(n_points: int, t_point_s: float) -> float:
    """Conventional steady-state curve (9.4): ``t_SS = N_points * t_point`` [s]."""
    return n_points * t_point_s


def dual_slow_ramp_time_s(t_low_s: float, t_high_s: float, t_ramp_sds_s: float) -> float:
    """Quasi steady-state dual slow ramp (9.5): ``t_SDS = 2 t_low + t_high + 2 t_ramp,SDS`` [s]."""
    return 2.0 * t_low_s + t_high_s + 2.0 * t_ramp_sds_s


def single_slow_ramp_time_s(t_low_s: float, t_high_s: float, t_ramp_sds_s: float) -> float:
    """Quasi steady-state single slow ramp (9.6): ``t_SDS = t_low + t_ramp,SDS + t_high`` [s]."""
    return t_low_s + t_ramp_sds_s + t_high_s


@dataclass(frozen=True)
class TimeSaving:
    """One row of the accounting: a reference method against the dual-ramp sweep."""

    reference: str
    t_ref_s: float
    t_sweep_s: float

    @property
    def saving_s(self) -> float:
        return time_saving_s(self.t_ref_s, self.t_sweep_s)

    @property
    def saving_pct(self) -> float:
        return time_saving_pct(self.t_ref_s, self.t_sweep_s)

    def to_dict(self) -> dict[str, float | str]:
        return {"reference": self.reference, "t_ref_s": self.t_ref_s,
                "t_sweep_s": self.t_sweep_s, "saving_s": self.saving_s,
                "saving_pct": self.saving_pct}


def compare_test_time(t_low_s: float, t_high_s: float, t_ramp_s: float, *,
                      t_ramp_down_s: float | None = None, n_points: int = 60,
                      t_point_s: float = 120.0, t_ramp_sds_s: float = 1200.0,
                      t_low_sds_s: float | None = None,
                      t_high_sds_s: float | None = None) -> list[TimeSaving]:
    """Savings of one dual-ramp sweep against steady state, dual and single slow ramp.

    Defaults are the thesis's case study (60 points x 120 s, 20 min slow ramps); the
    slow ramps use the sweep's own hold times unless ``t_low_sds_s`` / ``t_high_sds_s``
    are given. Returns rows ``steady_state``, ``dual_slow_ramp``, ``single_slow_ramp``.
    """
    t_sweep = dual_ramp_sweep_time_s(t_low_s, t_high_s, t_ramp_s, t_ramp_down_s)
    lo = t_low_s if t_low_sds_s is None else t_low_sds_s
    hi = t_high_s if t_high_sds_s is None else t_high_sds_s
    return [
        TimeSaving("steady_state", steady_state_time_s(n_points, t_point_s), t_sweep),
        TimeSaving("dual_slow_ramp", dual_slow_ramp_time_s(lo, hi, t_ramp_sds_s), t_sweep),
        TimeSaving("single_slow_ramp", single_slow_ramp_time_s(lo, hi, t_ramp_sds_s), t_sweep),
    ]


def campaign_time_s(sweeps: Iterable[DualRampSweep]) -> float:
    """Total schedule time of a list of sweeps, (9.3) summed [s] (no settling between sweeps)."""
    return float(sum(dual_ramp_sweep_time_s(s.t_low_s, s.t_high_s, s.t_ramp_s, s.t_ramp_down_s)
                     for s in sweeps))
