"""Thermocouple input reconstruction: the gas temperature behind a lagging sensor (5.20)-(5.24).

A thermocouple is a first-order lag whose time constant falls with mass flow
(Forney & Fralick; thesis Sec. 5.4):

    dT_m/dt = (T_g - T_m) / tau(mdot)                                      (5.20)

The mass-based observer needs the gas temperature T_g, so the lag is inverted:
offline by model inversion (5.21) on filtered data, online by an AEKF in which T_g
is the random-walk parameter (5.22)-(5.24).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sweeps.observers.aekf import aekf_step
from sweeps.observers.unknown_input import backward_difference


def thermocouple_time_constant(mdot_kg_s, tau_ref_s: float, mdot_ref_kg_s: float,
                               exponent: float = 0.5, tau_min_s: float = 1e-4,
                               tau_max_s: float | None = None) -> np.ndarray:
    """Time constant tau(mdot) of a thermocouple in a flow [s] (Sec. 5.4, after (5.20)).

    tau = tau_ref * (mdot_ref / mdot) ** exponent: convective heat transfer grows with
    mass flux, so the sensor speeds up as flow rises (exponent ~0.5 for a wire in
    cross flow). Flow is floored at 1 % of ``mdot_ref`` so a stalled flow gives a
    long but finite tau; the result is clipped to [tau_min_s, tau_max_s].
    """
    mdot = np.maximum(np.asarray(mdot_kg_s, dtype=float), 0.01 * mdot_ref_kg_s)
    tau = tau_ref_s * (mdot_ref_kg_s / mdot) ** exponent
    return np.clip(tau, tau_min_s, tau_max_s if tau_max_s is not None else np.inf)


def reconstruct_gas_temperature_offline(t_measured_k, tau_s, sample_time_s: float) -> np.ndarray:
    """Offline input reconstruction, T_g = T_m + tau * dT_m/dt, eq. (5.21).

    dT_m/dt by backward Euler (4.6). ``tau_s`` may be a scalar or an array (tau of
    the local flow). Noise in T_m is amplified by tau/Ts: filter first (Sec. 6.6).
    """
    t_m = np.asarray(t_measured_k, dtype=float)
    return t_m + np.asarray(tau_s, dtype=float) * backward_difference(t_m, sample_time_s)


def thermocouple_pole(tau_s, sample_time_s: float) -> np.ndarray:
    """Zero-order-hold discretisation of (5.20): a = exp(-Ts/tau), b = 1 - a, eq. (5.23)."""
    return np.exp(-sample_time_s / np.asarray(tau_s, dtype=float))


@njit(cache=True)
def _simulate_lag(t_gas, a):
    n = t_gas.shape[0]
    out = np.empty(n)
    out[0] = t_gas[0]
    for k in range(1, n):
        out[k] = a[k - 1] * out[k - 1] + (1.0 - a[k - 1]) * t_gas[k - 1]  # (5.22)
    return out


def simulate_thermocouple(t_gas_k, tau_s, sample_time_s: float) -> np.ndarray:
    """Sensor reading for a gas temperature history, T_m[k] = a T_m[k-1] + b T_g[k-1] (5.22)-(5.23).

    Starts settled (T_m[0] = T_g[0]). ``tau_s`` scalar or per sample.
    """
    t_gas = np.ascontiguousarray(t_gas_k, dtype=float)
    a = np.ascontiguousarray(np.broadcast_to(thermocouple_pole(tau_s, sample_time_s), t_gas.shape), dtype=float)
    return _simulate_lag(t_gas, a)


@njit(cache=True)
def _online_loop(t_m, a, q_m, q_g, r, p0_g):
    n = t_m.shape[0]
    tm_hat = np.empty(n)
    tg_hat = np.empty(n)
    x, g = t_m[0], t_m[0]
    p00, p01, p11 = 0.0, 0.0, p0_g
    tm_hat[0], tg_hat[0] = x, g
    for k in range(1, n):
        ak = a[k - 1]
        pred = ak * x + (1.0 - ak) * g  # (5.24)
        x, g, p00, p01, p11, _, _ = aekf_step(pred, g, p00, p01, p11, ak, 1.0 - ak,
                                              q_m, q_g, t_m[k], 1.0, r)
        tm_hat[k], tg_hat[k] = x, g
    return tm_hat, tg_hat


def reconstruct_gas_temperature_online(t_measured_k, tau_s, sample_time_s: float, *,
                                       q_sensor_k2: float = 0.0, q_gas_k2: float = 1e-3,
                                       r_k2: float = 0.01, p0_gas_k2: float = 1.0) -> np.ndarray:
    """Online input reconstruction by AEKF, eq. (5.22)-(5.24).

    x = [T_m, T_g]: T_m[k] = a T_m[k-1] + (1 - a) T_g[k-1], a = exp(-Ts/tau(mdot)),
    T_g a random walk with variance ``q_gas_k2`` per sample; y = T_m with variance
    ``r_k2``. Causal: usable sample by sample. Returns the estimated gas temperature.
    """
    t_m = np.ascontiguousarray(t_measured_k, dtype=float)
    a = np.ascontiguousarray(np.broadcast_to(thermocouple_pole(tau_s, sample_time_s), t_m.shape), dtype=float)
    return _online_loop(t_m, a, float(q_sensor_k2), float(q_gas_k2), float(r_k2), float(p0_gas_k2))[1]
