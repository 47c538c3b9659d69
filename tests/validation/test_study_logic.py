"""The study's planning, aggregation and recommendation logic, on hand-made outcomes."""

import json
import math
import tomllib

import pytest

from cellctl.validation import study as st
from cellctl.validation.recommend import (campaign_snippet, passes, recommend,
                                          recommendations_to_dict, savings, sweep_duration_s)
from tests.validation.fakes import failing_case, fake_case

ROW_KEYS = {"speed_rpm", "ramp_s", "smoothing", "method", "ramp", "rmse_pct", "mae_pct"}


def test_default_plan_is_the_thesis_grid_plus_smoothing_and_asymmetric_cases():
    cases = st.plan_cases()
    grid = [c for c in cases if c.kind == "grid"]
    assert len(grid) == 25
    assert {c.speed_rpm for c in grid} == set(st.DEFAULT_SPEEDS_RPM)
    assert {c.ramp_s for c in grid} == set(st.DEFAULT_RAMPS_S)
    assert len({c.key for c in cases}) == len(cases), "no sweep is run twice"
    smooth = [c for c in cases if c.kind == "smoothing"]
    # 0.2 is already in the grid; 0 and 0.5 at 2000 rpm over the ramps <= 30 s
    assert {(c.speed_rpm, c.smoothing) for c in smooth} == {(2000.0, 0.0), (2000.0, 0.5)}
    assert {c.ramp_s for c in smooth} == {3.0, 10.0, 30.0}
    asym = [c for c in cases if c.kind == "asymmetric"]
    assert len(asym) == 1 and asym[0].ramp_down_s is not None
    assert asym[0].ramp_down_s != asym[0].ramp_s
    assert asym[0].sweep_s == 2 * st.T_LOW_S + st.T_HIGH_S + asym[0].ramp_s + asym[0].ramp_down_s


def test_reduced_plan_adds_the_symmetric_twin_of_the_asymmetric_case():
    cases = st.plan_cases((3000,), (3, 10))
    keys = {c.key for c in cases}
    up, down = st.ASYMMETRIC_RAMPS_BY_PROFILE_S["cell"][0]
    assert (3000.0, up, 0.2, down, "cell", 0, 0.0) in keys and (3000.0, up, 0.2, None, "cell", 0, 0.0) in keys
    assert len(cases) == 2 + 4 + 2  # grid, smoothing 0/0.5 x 2 ramps, asymmetric + twin


def test_plan_rejects_an_empty_grid():
    with pytest.raises(ValueError):
        st.plan_cases((), (3,))


def test_rows_have_the_documented_shape_and_cover_every_method_and_ramp():
    rep = st.run_study(st.StudyConfig(speeds_rpm=(3000,), ramps_s=(3, 30), extend_max_s=0,
                                      workers=1), case_fn=fake_case)
    rows = rep.rows
    assert rows and all(ROW_KEYS <= set(r) for r in rows)
    grid = [r for r in rows if r["kind"] == "grid" and r["ramp_down_s"] is None and r["smoothing"] == 0.2]
    assert {(r["method"], r["ramp"]) for r in grid} == {(m, r) for m in st.METHODS for r in st.RAMPS}
    r = next(r for r in grid if r["method"] == "observer" and r["ramp"] == "dra" and r["ramp_s"] == 30)
    assert math.isclose(r["rmse_pct"], 10 / 30) and math.isclose(r["mae_pct"], 25 / 30)


def test_report_json_is_strict_json_with_rows_recommended_and_asymmetric():
    rep = st.run_study(st.StudyConfig(speeds_rpm=(3000,), ramps_s=(3, 10, 30), extend_max_s=0,
                                      workers=1), case_fn=fake_case)
    d = json.loads(json.dumps(rep.to_dict(), allow_nan=False))
    assert set(d) >= {"rows", "recommended", "asymmetric", "cases", "wall_s", "engine"}
    assert d["recommended"][0]["speed_rpm"] == 3000.0
    assert d["recommended"][0]["observer"]["ramp_s"] == 30.0
    assert len(d["cases"]) == len(rep.results)


def test_recommendation_is_the_shortest_passing_ramp_per_speed_and_method():
    rep = st.run_study(st.StudyConfig(speeds_rpm=(1000, 3000), ramps_s=(3, 10, 30, 60, 120),
                                      extend_max_s=0, smoothing_study=False, asymmetric=False,
                                      workers=1), case_fn=fake_case)
    recs = recommend(rep.rows)
    # observer: RMSE 10/r < 1 and MAE 25/r < 2 -> r > 12.5 s -> 30 s; 3x slower at 1000 rpm -> 60 s
    assert recs[3000.0]["observer"].ramp_s == 30.0
    assert recs[1000.0]["observer"].ramp_s == 60.0
    # MAF-only: MAE 250/r < 2 needs r > 125 s: nothing tested qualifies
    assert recs[3000.0]["maf"].ramp_s is None
    assert "120" in recs[3000.0]["maf"].note
    assert recs[3000.0]["observer"].passing_ramps_s == [30.0, 60.0, 120.0]


