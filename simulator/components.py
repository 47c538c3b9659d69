"""Component laws of the air path, scalar and compiled (numba), one per function.

Each returns the flow and, where the integrator treats it implicitly, its partial
derivatives with respect to the pressures on either side (see
:mod:`simulator.integrator` for why). Pressures [Pa], temperatures [K], flows [kg/s].
"""

from __future__ import annotations

import math

from numba import njit

from simulator.layout import (
    P_C_EMAX, P_C_EMIN, P_C_EQCURV, P_C_EQOPT, P_C_EUCURV, P_C_EUOPT, P_C_HEAD, P_C_NREF,
    P_C_PREF, P_C_Q0, P_C_QREF, P_C_TREF, P_E_GAMMA, P_E_T0, P_E_TN, P_E_TP, P_EV_IVC0,
    P_EV_IVCCURV, P_EV_IVCN, P_EV_NCURV, P_EV_NPEAK, P_EV_OV, P_EV_PEAK, P_EV_TEMK,
    P_EV_TEMREF, P_EV_TIMREF, P_IDUR, P_RC, P_T_BSR, P_T_EMAX, P_T_RAD, P_TH_A0, P_TH_CD,
    P_TH_D, P_TH_LEAK, P_PW_BASE, P_PW_NEXP, P_PW_RISE, P_PW_SENS, R_AIR,
    P_PW_LEXP, P_ENR_TTHR, P_ENR_SLOPE, P_ENR_LMIN, P_ENR_COOL,
)

# Psi (3.3) has an infinite slope at pr -> 1; above PR_LIN it is replaced by its chord
# to (1, 0). This only matters for a wide-open throttle or wastegate at tiny pressure drop.
PR_LIN = 0.995


@njit(cache=True)
def psi_constants(g):
    """(pr_crit, Psi_choked, slope of the chord above PR_LIN) of :func:`psi_flow` for g."""
    pr_crit = (2.0 / (g + 1.0)) ** (g / (g - 1.0))
    choke = math.sqrt(g) * (2.0 / (g + 1.0)) ** ((g + 1.0) / (2.0 * (g - 1.0)))
    c = 2.0 * g / (g - 1.0)
    s = PR_LIN ** (1.0 / g) * math.sqrt(c * (1.0 - PR_LIN ** ((g - 1.0) / g))) / (1.0 - PR_LIN)
    return pr_crit, choke, s


@njit(cache=True)
def psi_flow(pr, g, pc):
    """Flow function Psi(pr) of a compressible restriction, (3.3)-(3.4), and dPsi/dpr.

    Subsonic: Psi = pr^(1/g) sqrt(2g/(g-1) (1 - pr^((g-1)/g))); choked below
    pr_crit = (2/(g+1))^(g/(g-1)): Psi = sqrt(g) (2/(g+1))^((g+1)/(2(g-1))).
    For pr > PR_LIN the chord to Psi(1) = 0 (linear, finite slope).
    ``pc`` = :func:`psi_constants` (g), computed once per call of the integrator.
    """
    if pr <= pc[0]:
        return pc[1], 0.0
    if pr >= PR_LIN:
        return pc[2] * (1.0 - pr), -pc[2]
    c = 2.0 * g / (g - 1.0)
    b = pr ** ((g - 1.0) / g)
    a = pr / b  # pr^(1/g), since 1/g + (g-1)/g = 1
    root = math.sqrt(c * (1.0 - b))
    val = a * root
    dval = val / (g * pr) - a * c * (g - 1.0) / g * b / pr / (2.0 * root)
    return val, dval


@njit(cache=True)
def restriction_flow(cda, pa, ta, pb, tb, g, pc):
    """Compressible restriction flow a -> b (3.2), signed, and (dq/dpa, dq/dpb).

    mdot = Cd*A * p_in / sqrt(R T_in) * Psi(p_out / p_in); reverse flow uses b as inlet.
    """
    if pa >= pb:
        k = cda / math.sqrt(R_AIR * ta)
        pr = pb / pa
        ps, dps = psi_flow(pr, g, pc)
        return k * pa * ps, k * (ps - pr * dps), k * dps
    k = cda / math.sqrt(R_AIR * tb)
    pr = pa / pb
    ps, dps = psi_flow(pr, g, pc)
    return -k * pb * ps, -k * dps, -k * (ps - pr * dps)


