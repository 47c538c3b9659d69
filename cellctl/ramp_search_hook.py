"""The ramp search in a campaign: plan, journal and daemon side of :mod:`cellctl.ramp_search`.

Plan (:func:`plan_auto`): at each speed whose ramp is ``"auto"``, the first cam point
becomes three search sweeps, ``<id>_ramp<T0>s``, ``<id>_ramp<f T0>s`` and
``<id>_ramp<f^2 T0>s`` (a decision needs two pairs, see ``Criterion.confirm_decay``, so
they are queued at once and the cell is not idle for their analyses; with steady check
points, ``check_points = N``, the first pair can decide, so two are queued and the first
of them carries the check-point levels); the speed's other cam points are *held* (journal
``sweeps.ramp_search = 'held'``): they wait in the journal, and the executor runs other
speeds' sweeps meanwhile.

Search (:func:`advance`): after every analysed sweep (and at every daemon start, so a
crash loses nothing) each searching speed's steps are read from the journal and their
results, and :func:`cellctl.ramp_search.decide` says what next: wait, queue the next
longer search sweep right behind the last one, or decide. A decision releases the held
sweeps with the decided ramp, supersedes the other search sweeps by the deciding one
(the map keeps that curve) and is logged (``ramp_decided``) with its reason. The whole
state is in the journal (``ramp_searches`` table, sweep rows): the function is
idempotent, which is what makes ``kill -9`` during the search safe.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from cellctl.campaign import AutoRampSection, Campaign
from cellctl.ramp_search import (CheckPoint, Criterion, Decision, Step, cost_range_s, decide,
                                 first_sweeps_needed, next_ramp_s)
from cellctl.report.state import estimate_used

log = logging.getLogger("cellctl.ramp_search")


def criterion_for(auto: AutoRampSection) -> Criterion:
    """The campaign's ``[sweeps.auto_ramp]`` as a :class:`Criterion`."""
    return Criterion(auto.agree_rms_pct, auto.agree_max_pct, auto.factor,
                     auto.max_hysteresis_rms_pct, auto.min_dra_coverage)


#: the plan's cell-time allowance for one steady-state check point [s]: reaching the level
#: and the stability window (a few s) plus the thermal hold, which on the cell profile ends
#: within 20-60 s of a settled start (hot walls after a sweep: up to ``check_hold_max_s``)
CHECK_POINT_ALLOWANCE_S = 60.0
#: the key of a search sweep's definition that lists its check-point levels [Pa]; the
#: sweep runner holds them (``run_sweep(check_points_pa=...)``), never DualRampSweep
CHECK_POINTS_KEY = "check_points_pa"


def check_point_allowance_s(definition: dict) -> float:
    """The plan's allowance [s] for the check points a sweep definition carries."""
    return CHECK_POINT_ALLOWANCE_S * len(definition.get(CHECK_POINTS_KEY) or ())


def sweep_definition(definition: dict) -> tuple[dict, tuple[float, ...]]:
    """(the DualRampSweep part of a journal definition, its check-point levels [Pa])."""
    d = dict(definition)
    return d, tuple(float(p) for p in d.pop(CHECK_POINTS_KEY, None) or ())


def _ramp_tag(ramp_s: float) -> str:
    return f"{ramp_s:g}".replace(".", "p")


def search_sweep_id(base_id: str, ramp_s: float) -> str:
    """``n3000_ivo20_evc10_ramp20s``: the search sweep of ``base_id`` at ``ramp_s``."""
    return f"{base_id}_ramp{_ramp_tag(ramp_s)}s"


