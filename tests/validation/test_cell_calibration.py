"""The cell profile is as hard as the thesis's real engine (issue: a simulated cell as
hard as the real one). Each case is one closed-loop sweep through the same code as
``cellctl validate``; the figures are the observer's against the steady state.

Measure of success (method.md Sec. 5): RMSE < 1 %, MAE < 2 %.
"""

import pytest

from cellctl.validation._case import run_simulated_case
from cellctl.validation.study import StudyCase

pytestmark = pytest.mark.slow


def _case(speed, ramp, down=None, profile="cell"):
    res = run_simulated_case(StudyCase(float(speed), float(ramp), 0.2, ramp_down_s=down, profile=profile))
    assert res.failure is None, res.failure
    return res


def _passes(res, method="observer", ramp="dra"):
    return res.error(method, ramp, "rmse_pct") < 1.0 and res.error(method, ramp, "mae_pct") < 2.0


def test_3000_rpm_fails_at_30_s_and_passes_at_120_s_like_the_real_engine():
    # thesis Sec. 9.4.2: a sharp rise of the error below 60 s; 120 s meets the measure
    assert not _passes(_case(3000, 30))
    assert _passes(_case(3000, 120))


def test_3000_rpm_60_s_single_ramps_are_off_by_1_to_3_percent_most_at_low_p_im():
    res = _case(3000, 60)
    worst = max(res.error("observer", r, "mae_pct") for r in ("up", "down"))
    assert 1.0 <= worst <= 3.0  # thesis Fig. 9.17 / 9.18


def test_1000_rpm_needs_more_than_120_s():
    # thesis Sec. 8.4.5 / 9.4.4: below 2000 rpm the ramp must be longer (300 s at 1000 rpm)
    assert not _passes(_case(1000, 120))


def test_maf_only_dra_is_almost_as_good_as_the_observer_on_symmetric_ramps():
    # thesis Sec. 9.4.3: "almost identical" on the real engine: the thermal error dominates
    res = _case(3000, 120)
    ratio = res.error("maf", "dra", "mae_pct") / res.error("observer", "dra", "mae_pct")
    assert 0.95 <= ratio <= 1.5


def test_the_ideal_profile_still_passes_at_30_s_as_the_thesis_simulation_did():
    assert _passes(_case(3000, 30, profile="ideal"))


def test_the_thermal_lag_correction_passes_at_10_s_where_the_observer_needs_60_s():
    # issue "beyond the thesis": at least 2x shorter at 3000 rpm with sensor channels only
    res = _case(3000, 10)
    assert not _passes(res, "observer")
    assert _passes(res, "observer_tlc")
