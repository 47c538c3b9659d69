"""Dual-ramp averaging: split at peak, binning on a p_im grid, coverage, folds."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sweeps.dra import (
    bin_edges,
    bin_on_grid,
    dual_ramp_average,
    p_im_grid,
    p_im_grid_for,
    split_at_peak,
    split_ramps,
)
from sweeps.schedule import DualRampSweep, dual_ramp_target


def eta(p):
    """A smooth, curved eta_v(p_im) stand-in."""
    return 0.6 + 0.3 * (p / 2e5) - 0.08 * (p / 2e5) ** 2


def test_grid_on_multiples_of_step():
    g = p_im_grid(31e3, 202e3, 5e3)
    assert g[0] == 35e3 and g[-1] == 200e3 and np.allclose(np.diff(g), 5e3)
    s = DualRampSweep(p_min_pa=30e3, p_max_pa=200e3, t_ramp_s=30, speed_rpm=2000)
    assert np.array_equal(p_im_grid_for(s, 10e3), np.arange(30e3, 200e3 + 1, 10e3))
    with pytest.raises(ValueError, match="step_pa"):
        p_im_grid(1, 2, 0)


def test_bin_edges_centred():
    e = bin_edges(np.array([10.0, 20.0, 30.0]))
    assert np.allclose(e, [5, 15, 25, 35])


def test_split_at_peak_ignores_a_spike():
    s = DualRampSweep(p_min_pa=30e3, p_max_pa=200e3, t_ramp_s=30, speed_rpm=2000, t_high_s=0.0)
    t, p = dual_ramp_target(s)
    p = p + np.random.default_rng(0).normal(0, 200, p.size)
    k_true = int(np.argmin(np.abs(t - 40.0)))
    spiked = p.copy()
    spiked[1500] = 500e3  # one bad sample early on the up-ramp
    assert np.argmax(spiked) == 1500
    k = split_at_peak(spiked)
    assert abs(k - k_true) < 100  # within 1 s of the true peak at t3 = t4 = 40 s
    (p_up, t_up), (p_dn, t_dn) = split_ramps(spiked, t)
    assert t_up[-1] == t_dn[0] == t[k] and len(t_up) + len(t_dn) == len(t) + 1


def test_coverage_counts_exact():
    g = np.array([100.0, 200.0, 300.0])
    p = np.array([60.0, 149.9, 150.0, 151, 240, 260, 349.9, 350.0, np.nan, 200.0])
    y = np.array([1.0, 2, 3, 4, 5, 6, 7, 8, 9, np.nan])
    v, n = bin_on_grid(p, y, g)
    # bins [50, 150), [150, 250), [250, 350): 350 is outside, NaN samples do not count
    assert n.tolist() == [2, 3, 2]
    assert v[0] == pytest.approx(1.5) and v[1] == pytest.approx((3 + 4 + 5) / 3)
    assert v[2] == pytest.approx((6 + 7) / 2)


@settings(max_examples=50, deadline=None)
@given(st.integers(200, 5000), st.floats(20e3, 80e3), st.floats(150e3, 250e3),
       st.booleans())
def test_property_identical_ramps_return_the_ramp(n, p_lo, p_hi, local_fit):
    p_up = np.linspace(p_lo, p_hi, n)
    y_up = eta(p_up)
    g = p_im_grid(p_lo, p_hi, 5e3)
    c = dual_ramp_average(p_up, y_up, p_up[::-1], y_up[::-1], g, local_fit=local_fit)
    assert np.array_equal(c.coverage_up, c.coverage_down)
    assert np.allclose(c.up[c.valid], c.down[c.valid], rtol=0, atol=1e-12)
    assert np.allclose(c.dra[c.valid], c.up[c.valid], rtol=0, atol=1e-12)
    # The bin mean is eta at the mean p of the bin's samples, the local fit eta at the grid
    # point, both up to the in-bin curvature (< 2e-5 here, 0.003 % of eta).
    if local_fit:
        ref = eta(g[c.valid])
    else:
        idx = np.searchsorted(bin_edges(g), p_up, side="right") - 1
        p_mean = np.array([p_up[idx == i].mean() for i in np.flatnonzero(c.valid)])
        ref = eta(p_mean)
    assert np.allclose(c.dra[c.valid], ref, rtol=0, atol=2e-5)
    dense = c.coverage_up >= 3
    assert np.array_equal(c.valid, dense)


def test_local_fit_removes_uneven_sampling_bias():
    g = np.array([100e3, 110e3, 120e3])
    # all samples of the middle bin on its upper half, on a steep slope
    p = np.linspace(110e3, 114.9e3, 50)
    y = 1e-5 * p
    mean, _ = bin_on_grid(p, y, g)
    fit, _ = bin_on_grid(p, y, g, local_fit=True)
    assert mean[1] - 1e-5 * 110e3 > 0.02  # biased
    assert fit[1] == pytest.approx(1e-5 * 110e3, abs=1e-12)


def test_folds_and_noise_do_not_break_dra():
    """A non-monotone, noisy ramp with a fold: binning keeps the curve, never bridges gaps."""
    rng = np.random.default_rng(4)
    t = np.linspace(0, 1, 20000)
    p_up = 30e3 + 170e3 * t + 8e3 * np.sin(2 * np.pi * 6 * t)  # folds: dp/dt < 0 in places
    assert np.any(np.diff(p_up) < 0)
    p_dn = p_up[::-1] + rng.normal(0, 300, t.size)
    hyst = 0.01
    y_up = eta(p_up) + hyst + rng.normal(0, 0.002, t.size)
    y_dn = eta(p_dn) - hyst + rng.normal(0, 0.002, t.size)
    # a gap: the down-ramp lost its data between 120 and 140 kPa
    gap = (p_dn > 120e3) & (p_dn < 140e3)
    y_dn[gap] = np.nan
    g = p_im_grid(20e3, 220e3, 5e3)
    c = dual_ramp_average(p_up, y_up, p_dn, y_dn, g, min_coverage=20)
    in_gap = (g > 122.5e3) & (g < 137.5e3)
    assert np.all(np.isnan(c.dra[in_gap])) and np.all(c.coverage_down[in_gap] == 0)
    assert np.all(np.isfinite(c.up[in_gap]))
    outside = (g < 25e3) | (g > 205e3)
    assert not c.valid[outside].any()  # no extrapolation beyond the data
    ok = c.valid
    assert ok.sum() > 25
    # hysteresis +-1 % cancels; residual from noise only
    assert np.max(np.abs(c.dra[ok] - eta(g[ok]))) < 2e-3
    assert np.allclose(c.hysteresis[ok], 2 * hyst, atol=4e-3)


def test_min_coverage_marks_sparse_points_nan():
    g = np.array([1.0, 2.0, 3.0])
    c = dual_ramp_average([1.0, 2, 2, 3, 3, 3], [1.0] * 6, [1.0, 2, 2, 3, 3, 3], [3.0] * 6, g,
                          min_coverage=2)
    assert c.valid.tolist() == [False, True, True]
    assert c.dra[1] == 2.0 and np.isnan(c.up[0])
    d = c.to_dict()
    assert d["dra"][0] is None and d["coverage_up"] == [1, 2, 3]


def test_irregular_grid_uses_midpoint_edges():
    g = np.array([100.0, 200.0, 400.0])  # edges 50, 150, 300, 500
    p = np.array([149.0, 151.0, 299.0, 301.0, 499.0, 501.0])
    v, n = bin_on_grid(p, np.arange(6.0), g)
    assert n.tolist() == [1, 2, 2]
    assert v.tolist() == [0.0, 1.5, 3.5]


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 20e3))
def test_property_binning_ignores_sample_order(seed, fold_pa):
    """Binning depends on which samples fall in a bin, not on the path: a folded,
    shuffled ramp gives the same curve (interpolation along the path would not)."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, 3000)
    p = 30e3 + 170e3 * s + fold_pa * np.sin(2 * np.pi * 5 * s)
    y = eta(p) + rng.normal(0, 1e-3, p.size)
    g = p_im_grid(30e3, 200e3, 5e3)
    perm = rng.permutation(p.size)
    a = dual_ramp_average(p, y, p, y, g, local_fit=True)
    b = dual_ramp_average(p[perm], y[perm], p[::-1], y[::-1], g, local_fit=True)
    assert np.array_equal(a.coverage_up, b.coverage_up)
    assert np.allclose(a.dra, b.dra, rtol=0, atol=1e-9, equal_nan=True)


