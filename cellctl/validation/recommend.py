"""From the study's error rows to ramp times a campaign can use, and what they save.

Per speed and method (``observer``: the AEKF chain; ``maf``: MAF-only DRA), the
recommended ramp time is the shortest tested ramp time whose dual-ramp-averaged
eta_v meets the measure of success (RMSE < 1 %, MAE < 2 %, method.md 5) **and from
which on every longer tested ramp time meets it too**. With several noise seeds
(``--seeds N``) "meets" means: in at least the ``confidence`` share of the seeds
(:mod:`cellctl.validation.spread`); the figures shown are the medians over the seeds,
beside the worst. The second condition keeps a
lucky short ramp (a pass between two failures) from being recommended: the error
falls with ramp time, so a failure above a pass means the pass was noise.

The saving of a sweep at that ramp time is counted as in method.md 6 (9.1)-(9.6),
against steady-state testing (60 points x 120 s) and against dual and single slow
ramps (20 min ramps), with the thesis's holds t_low = t_high = 10 s.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field

from cellctl.validation.spread import DEFAULT_CONFIDENCE, meets_with_confidence, summary_rows
from cellctl.validation.study import T_HIGH_S, T_LOW_S

#: steady-state reference of the accounting: points per curve and time per point [s]
STEADY_POINTS = 60
STEADY_POINT_S = 120.0
#: ramp time of a quasi-steady slow ramp [s] (method.md 6: t_ramp,SDS = 20 min)
SLOW_RAMP_S = 1200.0
#: the campaign file's table of ramp time per speed [s], keyed by speed [rpm]
#: (``SweepsSection.ramp_per_speed`` of cellctl/campaign.py)
CAMPAIGN_TABLE = "sweeps.ramp_per_speed"


@dataclass
class Recommendation:
    """The shortest robustly passing ramp time of one method at one speed.

    Attributes
    ----------
    speed_rpm : float
    method : str
        ``observer`` or ``maf`` (errors of the dual-ramp average).
    smoothing : float
    ramp_s : float or None
        Recommended ramp time [s]; ``None`` when no tested ramp time qualifies.
    rmse_pct, mae_pct : float or None
        Errors of the DRA curve at ``ramp_s``.
    tested_ramps_s : list of float
    passing_ramps_s : list of float
        Tested ramp times that meet the measure of success on their own.
    sweep_s : float or None
        Duration of one sweep at ``ramp_s`` (9.3) [s].
    savings : dict
        Per reference (``steady_state``, ``slow_dual``, ``slow_single``):
        ``{"t_ref_s", "t_save_s", "saving_pct"}``.
    note : str
    confidence : float
        Share of the seeds that must meet the measure of success.
    seeds : int
        Seeds run per ramp time.
    passes : int or None
        Seeds meeting the measure of success at ``ramp_s``.
    rmse_pct_worst, mae_pct_worst : float or None
        Worst seed's errors at ``ramp_s`` (``rmse_pct``, ``mae_pct``: the medians).
    pass_counts : list of [ramp_s, passes, seeds]
        Per tested ramp time, how many seeds met the measure of success.
    """

    speed_rpm: float
    method: str
    smoothing: float
    ramp_s: float | None
    rmse_pct: float | None = None
    mae_pct: float | None = None
    tested_ramps_s: list[float] = field(default_factory=list)
    passing_ramps_s: list[float] = field(default_factory=list)
    sweep_s: float | None = None
    savings: dict[str, dict[str, float]] = field(default_factory=dict)
    note: str = ""
    confidence: float = DEFAULT_CONFIDENCE
    seeds: int = 1
    passes: int | None = None
    rmse_pct_worst: float | None = None
    mae_pct_worst: float | None = None
    pass_counts: list[list[float]] = field(default_factory=list)


def passes(rmse_pct: float | None, mae_pct: float | None,
           reference_coverage: float | None = None) -> bool:
    """The measure of success of method.md 5 (missing figures fail; so does a reference
    covering less than the swept grid, ``reference_coverage`` < 1; ``None``: not recorded)."""
    if rmse_pct is None or mae_pct is None or rmse_pct != rmse_pct or mae_pct != mae_pct:
        return False
    from sweeps.metrics import covers_sweep, meets_success

    return bool(meets_success(rmse_pct, mae_pct)) and covers_sweep(reference_coverage)


def recommend(
    rows: Iterable[Mapping],
    *,
    smoothing: float = 0.2,
    methods: Sequence[str] = ("observer", "maf"),
    ramp: str = "dra",
    confidence: float = DEFAULT_CONFIDENCE,
    seeds: int | None = None,
) -> dict[float, dict[str, Recommendation]]:
    """Per speed and method, the recommended ramp time (see the module docstring).

    Only symmetric sweeps of the grid and the extension rounds at ``smoothing``
    count; the smoothing study and the asymmetric case are reported on their own.

    Parameters
    ----------
    rows : iterable of mapping
        The study's rows (``rows_from``), one per case, seed, method and ramp.
    confidence : float
        Share of the seeds that must meet the measure of success (0 .. 1].
    seeds : int, optional
        Seeds the study ran per case; a seed without rows (its sweep failed) counts as
        a miss. None: the seeds found in the rows.

    Returns
    -------
    dict
        ``{speed_rpm: {method: Recommendation}}``, speeds ascending.
    """
    if not 0 < confidence <= 1:
        raise ValueError(f"confidence {confidence!r} must be in (0, 1]")
    sel = [r for r in rows
           if r["ramp"] == ramp and r["method"] in methods and r.get("ramp_down_s") is None
           and r.get("kind", "grid") in ("grid", "extension")
           and abs(float(r["smoothing"]) - smoothing) <= 1e-9]
    by: dict[tuple[float, str], dict[float, dict]] = defaultdict(dict)
    for s in summary_rows(sel, seeds):
        by[(float(s["speed_rpm"]), s["method"])][float(s["ramp_s"])] = s
    out: dict[float, dict[str, Recommendation]] = {}
    for (speed, method), per_ramp in sorted(by.items()):
        out.setdefault(speed, {})[method] = _recommend_one(speed, method, smoothing, per_ramp,
                                                           confidence)
    return out


def _recommend_one(speed: float, method: str, smoothing: float,
                   per_ramp: dict[float, dict], confidence: float) -> Recommendation:
    ramps = sorted(per_ramp)
    ok = [meets_with_confidence(per_ramp[r]["passes"], per_ramp[r]["seeds"], confidence)
          for r in ramps]
    passing = [r for r, p in zip(ramps, ok) if p]
    chosen = None
    for i in range(len(ramps)):
        if all(ok[i:]):
            chosen = ramps[i]
            break
    n_seeds = max((per_ramp[r]["seeds"] for r in ramps), default=1)
    rec = Recommendation(speed, method, smoothing, chosen, tested_ramps_s=ramps,
                         passing_ramps_s=passing, confidence=confidence, seeds=n_seeds,
                         pass_counts=[[r, per_ramp[r]["passes"], per_ramp[r]["seeds"]] for r in ramps])
    criterion = "RMSE < 1 %, MAE < 2 %" + (
        f" in {confidence * 100:g} % of {n_seeds} seeds" if n_seeds > 1 else "")
    if chosen is None:
        rec.note = (f"no tested ramp time up to {ramps[-1]:g} s meets {criterion}"
                    if ramps else "no results")
        return rec
    s = per_ramp[chosen]
    rec.rmse_pct, rec.mae_pct = s["rmse_pct"], s["mae_pct"]
    rec.rmse_pct_worst, rec.mae_pct_worst = s["rmse_pct_worst"], s["mae_pct_worst"]
    rec.passes = s["passes"]
    rec.sweep_s = sweep_duration_s(chosen)
    rec.savings = savings(rec.sweep_s)
    if passing and passing[0] < chosen:
        rec.note = (f"{passing[0]:g} s passed but a longer ramp failed; "
                    f"recommending {chosen:g} s, from which on every ramp passes")
    return rec


def sweep_duration_s(ramp_s: float, t_low_s: float = T_LOW_S, t_high_s: float = T_HIGH_S) -> float:
    """One symmetric dual-ramp sweep (9.3) [s]."""
    from sweeps import accounting

    return float(accounting.dual_ramp_sweep_time_s(t_low_s, t_high_s, ramp_s))


def savings(sweep_s: float, t_low_s: float = T_LOW_S, t_high_s: float = T_HIGH_S) -> dict:
    """Time saved by one sweep against the three references of method.md 6 (9.1)-(9.6)."""
    from sweeps import accounting

    refs = {
        "steady_state": accounting.steady_state_time_s(STEADY_POINTS, STEADY_POINT_S),
        "slow_dual": accounting.dual_slow_ramp_time_s(t_low_s, t_high_s, SLOW_RAMP_S),
        "slow_single": accounting.single_slow_ramp_time_s(t_low_s, t_high_s, SLOW_RAMP_S),
    }
    out = {}
    for name, t_ref in refs.items():
        out[name] = {"t_ref_s": float(t_ref),
                     "t_save_s": float(accounting.time_saving_s(t_ref, sweep_s)),
                     "saving_pct": float(accounting.time_saving_pct(t_ref, sweep_s))}
    return out


def recommendations_to_dict(recs: Mapping[float, Mapping[str, Recommendation]]) -> list[dict]:
    """JSON: one object per speed, ``{"speed_rpm", "observer": {...}, "maf": {...}}``."""
    return [{"speed_rpm": speed, **{m: asdict(r) for m, r in by.items()}}
            for speed, by in sorted(recs.items())]


def campaign_snippet(recs: Mapping[float, Mapping[str, Recommendation]], *,
                     method: str = "observer", engine: str = "", command: str = "") -> str:
    """A TOML table of ramp time per speed, ready to paste into a campaign file.

    Speeds without a qualifying ramp time are left out, with a comment saying so,
    so that a campaign never silently runs a ramp the study did not validate.
    """
    any_rec = next((by[method] for by in recs.values() if by.get(method)), None)
    in_seeds = (f" in >= {any_rec.confidence * 100:g} % of {any_rec.seeds} seeds"
                if any_rec is not None and any_rec.seeds > 1 else "")
    lines = [f"# recommended {method} ramp times: shortest ramp meeting RMSE < 1 %, MAE < 2 %{in_seeds}"]
    if engine:
        lines.append(f"# engine: {engine}")
    if command:
        lines.append(f"# produced by: {command}")
    speeds = [f"{n:g}" for n, by in sorted(recs.items()) if by.get(method) and by[method].ramp_s]
    lines.append(f"# every speed below must also be in [sweeps] speeds_rpm: [{', '.join(speeds)}]")
    lines.append(f"[{CAMPAIGN_TABLE}]")
    for speed, by in sorted(recs.items()):
        r = by.get(method)
        if r is None:
            continue
        if r.ramp_s is None:
            lines.append(f"# {speed:g} rpm: {r.note}")
        else:
            lines.append(f'"{speed:g}" = {r.ramp_s:g}')
    return "\n".join(lines) + "\n"
