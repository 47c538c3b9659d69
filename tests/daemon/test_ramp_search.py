"""Ramp times found in the cell (ramp_s = "auto"): decision logic, campaign file, journal, daemon.

The decision logic is pure (cellctl.ramp_search); the daemon tests run on the fake cell
with a fake analysis whose DRA error falls like 1/T (auto_ramp_fakes.py), so the search
must decide 40 s there: 5, 10 and 20 s are too short by the criterion.
"""

import sqlite3

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cellctl.campaign import parse_campaign
from cellctl.daemon import Daemon
from cellctl.errors import UserError
from cellctl.journal import Journal
from cellctl.ramp_search import Criterion, Step, agrees, curve_agreement, decide
from tests.daemon.auto_ramp_fakes import EXPECTED_RAMP_S, auto_campaign, converging_analyze
from tests.daemon.fakes import FakeCell

P = np.arange(30e3, 200e3 + 1, 5e3)
ETA = 0.6 + 0.3 * np.sin((P - 30e3) / 170e3 * 2.5)


def _curve(err_pct, noise_pct=0.0, seed=0):
    rng = np.random.default_rng(seed)
    shape = 0.5 + (P - P[0]) / (P[-1] - P[0])  # a systematic error that varies along p_im
    return ETA * (1 + (err_pct * shape + noise_pct * rng.standard_normal(P.size)) / 100.0)


def _step(ramp, err_pct, noise_pct=0.0, seed=0, status="analysed", hyst=0.5, cov=1.0):
    return Step(f"s{ramp:g}", ramp, status, tuple(P), tuple(_curve(err_pct, noise_pct, seed)), hyst, cov,
                "observer_tlc")


def test_identical_curves_agree_and_a_1_over_t_error_is_predicted():
    a = curve_agreement(P, ETA, P, ETA)
    assert a.error_rms_pct < 1e-9 and agrees(a, Criterion())[0]
    # e(T) = c/T: D(T, 2T) = e(2T); the prediction is the longer curve's true error
    c = 8.0
    for t in (5.0, 10.0, 40.0):
        true = _curve(c / (2 * t))
        a = curve_agreement(P, _curve(c / t), P, true)
        rms_true = float(np.sqrt(np.mean(((true - ETA) / ETA * 100) ** 2)))
        assert a.error_rms_pct == pytest.approx(rms_true, rel=0.05)


@settings(max_examples=60, deadline=None)
@given(noise=st.floats(0.0, 0.2), seed=st.integers(0, 10_000))
def test_noise_neither_fakes_agreement_nor_blocks_it(noise, seed):
    c = Criterion()
    # systematic error of the longer ramp 2x the criterion: never agreed, whatever the noise
    short, long = _curve(4 * c.rms_pct, noise, seed), _curve(2 * c.rms_pct, noise, seed + 1)
    assert not agrees(curve_agreement(P, short, P, long), c)[0]
    # converged (no systematic difference left) and noisy up to 0.2 % per curve (measured on
    # the cell profile: 0.03-0.2 % once the ramps are 10 s or more): agreed
    short, long = _curve(0.1, noise, seed), _curve(0.05, noise, seed + 1)
    assert agrees(curve_agreement(P, short, P, long), c)[0]


def test_decide_waits_extends_decides_and_gives_up():
    c = Criterion()
    # the 2nd sweep is out: wait, and say what is compared
    d = decide([_step(10, 4.0), _step(20, 0, status="pending")], c, 160)
    assert d.action == "wait" and d.reason == "searching: 10 s vs 20 s"
    # 4 % vs 2 %: too far apart -> the next ramp, twice as long
    d = decide([_step(10, 4.0), _step(20, 2.0)], c, 160)
    assert d.action == "extend" and d.ramp_s == 40
    # 2 % vs 1 %... then 1 % vs 0.25 % (predicted 0.75 > 0.5) then 0.25 vs 0.1: the longer one
    steps = [_step(10, 4.0), _step(20, 2.0), _step(40, 1.0), _step(80, 0.25), _step(160, 0.1)]
    d = decide(steps, c, 320)
    assert d.action == "decided" and d.ramp_s == 160 and d.sweep_id == "s160"
    assert "DRA(80 s) vs DRA(160 s)" in d.reason and "estimate observer_tlc" in d.reason
    # no agreement at the longest ramp: give up on it, say so
    d = decide([_step(10, 4.0), _step(20, 2.0)], c, 20)
    assert d.action == "gave_up" and d.ramp_s == 20 and "no agreement up to max_ramp_s 20 s" in d.reason


