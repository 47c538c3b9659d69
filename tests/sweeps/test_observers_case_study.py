"""Thesis chapter 4 case study: x' = u - x(x+1), unknown theta = -(x+1) (4.24)-(4.25).

The identification model is x' = x*theta + u (4.1); the data come from (4.25), so
theta(t) = -(x(t)+1) is the truth. Input: a step and a ramp (Sec. 4.4), held
zero-order over each 1 ms sample.
"""

import numpy as np
import pytest

from sweeps.observers.aekf import aekf_case_study
from sweeps.observers.unknown_input import high_gain_uio_input, model_inversion_input

TS = 0.001
DURATION_S = 20.0
NOISE_VAR = 0.005  # Sec. 4.4.2


def case_study_input(t):
    """u = 1, step to 3 at 2 s, ramp down to 0.5 from 8 s to 16 s, hold."""
    return np.where(t < 2.0, 1.0, np.where(t < 8.0, 3.0, np.where(t < 16.0, 3.0 - 2.5 * (t - 8.0) / 8.0, 0.5)))


@pytest.fixture(scope="module")
def truth():
    t = np.arange(0.0, DURATION_S, TS)
    u = case_study_input(t)
    x = np.empty_like(t)
    x[0] = (-1.0 + np.sqrt(5.0)) / 2.0  # steady state for u = 1
    h = TS / 4
    for k in range(1, t.size):  # RK4 of (4.25), input held over the sample
        xi, uk = x[k - 1], u[k - 1]
        for _ in range(4):
            f = lambda z: uk - z * (z + 1.0)  # noqa: E731
            k1 = f(xi); k2 = f(xi + h / 2 * k1); k3 = f(xi + h / 2 * k2); k4 = f(xi + h * k3)
            xi += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[k] = xi
    return t, u, x, -(x + 1.0)  # (4.24)


def pct_error(est, ref):
    return np.abs(est - ref) / np.abs(ref) * 100.0


def test_noise_free_model_inversion_identifies_theta_within_half_percent(truth):
    t, u, x, theta = truth
    d_hat = model_inversion_input(x, u, TS, input_held=True)  # (4.4)-(4.6)
    theta_hat = d_hat / x  # (4.3)
    err = pct_error(theta_hat[1:], theta[1:])
    assert err.max() < 0.5, err.max()


def test_thesis_form_of_inversion_errs_only_at_the_step(truth):
    t, u, x, theta = truth
    err = pct_error(model_inversion_input(x, u, TS)[1:] / x[1:], theta[1:])
    assert err.max() > 5.0  # u[k] paired with the difference over [k-1, k]: wrong at the step
    assert np.sort(err)[-2] < 0.5  # ... and only there


def test_noise_free_aekf_identifies_theta_within_half_percent(truth):
    t, u, x, theta = truth
    # R = 0 (noise-free, Sec. 4.4.1), q_x = 0: the AEKF becomes a high-gain observer
    _, theta_hat, _, _ = aekf_case_study(u, x, TS, 0.0, 1e-3, 0.0, x[0], theta[0], 1.0)
    err = pct_error(theta_hat[1:], theta[1:])
    assert err.max() < 0.5, err.max()


def test_with_noise_aekf_is_markedly_more_accurate_than_uio_gain_8(truth):
    t, u, x, theta = truth
    rng = np.random.default_rng(1)
    y = x + rng.normal(0.0, np.sqrt(NOISE_VAR), x.size)
    _, theta_aekf, _, _ = aekf_case_study(u, y, TS, 0.0, 1e-5, NOISE_VAR, y[0], -(y[0] + 1.0), 1.0)
    theta_uio = high_gain_uio_input(y, u, TS, gain=8.0) / y  # (4.7)-(4.8), (4.3)
    settled = t > 1.0  # both start-up transients over
    rms = lambda e: float(np.sqrt(np.mean(e[settled[1:]] ** 2)))  # noqa: E731
    rms_aekf = rms(pct_error(theta_aekf[1:], theta[1:]))
    rms_uio = rms(pct_error(theta_uio[1:], theta[1:]))
    assert rms_aekf < 5.0, rms_aekf
    assert rms_aekf < rms_uio / 5.0, (rms_aekf, rms_uio)


def test_uio_follows_a_constant_input_without_noise():
    # d_hat' = L (d - d_hat): converges to a constant unknown input
    ts, n = 0.001, 3000
    d_true = -0.7
    x = np.cumsum(np.full(n, (d_true + 0.2) * ts))  # x' = d + u with u = 0.2
    d_hat = high_gain_uio_input(x, np.full(n, 0.2), ts, gain=8.0)
    assert abs(d_hat[-1] - d_true) < 1e-3
    assert abs(d_hat[200] - d_true) > 0.1  # but with a lag of ~1/L = 0.125 s
