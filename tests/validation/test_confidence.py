"""Validation with confidence (``--seeds``, ``--confidence``, ``--perturb``) on hand-made
outcomes whose spread over the seeds is known (tests/validation/fakes.py)."""

import json

import pytest

from cellctl.validation import study as st
from cellctl.validation.recommend import recommend
from tests.validation.fakes import fake_case, seed_noisy_case


def _study(case_fn=seed_noisy_case, **kw):
    cfg = dict(speeds_rpm=(3000,), ramps_s=(10, 20, 30, 60), extend_max_s=0, smoothing_study=False,
               asymmetric=False, workers=1, seeds=4)
    cfg.update(kw)
    return st.run_study(st.StudyConfig(**cfg), case_fn=case_fn)


@pytest.mark.parametrize("confidence, ramp_s", [(0.95, 60.0), (0.75, 30.0), (0.5, 20.0)])
def test_recommended_ramp_is_the_shortest_meeting_the_measure_in_the_confidence_share(confidence, ramp_s):
    rep = _study(confidence=confidence)
    assert len(rep.results) == 4 * 4 and {r.case.seed for r in rep.results} == {0, 1, 2, 3}
    d = json.loads(json.dumps(rep.to_dict()))
    (rec,) = d["recommended"]
    obs = rec["observer"]
    assert obs["ramp_s"] == ramp_s
    assert [c[1:] for c in obs["pass_counts"]] == [[0, 4], [2, 4], [3, 4], [4, 4]]
    # medians and the worst seed at the chosen ramp: MAE 25 / ramp x (1 + 0.5 seed)
    factors = [1.0, 1.5, 2.0, 2.5]
    assert obs["mae_pct_worst"] == pytest.approx(25.0 / ramp_s * 2.5)
    assert obs["mae_pct"] == pytest.approx(25.0 / ramp_s * 1.75)  # median of the four factors
    assert obs["passes"] == {60.0: 4, 30.0: 3, 20.0: 2}[ramp_s]
    assert len(factors) == obs["seeds"]


def test_one_seed_gives_the_single_seed_recommendation_of_before():
    rep = _study(seeds=1)
    assert recommend(rep.rows)[3000.0]["observer"].ramp_s == 20.0  # seed 0 alone passes at 20 s


def test_summary_rows_and_tables_show_the_spread():
    from cellctl.validation.tables import markdown_report

    d = json.loads(json.dumps(_study().to_dict()))
    s = {(r["ramp_s"], r["method"], r["ramp"]): r for r in d["summary"]}
    row = s[(30.0, "observer", "dra")]
    assert (row["seeds"], row["passes"]) == (4, 3)
    assert row["mae_pct_best"] < row["mae_pct"] < row["mae_pct_p95"] <= row["mae_pct_worst"]
    assert s[(30.0, "maf", "dra")]["passes"] == 0  # MAF: 250 / 30 = 8.3 %
    md = markdown_report(d)
    assert "Median over 4 noise seeds" in md
    assert "| 3000 | 30 | " in md and "| fail | pass | - | 0.83 / 2.08 | 3/4 | 4/4 | 0/4 |" in md
    assert "| 3000 | 60 | " in md and "| pass | pass | - | 0.42 / 1.04 | 4/4 | 4/4 | 0/4 |" in md
    assert "in at least 95 % of 4 seeds" in md
    assert "| 4/4 | 0.29 / 0.73 | 0.42 / 1.04 |" in md  # recommendation: k/N, median, worst


def test_extension_rounds_double_the_ramp_until_the_confidence_share_passes():
    # 1000 rpm (3x the error): at 60 s seeds 0, 1 pass (DRA MAE 1.25, 1.9 %), seeds 2, 3 do not
    rep = _study(speeds_rpm=(1000,), ramps_s=(30, 60), extend_max_s=240, confidence=0.95)
    ext = [r.case for r in rep.results if r.case.kind == "extension"]
    assert sorted((c.ramp_s, c.seed) for c in ext) == [(120.0, s) for s in range(4)]
    assert recommend(rep.rows, seeds=4)[1000.0]["observer"].ramp_s == 120.0
    # with a confidence that seeds 0, 1 meet, 60 s is enough and nothing is extended
    rep = _study(speeds_rpm=(1000,), ramps_s=(30, 60), extend_max_s=240, confidence=0.5)
    assert not [r for r in rep.results if r.case.kind == "extension"]


def test_a_failed_seed_counts_as_a_miss():
    def one_seed_fails(case):
        if case.seed == 2 and case.ramp_s == 60.0:
            raise RuntimeError("limit monitor aborted")
        return fake_case(case)

    rep = _study(case_fn=one_seed_fails, ramps_s=(30, 60))
    rec = recommend(rep.rows, seeds=4)[3000.0]["observer"]
    assert rec.pass_counts == [[30.0, 4, 4], [60.0, 3, 4]]
    assert rec.ramp_s is None  # 60 s met it in 3 of 4 seeds only: 30 s alone is a lucky pass
    assert recommend(rep.rows, seeds=4, confidence=0.75)[3000.0]["observer"].ramp_s == 30.0