def test_extension_rounds_find_what_a_slow_speed_needs():
    rep = st.run_study(st.StudyConfig(speeds_rpm=(1000, 3000), ramps_s=(3, 10, 30), extend_max_s=240,
                                      smoothing_study=False, asymmetric=False, workers=1),
                       case_fn=fake_case)
    ext = [r.case for r in rep.results if r.case.kind == "extension"]
    # 3000 rpm passes at 30 s: only 1000 rpm is extended, once (60 s passes)
    assert [(c.speed_rpm, c.ramp_s) for c in ext] == [(1000.0, 60.0)]
    assert recommend(rep.rows)[1000.0]["observer"].ramp_s == 60.0


def _rows(speed, method, per_ramp):
    return [{"speed_rpm": speed, "ramp_s": r, "smoothing": 0.2, "method": method, "ramp": "dra",
             "rmse_pct": e[0], "mae_pct": e[1], "ramp_down_s": None, "kind": "grid"}
            for r, e in per_ramp.items()]


def test_recommend_on_hand_made_rows_skips_a_lucky_short_ramp():
    rows = _rows(2000, "observer", {3: (3.0, 9.0), 10: (0.5, 1.5), 30: (0.9, 2.5),
                                    60: (0.4, 1.0), 120: (0.2, 0.5)})
    rec = recommend(rows)[2000.0]["observer"]
    assert rec.passing_ramps_s == [10.0, 60.0, 120.0]
    assert rec.ramp_s == 60.0 and "10 s passed" in rec.note
    assert (rec.rmse_pct, rec.mae_pct) == (0.4, 1.0)


def test_recommend_ignores_other_smoothing_asymmetric_and_single_ramp_rows():
    rows = _rows(2000, "observer", {10: (2.0, 5.0), 30: (0.5, 1.0)})
    noise = [dict(rows[0], rmse_pct=0.1, mae_pct=0.1, **kw) for kw in
             ({"smoothing": 0.0}, {"ramp_down_s": 3.0}, {"ramp": "up"}, {"kind": "smoothing"})]
    assert recommend(rows + noise)[2000.0]["observer"].ramp_s == 30.0


def test_missing_or_nan_figures_never_pass():
    assert not passes(None, 0.1)
    assert not passes(float("nan"), 0.1)
    assert passes(0.99, 1.99) and not passes(1.0, 1.0) and not passes(0.5, 2.0)
    rows = _rows(2000, "observer", {30: (None, None), 60: (0.3, 0.8)})
    assert recommend(rows)[2000.0]["observer"].ramp_s == 60.0


def test_time_saving_of_a_60_s_ramp_against_60_steady_state_points():
    assert sweep_duration_s(60.0) == 150.0
    s = savings(150.0)
    assert s["steady_state"]["t_ref_s"] == 7200.0
    assert s["steady_state"]["saving_pct"] == pytest.approx((7200 - 150) / 7200 * 100)
    assert s["steady_state"]["saving_pct"] >= 97.9
    # slow ramps of 20 min (method.md 6): dual 2*10 + 10 + 2*1200, single 10 + 1200 + 10
    assert s["slow_dual"]["t_ref_s"] == 2430.0 and s["slow_single"]["t_ref_s"] == 1220.0
    assert s["slow_single"]["t_save_s"] == 1070.0


def test_campaign_snippet_parses_and_skips_unresolved_speeds():
    rows = (_rows(1000, "observer", {30: (2.0, 5.0)}) + _rows(2000, "observer", {30: (0.5, 1.0)})
            + _rows(4500, "observer", {10: (0.5, 1.0), 30: (0.3, 0.7)}))
    recs = recommend(rows)
    text = campaign_snippet(recs, engine="gtdi")
    table = tomllib.loads(text)["sweeps"]["ramp_per_speed"]
    assert table == {"2000": 30.0, "4500": 10.0}
    assert "1000 rpm" in text  # said why it is missing
    try:
        from cellctl.campaign import SweepsSection
    except ImportError:  # pragma: no cover - the campaign module is another area's
        return
    sec = SweepsSection(speeds_rpm=[2000, 4500], ramp_per_speed=table)
    assert sec.ramp_for(4500) == 10.0 and sec.ramp_for(2000) == 30.0


def test_recommendations_json_lists_one_object_per_speed():
    rows = _rows(2000, "observer", {30: (0.5, 1.0)}) + _rows(2000, "maf", {30: (3.0, 6.0)})
    d = recommendations_to_dict(recommend(rows))
    assert [x["speed_rpm"] for x in d] == [2000.0]
    assert d[0]["observer"]["ramp_s"] == 30.0 and d[0]["maf"]["ramp_s"] is None
    assert d[0]["observer"]["savings"]["steady_state"]["saving_pct"] > 90


