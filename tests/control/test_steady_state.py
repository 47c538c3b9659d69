"""The thermal steady-state criterion (cellctl.control.steady_state) and `[control] settle = "steady"`."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cellctl.control.steady_state import SteadyStateCriteria, SteadyStateWindow, drift_per_min


def test_drift_per_min_is_the_least_squares_slope_with_its_error():
    t = np.arange(0.0, 20.0, 0.01)
    slope, se = drift_per_min(t, 3.0 + 0.5 * t)  # 0.5 per s = 30 per min, no noise
    assert slope == pytest.approx(30.0)
    assert se == pytest.approx(0.0, abs=1e-9)
    rng = np.random.default_rng(1)
    fits = [drift_per_min(t, rng.normal(0.0, 1.0, t.size)) for _ in range(200)]
    slopes, ses = np.array([f[0] for f in fits]), np.array([f[1] for f in fits])
    # the stated standard error is the spread of the slope over noise draws
    assert np.std(slopes) == pytest.approx(np.mean(ses), rel=0.15)
    assert all(math.isnan(x) for x in drift_per_min([0.0, 1.0], [1.0, 2.0]))


def _feed(window: SteadyStateWindow, t, q_rel, p_im_pa=40e3, t_im_k=320.0):
    for ti, qi in zip(t, q_rel):
        # q = mdot * T / p: the air flow carries the drift, p_im and T_im stand still
        window.add(ti, {"mdot_maf_kg_s": 1e-3 * qi, "p_im_pa": p_im_pa, "t_im_k": t_im_k, "speed_rpm": 1000.0})


def test_a_cooling_wall_is_not_steady_until_its_drift_is_below_the_limit():
    dt, tau = 0.01, 24.0
    crit = SteadyStateCriteria(window_s=20.0, max_charge_drift_pct_per_min=0.6)
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 240.0, dt)
    q = (1.0 - 0.10 * np.exp(-t / tau)) * (1.0 + rng.normal(0.0, 0.01, t.size))  # 10 % low, 1 % noise
    w = SteadyStateWindow(crit, dt)
    first = None
    for k in range(t.size):
        _feed(w, t[k:k + 1], q[k:k + 1])
        if k % 50 == 0 and w.steady():
            first = t[k]
            break
    assert first is not None
    # slope of 10 % e^{-t/tau}/tau per s = 0.6 %/min at t = tau ln(10 * 60 / (0.6 * tau)) ~ 88 s
    assert 70.0 < first < 110.0
    assert abs(w.last["charge_drift_pct_per_min"]) <= 0.6
    remaining_pct = 10.0 * math.exp(-first / tau)
    assert remaining_pct < 0.5  # what the wait was for


def test_noise_alone_is_steady_and_a_short_window_is_not_judged():
    dt = 0.01
    w = SteadyStateWindow(SteadyStateCriteria(window_s=20.0), dt)
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 10.0, dt)
    _feed(w, t, 1.0 + rng.normal(0.0, 0.01, t.size))
    assert not w.steady()  # half a window
    t2 = np.arange(10.0, 25.0, dt)
    _feed(w, t2, 1.0 + rng.normal(0.0, 0.01, t2.size))
    assert w.steady()
    m = w.means()
    assert m["mdot_maf_kg_s"] == pytest.approx(1e-3, rel=2e-3)
    assert m["mdot_maf_se_kg_s"] == pytest.approx(1e-5 / math.sqrt(m["n_samples"]), rel=0.1)


def test_a_missing_air_flow_is_never_steady():
    w = SteadyStateWindow(SteadyStateCriteria(window_s=1.0), 0.01)
    for k in range(200):
        w.add(k * 0.01, {"p_im_pa": 40e3, "t_im_k": 320.0})
    assert not w.steady()