@njit(cache=True)
def exhaust_back_pressure(cda, p_em, t_em, p_amb, t_amb, k_bp, g, pc, p_guess):
    """Turbine outlet pressure p_es = p_amb + k_bp q|q| with q the flow through ``cda``.

    q = :func:`restriction_flow` (cda, p_em -> p_es) itself depends on p_es, so p_es is
    the root of h(p) = p - p_amb - k_bp q(p)|q(p)|, which lies between p_amb and p_em
    (h < 0 at p_amb, h > 0 at p_em, h' >= 1). Solving it within the step, rather than
    taking last step's flow, keeps a large wastegate on a restrictive exhaust from
    oscillating (the explicit update diverges once 2 k_bp |q| |dq/dp_es| > 1).
    Safeguarded Newton from ``p_guess`` (last step's p_es), bisection when it leaves the
    bracket.
    """
    if k_bp <= 0.0 or p_em == p_amb:
        return p_amb
    lo, hi = min(p_amb, p_em), max(p_amb, p_em)
    p = min(max(p_guess, lo), hi)
    tol = 1e-7 * p_amb
    for _ in range(60):
        q, _dqa, dqb = restriction_flow(cda, p_em, t_em, p, t_amb, g, pc)
        h = p - p_amb - k_bp * q * abs(q)
        if abs(h) < tol:
            return p
        if h > 0.0:
            hi = p
        else:
            lo = p
        step = h / (1.0 - 2.0 * k_bp * abs(q) * dqb)
        p_new = p - step
        if not lo < p_new < hi:
            p_new = 0.5 * (lo + hi)
        p = p_new
    return p


@njit(cache=True)
def incompressible_flow(cda, pa, ta, pb, tb, dp_lin):
    """Incompressible restriction (air filter) a -> b (3.5), signed, and dq/dpb.

    mdot = Cd*A sqrt(2 p_in (p_in - p_out) / (R T_in)); linear below dp_lin so the
    slope stays finite at zero flow.
    """
    dp = pa - pb
    p_in = pa if dp >= 0.0 else pb
    t_in = ta if dp >= 0.0 else tb
    k = cda * math.sqrt(2.0 * p_in / (R_AIR * t_in))
    adp = abs(dp)
    if adp < dp_lin:
        return k * dp / math.sqrt(dp_lin), -k / math.sqrt(dp_lin)
    q = k * math.sqrt(adp)
    dq = -0.5 * k / math.sqrt(adp)
    return (q if dp >= 0.0 else -q), dq


@njit(cache=True)
def throttle_cda(theta_deg, P):
    """Effective throttle area Cd*A(theta) [m^2], theta 0 (closed stop) .. 90 (wide open).

    Plate geometry: A = pi D^2/4 (1 - cos(alpha)/cos(alpha0)) + leak, with the plate angle
    alpha running from alpha0 (closed stop) to 90 deg.
    """
    th = min(max(theta_deg, 0.0), 90.0)
    a0 = P[P_TH_A0]
    alpha = a0 + th / 90.0 * (0.5 * math.pi - a0)
    area = 0.25 * math.pi * P[P_TH_D] ** 2 * (1.0 - math.cos(alpha) / math.cos(a0))
    return P[P_TH_CD] * (area + P[P_TH_LEAK])


@njit(cache=True)
def throttle_angle_for(cda, P):
    """Inverse of :func:`throttle_cda`: the angle [deg] giving Cd*A (clipped to 0..90)."""
    a0 = P[P_TH_A0]
    a_full = 0.25 * math.pi * P[P_TH_D] ** 2
    frac = (cda / P[P_TH_CD] - P[P_TH_LEAK]) / a_full
    c = math.cos(a0) * (1.0 - frac)
    if c >= math.cos(a0):
        return 0.0
    if c <= 0.0:
        return 90.0
    alpha = math.acos(c)
    return min(max((alpha - a0) / (0.5 * math.pi - a0) * 90.0, 0.0), 90.0)