def plan_auto(planned: list, campaign: Campaign, overhead_s: float) -> list:
    """The campaign's planned sweeps with every auto speed's first cam point turned into its
    first two search sweeps and its other cam points held (see the module docstring).

    ``planned``: :class:`cellctl.preflight.PlannedSweep` list built with each auto speed's
    start ramp; ``overhead_s``: holds, settle and move of one sweep (its time minus ramps).
    """
    sw = campaign.sweeps
    auto = sw.auto_ramp
    c = criterion_for(auto)
    seen: set[float] = set()
    out = []
    for p in planned:
        n = float(p.definition["speed_rpm"])
        if not sw.is_auto(n):
            out.append(p)
            continue
        t0 = float(p.definition["t_ramp_s"])
        first = [t0]  # the sweeps any decision needs: two pairs with confirm_decay, else one
        # (steady check points can anchor the first pair: then a third is queued only if needed)
        while len(first) < first_sweeps_needed(c, auto.check_points > 0) and first[-1] < auto.max_ramp_s:
            first.append(next_ramp_s(first[-1], c, auto.max_ramp_s))
        t1 = first[-1]
        if n not in seen:
            seen.add(n)
            for t in first:
                d = {**p.definition, "t_ramp_s": t}
                if t == t0 and auto.check_points:  # held once per speed, before its first ramp
                    d[CHECK_POINTS_KEY] = auto.check_levels_pa(float(d["p_min_pa"]), float(d["p_max_pa"]))
                extra = 2 * (t - t0) + check_point_allowance_s(d)
                out.append(replace(p, sweep_id=search_sweep_id(p.sweep_id, t), definition=d,
                                   duration_s=p.duration_s + extra,
                                   est_duration_s=p.est_duration_s + extra, ramp_search="search"))
        else:  # held: planned at the best case (decided as early as it can), ramp set later
            d = {**p.definition, "t_ramp_s": t1}
            out.append(replace(p, definition=d, duration_s=p.duration_s + 2 * (t1 - t0),
                               est_duration_s=p.est_duration_s + 2 * (t1 - t0), ramp_search="held"))
    return [replace(p, seq=i) for i, p in enumerate(out)]


def cell_time_range_s(plan) -> tuple[float, float]:
    """(best, worst) estimated cell time [s] of a plan with auto speeds: every search
    decided as early as it can, or every one doubled up to ``max_ramp_s`` (held sweeps too)."""
    auto = plan.campaign.sweeps.auto_ramp
    c = criterion_for(auto)
    fixed = sum(s.est_duration_s for s in plan.sweeps if s.ramp_search is None)
    best = worst = fixed
    for n in sorted({float(s.definition["speed_rpm"]) for s in plan.sweeps if s.ramp_search}):
        rows = [s for s in plan.sweeps if s.ramp_search and float(s.definition["speed_rpm"]) == n]
        first = min((s for s in rows if s.ramp_search == "search"), key=lambda s: s.definition["t_ramp_s"])
        checks = check_point_allowance_s(first.definition)  # once per speed, not per sweep
        overhead = first.est_duration_s - 2 * float(first.definition["t_ramp_s"]) - checks
        b, w = cost_range_s(float(first.definition["t_ramp_s"]), c, auto.max_ramp_s, overhead,
                            sum(1 for s in rows if s.ramp_search == "held"), checks > 0)
        best += b + checks
        worst += w + checks
    return best, worst


def _result(path: str | None, fallback: Path | None = None) -> dict | None:
    """The SweepResult dict of a result file; ``fallback``: where it is when the state
    directory was moved since the journal recorded the path."""
    for p in (path, fallback):
        if not p:
            continue
        try:
            return json.loads(Path(p).read_text()).get("result")
        except (OSError, ValueError, AttributeError):
            continue
    return None


def step_of(row, estimate: str, results_dir: Path | None = None) -> Step:
    """A journal sweep row (and its result file) as a search :class:`Step`.

    ``estimate`` observer_tlc falls back to the sweep's plain observer curve when the
    thermal-lag model was refused for that sweep (the step says which it is)."""
    ramp = float(row.definition["t_ramp_s"])
    if row.status == "failed" or row.status == "skipped":
        return Step(row.sweep_id, ramp, "failed")
    if row.status != "analysed":
        return Step(row.sweep_id, ramp, "pending")
    res = _result(row.result_path, results_dir / f"{row.sweep_id}.json" if results_dir else None)
    if res is None:
        return Step(row.sweep_id, ramp, "failed")
    used, _ = estimate_used(estimate, res.get("curves") or {}, (res.get("quality") or {}).get("thermal_lag"))
    curves = (res.get("curves") or {}).get(used) or {}
    up, down, dra = (curves.get(k) or [] for k in ("up", "down", "dra"))
    hyst = _hysteresis_rms_pct(up, down, dra)
    cov = (res.get("quality") or {}).get("dra_coverage_fraction")
    nan = float("nan")
    return Step(row.sweep_id, ramp, "analysed", tuple(nan if v is None else float(v) for v in res.get("p_im_pa") or []),
                tuple(nan if v is None else float(v) for v in dra), hyst,
                None if cov is None else float(cov), used)


