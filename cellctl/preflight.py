"""Pre-flight: expand a campaign into its ordered sweeps and check every target against the limits.

``cellctl plan CAMPAIGN.toml`` prints the result; ``cellctl run`` refuses a campaign
with any violation (a dry run before anything moves, as bluesky users expect).

Checks, each naming the field and the value:

* speeds within the engine's ``[speed_min_rpm, speed_max_rpm]``
  (``sweeps.speeds_rpm[3]: 9000 rpm exceeds engine limit 6500``);
* cam points within the phaser ranges;
* each sweep's pressure range within ``[p_im_min_pa, full-load p_im at that speed]``
  and below the limit monitor's abort threshold, and its boost target (6.22) below the
  boost limit;
* the schedule itself (``sweeps.schedule.DualRampSweep`` validation: ramps longer
  than the smoothing window, ...);
* reachability (:func:`check_reachability`, ``cellctl plan``): whether the engine
  settles at each sweep's start point (p_min at its speed and cams) and reaches its
  p_max, from the engine file's steady state: on a simulated cell that is the cell
  itself; on a real cell it is the range of the feed-forward map the controller starts
  from (built from the same steady state). A sweep that cannot start is named with the
  pressure the engine does settle at (e.g. IVO 35 / EVC 35: the throttle closed, the
  overlap backflow holds p_im above 30 kPa).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path

from cellctl.campaign import Campaign
from cellctl.errors import UserError

MOVE_TIME_S = 5.0  # estimated time to reach a new operating point (speed, cams) [s]


@dataclass(frozen=True)
class PlannedSweep:
    sweep_id: str
    seq: int
    definition: dict  # DualRampSweep.to_dict() without breakpoints
    duration_s: float  # schedule time (9.3)
    est_duration_s: float  # plus settle and move time
    ramp_search: str | None = None  # ramp_s = "auto": "search" or "held" (cellctl.ramp_search_hook)


@dataclass
class Plan:
    campaign: Campaign
    engine_name: str
    engine_sha256: str | None
    sweeps: list[PlannedSweep]
    violations: list[str] = field(default_factory=list)
    limits: dict = field(default_factory=dict)  # channel -> abort limit, for the suspenders

    @property
    def total_s(self) -> float:
        return sum(s.est_duration_s for s in self.sweeps)

    def check(self) -> None:
        """Raise UserError with the first violation (and how many more)."""
        if self.violations:
            more = f" (and {len(self.violations) - 1} more: see `cellctl plan`)" \
                if len(self.violations) > 1 else ""
            raise UserError(f"pre-flight failed: {self.violations[0]}{more}")


def sweep_id_for(speed_rpm: float, ivo_deg: float, evc_deg: float) -> str:
    """Stable id from the operating point: a resumed campaign finds its sweeps again."""
    def f(x: float) -> str:
        return f"{x:g}".replace("-", "m").replace(".", "p")
    return f"n{f(speed_rpm)}_ivo{f(ivo_deg)}_evc{f(evc_deg)}"


def _interp(x: float, xs: list[float], ys: list[float]) -> float:
    import numpy as np

    return float(np.interp(x, xs, ys))


def _default_p_max_pa(eng, speed_rpm: float, limits, dp_th_pa: float, cam: tuple[float, float]) -> float:
    """High pressure of a speed with no p_max in the campaign [Pa]: the engine's full-load
    curve, kept inside the limits and 5 % inside what its steady state holds there (at the
    campaign's first cam point), as ``cellctl sweep`` and ``cellctl validate`` choose it."""
    from cellctl.sweep_range import default_p_max_pa

    try:
        return float(default_p_max_pa(eng, speed_rpm, limits, dp_th_pa, cam[0], cam[1]))
    except Exception:  # noqa: BLE001 - an engine the solver cannot hold: the limits decide alone
        return float("inf")


def load_engine_for(campaign: Campaign):
    try:
        from simulator import load_engine
    except ImportError:  # the package's public names are not exported yet
        from simulator.engine_file import load_engine

    path = campaign.engine_path()
    if path is not None and not path.is_file():
        raise UserError(f"engine.file: {path} not found")
    return load_engine(path, profile=campaign.engine.profile)


def limit_config_for(campaign: Campaign, engine):
    """The limit monitor's configuration: engine limits, then the campaign's overrides.

    ``LimitConfig.for_engine`` reads the engine file's own limits (p_im, boost, turbo
    speed, exhaust temperature); a value in the campaign's ``[limits]`` replaces the
    engine's, graded as there: warn 4 % below, abort at the limit, and for pressures
    stop the campaign 12 % above it, with each limit's persistence (docs/limits.md).
    """
    from cellctl.control.limits import LimitConfig, Threshold, engine_threshold

    lim = campaign.limits
    over = {}
    for key, value, stop in (("p_im_max_pa", lim.p_im_max_pa, True),
                             ("p_boost_max_pa", lim.p2_max_pa, True),
                             ("n_tc_max_rpm", lim.n_tc_max_rpm, False),
                             ("t_em_max_k", lim.t_em_max_k, False)):
        if value is not None:
            over[key] = engine_threshold(key, value, 1.12 if stop else None)
    if lim.stale_timeout_s is not None:
        over["stale_s"] = Threshold(warn=0.2 * lim.stale_timeout_s, abort_sweep=lim.stale_timeout_s)
    return LimitConfig.for_engine(engine, **over)


def planned_settle_s(campaign: Campaign) -> float:
    """The settle a plan counts per sweep: ``settle_s``, and with ``settle = "steady"`` one
    drift window more (the shortest the steady test can take; it may take up to
    ``settle_max_s``, which :func:`print_plan` says)."""
    from cellctl.control.steady_state import SteadyStateCriteria

    c = campaign.control
    return float(c.settle_s) + (SteadyStateCriteria().window_s if c.settle == "steady" else 0.0)


def build_plan(campaign: Campaign, engine=None) -> Plan:
    """Expand the campaign (``sweeps.schedule.expand_campaign``) and check it against the limits."""
    from sweeps.errors import SweepDefinitionError
    from sweeps.schedule import boost_target, expand_campaign, sweep_time_s

    eng = engine if engine is not None else load_engine_for(campaign)
    el = eng.limits
    sw = campaign.sweeps
    bad: list[str] = []
    speed_max = min(el.speed_max_rpm, campaign.limits.speed_max_rpm or el.speed_max_rpm)
    for i, n in enumerate(sw.speeds_rpm):
        if n > speed_max:
            which = "engine" if speed_max == el.speed_max_rpm else "campaign"
            bad.append(f"sweeps.speeds_rpm[{i}]: {n:g} rpm exceeds {which} limit {speed_max:g}")
        elif n < el.speed_min_rpm:
            bad.append(f"sweeps.speeds_rpm[{i}]: {n:g} rpm is below the engine's lowest sweep "
                       f"speed {el.speed_min_rpm:g}")
    cams = [(c.ivo_deg, c.evc_deg) for c in sw.cam_points] or \
        [(eng.cams.ivo_default_deg, eng.cams.evc_default_deg)]
    for i, (ivo, evc) in enumerate(cams):
        if not eng.cams.ivo_min_deg <= ivo <= eng.cams.ivo_max_deg:
            bad.append(f"sweeps.cam_points[{i}]: IVO {ivo:g} deg outside the phaser range "
                       f"[{eng.cams.ivo_min_deg:g}, {eng.cams.ivo_max_deg:g}]")
        if not eng.cams.evc_min_deg <= evc <= eng.cams.evc_max_deg:
            bad.append(f"sweeps.cam_points[{i}]: EVC {evc:g} deg outside the phaser range "
                       f"[{eng.cams.evc_min_deg:g}, {eng.cams.evc_max_deg:g}]")

    limits = limit_config_for(campaign, eng)
    p_abort = limits.p_im_max_pa.abort_sweep or el.p_im_max_pa
    p2_abort = min(limits.p_boost_max_pa.abort_sweep or el.boost_max_pa, el.boost_max_pa)
    p_floor = max(el.p_im_min_pa, campaign.limits.p_im_min_pa or 0.0)
    full_load = el.full_load

    def p_max_allowed(n: float) -> float:
        return min(_interp(n, full_load.speed_rpm, full_load.p_im_max_pa), p_abort, el.p_im_max_pa)

    p_min_of: dict[float, float] = {}
    p_max_of: dict[float, float] = {}
    for i, n in enumerate(sw.speeds_rpm):
        lo, hi = sw.pressure_for(n)
        k = next((k for k in sw.pressure_per_speed if float(k) == n), None)
        where = f"sweeps.pressure_per_speed[{k}]" if k is not None else "sweeps"
        # Defaults from the engine: 5 % inside its range, so the limit monitor never trips on them.
        lo = lo if lo is not None else max(p_floor * 1.05, 30e3)
        if hi is None:  # the rule of `cellctl sweep` and validate: full load, limits, steady reach
            hi = min(0.95 * p_max_allowed(n), _default_p_max_pa(eng, n, limits, sw.dp_th_pa, cams[0]))
        if lo < p_floor:
            bad.append(f"{where}.p_min_pa: {lo:g} Pa at {n:g} rpm is below the limit {p_floor:g} Pa")
        if hi > p_max_allowed(n):
            bad.append(f"{where}.p_max_pa: {hi:g} Pa at {n:g} rpm exceeds the limit "
                       f"{p_max_allowed(n):g} Pa (full load / p_im limit)")
        boost = float(boost_target(hi, sw.dp_th_pa, sw.p_ambient_pa))
        if boost > p2_abort:
            bad.append(f"{where}.p_max_pa: boost target {boost:g} Pa at {n:g} rpm exceeds the boost "
                       f"limit {p2_abort:g} Pa (p_max + dp_th {sw.dp_th_pa:g})")
        p_min_of[n], p_max_of[n] = lo, hi

    try:
        sweeps = expand_campaign(
            sw.speeds_rpm, cams, p_min_pa=p_min_of, p_max_pa=p_max_of,
            t_ramp_s={n: sw.auto_ramp.start_for(n) if sw.is_auto(n) else sw.ramp_for(n)
                      for n in sw.speeds_rpm}, t_low_s=sw.t_low_s,
            t_high_s=sw.t_high_s, smoothing=sw.smoothing, sample_time_s=1.0 / sw.sample_rate_hz,
            p_ambient_pa=sw.p_ambient_pa, dp_th_pa=sw.dp_th_pa)
    except SweepDefinitionError as exc:
        bad.append(f"sweeps: {exc}")
        sweeps = []
    planned = []
    lead_in_s = planned_settle_s(campaign) + MOVE_TIME_S
    for seq, s in enumerate(sweeps):
        d = s.to_dict()
        d.pop("breakpoints_s", None)
        t = sweep_time_s(s.t_low_s, s.t_high_s, s.t_ramp_s, s.t_ramp_down_s)
        planned.append(PlannedSweep(sweep_id_for(s.speed_rpm, s.ivo_deg, s.evc_deg), seq, d, t,
                                    t + lead_in_s))
    if any(sw.is_auto(n) for n in sw.speeds_rpm):
        from cellctl.ramp_search_hook import plan_auto

        planned = plan_auto(planned, campaign, lead_in_s)
    cal = campaign.resolve(campaign.analysis.calibration)
    if cal is not None:  # a bad calibration file would fail every analysis of the night
        from sweeps.calibration import CellCalibration
        from sweeps.errors import RecordingError

        try:
            CellCalibration.load(cal)
        except RecordingError as exc:
            bad.append(f"analysis.calibration: {exc}")
    lim_map = {"p_im_pa": p_abort, "p2_pa": p2_abort}
    if limits.n_tc_max_rpm.abort_sweep is not None:
        lim_map["n_tc_rpm"] = limits.n_tc_max_rpm.abort_sweep
    if limits.t_em_max_k.abort_sweep is not None:
        lim_map["t_em_k"] = limits.t_em_max_k.abort_sweep
    return Plan(campaign, eng.name, getattr(eng, "sha256", None), planned, bad, lim_map)


@dataclass(frozen=True)
class Reachability:
    """Whether one planned sweep's start (p_min) and top (p_max) are reachable."""

    sweep_id: str
    start_ok: bool
    top_ok: bool
    start_settles_pa: float  # where the engine settles when asked for p_min [Pa]
    top_settles_pa: float  # where it settles when asked for p_max [Pa]

    @property
    def ok(self) -> bool:
        return self.start_ok and self.top_ok

    def describe(self, d: dict, source: str) -> str:
        parts = []
        if not self.start_ok:
            parts.append(f"will not start: p_min {d['p_min_pa'] / 1e3:.0f} kPa not reachable, the "
                         f"engine settles at {self.start_settles_pa / 1e3:.1f} kPa ({source}); raise p_min "
                         f"to >= {_round_up_kpa(self.start_settles_pa):.0f} kPa for this speed")
        if not self.top_ok:
            parts.append(f"p_max {d['p_max_pa'] / 1e3:.0f} kPa not reachable, the engine gets to "
                         f"{self.top_settles_pa / 1e3:.1f} kPa ({source})")
        return f"{self.sweep_id} ({d['speed_rpm']:g} rpm, IVO {d['ivo_deg']:g} / EVC {d['evc_deg']:g} deg): " \
            + "; ".join(parts)


def _round_up_kpa(p_pa: float, step_kpa: float = 1.0) -> float:
    import math

    return math.ceil((p_pa / 1e3 + 0.5) / step_kpa) * step_kpa


def check_reachability(plan: Plan, engine, progress=None) -> list[Reachability]:
    """Steady state of ``engine`` at each planned sweep's p_min and p_max (issue 13, item 4).

    Parameters
    ----------
    plan : the expanded campaign.
    engine : engine definition; its steady state is the simulated cell, or the range of
        a real cell's feed-forward map.
    progress : optional ``progress(done, total)``.

    Returns
    -------
    One :class:`Reachability` per sweep, in plan order. A target counts as reached when
    the steady-state solver settles within 0.1 % of it (``SteadyPoint.reached``).
    """
    from simulator import steady_curve

    out = []
    cache: dict[tuple, tuple] = {}
    for i, s in enumerate(plan.sweeps):
        d = s.definition
        key = (d["speed_rpm"], d["ivo_deg"], d["evc_deg"], d["dp_th_pa"], d["p_min_pa"], d["p_max_pa"])
        if key not in cache:
            df = steady_curve(engine, float(d["speed_rpm"]), [d["p_min_pa"], d["p_max_pa"]],
                              ivo_deg=d["ivo_deg"], evc_deg=d["evc_deg"], dp_th_pa=d["dp_th_pa"])
            cache[key] = (bool(df["reached"].iloc[0]), bool(df["reached"].iloc[1]),
                          float(df["p_im_pa"].iloc[0]), float(df["p_im_pa"].iloc[1]))
        out.append(Reachability(s.sweep_id, *cache[key]))
        if progress is not None:
            progress(i + 1, len(plan.sweeps))
    return out


def plan_json(plan: Plan, reach: list[Reachability] | None = None, pace: float | None = None,
              start: datetime | None = None) -> dict:
    """``cellctl plan --json``: every sweep with its start offset, the checks and the totals."""
    start = start or datetime.now(timezone.utc)
    by_id = {r.sweep_id: r for r in reach or []}
    clock, rows = 0.0, []
    source = _reach_source(plan)
    for s in plan.sweeps:
        r = by_id.get(s.sweep_id)
        rows.append({"sweep_id": s.sweep_id, "seq": s.seq, **{k: s.definition.get(k) for k in (
            "speed_rpm", "ivo_deg", "evc_deg", "p_min_pa", "p_max_pa", "t_ramp_s", "dp_th_pa")},
            "duration_s": s.duration_s, "est_duration_s": s.est_duration_s, "starts_after_s": clock,
            "ramp_search": s.ramp_search,
            **({"check_points_pa": s.definition["check_points_pa"]} if s.definition.get("check_points_pa") else {}),
            "reachable": None if r is None else r.ok,
            "problem": None if r is None or r.ok else r.describe(s.definition, source)})
        clock += s.est_duration_s
    wall = plan.total_s / pace if pace else None
    search = {}
    if any(s.ramp_search for s in plan.sweeps):  # ramp_s = "auto": the cell time is a range
        from cellctl.ramp_search_hook import cell_time_range_s

        best, worst = cell_time_range_s(plan)
        search = {"ramp_search_cell_time_s": {"best": best, "worst": worst}}
    return {**search, "campaign": plan.campaign.name, "engine": plan.engine_name, "engine_sha256": plan.engine_sha256,
            "n_sweeps": len(plan.sweeps), "cell_time_s": plan.total_s, "pace": pace,
            "finish_utc": None if wall is None else (start + timedelta(seconds=wall)).isoformat(),
            "violations": list(plan.violations),
            "will_not_start": [row["sweep_id"] for row, r in zip(rows, [by_id.get(s.sweep_id) for s in plan.sweeps])
                               if r is not None and not r.start_ok],
            "passed": not plan.violations, "sweeps": rows}


def _reach_source(plan: Plan) -> str:
    return ("steady state of the simulated engine" if plan.campaign.adapter.kind == "sim"
            else "feed-forward map range, from the engine file's steady state")


def format_duration(s: float) -> str:
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}"


