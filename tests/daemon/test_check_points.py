"""Steady-state check points (`[sweeps.auto_ramp] check_points = N`): plan, runner, analysis.

The decision itself is tested in test_ramp_search.py (pure); here: the first search sweep
of each auto speed carries the levels, the sweep runner holds them before its approach and
records their window means, and the analysis turns them into eta_v by (5.13) from sensor
channels only, close to the simulator's steady state (which only this test reads).
"""

from __future__ import annotations

import numpy as np
import pytest

from cellctl.campaign import parse_campaign
from cellctl.errors import UserError
from tests.daemon.auto_ramp_fakes import auto_campaign_text
from tests.daemon.test_settle import CAMPAIGN


def test_the_first_search_sweep_of_each_auto_speed_carries_the_levels(tmp_path, free_port):
    from cellctl.preflight import build_plan
    from cellctl.ramp_search_hook import CHECK_POINT_ALLOWANCE_S, cell_time_range_s

    text = auto_campaign_text(tmp_path, free_port, cams=((10, 10), (20, 10)))
    plain = build_plan(parse_campaign(text, "auto.toml"))
    plan = build_plan(parse_campaign(text + "check_points = 2\n", "auto.toml"))
    rows = {s.sweep_id: s for s in plan.sweeps}
    first = rows["n2000_ivo10_evc10_ramp5s"]
    p_min, p_max = first.definition["p_min_pa"], first.definition["p_max_pa"]
    assert first.definition["check_points_pa"] == pytest.approx(
        [p_min + (p_max - p_min) / 3, p_min + 2 * (p_max - p_min) / 3])
    from cellctl.preflight import plan_json

    shown = {r["sweep_id"]: r.get("check_points_pa") for r in plan_json(plan)["sweeps"]}
    assert shown[first.sweep_id] == first.definition["check_points_pa"] and shown["n2000_ivo10_evc10_ramp10s"] is None
    others = [s for s in plan.sweeps if s.sweep_id != first.sweep_id]
    assert not any("check_points_pa" in s.definition for s in others)  # search, held and fixed
    # the points can anchor the first pair: two search sweeps queued, not three
    search = [s.definition["t_ramp_s"] for s in plan.sweeps if s.ramp_search == "search"]
    assert search == [5.0, 10.0] and rows["n2000_ivo20_evc10"].definition["t_ramp_s"] == 10.0
    # the plan counts a stated allowance per point, once per speed, in both ends of the range
    same = {s.sweep_id: s for s in plain.sweeps}[first.sweep_id]
    assert first.est_duration_s == pytest.approx(same.est_duration_s + 2 * CHECK_POINT_ALLOWANCE_S)
    best, worst = cell_time_range_s(plan)
    assert best == pytest.approx(plan.total_s)
    assert worst - cell_time_range_s(plain)[1] == pytest.approx(2 * CHECK_POINT_ALLOWANCE_S)


@pytest.mark.parametrize("line, message", [
    ("check_points = 9", "sweeps.auto_ramp.check_points: Input should be less than or equal to 5"),
    ("check_points = -1", "sweeps.auto_ramp.check_points: Input should be greater than or equal to 0"),
    ('check_points = "two"', "sweeps.auto_ramp.check_points: Input should be a valid integer"),
    ("check_hold_max_s = 0", "sweeps.auto_ramp.check_hold_max_s: Input should be greater than 0"),
])
def test_a_bad_check_points_value_is_one_line_naming_the_field(line, message):
    with pytest.raises(UserError) as exc:
        parse_campaign(f'name = "x"\n[sweeps]\nspeeds_rpm = [1000]\nramp_s = "auto"\n[sweeps.auto_ramp]\n{line}\n',
                       "c.toml")
    assert str(exc.value).startswith("c.toml: " + message) and "\n" not in str(exc.value)


def test_the_runner_holds_two_check_points_whose_eta_v_is_the_steady_state(tmp_path):
    from cellctl.sim_reference import reference_curve
    from sweeps.analysis import analyze_sweep
    from sweeps.check_points import check_point_eta_v
    from sweeps.schedule import DualRampSweep
    from tests.daemon.sim_attempt import run_sim_attempt

    camp = parse_campaign(CAMPAIGN.format(settle=""), "c.toml")
    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=80e3, t_ramp_s=2.0, speed_rpm=3000.0, t_low_s=1.0,
                          t_high_s=1.0, sample_time_s=0.01)
    out, meta, engine = run_sim_attempt(tmp_path, camp, {**sweep.to_dict(), "check_points_pa": [45e3, 65e3]})
    assert out.status == "recorded", out.reason
    points = meta["check_points"]
    assert [p["level_pa"] for p in points] == [45e3, 65e3]
    assert all(p["steady"] and p["stable"] and p["hold_s"] >= 20.0 for p in points)  # a full drift window
    ref = reference_curve(engine, camp.engine.profile, sweep)  # the test may read truth, the code not
    ref_p = np.array(ref["p_im_pa"], float)
    ref_eta = np.array([np.nan if v is None else v for v in ref["eta_v"]], float)
    for p in points:
        assert p["p_im_pa"] == pytest.approx(p["level_pa"], abs=500.0)
        eta, se = check_point_eta_v(p["mdot_maf_kg_s"], p["mdot_maf_se_kg_s"], p["p_im_pa"], p["t_im_k"],
                                    p["speed_rpm"], meta["displacement_m3"], meta["gas_constant_j_kg_k"])
        assert 0 < se < 0.01 * eta
        assert eta == pytest.approx(float(np.interp(p["p_im_pa"], ref_p, ref_eta)), rel=0.01)
    # the analysis gives the same points in the result, and the ramp still starts at p_min
    res = analyze_sweep(tmp_path / "s.mf4")
    assert [c["level_pa"] for c in res.to_dict()["check_points"]] == [45e3, 65e3]
    assert all(c["steady"] and c["eta_v"] > 0 for c in res.check_points)
    assert res.quality.p_im_min_pa < 35e3