@njit(cache=True)
def compressor_map(omega, q, p_in, t_in, P, g):
    """Compressor map regression (3.6)-(3.9): PI_c(omega, mdot), dPI/dmdot, eta_c, head.

    The integrator takes T_c,out (3.8) and the power (3.10) from the head and eta_c.

    Corrected speed u = N sqrt(T_ref/T_in) / N_ref, corrected flow qn = mdot sqrt(T_in/T_ref)
    (p_ref/p_in) / q_ref. Head  h = PI^((g-1)/g) - 1 = head (u^2 - qn|qn| / q0^2): monotonically
    falling in flow (no surge branch), shut-off head at zero flow, a pure loss at standstill.
    eta_c = eta_max - k_q (qn - q_opt u)^2 - k_u (u - u_opt)^2, clipped to [eta_min, eta_max].
    """
    th = math.sqrt(t_in / P[P_C_TREF])
    dq_dm = th * P[P_C_PREF] / p_in / P[P_C_QREF]
    u = omega * 30.0 / math.pi / th / P[P_C_NREF]
    qn = q * dq_dm
    q0 = P[P_C_Q0]
    hd = P[P_C_HEAD]
    h = hd * (u * u - qn * abs(qn) / (q0 * q0))
    dh = -2.0 * hd * abs(qn) / (q0 * q0) * dq_dm
    if h < -0.5:
        h, dh = -0.5, 0.0
    ex = g / (g - 1.0)
    pi_c = (1.0 + h) ** ex
    dpi = ex * pi_c / (1.0 + h) * dh
    eta = P[P_C_EMAX] - P[P_C_EQCURV] * (qn - P[P_C_EQOPT] * u) ** 2 \
        - P[P_C_EUCURV] * (u - P[P_C_EUOPT]) ** 2
    eta = min(max(eta, P[P_C_EMIN]), P[P_C_EMAX])
    return pi_c, dpi, eta, h


@njit(cache=True)
def turbine_efficiency(omega, p_em, t_em, p_es, P):
    """Turbine efficiency (3.14), here from the blade speed ratio BSR = omega r / c_s.

    c_s = sqrt(2 cp T_em (1 - (p_es/p_em)^((g-1)/g))); eta_t = eta_max (1 - ((BSR-opt)/opt)^2).
    Returns (eta_t, the expansion term 1 - pr^((g-1)/g) of (3.13) and (3.15)).

    The expansion term is computed as -expm1(k log(pr)) so it stays accurate (and > 0)
    for pr a rounding step below 1, where 1 - pr^k would round to 0. The parabola in BSR
    is zero from BSR = 2 opt upwards, i.e. whenever opt c_s <= omega r / 2; the BSR is only
    formed when that test fails, so its divisor opt c_s is positive. With omega > 0, eta_t
    therefore falls to 0 before pr reaches 1 and the power (3.15) is continuous through
    pr = 1 (no flow, no work, for pr >= 1).
    """
    g = P[P_E_GAMMA]
    if not p_em > p_es:
        return 0.0, 0.0
    cp = g * R_AIR / (g - 1.0)
    ex = -math.expm1((g - 1.0) / g * math.log(p_es / p_em))
    cs = math.sqrt(2.0 * cp * t_em * max(ex, 0.0))
    blade = max(omega, 0.0) * P[P_T_RAD]
    opt_cs = P[P_T_BSR] * cs
    if opt_cs <= 0.5 * blade:
        return 0.0, ex
    x = blade / opt_cs  # BSR / BSR_opt, in [0, 2)
    eta = P[P_T_EMAX] * x * (2.0 - x)  # = eta_max (1 - (x - 1)^2)
    return min(max(eta, 0.0), P[P_T_EMAX]), ex


@njit(cache=True)
def exhaust_gas_temperature(speed_rpm, p_im_pa, P):
    """Cylinder-out exhaust gas temperature [K]: regression in speed and load."""
    return P[P_E_T0] + P[P_E_TN] * speed_rpm / 1000.0 + P[P_E_TP] * p_im_pa / 1e5


@njit(cache=True)
def eta_v_true(speed_rpm, p_im, t_im, p_em, t_em, ivo_deg, evc_deg, P, g):
    """The engine's "true" (quasi-steady) volumetric efficiency, referred to p_im and T_im.

    eta_v = E_n * F_p * F_T * F_Tim with
    * E_n  = peak - c_n ((n - n_peak)/1000)^2 - c_ivc ((IVC - IVC_opt(n))/10)^2: tuning
      and inlet closing; IVC after BDC = duration - IVO - 180, IVC_opt = ivc0 + ivcn n/1000;
    * F_p  = (r_c - k_ov (p_em/p_im)^(1/g)) / (r_c - k_ov), k_ov = 1 + c_ov * overlap/10:
      residual gas and backflow grow with the exhaust-to-intake pressure ratio and with
      valve overlap (IVO + EVC);
    * F_T  = 1 - c_T x_r (T_em - T_em,ref)/T_em,ref with x_r = (p_em/p_im)^(1/g)/r_c: hot
      residual gas heats the charge;
    * F_Tim = sqrt(T_im / T_im,ref), the temperature dependence of correction (6.1).
    """
    rc = P[P_RC]
    ivc = P[P_IDUR] - ivo_deg - 180.0
    ivc_opt = P[P_EV_IVC0] + P[P_EV_IVCN] * speed_rpm / 1000.0
    e_n = P[P_EV_PEAK] - P[P_EV_NCURV] * ((speed_rpm - P[P_EV_NPEAK]) / 1000.0) ** 2 \
        - P[P_EV_IVCCURV] * ((ivc - ivc_opt) / 10.0) ** 2
    overlap = max(ivo_deg + evc_deg, 0.0)
    k_ov = 1.0 + P[P_EV_OV] * overlap / 10.0
    rr = (p_em / p_im) ** (1.0 / g)
    f_p = (rc - k_ov * rr) / (rc - k_ov)
    f_t = 1.0 - P[P_EV_TEMK] * rr / rc * (t_em - P[P_EV_TEMREF]) / P[P_EV_TEMREF]
    f_tim = math.sqrt(t_im / P[P_EV_TIMREF])
    return min(max(e_n * f_p * f_t * f_tim, 0.05), 1.3)


