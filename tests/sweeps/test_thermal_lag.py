"""The thermal-lag correction (sweeps.thermal_lag) recovers a wall-lag model from the
up/down difference alone, and refuses sweeps that do not show one."""

import numpy as np
import pytest

from sweeps.dra import dual_ramp_average, p_im_grid
from sweeps.thermal_lag import correction_factor, identify_thermal_lag, wall_state_lag

TS = 0.01


def _sweep(t_ramp_s=30.0, hold_s=10.0):
    """p_im [Pa] of a dual ramp 30 -> 200 kPa, and the up/down masks."""
    up = np.linspace(30e3, 200e3, int(t_ramp_s / TS))
    p = np.concatenate([np.full(int(hold_s / TS), 30e3), up, np.full(int(hold_s / TS), 200e3), up[::-1],
                        np.full(int(hold_s / TS), 30e3)])
    k = int(np.argmax(p)) + int(hold_s / TS) // 2
    is_up = np.zeros(p.size, bool)
    is_up[:k + 1] = True
    is_down = ~is_up
    is_down[k] = True
    return p, is_up, is_down


def _eta_ss(p_pa):
    return 0.6 + 0.3 * (1.0 - np.exp(-p_pa / 60e3))


def test_wall_state_starts_settled_and_lags_a_ramp_by_tau_times_its_rate():
    p = np.concatenate([np.full(100, 0.3), 0.3 + 0.01 * TS * np.arange(20000)])  # 0.01 bar/s
    x = wall_state_lag(p, TS, 5.0)
    assert x[0] == 0.0
    assert x[-1] == pytest.approx(-5.0 * 0.01, rel=2e-3)  # w trails p by tau * dp/dt


def test_a_lagging_wall_is_identified_and_removed_without_any_reference():
    p, is_up, is_down = _sweep()
    tau, a, b = 12.0, -0.05, 0.01
    x = wall_state_lag(p / 1e5, TS, tau)
    eta_ss = _eta_ss(p)
    eta = eta_ss * (1.0 + (a / (p / 1e5) + b) * x)
    grid = p_im_grid(30e3, 200e3, 5e3)
    fit = identify_thermal_lag(p, eta, is_up, is_down, TS, grid)
    assert fit.applied, fit.reason
    assert fit.tau_s == pytest.approx(tau, rel=0.15)
    assert fit.hysteresis_after_rms_pct < 0.1 * fit.hysteresis_rms_pct
    corrected = eta / correction_factor(p / 1e5, TS, fit)
    raw = dual_ramp_average(p[is_up], eta[is_up], p[is_down], eta[is_down], grid)
    fixed = dual_ramp_average(p[is_up], corrected[is_up], p[is_down], corrected[is_down], grid)
    truth = _eta_ss(grid)
    err_raw = np.nanmax(np.abs(raw.dra / truth - 1))
    err_fixed = np.nanmax(np.abs(fixed.dra / truth - 1))
    assert err_raw > 0.01  # the lag leaves > 1 % in the dual-ramp average at low p_im
    assert err_fixed < 0.15 * err_raw


def test_a_sweep_without_thermal_hysteresis_is_left_alone():
    p, is_up, is_down = _sweep()
    rng = np.random.default_rng(0)
    eta = _eta_ss(p) * (1.0 + 0.002 * rng.standard_normal(p.size))
    fit = identify_thermal_lag(p, eta, is_up, is_down, TS, p_im_grid(30e3, 200e3, 5e3))
    assert not fit.applied
    assert fit.reason


def test_too_little_data_is_a_reason_not_a_crash():
    p, is_up, is_down = _sweep()
    fit = identify_thermal_lag(p[:50], _eta_ss(p[:50]), is_up[:50], is_down[:50], TS,
                               p_im_grid(30e3, 200e3, 5e3))
    assert not fit.applied and "grid points" in fit.reason


def test_two_walls_of_different_time_constants_are_mostly_removed_by_one_lag():
    # a real engine has several lagging parts (ports 8 s, manifold 60 s): the one-lag model
    # is an approximation; it must still remove most of what DRA leaves, never add to it
    p, is_up, is_down = _sweep(t_ramp_s=30.0)
    f = 1.0 + sum((a / (p / 1e5) + b) * wall_state_lag(p / 1e5, TS, tau)
                  for tau, a, b in ((8.0, -0.03, 0.005), (60.0, -0.03, 0.005)))
    eta = _eta_ss(p) * f
    grid = p_im_grid(30e3, 200e3, 5e3)
    fit = identify_thermal_lag(p, eta, is_up, is_down, TS, grid)
    assert fit.applied, fit.reason
    corrected = eta / correction_factor(p / 1e5, TS, fit)
    truth = _eta_ss(grid)
    raw = dual_ramp_average(p[is_up], eta[is_up], p[is_down], eta[is_down], grid).dra
    fixed = dual_ramp_average(p[is_up], corrected[is_up], p[is_down], corrected[is_down], grid).dra
    assert np.nanmax(np.abs(fixed / truth - 1)) < 0.5 * np.nanmax(np.abs(raw / truth - 1))
