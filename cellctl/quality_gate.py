"""Quality gate (beyond the thesis): re-run a sweep whose analysis misses the campaign's criterion.

A dual-ramp sweep that is too fast for the engine shows it in its own data: the
observer's up- and down-ramp curves disagree (hysteresis), or the two ramps cover
too little common pressure range for dual-ramp averaging. The campaign's
``[quality]`` table sets the criteria; a sweep that misses one is re-queued right
after itself with a ramp ``ramp_factor`` times longer (up to ``max_ramp_s``), as long
as the campaign's ``rerun_budget`` (extra sweeps in total) and ``max_reruns_per_sweep``
allow. The re-run gets its own sweep id (``<id>_q<k>``) and supersedes its parent in
the map; the parent's recording and result stay in the journal.
"""

from __future__ import annotations

from cellctl.campaign import QualitySection
from cellctl.journal import Journal, SweepRow


def verdict(summary: dict, q: QualitySection) -> tuple[bool | None, str | None]:
    """(passed, reason) of one analysed sweep; ``(None, None)`` when no criterion is set."""
    if q.max_hysteresis_rms_pct is None and q.min_dra_coverage is None:
        return None, None
    problems = []
    h = summary.get("hysteresis_rms_pct")
    if q.max_hysteresis_rms_pct is not None:
        if h is None:
            problems.append("hysteresis not available")
        elif h > q.max_hysteresis_rms_pct:
            problems.append(f"up/down hysteresis {h:.2f} % RMS > {q.max_hysteresis_rms_pct:g} %")
    c = summary.get("dra_coverage_fraction")
    if q.min_dra_coverage is not None:
        if c is None:
            problems.append("DRA coverage not available")
        elif c < q.min_dra_coverage:
            problems.append(f"DRA coverage {c:.0%} < {q.min_dra_coverage:.0%}")
    return (not problems), ("; ".join(problems) or None)


def convergence_verdict(journal: Journal, row: SweepRow, auto) -> tuple[bool | None, str | None]:
    """Does a re-run's DRA agree with its parent's (``[quality] converge``)? The ramp search's
    criterion and function (:func:`cellctl.ramp_search.curve_agreement`, :func:`agrees`);
    ``(None, None)``: not a gate re-run, or a curve is missing."""
    from cellctl.ramp_search import agrees, curve_agreement
    from cellctl.ramp_search_hook import criterion_for, step_of

    if row.parent_id is None or row.ramp_search is not None:
        return None, None
    mine, parent = step_of(row, auto.estimate), step_of(journal.sweep(row.parent_id), auto.estimate)
    if mine.status != "analysed" or parent.status != "analysed":
        return None, None
    f = mine.ramp_s / parent.ramp_s
    a = curve_agreement(parent.p_im_pa, parent.eta_v_dra, mine.p_im_pa, mine.eta_v_dra, f)
    ok, why = agrees(a, criterion_for(auto))
    text = a.describe(parent.ramp_s, mine.ramp_s) if a is not None else "no common p_im range"
    return ok, None if ok else f"not converged: {text}: {why}"


def _generation(sweep_id: str) -> tuple[str, int]:
    base, sep, k = sweep_id.rpartition("_q")
    if sep and k.isdigit():
        return base, int(k)
    return sweep_id, 0


def reruns_used(journal: Journal) -> int:
    # a ramp search's longer sweeps (ramp_s = "auto") are the search's, not the gate's re-runs
    return sum(1 for s in journal.sweeps() if s.parent_id is not None and s.ramp_search != "search")


def maybe_requeue(journal: Journal, row: SweepRow, passed: bool | None, reason: str | None,
                  q: QualitySection, est_extra_s: float = 0.0, quiet: bool = False) -> str | None:
    """Queue a longer-ramp re-run of a failed sweep if the budget allows; returns its id.

    ``quiet``: do not log why no re-run is queued (the restart check runs every start).
    """
    def no(why: str) -> None:
        if not quiet:
            journal.add_event("quality_gate", f"{row.sweep_id}: {reason}; {why}", row.sweep_id)

    if passed is not False or row.superseded_by is not None:
        return None
    if row.ramp_search == "search":  # its ramp search lengthens it (cellctl.ramp_search_hook)
        return None
    base, k = _generation(row.sweep_id)
    if k >= q.max_reruns_per_sweep:
        no("no re-run left for this sweep")
        return None
    if reruns_used(journal) >= q.rerun_budget:
        no(f"campaign re-run budget ({q.rerun_budget}) used up")
        return None
    d = dict(row.definition)
    old = float(d["t_ramp_s"])
    new = min(old * q.ramp_factor, q.max_ramp_s)
    if new <= old:
        no(f"ramp already at max_ramp_s {q.max_ramp_s:g} s")
        return None
    d["t_ramp_s"] = new
    extra_s = new - old  # the up-ramp's growth, plus the down-ramp's (the same if symmetric)
    if d.get("t_ramp_down_s") is not None:
        old_down = float(d["t_ramp_down_s"])
        d["t_ramp_down_s"] = old_down * new / old
        extra_s += d["t_ramp_down_s"] - old_down
    else:
        extra_s += new - old
    new_id = f"{base}_q{k + 1}"
    est = (row.est_duration_s or 0.0) + extra_s + est_extra_s
    journal.add_rerun(row.sweep_id, new_id, d, est,
                      f"{reason}; ramp {old:g} s -> {new:g} s")
    return new_id


def requeue_missed(journal: Journal, q: QualitySection) -> list[str]:
    """After a restart: queue re-runs a crash may have lost (failed verdict, no re-run yet)."""
    out = []
    for s in journal.sweeps():
        if s.status == "analysed" and s.quality_ok is False and s.superseded_by is None:
            rid = maybe_requeue(journal, s, False, s.quality_reason, q, quiet=True)
            if rid:
                out.append(rid)
    return out