def test_check_point_metadata_from_a_hostile_recording_gives_no_points_not_a_crash():
    from sweeps.check_points import check_points_from_metadata

    assert check_points_from_metadata("x", 1e-3, 287.0) == []
    pts = check_points_from_metadata([1, {"mdot_maf_kg_s": "a", "steady": True}, {"steady": "yes"}], 1e-3, 287.0)
    assert len(pts) == 2 and not any(p["steady"] for p in pts)


@pytest.mark.parametrize("offset_pct, state, ramp_s, why", [
    # the curves converge onto the points; the fake curves end at 100 kPa, so the upper
    # level (143 kPa) is outside them and not compared
    (0.0, "decided", 40.0, "anchored by 1 check point(s): worst 0.43 % at 86 kPa"),
    (-1.5, "gave_up", 80.0, "miss the steady check points by"),  # they converge, but not onto them
])
def test_the_search_reads_the_first_sweeps_check_points_and_says_so(tmp_path, free_port, offset_pct, state,
                                                                     ramp_s, why):
    from cellctl.daemon import Daemon
    from tests.daemon.auto_ramp_fakes import anchored_analyze
    from tests.daemon.fakes import FakeCell

    camp = parse_campaign(auto_campaign_text(tmp_path / "st", free_port) + "check_points = 2\n", "auto.toml")
    cell = FakeCell(sweep_s=0.02)
    d = Daemon(camp, run_attempt=cell.run_attempt, probe=cell.probe, analyze=anchored_analyze(offset_pct))
    d.prepare()
    assert d.run() == "completed"
    (s2000,) = [s for s in d.journal.ramp_searches() if s["speed_rpm"] == 2000]
    assert (s2000["state"], s2000["ramp_s"]) == (state, ramp_s) and why in s2000["reason"], s2000["reason"]
    search = sorted((s for s in d.journal.sweeps() if s.ramp_search == "search"), key=lambda s: s.t_ramp_s)
    assert [s.t_ramp_s for s in search] == [5, 10, 20, 40, 80][:len(search)]
    assert [("check_points_pa" in s.definition) for s in search] == [True] + [False] * (len(search) - 1)


def test_a_point_accepted_while_drifting_is_no_better_known_than_its_drift_over_the_window():
    from sweeps.check_points import check_point_eta_v

    eta, se_noise = check_point_eta_v(0.01, 1e-6, 50e3, 300.0, 2000.0, 1e-3, 287.0)
    assert se_noise / eta == pytest.approx(1e-4)
    eta2, se = check_point_eta_v(0.01, 1e-6, 50e3, 300.0, 2000.0, 1e-3, 287.0, drift_pct_per_min=-0.6, window_s=20.0)
    assert eta2 == eta and se / eta == pytest.approx(float(np.hypot(1e-4, 0.002)))


def test_a_check_point_at_1000_rpm_becomes_stable_despite_the_firing_ripple(tmp_path):
    """At 1000 rpm on the cell profile p_im carries ~620 Pa std of firing ripple at 52 kPa;
    the approach's 500 Pa floor (set for p_min) would never call the point stable."""
    from cellctl.cell import open_adapter
    from cellctl.control.steady_state import SteadyStateCriteria
    from cellctl.preflight import limit_config_for, load_engine_for
    from cellctl.sweep_runner import run_sweep
    from sweeps.recording_io import read_recording
    from sweeps.schedule import DualRampSweep

    camp = parse_campaign(CAMPAIGN.format(settle="").replace("speeds_rpm = [3000]", "speeds_rpm = [1000]"), "c.toml")
    engine = load_engine_for(camp)
    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=95e3, t_ramp_s=1.0, speed_rpm=1000.0, t_low_s=0.5,
                          t_high_s=0.5, sample_time_s=0.01)
    adapter = open_adapter(camp, "sim", "max", False, 1000.0)
    try:
        out = run_sweep(adapter, sweep, limits=limit_config_for(camp, engine), out_path=tmp_path / "s.mf4",
                        engine=engine, check_points_pa=(51.7e3,), check_steady=SteadyStateCriteria(max_s=3.0),
                        live_eta_v=False)
    finally:
        adapter.close()
    assert out.status == "recorded", out.reason
    (point,) = read_recording(tmp_path / "s.mf4", validate=False)[1]["check_points"]
    assert point["stable"] is True, point
    assert point["hold_s"] < 30.0
