"""Test-time accounting (9.1)-(9.6) and the thesis case study (Sec. 9.5)."""

import pytest

from sweeps.accounting import (
    campaign_time_s,
    compare_test_time,
    dual_ramp_sweep_time_s,
    dual_slow_ramp_time_s,
    single_slow_ramp_time_s,
    steady_state_time_s,
    time_saving_pct,
    time_saving_s,
)
from sweeps.schedule import DualRampSweep

# Thesis case study inputs (Sec. 9.5.1 / 9.5.2) and its printed results
N_POINTS, T_POINT, T_LOW, T_HIGH, T_RAMP, T_SDS = 60, 120.0, 10.0, 10.0, 180.0, 20 * 60.0
PRINTED = {  # reference: (minutes saved, percent saved), as printed, rounded to integers
    "steady_state": (113, 95),
    "dual_slow_ramp": (34, 84),
    "single_slow_ramp": (14, 68),
}


def test_formulae():
    assert dual_ramp_sweep_time_s(10, 10, 180) == 2 * 10 + 10 + 2 * 180  # (9.3)
    assert dual_ramp_sweep_time_s(10, 10, 180, 120) == 2 * 10 + 10 + 180 + 120
    assert steady_state_time_s(60, 120) == 7200  # (9.4)
    assert dual_slow_ramp_time_s(10, 10, 1200) == 2 * 10 + 10 + 2 * 1200  # (9.5)
    assert single_slow_ramp_time_s(10, 10, 1200) == 10 + 1200 + 10  # (9.6)
    assert time_saving_s(100, 30) == 70  # (9.1)
    assert time_saving_pct(200, 50) == 75  # (9.2)
    with pytest.raises(ValueError, match="t_ref_s"):
        time_saving_pct(0, 10)


def test_thesis_case_study():
    rows = {r.reference: r for r in compare_test_time(
        T_LOW, T_HIGH, T_RAMP, n_points=N_POINTS, t_point_s=T_POINT, t_ramp_sds_s=T_SDS)}
    assert set(rows) == set(PRINTED)
    # derived from the formulae: sweep 390 s; references 7200 s, 2430 s, 1220 s
    assert rows["steady_state"].t_sweep_s == 390.0
    exact = {"steady_state": (113.5, 94.583), "dual_slow_ramp": (34.0, 83.951),
             "single_slow_ramp": (13.833, 68.033)}
    for ref, (minutes, pct) in exact.items():
        assert rows[ref].saving_s / 60 == pytest.approx(minutes, abs=1e-3)
        assert rows[ref].saving_pct == pytest.approx(pct, abs=1e-3)
    # The thesis prints whole minutes and percent. 113.5 min appears as 113 (truncated)
    # while 13.83 appears as 14 (rounded), so the printed minutes agree with the formulae
    # to within half a minute, the percentages to within half a percent.
    for ref, (m_printed, pct_printed) in PRINTED.items():
        assert abs(rows[ref].saving_s / 60 - m_printed) <= 0.5 + 1e-9
        assert abs(rows[ref].saving_pct - pct_printed) <= 0.5
        assert round(rows[ref].saving_pct) == pct_printed


def test_to_dict_and_campaign_total():
    row = compare_test_time(10, 10, 30)[0]
    assert row.to_dict()["saving_s"] == 7200 - 90
    s = DualRampSweep(p_min_pa=3e4, p_max_pa=2e5, t_ramp_s=30, speed_rpm=2000)
    s2 = DualRampSweep(p_min_pa=3e4, p_max_pa=2e5, t_ramp_s=120, t_ramp_down_s=60, speed_rpm=1000)
    assert campaign_time_s([s, s2]) == 90 + (20 + 10 + 180)
