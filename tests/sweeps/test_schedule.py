"""Schedules: sweep validation, breakpoints, smoothed target (6.4)-(6.16), boost target, campaigns."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sweeps.errors import SweepDefinitionError
from sweeps.schedule import (
    DualRampSweep,
    boost_target,
    breakpoints,
    dual_ramp_target,
    expand_campaign,
    linear_target,
    smoothing_half_width,
    target_at,
)


def make(**kw):
    base = dict(p_min_pa=30e3, p_max_pa=200e3, t_ramp_s=30.0, speed_rpm=3000.0,
                t_low_s=10.0, t_high_s=10.0, smoothing=0.2, sample_time_s=0.01)
    base.update(kw)
    return DualRampSweep(**base)


# --- validation -------------------------------------------------------------------

@pytest.mark.parametrize("kw, name", [
    (dict(p_min_pa=2e5, p_max_pa=1e5), "p_min_pa"),
    (dict(p_min_pa=1e5, p_max_pa=1e5), "p_min_pa"),
    (dict(smoothing=1.5), "smoothing"),
    (dict(smoothing=-0.1), "smoothing"),
    (dict(sample_time_s=0.0), "sample_time_s"),
    (dict(sample_time_s=-0.01), "sample_time_s"),
    (dict(t_ramp_s=0.015), "t_ramp_s"),
    (dict(t_ramp_s=-1.0), "t_ramp_s"),
    (dict(t_ramp_down_s=0.01), "t_ramp_down_s"),
    (dict(t_low_s=-1.0), "t_low_s"),
    (dict(speed_rpm=0.0), "speed_rpm"),
    (dict(p_min_pa=float("nan")), "p_min_pa"),
    (dict(t_high_s="ten"), "t_high_s"),
])
def test_invalid_definitions_name_the_parameter(kw, name):
    with pytest.raises(SweepDefinitionError, match=name):
        make(**kw)


def test_error_is_one_line_and_carries_the_value():
    with pytest.raises(SweepDefinitionError) as e:
        make(smoothing=1.5)
    assert "\n" not in str(e.value) and "1.5" in str(e.value)


def test_dict_round_trip_and_unknown_key():
    s = make(t_ramp_down_s=40.0, ivo_deg=10.0, evc_deg=5.0)
    d = s.to_dict()
    assert d["breakpoints_s"]["t6"] == pytest.approx(10 + 30 + 10 + 40)
    assert DualRampSweep.from_dict(d) == s
    with pytest.raises(SweepDefinitionError, match="t_rmap_s"):
        DualRampSweep.from_dict({**d, "t_rmap_s": 3})
    with pytest.raises(SweepDefinitionError, match="speed_rpm"):
        DualRampSweep.from_dict({k: v for k, v in d.items() if k != "speed_rpm"})


# --- breakpoints ------------------------------------------------------------------

def test_breakpoints_and_sweep_time():
    s = make(p_ambient_pa=101325.0)
    bp = breakpoints(s)
    assert (bp.t0, bp.t1, bp.t3, bp.t4, bp.t6, bp.t7) == (0, 10, 40, 50, 80, 90)
    assert bp.t_sweep == 2 * 10 + 10 + 2 * 30  # (9.3)
    assert target_at(s, bp.t2) == pytest.approx(101325.0, abs=1e-3)
    assert target_at(s, bp.t5) == pytest.approx(101325.0, abs=1e-3)
    assert bp.t1 < bp.t2 < bp.t3 and bp.t4 < bp.t5 < bp.t6
    # symmetric sweep: crossings mirror about the middle of the high hold
    assert bp.t2 + bp.t5 == pytest.approx(bp.t3 + bp.t4, abs=1e-6)


def test_no_ambient_crossing_gives_none():
    bp = breakpoints(make(p_min_pa=30e3, p_max_pa=90e3))
    assert bp.t2 is None and bp.t5 is None


# --- target -----------------------------------------------------------------------

def test_matches_literal_moving_average_of_shifted_signal():
    """(6.7) applied literally (np.convolve, ends padded) to (6.14) equals dual_ramp_target."""
    s = make(t_ramp_s=20.0, t_ramp_down_s=12.0, smoothing=0.6, sample_time_s=0.02)
    t, p = dual_ramp_target(s)
    raw = linear_target(s, t, shifted=True)
    out = np.empty_like(raw)
    n_up = smoothing_half_width(s.t_ramp_s, s.smoothing, s.sample_time_s)
    n_dn = smoothing_half_width(s.t_down_s, s.smoothing, s.sample_time_s)
    mid = (breakpoints(s).t3 + breakpoints(s).t4) / 2
    for n, sel in ((n_up, t <= mid), (n_dn, t > mid)):
        pad = np.pad(raw, n, mode="edge")
        ma = np.convolve(pad, np.ones(2 * n + 1) / (2 * n + 1), mode="valid")
        out[sel] = ma[sel]
    assert np.max(np.abs(out - p)) < 1e-6


def test_smoothing_half_width_eq_6_9():
    # t_smooth = 0.2 * 30 / 2 = 3 s; N = (3 / 0.01 - 1) / 2 = 149.5 -> 150 (round half up)
    assert smoothing_half_width(30.0, 0.2, 0.01) == 150
    assert smoothing_half_width(30.0, 0.0, 0.01) == 0
    assert smoothing_half_width(100.0, 1.0, 0.1) == 250  # (50 / 0.1 - 1) / 2 = 249.5
    assert smoothing_half_width(30.2, 0.2, 0.01) == 151  # (302 - 1) / 2 = 150.5
    assert smoothing_half_width(30.4, 0.2, 0.01) == 152  # 151.5
    assert smoothing_half_width(30.1, 0.2, 0.01) == 150  # 150.0


def test_unsmoothed_target_is_the_linear_schedule():
    s = make(smoothing=0.0)
    t, p = dual_ramp_target(s)
    assert np.allclose(p, linear_target(s, t), atol=1e-6)
    assert target_at(s, 25.0) == pytest.approx(30e3 + 170e3 * 15 / 30)


def test_target_at_matches_grid_and_is_scalar_for_scalar():
    s = make()
    t, p = dual_ramp_target(s)
    assert isinstance(target_at(s, 12.3), float)
    assert target_at(s, t[1234]) == pytest.approx(p[1234])
    # between grid samples the target is between its neighbours (monotone up-ramp)
    mid = target_at(s, (t[1234] + t[1235]) / 2)
    assert p[1234] <= mid <= p[1235]


sweeps_st = st.builds(
    make,
    p_min_pa=st.floats(20e3, 100e3),
    p_max_pa=st.floats(120e3, 250e3),
    t_ramp_s=st.floats(1.0, 40.0),
    t_low_s=st.floats(0.0, 5.0),
    t_high_s=st.floats(0.0, 5.0),
    smoothing=st.floats(0.0, 1.0),
    sample_time_s=st.sampled_from([0.01, 0.02, 0.05]),
)


@settings(max_examples=60, deadline=None)
@given(sweeps_st)
def test_property_within_limits_and_ramps_at_breakpoints(s):
    t, p = dual_ramp_target(s)
    assert np.all(p >= s.p_min_pa) and np.all(p <= s.p_max_pa)
    bp = breakpoints(s)
    ts = s.sample_time_s
    eps = 1e-9
    low1, ramp_up = t <= bp.t1 + eps, (t > bp.t1 + ts / 2) & (t < bp.t3 - ts / 2)
    high, ramp_dn = (t >= bp.t3 - eps) & (t <= bp.t4 + eps), (t > bp.t4 + ts / 2) & (t < bp.t6 - ts / 2)
    low2 = t >= bp.t6 - eps
    # exact up to what a time within eps of a breakpoint moves the target (< 1e-3 Pa)
    assert np.allclose(p[low1], s.p_min_pa, rtol=0, atol=1e-3)
    assert np.allclose(p[low2], s.p_min_pa, rtol=0, atol=1e-3)
    assert np.allclose(p[high], s.p_max_pa, rtol=0, atol=1e-3)
    # strictly inside the ramps the target has left the holds and moves monotonically
    assert np.all(p[ramp_up] > s.p_min_pa) and np.all(p[ramp_up] < s.p_max_pa)
    assert np.all(p[ramp_dn] > s.p_min_pa) and np.all(p[ramp_dn] < s.p_max_pa)
    assert np.all(np.diff(p[(t >= bp.t1) & (t <= bp.t3)]) >= -1e-6)
    assert np.all(np.diff(p[(t >= bp.t4) & (t <= bp.t6)]) <= 1e-6)


@settings(max_examples=40, deadline=None)
@given(sweeps_st, st.floats(0.0, 1.0))
def test_property_time_reversal_symmetric(s, u):
    """Equal ramps: p(t_c + x) == p(t_c - x) about the middle of the high hold."""
    bp = breakpoints(s)
    t_c = (bp.t3 + bp.t4) / 2
    x = np.linspace(0.0, t_c, 501) + u * s.sample_time_s  # on and off the sample grid
    assert np.allclose(target_at(s, t_c + x), target_at(s, t_c - x), atol=1e-6 * s.p_max_pa)


def test_asymmetric_sweep_is_not_symmetric_but_hits_breakpoints():
    s = make(t_ramp_down_s=60.0)
    bp = breakpoints(s)
    assert bp.t6 == pytest.approx(50 + 60)
    assert target_at(s, bp.t6) == s.p_min_pa and target_at(s, bp.t6 - 1) > s.p_min_pa
    t_c = (bp.t3 + bp.t4) / 2
    assert abs(target_at(s, t_c + 20) - target_at(s, t_c - 20)) > 1e3


# --- boost target -----------------------------------------------------------------

def test_boost_target_eq_6_22():
    p = np.array([50e3, 91325.0, 95e3, 150e3])
    out = boost_target(p, 10e3, 101325.0)
    assert np.allclose(out, [101325.0, 101325.0, 105e3, 160e3])
    assert boost_target(150e3, 10e3, 101325.0) == 160e3


# --- campaign ---------------------------------------------------------------------

def test_expand_campaign_order_and_per_speed_values():
    speeds = [3000.0, 1000.0, 2000.0]
    cams = [(0.0, 0.0), (20.0, 10.0), (40.0, 20.0)]
    sweeps = expand_campaign(speeds, cams, p_min_pa={1000: 25e3, 2000: 30e3, 3000: 35e3},
                             p_max_pa=lambda n: 1e5 + 50 * n, t_ramp_s=[30.0, 300.0, 120.0],
                             smoothing=0.2)
    assert len(sweeps) == 9
    order = [(s.ivo_deg, s.speed_rpm) for s in sweeps]
    assert order == [(0, 1000), (0, 2000), (0, 3000), (20, 3000), (20, 2000), (20, 1000),
                     (40, 1000), (40, 2000), (40, 3000)]
    by_speed = {s.speed_rpm: s for s in sweeps}
    assert by_speed[1000].t_ramp_s == 300.0 and by_speed[3000].t_ramp_s == 30.0
    assert by_speed[2000].p_min_pa == 30e3 and by_speed[2000].p_max_pa == 2e5
    # cam moves: exactly one per cam point
    moves = sum(1 for a, b in zip(sweeps, sweeps[1:]) if (a.ivo_deg, a.evc_deg) != (b.ivo_deg, b.evc_deg))
    assert moves == len(cams) - 1
    plain = expand_campaign(speeds, cams, p_min_pa=3e4, p_max_pa=2e5, t_ramp_s=30, serpentine=False)
    assert [s.speed_rpm for s in plain[3:6]] == [1000, 2000, 3000]


@pytest.mark.parametrize("kw, match", [
    (dict(p_min_pa={1000: 3e4}), "3000"),
    (dict(t_ramp_s=[30.0]), "t_ramp_s"),
    (dict(t_lwo_s=5), "t_lwo_s"),
    (dict(p_min_pa=3e5), "p_min_pa"),
])
def test_expand_campaign_errors(kw, match):
    args = dict(p_min_pa=3e4, p_max_pa=2e5, t_ramp_s=30.0)
    args.update(kw)
    with pytest.raises(SweepDefinitionError, match=match):
        expand_campaign([1000.0, 3000.0], [(0.0, 0.0)], **args)


def test_scalar_fast_path_equals_vector_path():
    s = make(t_ramp_s=30.0, t_ramp_down_s=17.0, sample_time_s=0.013, smoothing=0.7)
    t = np.concatenate([np.random.default_rng(0).uniform(-5, 100, 2000), dual_ramp_target(s)[0]])
    vec = target_at(s, t)
    sca = np.array([target_at(s, float(x)) for x in t])
    assert np.max(np.abs(vec - sca)) < 1e-6


@pytest.mark.parametrize("f", [0.0, 0.2, 0.5, 1.0])
def test_linear_part_of_the_ramp_is_1_minus_f(f):
    """(6.8): each corner is rounded over t_smooth = f t_ramp / 2, so f t_ramp of the ramp
    is curved and (1 - f) t_ramp stays linear; f = 1 leaves no linear part (Sec. 6.4.2)."""
    s = make(t_ramp_s=20.0, smoothing=f, sample_time_s=0.01)
    t, p = dual_ramp_target(s)
    bp = breakpoints(s)
    up = (t >= bp.t1) & (t <= bp.t3)
    d2 = np.abs(np.diff(p[up], 2))
    linear_s = np.count_nonzero(d2 < 1e-6) * s.sample_time_s
    assert linear_s == pytest.approx((1 - f) * s.t_ramp_s, abs=0.05)
    # and the rounding makes the corners C1: no slope jump larger than one ramp step
    slope = np.diff(p) / s.sample_time_s
    if f > 0:
        assert np.max(np.abs(np.diff(slope))) < 0.05 * np.max(np.abs(slope))
