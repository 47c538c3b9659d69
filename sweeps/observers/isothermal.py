"""Isothermal pressure-based unknown-input observer (5.2), kept for comparison.

Under the isothermal assumption dp/dt = (mdot_in - mdot_out) R T / V (3.27), so

    mdot_out = mdot_in - V / (R T) * dp/dt                                 (5.2)

It ignores the temperature change of the gas: its outflow error is
-p V / (R T^2) dT/dt (5.3), up to ~15 % in fast tip-ins. The mass-based observer
(:mod:`sweeps.observers.mass_uie`) does not have this error; this variant exists
to show the difference and for cells without usable temperature sensors.
"""

from __future__ import annotations

import numpy as np

from sweeps.observers.mass_uie import AirPathFlows, volume_mass
from sweeps.observers.unknown_input import backward_difference


def isothermal_outflow(mdot_in_kg_s, p_pa, t_k, volume_m3: float,
                       gas_constant_j_kg_k: float, sample_time_s: float) -> np.ndarray:
    """Outflow of a volume by inverting the isothermal model, eq. (5.2)."""
    dp_dt = backward_difference(p_pa, sample_time_s)
    return np.asarray(mdot_in_kg_s, dtype=float) - volume_m3 / (gas_constant_j_kg_k * np.asarray(t_k, dtype=float)) * dp_dt


def isothermal_error(p_pa, t_k, volume_m3: float, gas_constant_j_kg_k: float, sample_time_s: float) -> np.ndarray:
    """Outflow error of the isothermal observer against the mass balance, eq. (5.3).

    e_iso = -p V / (R T^2) * dT/dt  (positive when the gas cools).
    """
    t_k = np.asarray(t_k, dtype=float)
    return -np.asarray(p_pa, dtype=float) * volume_m3 / (gas_constant_j_kg_k * t_k ** 2) * backward_difference(t_k, sample_time_s)


def isothermal_uie_chain(mdot_maf_kg_s, p1_pa, t1_k, p2_pa, t2_k, p_im_pa, t_im_k,
                         volumes_m3, gas_constant_j_kg_k: float, sample_time_s: float) -> AirPathFlows:
    """The three volumes in series with the isothermal observer (5.2) in each."""
    v1, v2, v3 = volumes_m3
    r, ts = gas_constant_j_kg_k, sample_time_s
    mdot_c = isothermal_outflow(mdot_maf_kg_s, p1_pa, t1_k, v1, r, ts)
    mdot_th = isothermal_outflow(mdot_c, p2_pa, t2_k, v2, r, ts)
    mdot_cyl = isothermal_outflow(mdot_th, p_im_pa, t_im_k, v3, r, ts)
    masses = (volume_mass(p1_pa, t1_k, v1, r), volume_mass(p2_pa, t2_k, v2, r), volume_mass(p_im_pa, t_im_k, v3, r))
    return AirPathFlows(mdot_c, mdot_th, mdot_cyl, masses)
