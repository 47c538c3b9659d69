"""Offline air-path observer: unknown-input estimation with mass as the state (5.7)-(5.13).

For each lumped volume the mass follows from the ideal gas law, m_i = p_i V_i/(R T_i)
(5.8), (5.10), (5.12); its derivative by backward Euler (4.6) on filtered data; and
the outflow is the inflow minus the rate of change of mass, in series from the MAF
meter to the intake valves (5.7), (5.9), (5.11). Mass needs no thermodynamic
assumption (unlike the isothermal variant (5.2)), so with good gas temperatures it
is exact up to the lumping; this is the observer for recorded (offline) data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sweeps.observers.unknown_input import backward_difference


def volume_mass(p_pa, t_k, volume_m3: float, gas_constant_j_kg_k: float) -> np.ndarray:
    """Air mass in a lumped volume by the ideal gas law, m = p V / (R T), eq. (5.8)/(5.10)/(5.12)."""
    return np.asarray(p_pa, dtype=float) * volume_m3 / (gas_constant_j_kg_k * np.asarray(t_k, dtype=float))


def boost_volume_temperature(t2_k, t_c_out_k, hot_fraction: float) -> np.ndarray:
    """Mass-mean gas temperature of a boost volume in two zones, extending (5.10) [K].

    Between the compressor and the intercooler the charge is at compressor outlet
    temperature, downstream of the cooler at ``t2_k``: one temperature for all of V2
    (5.10) counts the hot part as dense as the cold one and overstates how much mass
    V2 stores per pascal (about 14 % on the default engine at 3000 rpm: the error the
    observer leaves on the boosted part of a single ramp). With ``hot_fraction`` f of
    V2 at ``t_c_out_k`` and the rest (the cooler core counted at its outlet
    temperature: an efficient core drops most of the temperature in its first part)
    at ``t2_k``,

        m2 = p2/R * (f V2 / T_c,out + (1 - f) V2 / T2) = p2 V2 / (R T_m),
        1/T_m = f / T_c,out + (1 - f) / T2.

    ``hot_fraction = 0`` returns ``t2_k``: the single-zone volume of the thesis.
    """
    t2 = np.asarray(t2_k, dtype=float)
    f = float(hot_fraction)
    if not 0.0 <= f < 1.0:
        raise ValueError(f"hot_fraction={hot_fraction!r} must be in [0, 1)")
    if f == 0.0:
        return t2
    return 1.0 / (f / np.asarray(t_c_out_k, dtype=float) + (1.0 - f) / t2)


def mass_balance_outflow(mdot_in_kg_s, mass_kg, sample_time_s: float) -> np.ndarray:
    """Outflow of a volume, mdot_out = mdot_in - dm/dt with backward Euler (5.4), (4.6)."""
    return np.asarray(mdot_in_kg_s, dtype=float) - backward_difference(mass_kg, sample_time_s)


def eta_v_from_cylinder_flow(mdot_cyl_kg_s, p_im_pa, t_im_k, speed_rpm,
                             displacement_m3: float, gas_constant_j_kg_k: float) -> np.ndarray:
    """Volumetric efficiency from cylinder flow, eta_v = mdot*120*R*T_im/(p_im*V_d*n), eq. (5.13).

    The same expression gives the actual (8.1), observed (8.3) and MAF-based (8.4)
    eta_v depending on which flow is passed. Four-stroke: one intake event per two
    revolutions, hence 120 = 2 * 60 s/min.
    """
    return (np.asarray(mdot_cyl_kg_s, dtype=float) * 120.0 * gas_constant_j_kg_k * np.asarray(t_im_k, dtype=float)
            / (np.asarray(p_im_pa, dtype=float) * displacement_m3 * np.asarray(speed_rpm, dtype=float)))


def cylinder_flow_speed_density(eta_v, p_im_pa, t_im_k, speed_rpm,
                                displacement_m3: float, gas_constant_j_kg_k: float) -> np.ndarray:
    """Speed-density cylinder flow, mdot_cyl = eta_v p_im V_d n / (120 R T_im), eq. (3.43)."""
    return (np.asarray(eta_v, dtype=float) * np.asarray(p_im_pa, dtype=float) * displacement_m3
            * np.asarray(speed_rpm, dtype=float) / (120.0 * gas_constant_j_kg_k * np.asarray(t_im_k, dtype=float)))


@dataclass
class AirPathFlows:
    """Observed flows along the air path [kg/s] and the masses behind them [kg]."""

    mdot_c_kg_s: np.ndarray  # compressor (intake-pipe outflow)
    mdot_th_kg_s: np.ndarray  # throttle (boost-volume outflow)
    mdot_cyl_kg_s: np.ndarray  # intake valves (manifold outflow)
    m_kg: tuple[np.ndarray, np.ndarray, np.ndarray]


def mass_uie_chain(mdot_maf_kg_s, p1_pa, t1_k, p2_pa, t2_k, p_im_pa, t_im_k,
                   volumes_m3, gas_constant_j_kg_k: float, sample_time_s: float) -> AirPathFlows:
    """The offline mass-based air-path observer, eq. (5.7)-(5.12), volumes in series.

    mdot_c   = mdot_MAF - dm1/dt      (5.7),  m1 = p1 V1 / (R T1)   (5.8)
    mdot_th  = mdot_c   - dm2/dt      (5.9),  m2 = p2 V2 / (R T2)   (5.10)
    mdot_cyl = mdot_th  - dm3/dt      (5.11), m3 = p_im V3 / (R T_im) (5.12)

    Feed it filtered signals (Sec. 6.6) and gas temperatures (thermocouple lag
    removed, Sec. 5.4): the backward difference amplifies noise.
    """
    v1, v2, v3 = volumes_m3
    m1 = volume_mass(p1_pa, t1_k, v1, gas_constant_j_kg_k)
    m2 = volume_mass(p2_pa, t2_k, v2, gas_constant_j_kg_k)
    m3 = volume_mass(p_im_pa, t_im_k, v3, gas_constant_j_kg_k)
    mdot_c = mass_balance_outflow(mdot_maf_kg_s, m1, sample_time_s)
    mdot_th = mass_balance_outflow(mdot_c, m2, sample_time_s)
    mdot_cyl = mass_balance_outflow(mdot_th, m3, sample_time_s)
    return AirPathFlows(mdot_c, mdot_th, mdot_cyl, (m1, m2, m3))