def test_gate_checks_block_a_decision_and_failed_steps_are_skipped():
    c = Criterion()
    converged = [_step(10, 0.1), _step(20, 0.05, hyst=9.0)]
    d = decide(converged, c, 160)
    assert d.action == "extend" and "hysteresis 9.00 % RMS > 5 %" in d.reason
    d = decide([_step(10, 0.1), _step(20, 0.05, cov=0.3)], c, 160)
    assert d.action == "extend" and "DRA coverage 30% < 80%" in d.reason
    # a failed 20 s sweep: 10 s and 40 s are compared (factor 4: D / 3)
    d = decide([_step(5, 0.8), _step(10, 0.4), _step(20, 0, status="failed"), _step(40, 0.1)], c, 160)
    assert d.action == "decided" and d.ramp_s == 40


def test_a_plateau_of_error_is_not_taken_for_convergence():
    """Short ramps almost equally wrong agree: the plain observer's plateau on the cell
    profile, 2000 rpm, measured: 3.07, 2.88, 2.41 % RMS at 5, 10, 20 s. The decay seen from
    pair to pair shows the 1/T model fails there."""
    c = Criterion()
    plateau = [_step(5, 3.07), _step(10, 2.88)]
    d = decide(plateau, c, 160)
    assert d.action == "extend" and "first pair" in d.reason
    d = decide(plateau + [_step(20, 2.41)], c, 160)
    assert d.action == "extend" and "not converging like the error model" in d.reason
    # the error falling like 1/T is confirmed on the second pair: decided there
    d = decide([_step(5, 2.0), _step(10, 1.0), _step(20, 0.5), _step(40, 0.25)], c, 160)
    assert d.action == "decided" and d.ramp_s == 40
    # without the check, the plateau is (wrongly) accepted at 10 s
    assert decide(plateau, Criterion(confirm_decay=False), 160).ramp_s == 10


@pytest.mark.parametrize("line, message", [
    ('ramp_s = "fast"', 'sweeps.ramp_s: \'fast\' is neither a ramp time in seconds nor "auto"'),
    ("ramp_s = true", 'sweeps.ramp_s: True is neither a ramp time in seconds nor "auto"'),
    ('ramp_per_speed = { "1000" = "slow" }', "sweeps.ramp_per_speed[1000]: 'slow' is neither"),
    ('ramp_s = "auto"\n[sweeps.auto_ramp]\nfactor = 1.0', "sweeps.auto_ramp.factor: Input should be greater"),
    ('ramp_s = "auto"\n[sweeps.auto_ramp]\nstart_ramp_s = 900\nmax_ramp_s = 100',
     "sweeps.auto_ramp.start_ramp_s: 900 s is above max_ramp_s 100 s"),
    ('[sweeps.auto_ramp]\nestimate = "maf"', "sweeps.auto_ramp.estimate: Input should be"),
    ('[sweeps.auto_ramp]\nagree_rms_pct = -1', "sweeps.auto_ramp.agree_rms_pct: Input should be greater"),
])
def test_campaign_file_mistakes_name_the_field(line, message):
    with pytest.raises(UserError) as exc:
        parse_campaign(f'name = "x"\n[sweeps]\nspeeds_rpm = [1000, 3000]\n{line}\n', "c.toml")
    assert str(exc.value).startswith("c.toml: " + message)


def test_auto_speeds_plan_three_search_sweeps_and_hold_the_other_cam_points(tmp_path, free_port):
    from cellctl.preflight import build_plan
    from cellctl.ramp_search_hook import cell_time_range_s

    plan = build_plan(auto_campaign(tmp_path, free_port, cams=((10, 10), (20, 10))))
    rows = [(s.sweep_id, s.definition["t_ramp_s"], s.ramp_search) for s in plan.sweeps]
    assert ("n2000_ivo10_evc10_ramp5s", 5.0, "search") in rows
    assert ("n2000_ivo10_evc10_ramp10s", 10.0, "search") in rows
    assert ("n2000_ivo10_evc10_ramp20s", 20.0, "search") in rows  # a decision needs two pairs
    assert ("n2000_ivo20_evc10", 20.0, "held") in rows
    assert ("n3000_ivo10_evc10", 3.0, None) in rows
    best, worst = cell_time_range_s(plan)
    assert best == pytest.approx(plan.total_s) and worst > best + 2 * (40 + 80) + 2 * 60


