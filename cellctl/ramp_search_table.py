"""The ramp search's account (``cellctl ramps STATE_DIR``, and the end of ``cellctl run``).

Per auto speed: the chosen ramp and why, the search sweeps it took, the cell time spent
at that speed (search included), the thesis's fixed plan for the same speed, holds and
cam points (300 s ramps below 2000 rpm, 120 s from 2000 rpm on, thesis Sec. 8.4.5 and
9.4.4), and, on a simulated cell, the final curve scored against the simulator's steady
state (the worker's reference errors: the search itself never reads them).
"""

from __future__ import annotations

import json
from pathlib import Path

from cellctl.preflight import MOVE_TIME_S

#: the thesis's fixed ramp plan [s]: 300 s at 1000 rpm, 120 s at 2000 rpm and above
THESIS_LOW_SPEED_RPM = 2000.0
THESIS_RAMP_LOW_S = 300.0
THESIS_RAMP_HIGH_S = 120.0


def thesis_ramp_s(speed_rpm: float) -> float:
    return THESIS_RAMP_LOW_S if speed_rpm < THESIS_LOW_SPEED_RPM else THESIS_RAMP_HIGH_S


def _schedule_s(definition: dict, ramp_s: float | None = None) -> float:
    """The recorded dual ramp's length [s] (holds and ramps), at ``ramp_s`` if given."""
    from sweeps.schedule import sweep_time_s

    t = float(definition["t_ramp_s"] if ramp_s is None else ramp_s)
    down = definition.get("t_ramp_down_s")
    return sweep_time_s(definition["t_low_s"], definition["t_high_s"], t,
                        None if down is None or ramp_s is not None else down)


def _sweep_cell_s(definition: dict, settle_s: float, ramp_s: float | None = None) -> float:
    """Planned cell time of one sweep: its schedule, the configured settle and a move."""
    return _schedule_s(definition, ramp_s) + settle_s + MOVE_TIME_S


def _lead_in_s(row) -> tuple[float, float] | None:
    """Measured cell time before a sweep's ramp, as ``(settle, check points)`` [s]: the move
    to p_min, the operating point's stability and the settle
    (``metadata.stability.after_s``), and any steady-state check points held first
    (``metadata.check_points[*].hold_s``). None when the result does not say (an older
    result, a failed sweep)."""
    try:
        res = json.loads(Path(row.result_path).read_text()).get("result") or {}
    except (OSError, ValueError, TypeError):
        return None
    md = res.get("metadata") or {}
    after = (md.get("stability") or {}).get("after_s")
    if not isinstance(after, (int, float)):
        return None
    holds = sum(float(c.get("hold_s") or 0.0) for c in md.get("check_points") or [] if isinstance(c, dict))
    return float(after), holds


def ramp_rows(journal, settle_s: float, estimate: str = "observer_tlc") -> list[dict]:
    """One row per auto speed (see the module docstring); cell times in s.

    A sweep's cell time is measured where its result says (the lead-in before the ramp,
    :func:`_lead_in_s`, plus the ramp's schedule), else planned (``settle_s`` and a move).
    The thesis's plan at that speed gets the lead-in of the speed's first sweep: its one
    sweep also comes right after a change of speed, and waits for the same settle rule.
    """
    searches = {float(s["speed_rpm"]): s for s in journal.ramp_searches()}
    rows = []
    sweeps = journal.sweeps()
    for n in sorted(searches):
        s = searches[n]
        at = [r for r in sweeps if float(r.speed_rpm) == n and r.ramp_search is not None]
        ran = [r for r in at if r.status in ("recorded", "analysed", "failed")]
        search = [r for r in at if r.ramp_search == "search"]
        map_rows = [r for r in at if r.status == "analysed" and r.superseded_by is None]
        parts = {r.sweep_id: _lead_in_s(r) for r in ran}
        lead = {sid: None if x is None else sum(x) for sid, x in parts.items()}
        measured = [lead[r.sweep_id] is not None for r in ran]

        def cell_s(r, ramp_s=None, lead_in=None):
            li = lead_in if lead_in is not None else lead.get(r.sweep_id)
            return _schedule_s(r.definition, ramp_s) + (li if li is not None else settle_s + MOVE_TIME_S)

        # the thesis plan has no check points: its lead-in is the settle alone
        first_lead = next((parts[r.sweep_id][0] for r in sorted(ran, key=lambda r: r.seq)
                           if parts[r.sweep_id] is not None), None)
        thesis = sum(cell_s(r, thesis_ramp_s(n), first_lead) for r in at if r.ramp_search != "search") + \
            (cell_s(search[0], thesis_ramp_s(n), first_lead) if search else 0.0)
        # what the same speed would cost if the search were cheaper than it can be: the
        # deciding pair alone (T/2, T), or the decided ramp known beforehand (one sweep)
        ramp, proto = s["ramp_s"], (search[0] if search else None)
        known = pair = None
        if ramp is not None and proto is not None:
            held = [r for r in at if r.ramp_search != "search"]
            known = cell_s(proto, ramp, first_lead) + sum(cell_s(r, ramp, first_lead) for r in held)
            pair = known + cell_s(proto, ramp / 2.0, first_lead)
        scores = [e for e in (_errors_of(r, estimate) for r in map_rows) if e]
        rows.append({"speed_rpm": n, "state": s["state"], "ramp_s": s["ramp_s"], "reason": s["reason"],
                     "search_sweeps": len([r for r in search if r.status != "pending"]),
                     "cell_s": sum(cell_s(r) for r in ran),
                     "thesis_cell_s": thesis,
                     "pair_only_cell_s": pair, "known_ramp_cell_s": known,
                     "cell_time": "measured" if measured and all(measured) else
                     ("planned" if not any(measured) else "partly measured"),
                     "rmse_pct": max((x[0] for x in scores), default=None),
                     "mae_pct": max((x[1] for x in scores), default=None),
                     "estimate": scores[0][2] if scores else None})
    return rows