def test_local_fit_removes_the_ramp_end_bias_of_a_steep_curve():
    """At the smoothed ramp ends the samples crowd towards p_min inside the first bins; on a
    steep eta_v (~1.7 %/kPa at 35 kPa, as the simulated engine's) the bin mean then reads the
    curve where the samples are, not at the grid point. Measured: mean -0.48 %, local fit -0.12 %."""
    from sweeps.dra import p_im_grid_for, split_ramps
    from sweeps.schedule import DualRampSweep, dual_ramp_target

    sw = DualRampSweep(p_min_pa=30e3, p_max_pa=200e3, t_ramp_s=30.0, speed_rpm=3000.0, smoothing=0.2,
                       sample_time_s=0.01)
    _, p = dual_ramp_target(sw)

    def steep(x):
        return 0.9 - 0.5 * np.exp(-(x - 20e3) / 15e3)

    (pu, eu), (pd, ed) = split_ramps(p, steep(p))
    g = p_im_grid_for(sw, step_pa=5e3)
    err = {lf: (dual_ramp_average(pu, eu, pd, ed, g, local_fit=lf).up / steep(g) - 1) * 100 for lf in (False, True)}
    at35 = int(np.flatnonzero(np.isclose(g, 35e3))[0])
    assert err[False][at35] < -0.3
    assert abs(err[True][at35]) < 0.15
    assert np.nanmax(np.abs(err[True])) < 0.5 * np.nanmax(np.abs(err[False]))