@njit(cache=True)
def port_wall_settled_k(p_im_pa, P):
    """Settled port/cylinder wall temperature [K]: base + rise per bar of p_im."""
    return P[P_PW_BASE] + P[P_PW_RISE] * p_im_pa / 1e5


@njit(cache=True)
def port_heating_factor(t_port_k, speed_rpm, p_im_pa, P):
    """Charge heating by the port walls: eta_v factor
    1 - s (1000/n)^k (1e5/p_im)^l (T_w - T_base)/100.

    Heating per kg of charge grows with the residence time, hence (1000/n)^k, and with a
    smaller charge, hence (1 bar/p_im)^l (l = 0 in the ideal profile). The wall
    temperature is a state that lags the load (tau ``port_wall_tau_s``), so during a
    ramp eta_v differs from the settled value; at steady state T_w is settled.
    """
    scale = (1000.0 / max(speed_rpm, 100.0)) ** P[P_PW_NEXP]
    if P[P_PW_LEXP] > 0.0:
        scale *= (1e5 / max(p_im_pa, 5e3)) ** P[P_PW_LEXP]
    return max(1.0 - P[P_PW_SENS] * scale * (t_port_k - P[P_PW_BASE]) / 100.0, 0.5)


@njit(cache=True)
def enrichment_lambda(t_model_k, P):
    """Lambda of the ECU's component protection: 1 below the threshold of its modelled
    exhaust temperature, then falling linearly per K above it, down to the richest."""
    over = t_model_k - P[P_ENR_TTHR]
    if over <= 0.0:
        return 1.0
    return max(1.0 - P[P_ENR_SLOPE] * over, P[P_ENR_LMIN])


@njit(cache=True)
def charge_cooling_factor(lam, P):
    """GDI charge cooling by the extra fuel of an enriched mixture: eta_v factor
    1 + c (1/lambda - 1) (the evaporating fuel cools, so densifies, the trapped charge)."""
    return 1.0 + P[P_ENR_COOL] * (1.0 / lam - 1.0)


@njit(cache=True)
def compressor_outlet(t_in, head, eta_c, mdot, g):
    """Compressor outlet temperature (3.8) and power (3.10) from the head PI^((g-1)/g) - 1.

    T_out = T_in (1 + head / eta_c); P_c = mdot cp T_in head / eta_c (no work for head <= 0
    or reverse flow).
    """
    h = max(head, 0.0)
    cp = g * R_AIR / (g - 1.0)
    return t_in * (1.0 + h / eta_c), max(mdot, 0.0) * cp * t_in * h / eta_c


@njit(cache=True)
def turbine_power(mdot_t, t_em, eta_t, expansion, g):
    """Turbine power (3.15): P_t = mdot_t cp eta_t T_em (1 - (p_es/p_em)^((g-1)/g))."""
    cp = g * R_AIR / (g - 1.0)
    return max(mdot_t, 0.0) * cp * eta_t * t_em * expansion


@njit(cache=True)
def shaft_acceleration(p_turbine, p_compressor, omega, inertia, k_friction, omega_floor):
    """Turbo shaft (3.16)-(3.17): d(omega)/dt = ((P_t - P_c)/omega - k_fr omega) / J.

    Below ``omega_floor`` the power balance is divided by the floor (finite torque at stall).
    """
    return ((p_turbine - p_compressor) / max(omega, omega_floor) - k_friction * omega) / inertia


@njit(cache=True)
def speed_density_flow(eta_v, mass_kg, volume_m3, displacement_m3, speed_rpm):
    """Cylinder air flow (3.43), mdot = eta_v p V_d n / (120 R T), with p/(R T) = m/V."""
    return eta_v * mass_kg / volume_m3 * displacement_m3 * speed_rpm / 120.0