def test_asymmetric_case_is_reported_beside_its_symmetric_twin():
    rep = st.run_study(st.StudyConfig(speeds_rpm=(3000,), ramps_s=(30,), extend_max_s=0,
                                      smoothing_study=False, workers=1), case_fn=fake_case)
    (a,) = st.asymmetric_summary(rep.results)
    up, down = st.ASYMMETRIC_RAMPS_BY_PROFILE_S["cell"][0]
    assert (a["ramp_up_s"], a["ramp_down_s"]) == (up, down)
    assert a["observer"]["degradation"] == pytest.approx(1.0)
    assert a["maf"]["degradation"] > 2.0
    assert a["maf"]["symmetric"]["mae_pct"] == pytest.approx(250 / up)


def test_a_failing_case_is_recorded_in_one_line_and_the_others_still_count():
    rep = st.run_study(st.StudyConfig(speeds_rpm=(3000,), ramps_s=(3, 10, 30), extend_max_s=0,
                                      smoothing_study=False, asymmetric=False, workers=1),
                       case_fn=failing_case)
    (bad,) = rep.failures
    assert bad.case.ramp_s == 10.0 and "controller lost track" in bad.failure
    assert "\n" not in bad.failure
    assert {r["ramp_s"] for r in rep.rows} == {3.0, 30.0}


def test_parallel_run_keeps_the_order_of_the_cases():
    cases = st.plan_cases((2000, 3000), (3, 60), smoothing_study=False, asymmetric=False)
    results = st.run_cases(cases, fake_case, workers=2)
    assert [r.case for r in results] == cases
    assert all(r.failure is None and r.errors for r in results)


def test_extension_stops_when_longer_ramps_do_not_help():
    from tests.validation.fakes import flat_case

    rep = st.run_study(st.StudyConfig(speeds_rpm=(3000,), ramps_s=(30, 60), extend_max_s=480,
                                      smoothing_study=False, asymmetric=False, workers=1),
                       case_fn=flat_case)
    assert not [r for r in rep.results if r.case.kind == "extension"]
    assert "barely falls" in rep.extension_stopped[3000.0]
    assert recommend(rep.rows)[3000.0]["observer"].ramp_s is None


def test_plots_are_written_per_speed_plus_summaries(tmp_path):
    from cellctl.validation.plots import plot_study

    rep = st.run_study(st.StudyConfig(speeds_rpm=(2000, 3000), ramps_s=(3, 10, 30), extend_max_s=0,
                                      workers=1), case_fn=fake_case)
    paths = plot_study(rep.rows, tmp_path, engine="fake")
    names = sorted(p.name for p in paths)
    assert names == ["dra_observer_by_speed.png", "errors_2000rpm.png", "errors_3000rpm.png",
                     "smoothing.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


def test_markdown_report_has_every_table_and_the_failures():
    from cellctl.validation.tables import markdown_report

    rep = st.run_study(st.StudyConfig(speeds_rpm=(3000,), ramps_s=(3, 10, 30), extend_max_s=0,
                                      workers=1, profile="ideal"), case_fn=failing_case)
    md = markdown_report(json.loads(json.dumps(rep.to_dict())))
    assert "| 3000 | 30 | " in md and "| pass |" in md
    assert "Failed sweeps" in md and "controller lost track" in md
    assert "Smoothing study" in md and "Asymmetric ramps" in md
    assert "| 3000 | 30 | 90 | " in md  # observer recommended at 30 s, a 90 s sweep
    # the thesis comparison: fake DRA MAE 25/30 %, MAF/observer = 100/10 on every measure
    assert "| observer eta_v, DRA MAE, 3000 rpm, 30 s | 0.4 % | 0.83 %" in md
    assert "10.0x MAE, 10.0x RMSE" in md


def test_resume_reuses_finished_cases_and_reruns_failed_ones():
    first = st.run_study(st.StudyConfig(speeds_rpm=(3000,), ramps_s=(3, 10, 30), extend_max_s=0,
                                        smoothing_study=False, asymmetric=False, workers=1),
                         case_fn=failing_case)
    logged = [st.CaseResult.from_dict(json.loads(json.dumps(r.to_dict()))) for r in first.results]
    ran = []

    def counting(case):
        ran.append(case.ramp_s)
        return fake_case(case)

    again = st.run_study(st.StudyConfig(speeds_rpm=(3000,), ramps_s=(3, 10, 30, 60), extend_max_s=0,
                                        smoothing_study=False, asymmetric=False, workers=1),
                         case_fn=counting, previous=logged)
    assert sorted(ran) == [10.0, 60.0]  # the failed case and the new one
    assert not again.failures and {r["ramp_s"] for r in again.rows} == {3.0, 10.0, 30.0, 60.0}