def _errors_of(row, method: str):
    """(RMSE, MAE, estimate) of a sweep's DRA against the reference, from its result file."""
    try:
        res = json.loads(Path(row.result_path).read_text()).get("result") or {}
    except (OSError, ValueError, TypeError):
        return None
    tl = (res.get("quality") or {}).get("thermal_lag") or {}
    if method == "observer_tlc" and not tl.get("applied"):
        method = "observer"
    e = ((res.get("errors") or {}).get(method) or {}).get("dra") or {}
    if e.get("rmse_pct") is None:
        return None
    return float(e["rmse_pct"]), float(e["mae_pct"]), method


def print_ramp_table(journal, console, settle_s: float, estimate: str = "observer_tlc") -> list[dict]:
    """The per-speed table and the totals; returns the rows."""
    from rich.table import Table

    from cellctl.preflight import format_duration

    rows = ramp_rows(journal, settle_s, estimate)
    if not rows:
        return rows
    t = Table(title="ramp search (ramp_s = \"auto\"): chosen ramp per speed, cell time beside the "
              "thesis's fixed plan")
    for col in ("rpm", "state", "ramp s", "search sweeps", "cell time (search incl.)",
                "thesis plan", "DRA RMSE / MAE % (vs steady state)", "estimate"):
        t.add_column(col, justify="right" if col not in ("state", "estimate") else "left")
    for r in rows:
        score = "-" if r["rmse_pct"] is None else f"{r['rmse_pct']:.2f} / {r['mae_pct']:.2f}" + (
            "" if r["rmse_pct"] < 1.0 and r["mae_pct"] < 2.0 else " FAIL")
        t.add_row(f"{r['speed_rpm']:g}", r["state"], "-" if r["ramp_s"] is None else f"{r['ramp_s']:g}",
                  str(r["search_sweeps"]), format_duration(r["cell_s"]), format_duration(r["thesis_cell_s"]),
                  score, r["estimate"] or "-")
    cell, thesis = sum(r["cell_s"] for r in rows), sum(r["thesis_cell_s"] for r in rows)
    t.add_row("all", "", "", str(sum(r["search_sweeps"] for r in rows)), format_duration(cell),
              format_duration(thesis), "", f"{100 * cell / thesis:.0f} % of the thesis plan" if thesis else "")
    console.print(t)
    if thesis and all(r["known_ramp_cell_s"] is not None for r in rows):
        pair = sum(r["pair_only_cell_s"] for r in rows)
        known = sum(r["known_ramp_cell_s"] for r in rows)
        console.print(f"  bounds at these ramps: {format_duration(pair)} ({100 * pair / thesis:.0f} %) if every "
                      f"speed had needed only its deciding pair (T/2 and T); {format_duration(known)} "
                      f"({100 * known / thesis:.0f} %) with the ramps known beforehand (one sweep per cam point)",
                      soft_wrap=True, highlight=False)
    kinds = {r["cell_time"] for r in rows}
    console.print("  cell time: " + ("measured (each sweep's move, settle and check points as recorded, "
                                      "plus its schedule); the thesis plan gets each speed's first lead-in"
                                      if kinds == {"measured"} else
                                      "planned (settle_s and a move per sweep) where a result did not record "
                                      "its lead-in"), soft_wrap=True, highlight=False)
    for r in rows:
        console.print(f"  {r['speed_rpm']:g} rpm: {r['reason']}", soft_wrap=True, highlight=False)
    return rows