def test_resume_with_seeds_reruns_only_the_missing_seeds():
    first = _study(seeds=2)
    logged = [st.CaseResult.from_dict(json.loads(json.dumps(r.to_dict()))) for r in first.results]
    ran = []

    def counting(case):
        ran.append((case.ramp_s, case.seed))
        return seed_noisy_case(case)

    again = st.run_study(st.StudyConfig(speeds_rpm=(3000,), ramps_s=(10, 20, 30, 60), extend_max_s=0,
                                        smoothing_study=False, asymmetric=False, workers=1, seeds=4),
                         case_fn=counting, previous=logged)
    assert sorted(ran) == sorted((r, s) for r in (10.0, 20.0, 30.0, 60.0) for s in (2, 3))
    assert recommend(again.rows, seeds=4)[3000.0]["observer"].ramp_s == 60.0


def test_extras_run_on_the_first_seed_only():
    cases = [c for c in _study(case_fn=fake_case, smoothing_study=True, asymmetric=True,
                               ramps_s=(10, 30), seeds=3).results]
    extra = [c.case for c in cases if c.case.kind in ("smoothing", "asymmetric")]
    assert extra and {c.seed for c in extra} == {0}
    assert {c.case.seed for c in cases if c.case.kind == "grid"} == {0, 1, 2}


def test_perturbed_engine_is_deterministic_per_seed_and_within_the_bounds():
    from simulator import load_engine

    from cellctl.validation.perturb import PERTURBED, perturbed_engine

    eng = load_engine(None, profile="cell")
    a, b, c = (perturbed_engine(eng, s, 0.1) for s in (5, 5, 6))
    assert a == b and a != c
    for sec, name in PERTURBED:
        ratio = getattr(getattr(a, sec), name) / getattr(getattr(eng, sec), name)
        assert 0.9 <= ratio <= 1.1 and ratio != 1.0
    assert a.volumes.exhaust_manifold_m3 == eng.volumes.exhaust_manifold_m3
    assert a.geometry == eng.geometry and a.sensors == eng.sensors
    assert perturbed_engine(eng, 5, 0.0) is eng


def test_a_perturbed_case_learns_on_the_perturbed_cell_with_the_engine_files_volumes(monkeypatch):
    import cellctl.calibration as calibration
    from cellctl.validation._case import _engine, run_simulated_case

    seen = {}

    def fake_feedforward(choice, engine, *a, **kw):
        seen["feedforward_engine"] = engine
        return None

    def fake_calibrate(engine, limits, **kw):
        seen["calibration_engine"], seen["geometry"] = engine, kw.get("geometry")
        raise RuntimeError("stop here: no sweep needed")

    monkeypatch.setattr(calibration, "resolve_feedforward", fake_feedforward)
    monkeypatch.setattr(calibration, "calibrate_on_cell", fake_calibrate)
    case = st.StudyCase(3000.0, 30.0, 0.2, seed=4, perturb=0.2)
    res = run_simulated_case(case)
    assert "stop here" in res.failure
    nominal = _engine(None, "cell")
    plant = seen["calibration_engine"]
    assert plant is seen["feedforward_engine"] and plant.volumes_m3 != nominal.volumes_m3
    assert seen["geometry"] == calibration.measured_geometry(nominal)  # what the user's file says
    assert case.key != st.StudyCase(3000.0, 30.0, 0.2, seed=4).key != st.StudyCase(3000.0, 30.0, 0.2).key


def test_the_real_engine_comparison_uses_the_confidence_verdict():
    from cellctl.validation.tables import markdown_report

    md = markdown_report(json.loads(json.dumps(_study().to_dict())))
    # 30 s: the median passes (0.58 / 1.46 %) but only 3 of 4 seeds do
    assert "| fails in 3/4 seeds: median 0.58 / 1.46 %, worst 0.83 / 2.08 % |" in md
    assert "| passes in 4/4 seeds: median 0.29 / 0.73 %, worst 0.42 / 1.04 % |" in md


@pytest.mark.parametrize("args, needle", [
    (("--seeds", "0"), "--seeds: 0"),
    (("--confidence", "0"), "--confidence: 0"),
    (("--confidence", "1.5"), "--confidence: 1.5"),
    (("--perturb", "-0.1"), "--perturb: -0.1"),
    (("--perturb", "0.9"), "--perturb: 0.9"),
])
def test_bad_confidence_arguments_are_one_line_exit_2(capsys, args, needle):
    from cellctl.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["validate", "--speeds", "3000", *args])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.startswith(f"cellctl: error: {needle}") and len(err.splitlines()) == 1


def test_summary_of_a_first_seed_only_case_counts_one_seed():
    d = _study(case_fn=fake_case, smoothing_study=True, asymmetric=True, ramps_s=(10, 30), seeds=3).to_dict()
    by_kind = {}
    for r in d["summary"]:
        by_kind.setdefault(r["kind"], set()).add(r["seeds"])
    assert by_kind["grid"] == {3} and by_kind["smoothing"] == {1} and by_kind["asymmetric"] == {1}
