"""The analysis worker scores a simulated sweep against the steady state of the same
realism profile the sweep ran on (the daemon's request names it): a cell-profile sweep
scored against the ideal engine showed 2.6 % RMSE where the right reference gives 0.3 %."""

import numpy as np

from cellctl.worker import cached_steady_reference


def _ref(profile):
    req = {"engine_file": None, "speed_rpm": 1500.0, "ivo_deg": 10.0, "evc_deg": 10.0,
           "dp_th_pa": 10e3, "p_min_pa": 30e3, "p_max_pa": 90e3, "n_points": 4}
    if profile is not None:
        req["profile"] = profile
    return cached_steady_reference(req)


def test_the_reference_follows_the_requested_profile():
    p_cell, eta_cell = _ref("cell")
    p_ideal, eta_ideal = _ref("ideal")
    assert np.array_equal(p_cell, p_ideal) and len(eta_cell) >= 4
    # the cell engine's hot ports cost eta_v at every point of a low-speed curve (points it
    # cannot hold at steady state stay NaN: a gap, never an interpolation)
    both = np.isfinite(eta_cell) & np.isfinite(eta_ideal)
    assert both.sum() >= 4 and np.all(eta_cell[both] < eta_ideal[both] - 0.005)


def test_the_reference_reaches_past_the_sweep_targets():
    # a sweep's measured p_im overshoots its targets: the reference must cover that margin
    p, _ = _ref("cell")
    assert p.min() <= 30e3 - 5e3 and p.max() >= 90e3 + 5e3


def test_a_request_without_a_profile_is_scored_as_before_the_profile_existed():
    assert np.array_equal(_ref(None)[1], _ref("ideal")[1])
