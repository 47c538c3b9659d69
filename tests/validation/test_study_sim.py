"""The study on the real simulated engine, on a reduced grid: 3000 rpm, 10 s and 30 s ramps,
plus the asymmetric case (30 s up, 10 s down), on the ideal profile (the thesis's
simulation chapter, where these filling effects dominate). Checks wiring and shapes,
not timings. The cell profile's calibration is tests/validation/test_cell_calibration.py."""

import pytest

from cellctl.validation import study as st
from cellctl.validation.recommend import recommend

SPEED = 3000.0


@pytest.fixture(scope="module")
def report():
    cfg = st.StudyConfig(speeds_rpm=(SPEED,), ramps_s=(10.0, 30.0), smoothing_study=False,
                         asymmetric=True, extend_max_s=0, workers=1, profile="ideal")
    return st.run_study(cfg)


def test_every_case_ran_and_produced_every_method_and_ramp(report):
    assert not report.failures, [r.failure for r in report.failures]
    for res in report.results:
        for m in st.METHODS:
            for r in st.RAMPS:
                e = res.errors[m][r]
                assert e["rmse_pct"] >= 0 and e["mae_pct"] >= e["rmse_pct"]
        assert res.simulated_s == pytest.approx(res.case.sweep_s, abs=0.05)
    rows = report.rows
    assert {r["ramp_s"] for r in rows} == {10.0, 30.0}
    assert len(rows) == len(report.results) * len(st.METHODS) * len(st.RAMPS)


def test_the_asymmetric_sweep_really_ramps_down_faster(report):
    up, down = st.ASYMMETRIC_RAMPS_S[0]
    by = {(r.case.ramp_s, r.case.ramp_down_s): r for r in report.results}
    asym, sym = by[(up, down)], by[(up, None)]
    ratio = -asym.extra["rate_down_pa_s"] / asym.extra["rate_up_pa_s"]
    assert ratio == pytest.approx(up / down, rel=0.15)
    assert -sym.extra["rate_down_pa_s"] / sym.extra["rate_up_pa_s"] == pytest.approx(1.0, rel=0.05)
    # unequal rates: MAF filling errors no longer cancel in the dual-ramp average
    assert asym.error("maf", "dra", "rmse_pct") > 1.5 * sym.error("maf", "dra", "rmse_pct")
    (summary,) = st.asymmetric_summary(report.results)
    assert summary["maf"]["degradation"] is not None


def test_observer_beats_maf_on_single_ramps_and_recommendation_is_a_tested_ramp(report):
    res = next(r for r in report.results if r.case.key == (SPEED, 10.0, 0.2, None, "ideal", 0, 0.0))
    for ramp in ("up", "down"):
        assert res.error("observer", ramp, "rmse_pct") < res.error("maf", ramp, "rmse_pct")
    rec = recommend(report.rows)[SPEED]["observer"]
    assert rec.tested_ramps_s == [10.0, 30.0]
    assert rec.ramp_s in (None, 10.0, 30.0)