def check_points_of(row, results_dir: Path | None = None) -> list[CheckPoint]:
    """The steady-state check points of a speed: those the worker computed for its first
    search sweep (result ``check_points``, :mod:`sweeps.check_points`); none while that
    sweep is not analysed or held none."""
    if row.status != "analysed":
        return []
    res = _result(row.result_path, results_dir / f"{row.sweep_id}.json" if results_dir else None) or {}
    out = []
    for cp in res.get("check_points") or []:
        try:
            eta = cp.get("eta_v")
            out.append(CheckPoint(float(cp["p_im_pa"]), math.nan if eta is None else float(eta),
                                  float(cp.get("eta_v_se") or 0.0), bool(cp.get("steady"))))
        except (KeyError, TypeError, ValueError):
            continue  # a malformed point is no evidence either way
    return out


def _hysteresis_rms_pct(up, down, dra) -> float | None:
    """RMS of |up - down| / dra [%] of the estimate compared (as ``sweeps.dra.hysteresis_pct``)."""
    import numpy as np

    from sweeps.dra import DraCurve, hysteresis_pct

    if not dra or len(up) != len(dra) or len(down) != len(dra):
        return None
    a = [np.array([np.nan if v is None else v for v in x], float) for x in (up, down, dra)]
    z = np.zeros(a[2].size, dtype=int)
    curve = DraCurve(p_im_pa=np.zeros(a[2].size), up=a[0], down=a[1], dra=a[2], coverage_up=z,
                     coverage_down=z, valid=np.isfinite(a[2]))
    rms, _ = hysteresis_pct(curve)
    return rms if math.isfinite(rms) else None


def auto_speeds(journal) -> list[float]:
    return sorted({float(r.speed_rpm) for r in journal.sweeps() if r.ramp_search is not None})