def test_auto_campaign_decides_runs_held_sweeps_with_the_ramp_and_reports_why(tmp_path, free_port):
    camp = auto_campaign(tmp_path / "st", free_port, cams=((10, 10), (20, 10)))
    cell = FakeCell(sweep_s=0.02)
    d = Daemon(camp, run_attempt=cell.run_attempt, probe=cell.probe, analyze=converging_analyze)
    d.prepare()
    assert d.run() == "completed"
    j = d.journal
    (s2000,) = [s for s in j.ramp_searches() if s["speed_rpm"] == 2000]
    assert s2000["state"] == "decided" and s2000["ramp_s"] == EXPECTED_RAMP_S
    assert "DRA(20 s) vs DRA(40 s)" in s2000["reason"]
    rows = {s.sweep_id: s for s in j.sweeps()}
    search = sorted((s for s in rows.values() if s.ramp_search == "search"), key=lambda s: s.t_ramp_s)
    assert [s.t_ramp_s for s in search] == [5, 10, 20, 40]
    # the held cam point ran with the decided ramp, after the decision; the search's shorter
    # sweeps are superseded by the deciding one (the map keeps that curve)
    held = rows["n2000_ivo20_evc10"]
    assert held.ramp_search == "released" and held.t_ramp_s == EXPECTED_RAMP_S
    assert held.definition["t_ramp_s"] == EXPECTED_RAMP_S and held.status == "analysed"
    assert [s.superseded_by for s in search] == [search[-1].sweep_id] * 3 + [None]
    ran = [sid for sid, _ in cell.attempts]
    assert ran.index("n2000_ivo20_evc10") > ran.index(search[-1].sweep_id)
    # search sweeps ran back to back (the fixed-ramp speed waited for the decision)
    first_3000 = min(i for i, sid in enumerate(ran) if sid.startswith("n3000"))
    assert first_3000 > ran.index(search[-1].sweep_id)
    assert any(e.kind == "ramp_decided" for e in j.events())
    snap = d.snapshot()
    assert snap["ramp_search"][0]["ramp_s"] == EXPECTED_RAMP_S
    # `cellctl ramps`: 4 search sweeps; cell time = the 4 search sweeps + the held one at 40 s
    from cellctl.ramp_search_table import ramp_rows
    from sweeps.schedule import sweep_time_s

    (row,) = ramp_rows(j, camp.control.settle_s)
    per = [sweep_time_s(1, 1, t) + camp.control.settle_s + 5.0 for t in (5, 10, 20, 40, 40)]
    assert row["search_sweeps"] == 4 and row["cell_s"] == pytest.approx(sum(per))
    assert row["thesis_cell_s"] == pytest.approx(2 * (sweep_time_s(1, 1, 120) + camp.control.settle_s + 5.0))
    # the campaign was never declared complete before the search ended
    states = [e.data["state"] for e in j.events(kind="campaign_state")]
    assert states.count("completed") == 1 and states[-1] == "completed"


def test_an_older_journal_opens_and_migrates_to_the_ramp_search_schema(tmp_path):
    from cellctl import journal as jm

    path = tmp_path / "journal.sqlite"
    db = sqlite3.connect(path)
    for stmt in jm._statements(jm._SCHEMA_V1):
        db.execute(stmt)
    db.execute("INSERT INTO meta VALUES ('schema_version', '1')")
    db.execute("INSERT INTO sweeps (sweep_id, seq, speed_rpm, ivo_deg, evc_deg, definition_json, status)"
               " VALUES ('a', 0, 2000, 10, 10, '{\"t_ramp_s\": 3}', 'pending')")
    db.commit()
    db.close()
    ro = Journal.open(tmp_path, readonly=True)  # read-only, not migrated: the new field defaults
    assert ro.sweeps()[0].ramp_search is None and ro.ramp_searches() == []
    ro.close()
    j = Journal.open(tmp_path)
    assert j.sweeps()[0].ramp_search is None and j.next_pending().sweep_id == "a"
    assert j.ramp_searches() == []
    assert any("ramp" in e.message for e in j.events(kind="journal_migrated"))


