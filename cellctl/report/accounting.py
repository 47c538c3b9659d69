"""Test-time accounting of a campaign for the report (method.md 6, (9.1)-(9.6)).

What the cell was used for (schedule time (9.3) of every recorded attempt) and what
the curves of the map would have cost by the reference methods, with
:mod:`sweeps.accounting`'s functions and the thesis's case-study assumptions.
"""

from __future__ import annotations

from cellctl.report.state import CampaignState, seconds_between

#: accounting assumptions for the steady-state equivalent (thesis case study, method.md 6)
SS_POINTS_PER_CURVE = 60
SS_SECONDS_PER_POINT = 120.0


def _sweep_time_s(definition: dict) -> float | None:
    from sweeps.accounting import dual_ramp_sweep_time_s

    try:
        return dual_ramp_sweep_time_s(float(definition["t_low_s"]), float(definition["t_high_s"]),
                                      float(definition["t_ramp_s"]), definition.get("t_ramp_down_s"))
    except (KeyError, TypeError, ValueError):
        return None


def accounting(state: CampaignState) -> dict:
    """Test time used and its steady-state equivalent (method.md 6, (9.1)-(9.4)).

    ``cell_time_s``: schedule time (9.3) of every recorded attempt, the bad and
    superseded ones included, since they used the cell too. ``ss_equivalent_s``: the
    conventional steady-state time (9.4) of the curves the map holds,
    ``SS_POINTS_PER_CURVE x SS_SECONDS_PER_POINT`` each (the thesis's case study).
    """
    from sweeps.accounting import steady_state_time_s, time_saving_pct

    cell = 0.0
    for e in state.entries:
        t = _sweep_time_s(e.row.definition)
        n_rec = sum(1 for a in e.attempts if a.outcome == "recorded")
        if t is not None:
            cell += t * n_rec
    n_curves = sum(1 for e in state.entries if e.in_map)
    ss = n_curves * steady_state_time_s(SS_POINTS_PER_CURVE, SS_SECONDS_PER_POINT)
    lost = sum(1 for e in state.entries for a in e.attempts
               if a.outcome in ("discarded", "interrupted", "failed"))
    wall = None
    if state.campaign is not None:
        wall = seconds_between(state.campaign.created_utc, state.campaign.updated_utc)
    return {"cell_time_s": cell, "ss_equivalent_s": ss, "n_curves": n_curves,
            "saving_pct": time_saving_pct(ss, cell) if ss > 0 else None,
            "attempts_not_kept": lost, "wall_s": wall, "per_reference": _per_reference(state)}


def _per_reference(state: CampaignState) -> list[dict]:
    """(9.1)-(9.6) summed over the map's sweeps: each sweep against steady state, a dual
    and a single slow ramp (:func:`sweeps.accounting.compare_test_time`, thesis defaults)."""
    from sweeps.accounting import compare_test_time

    totals: dict[str, list[float]] = {}
    for e in state.entries:
        d = e.row.definition
        if not e.in_map or _sweep_time_s(d) is None:
            continue
        rows = compare_test_time(float(d["t_low_s"]), float(d["t_high_s"]), float(d["t_ramp_s"]),
                                 t_ramp_down_s=d.get("t_ramp_down_s"), n_points=SS_POINTS_PER_CURVE,
                                 t_point_s=SS_SECONDS_PER_POINT)
        for r in rows:
            acc = totals.setdefault(r.reference, [0.0, 0.0])
            acc[0] += r.t_ref_s
            acc[1] += r.t_sweep_s
    return [{"reference": k, "t_ref_s": v[0], "t_sweep_s": v[1], "saving_s": v[0] - v[1],
             "saving_pct": (v[0] - v[1]) / v[0] * 100.0 if v[0] > 0 else float("nan")}
            for k, v in totals.items()]
