"""Thermocouple model (5.20), offline (5.21) and online (5.22)-(5.24) reconstruction."""

import numpy as np
import pytest

from sweeps.filters import zero_phase_lowpass
from sweeps.observers.thermocouple import (reconstruct_gas_temperature_offline, reconstruct_gas_temperature_online,
                                           simulate_thermocouple, thermocouple_time_constant)

TS = 0.001


def gas_temperature(t):
    """A smooth gas temperature history: 300 K, rising 30 K over 4 s, falling back."""
    return 300.0 + 30.0 * np.sin(np.pi * np.clip(t - 1.0, 0, 8.0) / 8.0) ** 2


def test_time_constant_falls_with_flow_and_is_tau_ref_at_the_reference_flow():
    tau = thermocouple_time_constant(np.array([0.01, 0.05, 0.2]), 0.1, 0.05, exponent=0.5)
    assert tau[1] == pytest.approx(0.1)
    assert tau[0] > tau[1] > tau[2]
    assert tau[2] == pytest.approx(0.1 * np.sqrt(0.05 / 0.2))
    assert np.isfinite(thermocouple_time_constant(0.0, 0.1, 0.05))  # stalled flow: long, finite


def test_simulated_sensor_lags_a_ramp_by_tau_times_rate():
    t = np.arange(0, 5, TS)
    tg = 300.0 + 10.0 * t
    tm = simulate_thermocouple(tg, 0.2, TS)
    assert tg[-1] - tm[-1] == pytest.approx(10.0 * 0.2, rel=0.01)


def test_offline_reconstruction_recovers_gas_temperature_with_flow_dependent_tau():
    t = np.arange(0, 10, TS)
    tg = gas_temperature(t)
    mdot = 0.02 + 0.06 * (tg - 300.0) / 30.0  # flow and temperature rise together
    tau = thermocouple_time_constant(mdot, 0.3, 0.05)
    tm = simulate_thermocouple(tg, tau, TS)
    lag_err = np.abs(tm - tg).max()
    rec = reconstruct_gas_temperature_offline(tm, tau, TS)
    assert lag_err > 1.0
    assert np.abs(rec - tg).max() < 0.02 * lag_err


def test_offline_reconstruction_of_noisy_data_after_zero_phase_filter():
    rng = np.random.default_rng(0)
    t = np.arange(0, 10, TS)
    tg = gas_temperature(t)
    tm = simulate_thermocouple(tg, 0.3, TS) + rng.normal(0, 0.2, t.size)
    rec = reconstruct_gas_temperature_offline(zero_phase_lowpass(tm, TS, 2.0), 0.3, TS)
    inner = slice(500, -500)
    assert np.abs(rec - tg)[inner].max() < 0.25 * np.abs(tm - tg)[inner].max()


@pytest.mark.parametrize("flow_dependent", [False, True])
def test_online_aekf_reconstruction_cuts_the_lag_on_noisy_data(flow_dependent):
    rng = np.random.default_rng(1)
    t = np.arange(0, 10, TS)
    tg = gas_temperature(t)
    tau = thermocouple_time_constant(0.02 + 0.06 * (tg - 300.0) / 30.0, 0.3, 0.05) if flow_dependent else 0.3
    tm = simulate_thermocouple(tg, tau, TS) + rng.normal(0, 0.1, t.size)
    rec = reconstruct_gas_temperature_online(tm, tau, TS, q_gas_k2=1e-3, r_k2=0.01)
    inner = slice(1000, None)
    rms = lambda e: np.sqrt(np.mean(e[inner] ** 2))  # noqa: E731
    assert rms(rec - tg) < 0.5 * rms(tm - tg)
