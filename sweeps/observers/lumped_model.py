"""A synthetic dual-ramp recording built from the observers' own lumped model.

The trajectory of the manifold pressure is prescribed (a smooth dual ramp), the
boost and intake-pipe pressures and the gas temperatures follow algebraically,
eta_v is a known function of p_im, and the flows are derived backwards through the
exact mass balances (3.18) of the three volumes:

    mdot_cyl = eta_v p_im V_d n / (120 R T_im)   (3.43)
    mdot_th  = mdot_cyl + dm3/dt,  mdot_c = mdot_th + dm2/dt,  mdot_MAF = mdot_c + dm1/dt

so an observer fed this recording must give back eta_v. Thermocouple lag (5.20) and
sensor noise can be switched on. This is a test and benchmark fixture with no gas
dynamics; :mod:`simulator` is the realistic engine.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from sweeps import schema
from sweeps.observers.mass_uie import cylinder_flow_speed_density, volume_mass
from sweeps.observers.thermocouple import simulate_thermocouple, thermocouple_time_constant

GAS_CONSTANT = 287.05
DEFAULT_VOLUMES = (4.0e-3, 6.0e-3, 1.25e-3)  # intake pipe, boost (method.md Sec. 2), manifold
DEFAULT_DISPLACEMENT = 0.998e-3


def reference_eta_v(p_im_pa) -> np.ndarray:
    """The synthetic engine's eta_v(p_im): smooth, rising then flattening, ~0.8-0.95."""
    x = np.asarray(p_im_pa, dtype=float) / 1e5
    return 0.78 + 0.12 * x - 0.03 * x * x


def smooth_dual_ramp(t_s, t_low_s, t_ramp_s, t_high_s, p_min_pa, p_max_pa, t_corner_s) -> np.ndarray:
    """p_im(t): hold, ramp up, hold, ramp down, hold, corners rounded over t_corner_s.

    A linear piecewise profile convolved with a box of width ``t_corner_s`` (the same
    idea as the moving average (6.7)), computed in closed form via the integral of
    the piecewise-linear profile.
    """
    t = np.asarray(t_s, dtype=float)
    t1 = t_low_s
    t3 = t1 + t_ramp_s
    t4 = t3 + t_high_s
    t6 = t4 + t_ramp_s
    slope = (p_max_pa - p_min_pa) / t_ramp_s

    def integral(x):  # integral of (p(x) - p_min) dx of the piecewise-linear profile
        up = np.clip(x - t1, 0, t_ramp_s)
        hi = np.clip(x - t3, 0, t_high_s)
        dn = np.clip(x - t4, 0, t_ramp_s)
        lo = np.clip(x - t6, 0, None)
        return (0.5 * slope * up ** 2 + (p_max_pa - p_min_pa) * hi
                + (p_max_pa - p_min_pa) * dn - 0.5 * slope * dn ** 2 + 0.0 * lo)

    if t_corner_s <= 0:
        return p_min_pa + np.gradient(integral(t), t)
    h = 0.5 * t_corner_s
    return p_min_pa + (integral(t + h) - integral(t - h)) / t_corner_s


def _softplus(x, width):
    return width * np.logaddexp(0.0, x / width)


