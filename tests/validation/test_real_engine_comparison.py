"""validate on the cell profile is held against the thesis's real engine, not its
simulation chapter (whose 0.4 % at 30 s a cell-profile run is not meant to reach)."""

from cellctl.validation import study as st
from cellctl.validation.tables import comparison_for, markdown_report

from tests.validation.fakes import fake_case


def _report(profile):
    cfg = st.StudyConfig(speeds_rpm=(3000,), ramps_s=(30, 60, 120), extend_max_s=0,
                         smoothing_study=False, workers=1, profile=profile)
    return st.run_study(cfg, case_fn=fake_case).to_dict()


def test_cell_profile_is_compared_with_the_real_engine():
    rows, title = comparison_for(_report("cell"))
    assert "real engine" in title
    findings = [r[0] for r in rows]
    assert "observer DRA RMSE / MAE, 3000 rpm, 30 s" in findings
    assert any(f.startswith("asymmetric 120 s up / 40 s down") for f in findings)
    assert "cell profile" in markdown_report(_report("cell"))


def test_ideal_profile_keeps_the_simulation_chapter_comparison():
    rows, title = comparison_for(_report("ideal"))
    assert "simulation study" in title
    assert rows[0][1] == "0.4 %"