def test_kill_9_during_the_search_resumes_it(tmp_path, free_port):
    import subprocess
    import sys

    from tests.daemon.daemon_process import kill_leftovers, wait_journal
    from tests.daemon.test_crash_recovery import ROOT, kill9

    sd = tmp_path / "state"

    def start():
        return subprocess.Popen([sys.executable, "-m", "tests.daemon.fake_auto_daemon", str(sd), str(free_port),
                                 "0.4"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def search_rows(j):
        return [s for s in j.sweeps() if s.ramp_search == "search"]

    procs = []
    try:
        # 1: the first extension (20 s) is queued: kill while the search is under way
        p = start()
        procs.append(p)
        wait_journal(sd, lambda j: len(search_rows(j)) >= 3, p)
        kill9(p)
        # 2: the 20 s sweep ran: kill the moment it is recorded, before the search sees it
        p = start()
        procs.append(p)
        wait_journal(sd, lambda j: any(s.t_ramp_s == 20 and s.status in ("recorded", "analysed")
                                       for s in search_rows(j)), p)
        kill9(p)
        # 3: to the end
        p = start()
        procs.append(p)
        out, _ = p.communicate(timeout=90)
        assert p.returncode == 0 and "OUTCOME completed" in out, out
    finally:
        kill_leftovers(procs)
    j = Journal.open(sd, readonly=True)
    (s2000,) = [s for s in j.ramp_searches() if s["speed_rpm"] == 2000]
    assert s2000["state"] == "decided" and s2000["ramp_s"] == EXPECTED_RAMP_S
    assert sorted(s.t_ramp_s for s in search_rows(j)) == [5, 10, 20, 40]  # no step lost or doubled
    assert all(s.status == "analysed" for s in j.sweeps())
    assert j.sweep("n2000_ivo20_evc10").t_ramp_s == EXPECTED_RAMP_S
    assert len([e for e in j.events(kind="ramp_decided")]) == 1


def _gated_daemon(tmp_path, free_port, quality_toml: str):
    """A prepared daemon of one 2000 rpm sweep at 5 s on the fake cell, whose hysteresis
    falls as 6 / ramp [%] (5 s: 1.2 %), under the ``[quality]`` table given."""
    from tests.daemon.fakes import fake_campaign

    def analyze(request):
        res = converging_analyze(request)
        res["quality"]["hysteresis_rms_pct"] = 6.0 / request["definition"]["t_ramp_s"]
        return res

    camp = fake_campaign(tmp_path / "st", free_port, speeds=(2000,), extra=quality_toml)
    camp = camp.model_copy(update={"sweeps": camp.sweeps.model_copy(update={"ramp_s": 5.0})})
    cell = FakeCell(sweep_s=0.02)
    d = Daemon(camp, run_attempt=cell.run_attempt, probe=cell.probe, analyze=analyze)
    d.prepare()
    return d


@pytest.mark.parametrize("converge, ramps", [(False, [5, 10]), (True, [5, 10, 20, 40])])
def test_quality_gate_reruns_until_converged_by_the_search_criterion(tmp_path, free_port, converge, ramps):
    extra = ("[quality]\nmax_hysteresis_rms_pct = 1.0\nrerun_budget = 5\nmax_reruns_per_sweep = 5\n"
             f"converge = {'true' if converge else 'false'}\n")
    d = _gated_daemon(tmp_path, free_port, extra)
    assert d.run() == "completed"
    rows = d.journal.sweeps()
    assert [r.t_ramp_s for r in rows] == ramps
    assert [r.superseded_by is None for r in rows] == [False] * (len(ramps) - 1) + [True]
    if converge:  # 10 s agreed with nothing: DRA(5 s) vs DRA(10 s) differ 1.8 % (predicted 1.8 > 0.5)
        assert "not converged: DRA(5 s) vs DRA(10 s)" in rows[1].quality_reason


def test_a_rerun_queued_by_a_slow_on_stored_hook_is_not_lost_at_the_campaign_end(tmp_path, free_port,
                                                                                  monkeypatch):
    """The daemon waited for the outbox to drain, then found no pending sweep while the last
    result's on_stored hook was still deciding its re-run: the campaign ended without it."""
    import time

    import cellctl.quality_gate as qg

    slow = qg.convergence_verdict

    def slow_verdict(*a, **kw):
        time.sleep(0.5)
        return slow(*a, **kw)

    monkeypatch.setattr(qg, "convergence_verdict", slow_verdict)

    extra = "[quality]\nmax_hysteresis_rms_pct = 1.0\nrerun_budget = 2\nmax_reruns_per_sweep = 2\nconverge = true\n"
    d = _gated_daemon(tmp_path, free_port, extra)
    assert d.run() == "completed"
    # 5 s missed the hysteresis; its re-run (10 s) did not converge (judged slowly, after
    # the outbox drained): the second re-run (20 s) must still run
    assert [r.t_ramp_s for r in d.journal.sweeps()] == [5, 10, 20]
    assert all(r.status == "analysed" for r in d.journal.sweeps())


def test_differences_of_changing_shape_are_not_extrapolated():
    """Measured at 2000 rpm in a campaign: the 15 s curve over-corrected (+1 %), 30 s and 60 s
    share a -3 % low-p_im error; D(30, 60) is small (0.3 % RMS, 1 % max, as measured), but
    it has the opposite shape of
    D(15, 30): the error is not a T^-a term, so 60 s is not decided."""
    tilt = 0.5 - (P - P[0]) / (P[-1] - P[0])  # + at low p_im, - at high p_im
    curve = lambda e: tuple(ETA * (1 + e * tilt / 100.0))  # noqa: E731
    steps = [Step("s15", 15, "analysed", tuple(P), curve(-2.0), 0.5, 1.0),
             Step("s30", 30, "analysed", tuple(P), curve(6.8), 0.5, 1.0),   # -3.4 % at 30 kPa
             Step("s60", 60, "analysed", tuple(P), curve(4.8), 0.5, 1.0)]   # -2.4 %
    d = decide(steps, Criterion(), 480)
    assert d.action == "extend" and "do not have the same shape" in d.reason


# --- steady-state check points (check_points = N) anchor the decision ----------------------
def _check_points(n=2, steady=True, se_pct=0.05):
    """N steady points on the true curve ETA at the interior levels the plan uses."""
    from cellctl.ramp_search import CheckPoint

    levels = [P[0] + (P[-1] - P[0]) * (k + 1) / (n + 1) for k in range(n)]
    return [CheckPoint(p, float(np.interp(p, P, ETA)), float(np.interp(p, P, ETA)) * se_pct / 100, steady)
            for p in levels]


def test_check_points_refuse_a_plateau_the_ramps_alone_would_accept():
    """Two curves that agree and are both ~2 % wrong: without the decay check the pair is
    (wrongly) decided; the steady check points see both miss them by 2 %."""
    plateau = [_step(10, 2.0), _step(20, 1.95)]
    no_decay = Criterion(confirm_decay=False)
    assert decide(plateau, no_decay, 160).action == "decided"
    for c in (no_decay, Criterion()):
        d = decide(plateau, c, 160, _check_points())
        assert d.action == "extend" and d.ramp_s == 40
        assert "the two curves agree but miss the steady check points by" in d.reason and "a plateau" in d.reason


def test_check_points_accept_a_floor_the_decay_check_refuses():
    """Errors 0.85, 0.55, 0.3 % at 10, 20, 40 s: the differences hardly fall (e ~ T^-0.26),
    so the decay check refuses every pair and the search goes on; the check points show
    the 20 s curve is already right (0.64 % at the worst point, less its noise), so the
    first pair, never trusted alone, decides. A 2x larger error there is still refused."""
    floor = [_step(10, 0.85), _step(20, 0.55), _step(40, 0.3)]
    d = decide(floor, Criterion(), 480)
    assert d.action == "extend" and "slower than T^-0.5" in d.reason
    d = decide(floor, Criterion(), 480, _check_points())
    assert d.action == "decided" and d.ramp_s == 20 and d.sweep_id == "s20"
    assert "anchored by 2 check point(s): worst 0.54 % at 143 kPa" in d.reason
    d = decide([_step(10, 1.4), _step(20, 1.1)], Criterion(), 480, _check_points())
    assert d.action == "extend" and "miss the steady check points by 1.18 % at 143 kPa" in d.reason


def test_a_noisy_check_point_is_allowed_its_own_noise():
    """A point 1.2 % off a right curve but with 0.5 % standard error is not evidence against it."""
    from cellctl.ramp_search import CheckPoint, check_point_anchor

    eta = float(np.interp(100e3, P, ETA))
    a = check_point_anchor(P, ETA, [CheckPoint(100e3, eta * 1.012, eta * 0.005)])
    assert a.n_points == 1 and a.worst_pct == pytest.approx(0.2, abs=0.02)
    assert check_point_anchor(P, ETA, [CheckPoint(300e3, eta, 0.0)]) is None  # outside the curve


def test_unsteady_check_points_are_not_used():
    plateau = [_step(10, 2.0), _step(20, 1.95)]
    d = decide(plateau, Criterion(confirm_decay=False), 160, _check_points(steady=False))
    assert d.action == "decided" and d.ramp_s == 20 and "2 check point(s) never steady, not used" in d.reason
    floor = [_step(10, 0.85), _step(20, 0.55), _step(40, 0.3)]
    assert decide(floor, Criterion(), 480, _check_points(steady=False)).action == "extend"


def test_ramps_table_counts_the_measured_lead_in_of_each_sweep(tmp_path):
    """`cellctl ramps` counts each sweep's recorded move + settle + check points, not the
    configured settle_s (a steady settle has no fixed length); the thesis plan gets the
    speed's first lead-in; a result without it falls back to the plan."""
    import json as _json
    from types import SimpleNamespace

    from cellctl.ramp_search_table import ramp_rows
    from sweeps.schedule import sweep_time_s

    def row(sid, seq, ramp, after_s, holds=()):
        path = tmp_path / f"{sid}.json"
        md = {} if after_s is None else {"stability": {"after_s": after_s},
                                         "check_points": [{"hold_s": h} for h in holds]}
        path.write_text(_json.dumps({"result": {"metadata": md}}))
        return SimpleNamespace(sweep_id=sid, seq=seq, speed_rpm=2000.0, ramp_search="search", status="analysed",
                               superseded_by=None, result_path=str(path),
                               definition={"t_ramp_s": ramp, "t_low_s": 1.0, "t_high_s": 1.0})

    sweeps = [row("a", 0, 5.0, 80.0, holds=(30.0, 40.0)), row("b", 1, 10.0, 25.0), row("c", 2, 20.0, None)]
    journal = SimpleNamespace(
        ramp_searches=lambda: [{"speed_rpm": 2000.0, "state": "decided", "ramp_s": 20.0, "reason": "x"}],
        sweeps=lambda: sweeps)
    (r,) = ramp_rows(journal, settle_s=60.0)
    want = (sweep_time_s(1, 1, 5) + 80 + 70) + (sweep_time_s(1, 1, 10) + 25) + (sweep_time_s(1, 1, 20) + 60 + 5)
    assert r["cell_s"] == pytest.approx(want)
    assert r["cell_time"] == "partly measured"
    assert r["thesis_cell_s"] == pytest.approx(sweep_time_s(1, 1, 120) + 80.0)  # no check points there
    # the bounds: the decided 20 s ramp alone, and with its half (10 s) before it
    assert r["known_ramp_cell_s"] == pytest.approx(sweep_time_s(1, 1, 20) + 80.0)
    assert r["pair_only_cell_s"] == pytest.approx(r["known_ramp_cell_s"] + sweep_time_s(1, 1, 10) + 80.0)


def _cell_clock_after_auto_campaign(tmp_path, port, analysis_s: float) -> float:
    import time as _time

    def slow_analyze(request):
        _time.sleep(analysis_s)
        return converging_analyze(request)

    camp = auto_campaign(tmp_path, port, cams=((10, 10),))
    cell = FakeCell(sweep_s=0.02)
    d = Daemon(camp, run_attempt=cell.run_attempt, probe=cell.probe, analyze=slow_analyze)
    d.prepare()
    assert d.run() == "completed"
    return cell.t


def test_the_cell_clock_does_not_run_while_a_search_waits_for_its_analysis(tmp_path, free_port):
    """A simulated cell's probe advances its clock. Probed at every poll of a hold, the cell
    idled as long as the analysis took on the machine, and the next sweep met other noise:
    one pace-max campaign decided 40, 160 and 80 s at 3000 rpm in three runs."""
    fast = _cell_clock_after_auto_campaign(tmp_path / "fast", free_port, 0.0)
    slow = _cell_clock_after_auto_campaign(tmp_path / "slow", free_port, 0.4)
    assert slow == pytest.approx(fast)
