"""Error measures (8.5)-(8.7) and the measure of success (Sec. 9.3)."""

import numpy as np
import pytest

from sweeps.metrics import error_summary, mae_pct, meets_success, percent_error, rmse_pct


def test_percent_error_eq_8_5():
    assert np.allclose(percent_error([1.02, 0.97], [1.0, 1.0]), [2.0, -3.0])
    e = percent_error([1.0, 1.0, np.nan], [0.0, np.nan, 1.0])
    assert np.all(np.isnan(e))


def test_rmse_and_max_abs_error():
    x_ref = np.array([0.8, 0.9, 1.0, 1.1])
    e = np.array([1.0, -2.0, 0.5, 0.0])
    x = x_ref * (1 + e / 100)
    assert rmse_pct(x, x_ref) == pytest.approx(np.sqrt(np.mean(e ** 2)))
    # MAE is the MAXIMUM absolute error in the thesis, not the mean (which would be 0.875)
    assert mae_pct(x, x_ref) == pytest.approx(2.0)


def test_nan_points_are_left_out():
    x = np.array([1.01, np.nan, 1.0])
    r = np.array([1.0, 1.0, 1.0])
    assert rmse_pct(x, r) == pytest.approx(np.sqrt((1.0 ** 2 + 0.0) / 2))
    s = error_summary(x, r)
    assert s.n_points == 2 and s.mae_pct == pytest.approx(1.0)
    none = error_summary([np.nan], [1.0])
    assert none.n_points == 0 and np.isnan(none.rmse_pct) and not none.success
    assert none.to_dict() == {"rmse_pct": None, "mae_pct": None, "n_points": 0}
    assert np.isnan(rmse_pct([], [])) and np.isnan(mae_pct([np.nan], [1.0]))


@pytest.mark.parametrize("rmse, mae, ok", [
    (0.5, 1.5, True), (1.0, 1.5, False), (0.5, 2.0, False), (0.99, 1.99, True),
    (float("nan"), 1.0, False), (0.5, float("nan"), False),
])
def test_meets_success(rmse, mae, ok):
    assert meets_success(rmse, mae) is ok


def test_meets_success_custom_limits():
    assert meets_success(1.5, 2.5, rmse_limit=2.0, mae_limit=3.0)
    assert not meets_success(1.5, 2.5)