def lumped_sweep_recording(*, speed_rpm: float = 3000.0, t_ramp_s: float = 30.0, t_low_s: float = 5.0,
                           t_high_s: float = 5.0, p_min_pa: float = 35e3, p_max_pa: float = 200e3,
                           sample_rate_hz: float = 1000.0, t_corner_s: float = 3.0,
                           volumes_m3=DEFAULT_VOLUMES, displacement_m3: float = DEFAULT_DISPLACEMENT,
                           p_amb_pa: float = 100e3, dp_th_pa: float = 10e3,
                           thermocouple_tau_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
                           thermocouple_mdot_ref_kg_s: float = 0.05, noise: dict | None = None,
                           steady_p_im_pa: float | None = None, duration_s: float | None = None,
                           seed: int = 0) -> pd.DataFrame:
    """A recording DataFrame (schema channels, ``attrs["metadata"]``) from the lumped model.

    Parameters
    ----------
    thermocouple_tau_s : (tau1, tau2, tau_im) at ``thermocouple_mdot_ref_kg_s``
        0 = ideal sensor. tau(mdot) follows :func:`thermocouple_time_constant`.
    noise : dict channel -> standard deviation, optional
        White Gaussian sensor noise added to the named channels.
    steady_p_im_pa : float, optional
        Hold p_im constant at this value for ``duration_s`` (steady-state data for
        covariance tuning) instead of the sweep.
    """
    ts = 1.0 / sample_rate_hz
    if steady_p_im_pa is None:
        total = 2 * t_low_s + t_high_s + 2 * t_ramp_s
    else:
        total = duration_s if duration_s is not None else 10.0
    t = np.arange(int(round(total * sample_rate_hz))) * ts
    if steady_p_im_pa is None:
        p3 = smooth_dual_ramp(t, t_low_s, t_ramp_s, t_high_s, p_min_pa, p_max_pa, t_corner_s)
    else:
        p3 = np.full_like(t, steady_p_im_pa)
    v1, v2, v3 = volumes_m3
    r = GAS_CONSTANT
    n = np.full_like(t, speed_rpm)
    # boost pressure: throttle reserve above ambient, ~ambient minus a small loss below
    p2 = p_amb_pa - 2e3 + _softplus(p3 + dp_th_pa - (p_amb_pa - 2e3), 3e3)
    # gas temperatures: compression heats the boost air, the intercooler takes most of it back
    t1g = np.full_like(t, 298.0)
    t2g = 300.0 + 25.0 * np.maximum(p2 / p_amb_pa - 1.0, 0.0)
    t3g = t2g + 2.0 + 3.0 * (1.0 - p3 / p2)  # throttling and port heat pick-up
    eta = reference_eta_v(p3)
    mdot_cyl = cylinder_flow_speed_density(eta, p3, t3g, n, displacement_m3, r)
    # intake pipe: air-filter drop ~ mdot^2, iterate once on the (small) flow change
    p1 = p_amb_pa - 2.0e5 * mdot_cyl ** 2
    m1, m2, m3 = volume_mass(p1, t1g, v1, r), volume_mass(p2, t2g, v2, r), volume_mass(p3, t3g, v3, r)
    mdot_th = mdot_cyl + np.gradient(m3, ts)
    mdot_c = mdot_th + np.gradient(m2, ts)
    mdot_maf = mdot_c + np.gradient(m1, ts)
    tau_law = lambda tau: thermocouple_time_constant(mdot_maf, tau, thermocouple_mdot_ref_kg_s)  # noqa: E731
    t_meas = [simulate_thermocouple(tg, tau_law(tau), ts) if tau > 0 else tg.copy()
              for tg, tau in zip((t1g, t2g, t3g), thermocouple_tau_s)]
    df = pd.DataFrame({
        schema.TIME: t, "speed_rpm": n, "mdot_maf_kg_s": mdot_maf, "p_amb_pa": np.full_like(t, p_amb_pa),
        "t_amb_k": np.full_like(t, 298.0), "p1_pa": p1, "t1_k": t_meas[0], "p2_pa": p2, "t2_k": t_meas[1],
        "p_im_pa": p3, "t_im_k": t_meas[2], "ivo_deg": np.full_like(t, 10.0), "evc_deg": np.full_like(t, 5.0),
        "p_im_target_pa": p3,
        "true_mdot_c_kg_s": mdot_c, "true_mdot_th_kg_s": mdot_th, "true_mdot_cyl_kg_s": mdot_cyl,
        "true_eta_v": eta, "true_m1_kg": m1, "true_m2_kg": m2, "true_m3_kg": m3,
        "true_p_im_pa": p3, "true_t_im_k": t3g, "true_t1_k": t1g, "true_t2_k": t2g,
    })
    if noise:
        rng = np.random.default_rng(seed)
        for name, sd in noise.items():
            df[name] = df[name] + rng.normal(0.0, sd, len(df))
    df.attrs["metadata"] = {
        "schema_version": schema.SCHEMA_VERSION, "producer": "sweeps.observers.lumped_model",
        "engine_name": "lumped synthetic", "displacement_m3": displacement_m3,
        "volumes_m3": list(volumes_m3), "gas_constant_j_kg_k": r, "sample_rate_hz": sample_rate_hz,
        "sweep": {"speed_rpm": speed_rpm, "ivo_deg": 10.0, "evc_deg": 5.0, "p_min_pa": p_min_pa,
                  "p_max_pa": p_max_pa, "t_ramp_s": t_ramp_s, "t_low_s": t_low_s, "t_high_s": t_high_s},
    }
    return df