def print_plan(plan: Plan, console, pace: float | None = None, start: datetime | None = None,
               reach: list[Reachability] | None = None) -> None:
    """The ordered sweep list, durations and finish time, as a rich table (never cut to
    the terminal's width: piped output keeps every column), then the checks."""
    from rich.markup import escape
    from rich.measure import Measurement
    from rich.table import Table

    start = start or datetime.now(timezone.utc)
    by_id = {r.sweep_id: r for r in reach or []}
    t = Table(title=f"campaign {plan.campaign.name}: {len(plan.sweeps)} sweeps on {plan.engine_name}")
    cols = ("sweep id", "rpm", "IVO/EVC deg", "p_im kPa", "ramp s", "total s", "starts", "reachable")
    for col in cols:
        t.add_column(col, justify="left" if col in ("sweep id", "reachable") else "right", no_wrap=True)
    clock = 0.0
    for s in plan.sweeps:
        d = s.definition
        r = by_id.get(s.sweep_id)
        ok = "-" if r is None else ("yes" if r.ok else ("NO: start" if not r.start_ok else "NO: p_max"))
        t.add_row(s.sweep_id, f"{d['speed_rpm']:g}", f"{d['ivo_deg']:g}/{d['evc_deg']:g}",
                  f"{d['p_min_pa'] / 1e3:.0f}-{d['p_max_pa'] / 1e3:.0f}",
                  "auto" if s.ramp_search == "held" else f"{d['t_ramp_s']:g}"
                  + (" (search)" if s.ramp_search == "search" else "")
                  + (f" +{len(d['check_points_pa'])} check points" if d.get("check_points_pa") else ""),
                  f"{s.duration_s:.0f}", f"+{format_duration(clock)}", ok)
        clock += s.est_duration_s
    natural = Measurement.get(console, console.options.update_width(10_000), t).maximum
    width = console.width
    console.width = max(width, natural)  # piped: rich assumes 80 columns and would cut
    try:
        console.print(t)
    finally:
        console.width = width
    wall = plan.total_s / pace if pace else None
    console.print(f"estimated cell time {format_duration(plan.total_s)} (schedules, settle and moves)")
    ctl = plan.campaign.control
    if ctl.settle == "steady":
        console.print(f"settle = \"steady\": each sweep holds at p_min until the air charge stops drifting "
                      f"(<= {ctl.settle_drift_pct_per_min:g} %/min); counted as {planned_settle_s(plan.campaign):g} s, "
                      f"it may take up to {ctl.settle_s + ctl.settle_max_s:g} s per sweep")
    if any(s.ramp_search for s in plan.sweeps):
        from cellctl.ramp_search_hook import cell_time_range_s

        best, worst = cell_time_range_s(plan)
        console.print(f"ramp search (ramp_s = \"auto\"): cell time between {format_duration(best)} "
                      f"(each speed decided as early as it can) and {format_duration(worst)} (every search "
                      f"doubled to max_ramp_s {plan.campaign.sweeps.auto_ramp.max_ramp_s:g} s); "
                      "the estimate above is the first case")
        n_cp = plan.campaign.sweeps.auto_ramp.check_points
        if n_cp:
            from cellctl.ramp_search_hook import CHECK_POINT_ALLOWANCE_S

            console.print(f"steady-state check points: {n_cp} per auto speed, before its first search sweep, "
                          f"counted {CHECK_POINT_ALLOWANCE_S:g} s each (a hold ends when the air charge is "
                          f"steady, at most check_hold_max_s "
                          f"{plan.campaign.sweeps.auto_ramp.check_hold_max_s:g} s)")
    if wall is None:
        console.print("at pace max the wall time is what the simulator needs (use --pace to plan)")
    else:
        finish = start + timedelta(seconds=wall)
        console.print(f"at pace x{pace:g}: finishes around {finish:%Y-%m-%d %H:%M} UTC "
                      f"({format_duration(wall)} from now)")
    bad_reach = [r for r in reach or [] if not r.ok]
    defs = {s.sweep_id: s.definition for s in plan.sweeps}
    if bad_reach:
        n_start = sum(1 for r in bad_reach if not r.start_ok)
        console.print(f"[yellow]reachability: {n_start} sweep(s) will not start, "
                      f"{len(bad_reach) - n_start} more will not reach p_max ({escape(_reach_source(plan))}):[/yellow]",
                      soft_wrap=True)
        for r in bad_reach:
            console.print(f"  [yellow]- {escape(r.describe(defs[r.sweep_id], 'steady state'))}[/yellow]",
                          soft_wrap=True)
    elif reach is not None:
        console.print("every sweep's start point and p_max are reachable "
                      f"({escape(_reach_source(plan))})")
    if plan.violations:
        console.print(f"[red]pre-flight FAILED: {len(plan.violations)} violation(s)[/red]")
        for v in plan.violations:
            console.print(f"  [red]- {escape(v)}[/red]", soft_wrap=True)
    elif bad_reach:
        console.print(f"[yellow]pre-flight passed the limit checks, but {len(bad_reach)} sweep(s) "
                      "cannot run as planned (listed above)[/yellow]")
    else:
        console.print("[green]pre-flight passed: every target within the limits[/green]")


def plan_campaign_file(path: str | Path) -> Plan:
    from cellctl.campaign import load_campaign

    return build_plan(load_campaign(path))