def advance(journal, campaign: Campaign, publish: Callable[[str, str, dict], None] | None = None,
            est_duration_s_of: Callable[[dict], float] | None = None) -> list[str]:
    """Move every undecided speed's search one step on, from the journal alone (idempotent).

    Returns one line per change (queued sweep, decision). ``est_duration_s_of(definition)``
    estimates a sweep's cell time (default: 2 ramps + the search sweep's own overhead).
    """
    publish = publish or (lambda kind, msg, data: None)
    auto = campaign.sweeps.auto_ramp
    c = criterion_for(auto)
    states = {float(s["speed_rpm"]): s for s in journal.ramp_searches()}
    rows = journal.sweeps()
    notes = []
    for n in auto_speeds(journal):
        if states.get(n, {}).get("state") in ("decided", "gave_up"):
            continue
        search = sorted((r for r in rows if r.ramp_search == "search" and float(r.speed_rpm) == n),
                        key=lambda r: float(r.definition["t_ramp_s"]))
        if not search:
            continue
        results = journal.path.parent / "results"
        d: Decision = decide([step_of(r, auto.estimate, results) for r in search], c, auto.max_ramp_s,
                             check_points_of(search[0], results))
        last = search[-1]
        overhead = ((last.est_duration_s or 0.0) - 2 * float(last.definition["t_ramp_s"])
                    - check_point_allowance_s(last.definition))
        est_of = est_duration_s_of or (lambda dd: overhead + 2 * float(dd["t_ramp_s"]))
        if d.action == "wait":
            if states.get(n, {}).get("reason") != d.reason:
                journal.set_ramp_search(n, "searching", d.reason, event="ramp_search")
                publish("ramp_search_state", f"{n:g} rpm: {d.reason}", {"speed_rpm": n})
        elif d.action == "extend":
            base = last.sweep_id.rsplit("_ramp", 1)[0]
            new_id = search_sweep_id(base, d.ramp_s)
            definition = {**sweep_definition(last.definition)[0], "t_ramp_s": d.ramp_s}
            if journal.add_search_sweep(last.sweep_id, new_id, definition, est_of(definition), d.reason):
                why = f"searching: {float(last.definition['t_ramp_s']):g} s vs {d.ramp_s:g} s ({d.reason})"
                journal.set_ramp_search(n, "searching", why)
                publish("ramp_search", f"{n:g} rpm: {why}; queued {new_id}",
                        {"speed_rpm": n, "sweep_id": new_id})
                notes.append(f"{n:g} rpm: queued {new_id}")
        else:
            state = "decided" if d.action == "decided" else "gave_up"
            released = journal.release_held(n, d.ramp_s, est_of, d.sweep_id, [r.sweep_id for r in search])
            data = {"n_search_sweeps": len(search), "released": released,
                    "search_cell_s": sum(r.est_duration_s or 0.0 for r in search)}
            if d.agreement is not None:
                data["agreement"] = {k: getattr(d.agreement, k) for k in (
                    "diff_rms_pct", "diff_max_pct", "noise_rms_pct", "error_rms_pct", "error_max_pct")}
            journal.set_ramp_search(n, state, d.reason, ramp_s=d.ramp_s, sweep_id=d.sweep_id,
                                    data=data, event="ramp_decided")
            publish("ramp_search_decided", f"{n:g} rpm: {d.reason}",
                    {"speed_rpm": n, "sweep_id": d.sweep_id, "ramp_s": d.ramp_s})
            notes.append(f"{n:g} rpm: {d.reason}")
    return notes


def next_sweep(journal, campaign: Campaign):
    """The sweep to run next: the journal's next pending one, except that (unless
    ``auto_ramp.interleave``) while the first searching speed waits for a search sweep's
    analysis nothing else runs (``None``: the executor holds, see :func:`waiting_reason`)."""
    row = journal.next_pending()
    if row is None or campaign.sweeps.auto_ramp.interleave:
        return row
    searching = {float(s["speed_rpm"]) for s in journal.ramp_searches() if s["state"] == "searching"}
    if not searching:
        return row
    sweeps = journal.sweeps()
    ran = [r for r in sweeps if r.ramp_search == "search" and float(r.speed_rpm) in searching
           and r.status != "pending"]
    if not ran:
        return row  # no search has started yet: the plan's order
    current = float(min(ran, key=lambda r: r.seq).speed_rpm)
    if float(row.speed_rpm) == current:
        return row
    # the current speed's search goes on as soon as its analysis is in: wait for that
    # (while no search sweep of it is pending, its next step is the search's to decide)
    pending_here = any(r.ramp_search == "search" and float(r.speed_rpm) == current and r.status == "pending"
                       for r in sweeps)
    return row if pending_here else None


def waiting_reason(journal) -> str | None:
    """Why the campaign cannot finish yet although no sweep can run: held sweeps wait for
    a speed's decision (which waits for a search sweep's analysis); ``None``: nothing waits."""
    held = [r for r in journal.sweeps() if r.ramp_search == "held" and r.status == "pending"]
    open_speeds = [s for s in journal.ramp_searches() if s["state"] == "searching"]
    if not held and not open_speeds:
        return None
    speeds = sorted({float(r.speed_rpm) for r in held} | {float(s["speed_rpm"]) for s in open_speeds})
    return "waiting for the ramp search at " + ", ".join(f"{n:g}" for n in speeds) + " rpm"


def status_lines(journal) -> list[dict]:
    """Per auto speed, for the status snapshot and the report: speed, state, ramp, reason."""
    return [{"speed_rpm": s["speed_rpm"], "state": s["state"], "ramp_s": s["ramp_s"],
             "sweep_id": s["sweep_id"], "reason": s["reason"]} for s in journal.ramp_searches()]
