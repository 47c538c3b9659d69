"""The compiled fixed-step integrator of the whole engine (numba, one call per advance).

Scheme, per internal step dt (the engine file's ``numerics.dt_s``):

1. actuator dynamics: first-order lag plus rate limit (throttle, wastegate, dyno, cams);
2. flows: inertial links (current momentum), cylinders by speed-density (3.43) with
   the true eta_v, exhaust inflow, and the three stiff restrictions (air filter,
   throttle, turbine + wastegate) **linearly implicit**: the flow q solves
   q = f + dq/dpa*dpa + dq/dpb*dpb with dp = dt*(rate of the other flows -/+ k*q), which
   is exact for a linear restriction and removes the step limit of the near-unity
   pressure ratio of a wide-open throttle;
3. cells: mass (3.18) and E = m*T from the energy balance (3.22)-(3.24),
   dE/dt = g*(sum_in q T_in - sum_out q T) + Qdot/cv, Qdot = hA(mdot) (T_w - T), forward Euler;
4. inertial links with the NEW pressures (symplectic Euler, stable for the acoustic
   modes), friction and the compressor's falling characteristic implicit;
5. turbo shaft (3.16)-(3.17), exhaust wall temperature, dp_im/dt filter, sensor dynamics.

The ``cell`` profile (:class:`simulator.engine_file.CellRealism`) adds slow thermal states
(intercooler core + coolant loop, catalyst + turbine housing; the port and exhaust walls
get real heat capacities), the ECU's component-protection enrichment driven by its
lagging exhaust-temperature model, and the dyno's speed ripple; under ``ideal`` their
switches in ``P`` are 0 and the kernel is the thesis's simulation.

``mode`` 1 ("settle") adds the steady-state solver's controllers and makes every slow
thermal state algebraic (its settled value), so a steady point settles in a few
simulated seconds and is an equilibrium of the dynamic model.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from simulator.components import (
    charge_cooling_factor, enrichment_lambda,
    compressor_map, compressor_outlet, eta_v_true, exhaust_back_pressure, exhaust_gas_temperature, incompressible_flow, port_heating_factor,
    port_wall_settled_k, psi_constants, psi_flow, restriction_flow, shaft_acceleration,
    speed_density_flow, turbine_power, throttle_angle_for, throttle_cda, turbine_efficiency,
)
from simulator.layout import (
    C_HA, C_TW, C_V, GAMMA_AIR, L_A, L_AOL, L_B, L_LOSS, P_AFR, P_CAM_RATE, P_CAM_TAU, P_DT,
    P_DY_RATE, P_DY_TAU, P_E_CW, P_E_GAMMA, P_E_HA, P_E_HLOSS, P_E_KBP, P_E_QREF, P_EV_LEAD,
    P_EV_TRANS, P_E_LAG, P_PW_ON, P_PW_TAU, S_TW_PORT, P_FILT_CDA, P_FILT_LIN, P_HT_EXP,
    P_HT_FLOOR, P_HT_QREF, P_J, P_KFR,
    P_MAF_TAU, P_PAMB, P_T_CDA, P_TAMB, P_TC1_TAU, P_TC2_TAU, P_TC_EXP, P_TC_QREF,
    P_TCCO_TAU, P_TCEM_TAU, P_TCIM_TAU, P_TH_RATE, P_TH_TAU, P_VD, P_WFLOOR, P_WG_AMAX,
    P_WG_RATE, P_WG_TAU, R_AIR, S_D_EVC, S_D_IVO, S_D_N, S_D_TH, S_D_WG, S_DPDT, S_ETAV,
    S_EVC, S_IVO, S_MAF_F, S_N, S_OMEGA, S_P_C, S_P_ES, S_P_T, S_PI_C, S_Q_AIR, S_Q_CYL,
    S_Q_T, S_Q_TH, S_Q_WG, S_STEPS, S_STUCK_CAM, S_STUCK_N, S_STUCK_TH, S_STUCK_WG,
    S_T_COUT, S_TC1, S_TC2, S_TCCO, S_TCEM, S_TCIM, S_TH, S_TW_EM, S_WG,
    S_WG_FORCED_CLOSED, Y_C1, Y_C2, Y_EM, Y_IM, Y_IR, Y_LCOMP, Y_NC, Y_NL, Y_OFF_E, Y_OFF_Q,
    Y_OFF_S, Y_P2, Y_T2,
    P_CAT_C, P_CAT_HA, P_CAT_LOSS, P_CAT_ON, P_CAT_TREF, P_DYN_VAR, P_ENR_ON, P_ENR_TAU,
    P_ENR_TDROP, P_ICL_C, P_ICL_ON, P_ICL_UA, P_IMW_FOLLOW, P_PW_BASE, P_PW_TEXP, S_LAMBDA, S_N_OSC,
    S_T_CAT, S_T_ECU_EM, S_T_ICL, Y_COOL,
)

REFRESH = 10  # steps between refreshes of the slow coefficients in ``wk``

# steady-state controller slots of the ``ctl`` array
K_MODE, K_PIM, K_P2, K_ITH, K_IWG, K_KP, K_KI = 0, 1, 2, 3, 4, 5, 6
N_CTL = 7


@njit(cache=True)
def _lag_rate(pos, demand, tau, rate, dt):
    """First-order lag toward the demand, limited to ``rate`` per second."""
    step = (demand - pos) * min(dt / tau, 1.0)
    lim = rate * dt
    return pos + min(max(step, -lim), lim)


@njit(cache=True)
def _tc_tau(tau_ref, q, P):
    """Thermocouple time constant, tau = tau_ref (q_ref/|q|)^exp (flow-dependent lag)."""
    qref = P[P_TC_QREF]
    return tau_ref * (qref / max(abs(q), 0.02 * qref)) ** P[P_TC_EXP]


@njit(cache=True)
def _tc_update(t_meas, t_gas, tau, dt):
    """Thermocouple (5.20): dT_m/dt = (T_g - T_m)/tau, backward Euler."""
    return t_meas + (t_gas - t_meas) * dt / (tau + dt)


@njit(cache=True)
def advance_steps(x, P, cells, links, lay, n_steps, ctl, wk):
    """Integrate ``n_steps`` internal steps in place (see the module docstring).

    ``wk`` (n_cells + 8) holds the slowly varying coefficients (flow-dependent heat
    transfer and thermocouple time constants), refreshed every ``REFRESH`` global steps
    because their powers dominate the cost of a step; wk[-1] < 0 forces a refresh.
    """
    nc, nl = lay[Y_NC], lay[Y_NL]
    oe, oq, os_ = lay[Y_OFF_E], lay[Y_OFF_Q], lay[Y_OFF_S]
    c1, c2, ip2, im, iem, it2 = lay[Y_C1], lay[Y_C2], lay[Y_P2], lay[Y_IM], lay[Y_EM], lay[Y_T2]
    lcomp = lay[Y_LCOMP]
    ir = lay[Y_IR]
    dt = P[P_DT]
    g = GAMMA_AIR
    ge = P[P_E_GAMMA]
    cv = R_AIR / (g - 1.0)
    cv_e = R_AIR / (ge - 1.0)
    p_amb, t_amb = P[P_PAMB], P[P_TAMB]
    p = np.empty(nc)
    T = np.empty(nc)
    dm = np.empty(nc)
    dE = np.empty(nc)
    thru = np.empty(nc)
    settle = ctl[K_MODE] > 0.5
    pca = psi_constants(g)
    pce = psi_constants(ge)
    for _ in range(n_steps):
        refresh = wk[nc + 7] < 0.0 or (int(x[os_ + S_STEPS]) % REFRESH) == 0
        # ---- 1. actuators --------------------------------------------------------------
        if x[os_ + S_STUCK_TH] < 0.5:
            if settle:
                x[os_ + S_TH] = x[os_ + S_D_TH]
            else:
                x[os_ + S_TH] = _lag_rate(x[os_ + S_TH], x[os_ + S_D_TH], P[P_TH_TAU], P[P_TH_RATE], dt)
        if x[os_ + S_WG_FORCED_CLOSED] > 0.5:
            x[os_ + S_WG] = 0.0
        elif x[os_ + S_STUCK_WG] < 0.5:
            if settle:
                x[os_ + S_WG] = x[os_ + S_D_WG]
            else:
                x[os_ + S_WG] = _lag_rate(x[os_ + S_WG], x[os_ + S_D_WG], P[P_WG_TAU], P[P_WG_RATE], dt)
        if settle:
            x[os_ + S_N] = x[os_ + S_D_N]
            x[os_ + S_IVO] = x[os_ + S_D_IVO]
            x[os_ + S_EVC] = x[os_ + S_D_EVC]
        elif x[os_ + S_STUCK_N] < 0.5:
            x[os_ + S_N] = _lag_rate(x[os_ + S_N], x[os_ + S_D_N], P[P_DY_TAU], P[P_DY_RATE], dt)
        if not settle and x[os_ + S_STUCK_CAM] < 0.5:
            x[os_ + S_IVO] = _lag_rate(x[os_ + S_IVO], x[os_ + S_D_IVO], P[P_CAM_TAU], P[P_CAM_RATE], dt)
            x[os_ + S_EVC] = _lag_rate(x[os_ + S_EVC], x[os_ + S_D_EVC], P[P_CAM_TAU], P[P_CAM_RATE], dt)
        n = x[os_ + S_N]
        if P[P_DYN_VAR] > 0.0 and not settle:
            # the dyno's speed control ripple, larger at low speed (two incommensurate tones)
            t_now = x[os_ + S_STEPS] * dt
            x[os_ + S_N_OSC] = P[P_DYN_VAR] * 1000.0 / max(n, 300.0) * (
                0.8 * math.sin(2.0 * math.pi * 0.7 * t_now) + 0.6 * math.sin(2.0 * math.pi * 2.3 * t_now + 1.0))
            n += x[os_ + S_N_OSC]
        else:
            x[os_ + S_N_OSC] = 0.0
        omega = x[os_ + S_OMEGA]

        # ---- 2. flows ------------------------------------------------------------------
        for i in range(nc):
            T[i] = x[oe + i] / x[i]
            p[i] = R_AIR * x[oe + i] / cells[i, C_V]
            dm[i] = 0.0
            dE[i] = 0.0
            thru[i] = 0.0
        q_c = x[oq + lcomp]
        pi_c, dpi_c, eta_c, head = compressor_map(omega, q_c, p[c1], T[c1], P, g)
        t_cout, p_comp = compressor_outlet(T[c1], head, eta_c, q_c, g)
        if q_c <= 0.0:
            t_cout = T[c2]  # surge / backflow: the outlet holds boost gas, no work is done
        for l in range(nl):
            a = int(links[l, L_A])
            b = int(links[l, L_B])
            q = x[oq + l]
            tup = T[a] if q >= 0.0 else T[b]
            # the compressor adds its work: the gas leaves cell a at T_a, enters b at T_c,out
            tin = t_cout if (l == lcomp and q >= 0.0) else tup
            dm[a] -= q
            dm[b] += q
            dE[a] -= g * q * tup
            dE[b] += g * q * tin
            thru[a] += abs(q)
            thru[b] += abs(q)
        # cylinders (3.43), drawing from the runners; eta_v is then referred to the
        # plenum state p_im, T_im that the sensors (and the map) use
        p_im, t_im = p[im], T[im]
        p_run, t_run = p[ir], T[ir]
        ev = eta_v_true(n, p_run, t_run, p[iem], T[iem], x[os_ + S_IVO], x[os_ + S_EVC], P, g)
        if P[P_EV_TRANS] > 0.5:
            ev *= 1.0 + P[P_EV_LEAD] * 120.0 / max(n, 100.0) * x[os_ + S_DPDT] / p_im
        if P[P_PW_ON] > 0.5:
            tpw_ss = port_wall_settled_k(p_im, P)
            tpw = tpw_ss if settle else x[os_ + S_TW_PORT]
            ev *= port_heating_factor(tpw, n, p_im, P)
            tau_pw = P[P_PW_TAU]
            if P[P_PW_TEXP] > 0.0:
                tau_pw *= (3000.0 / max(n, 300.0)) ** P[P_PW_TEXP]
            x[os_ + S_TW_PORT] = tpw + (tpw_ss - tpw) * min(dt / tau_pw, 1.0)
        t_exh = exhaust_gas_temperature(n, p_im, P)
        lam = 1.0
        if P[P_ENR_ON] > 0.5:
            # the ECU protects the turbine from its own lagging model of T_exhaust
            t_mod = t_exh if settle else x[os_ + S_T_ECU_EM] + (t_exh - x[os_ + S_T_ECU_EM]) * dt / P[P_ENR_TAU]
            x[os_ + S_T_ECU_EM] = t_mod
            lam = enrichment_lambda(t_mod, P)
            ev *= charge_cooling_factor(lam, P)
            t_exh -= P[P_ENR_TDROP] * (1.0 / lam - 1.0)
        x[os_ + S_LAMBDA] = lam
        q_cyl = speed_density_flow(ev, x[ir], cells[ir, C_V], P[P_VD], n)
        ev = q_cyl * 120.0 * R_AIR * t_im / (p_im * P[P_VD] * max(n, 1e-6))
        dm[ir] -= q_cyl
        dE[ir] -= g * q_cyl * t_run
        thru[ir] += q_cyl
        q_exin = q_cyl * (1.0 + 1.0 / (P[P_AFR] * lam))
        dm[iem] += q_exin
        dE[iem] += ge * q_exin * t_exh

        # wall heat transfer (3.24), the intercooler one of these cells; before the implicit
        # restrictions so that their 'other flows' terms are complete (exact steady state)
        if refresh:
            q_out_prev = x[os_ + S_Q_T] + x[os_ + S_Q_WG]
            thru[0] += abs(x[os_ + S_Q_AIR])
            thru[ip2] += abs(x[os_ + S_Q_TH])
            thru[im] += abs(x[os_ + S_Q_TH])
            qref = P[P_HT_QREF]
            for i in range(nc - 1):
                wk[i] = cells[i, C_HA] * max(0.5 * thru[i] / qref, P[P_HT_FLOOR]) ** P[P_HT_EXP]
            wk[nc] = P[P_E_HA] * max(abs(q_out_prev) / P[P_E_QREF], 0.05) ** 0.8
            wk[nc + 1] = _tc_tau(P[P_TC1_TAU], q_c, P)
            wk[nc + 2] = _tc_tau(P[P_TCCO_TAU], q_c, P)
            wk[nc + 3] = _tc_tau(P[P_TC2_TAU], x[os_ + S_Q_TH], P)
            wk[nc + 4] = _tc_tau(P[P_TCIM_TAU], q_cyl, P)
            wk[nc + 5] = _tc_tau(P[P_TCEM_TAU], q_out_prev, P)
            wk[nc + 7] = 1.0
        icool = lay[Y_COOL]
        q_to_loop = 0.0
        for i in range(nc - 1):
            if wk[i] > 0.0:
                t_wall = cells[i, C_TW]
                if i == ir and ir != im and P[P_PW_ON] > 0.5:
                    t_wall = x[os_ + S_TW_PORT]  # runners and ports: the lagging port wall
                elif i == im and P[P_IMW_FOLLOW] > 0.0:
                    # the manifold wall is bolted to the head: it follows the port wall
                    t_wall += P[P_IMW_FOLLOW] * (x[os_ + S_TW_PORT] - P[P_PW_BASE])
                elif i == icool and P[P_ICL_ON] > 0.5:
                    t_wall = x[os_ + S_T_ICL]  # the core and its coolant loop warm up
                    q_to_loop = wk[i] * (T[i] - t_wall)
                dE[i] += wk[i] * (t_wall - T[i]) / cv
        if P[P_ICL_ON] > 0.5:
            # C dT/dt = heat from the charge air - conditioning UA (T - T_supply)
            t_sup = cells[icool, C_TW]
            if settle:
                x[os_ + S_T_ICL] = (wk[icool] * T[icool] + P[P_ICL_UA] * t_sup) / (wk[icool] + P[P_ICL_UA])
            else:
                x[os_ + S_T_ICL] += dt * (q_to_loop - P[P_ICL_UA] * (x[os_ + S_T_ICL] - t_sup)) / P[P_ICL_C]
        hae = wk[nc]
        tw = x[os_ + S_TW_EM]
        t_em = T[iem]
        if settle or P[P_E_LAG] < 0.5:
            tw = (hae * t_em + P[P_E_HLOSS] * t_amb) / (hae + P[P_E_HLOSS])
        q_wall = hae * (tw - t_em)
        dE[iem] += q_wall / cv_e
        tw += dt * (-q_wall - P[P_E_HLOSS] * (tw - t_amb)) / P[P_E_CW]
        x[os_ + S_TW_EM] = tw

        # air filter, ambient -> cell 0, implicit in p0
        f, dqb = incompressible_flow(P[P_FILT_CDA], p_amb, t_amb, p[0], T[0], P[P_FILT_LIN])
        tup = t_amb if f >= 0.0 else T[0]
        kb = g * R_AIR * tup / cells[0, C_V]
        rb = R_AIR / cells[0, C_V] * dE[0]
        q_air = (f + dt * dqb * rb) / (1.0 - dt * dqb * kb)
        dm[0] += q_air
        dE[0] += g * q_air * tup

        # steady-state solver: throttle from the area that passes the cylinder flow at
        # the target pressure, wastegate PI on p2
        if settle:
            p_t = ctl[K_PIM]
            q_tgt = q_cyl * p_t / p_im * math.exp(ctl[K_ITH])
            if p[ip2] > p_t * 1.0005:
                ps, _d = psi_flow(p_t / p[ip2], g, pca)
                cda_req = q_tgt / (p[ip2] / math.sqrt(R_AIR * T[ip2]) * ps)
                x[os_ + S_D_TH] = throttle_angle_for(cda_req, P)
            else:
                x[os_ + S_D_TH] = 90.0
            ctl[K_ITH] += dt * 20.0 * (p_t - p_im) / p_t
            ctl[K_ITH] = min(max(ctl[K_ITH], -2.0), 2.0)
            if ctl[K_P2] > 0.0:
                err = (p[ip2] - ctl[K_P2]) / ctl[K_P2]
                ctl[K_IWG] = min(max(ctl[K_IWG] + dt * ctl[K_KI] * err, -0.2), 1.2)
                x[os_ + S_D_WG] = min(max(ctl[K_IWG] + ctl[K_KP] * err, 0.0), 1.0)
            else:
                x[os_ + S_D_WG] = 1.0

        # throttle, last boost cell -> manifold, implicit in both pressures
        cda = throttle_cda(x[os_ + S_TH], P)
        f, dqa, dqb = restriction_flow(cda, p[ip2], T[ip2], p[im], T[im], g, pca)
        tup = T[ip2] if f >= 0.0 else T[im]
        ka = g * R_AIR * tup / cells[ip2, C_V]
        kb = g * R_AIR * tup / cells[im, C_V]
        ra = R_AIR / cells[ip2, C_V] * dE[ip2]
        rb = R_AIR / cells[im, C_V] * dE[im]
        q_th = (f + dt * (dqa * ra + dqb * rb)) / (1.0 + dt * (dqa * ka - dqb * kb))
        dm[ip2] -= q_th
        dm[im] += q_th
        dE[ip2] -= g * q_th * tup
        dE[im] += g * q_th * tup
        thru[ip2] += abs(q_th)
        thru[im] += abs(q_th)

        # turbine (3.11)-(3.12) + wastegate in parallel, exhaust manifold -> exhaust system;
        # turbine power (3.15)
        p_em, t_em = p[iem], T[iem]
        cda_wg = P[P_WG_AMAX] * x[os_ + S_WG]
        # the downstream loss scales with the gas density in the catalyst (cell profile)
        k_bp = P[P_E_KBP]
        if P[P_CAT_ON] > 0.5:
            k_bp *= x[os_ + S_T_CAT] / P[P_CAT_TREF]
        p_es = exhaust_back_pressure(P[P_T_CDA] + cda_wg, p_em, t_em, p_amb, t_amb,
                                     k_bp, ge, pce, x[os_ + S_P_ES])
        x[os_ + S_P_ES] = p_es
        ft, dta, _d1 = restriction_flow(P[P_T_CDA], p_em, t_em, p_es, t_amb, ge, pce)
        wg_ratio = cda_wg / P[P_T_CDA]  # same law and pressures: the wastegate scales
        fw, dwa = ft * wg_ratio, dta * wg_ratio
        fsum = ft + fw
        dsum = dta + dwa
        ka = ge * R_AIR * t_em / cells[iem, C_V]
        ra = R_AIR / cells[iem, C_V] * dE[iem]
        q_out = (fsum + dt * dsum * ra) / (1.0 + dt * dsum * ka)
        scale = q_out / fsum if abs(fsum) > 1e-12 else 0.0
        q_t = ft * scale
        q_wg = fw * scale
        dm[iem] -= q_out
        dE[iem] -= ge * q_out * t_em
        eta_t, expn = turbine_efficiency(omega, p_em, t_em, p_es, P)
        p_turb = turbine_power(q_t, t_em, eta_t, expn, ge)
        if P[P_CAT_ON] > 0.5:
            # turbine housing + catalyst: heated by the gas leaving the turbine (3.13) and
            # the wastegate; their temperature sets the gas density, so the back-pressure
            q_tot = abs(q_out)
            q_sum = q_t + q_wg
            t_after = (q_t * t_em * (1.0 - eta_t * expn) + q_wg * t_em) / q_sum if q_sum > 1e-9 else t_em
            ha_cat = P[P_CAT_HA] * max(q_tot / P[P_E_QREF], 0.05) ** 0.8
            if settle:
                x[os_ + S_T_CAT] = (ha_cat * t_after + P[P_CAT_LOSS] * t_amb) / (ha_cat + P[P_CAT_LOSS])
            else:
                x[os_ + S_T_CAT] += dt * (ha_cat * (t_after - x[os_ + S_T_CAT])
                                          - P[P_CAT_LOSS] * (x[os_ + S_T_CAT] - t_amb)) / P[P_CAT_C]

        # ---- 3. cells --------------------------------------------------------------------
        for i in range(nc):
            x[i] += dt * dm[i]
            x[oe + i] += dt * dE[i]
            T[i] = x[oe + i] / x[i]
            p[i] = R_AIR * x[oe + i] / cells[i, C_V]

        # ---- 4. inertial links with the new pressures ------------------------------------
        for l in range(nl):
            a = int(links[l, L_A])
            b = int(links[l, L_B])
            q = x[oq + l]
            aol = links[l, L_AOL]
            up = a if q >= 0.0 else b
            rho = p[up] / (R_AIR * T[up])
            damp = links[l, L_LOSS] * abs(q) / rho
            if l == lcomp:
                # the map at the step's start, linearised in the flow (implicit)
                force = pi_c * p[a] - p[b] - dpi_c * p[a] * q
                x[oq + l] = (q + dt * aol * force) / (1.0 + dt * aol * (damp - dpi_c * p[a]))
            else:
                x[oq + l] = (q + dt * aol * (p[a] - p[b])) / (1.0 + dt * aol * damp)

        # ---- 5. shaft, filters, sensors --------------------------------------------------
        omega += dt * shaft_acceleration(p_turb, p_comp, omega, P[P_J], P[P_KFR], P[P_WFLOOR])
        x[os_ + S_OMEGA] = max(omega, 0.0)
        t_cyc = 120.0 / max(n, 100.0)
        raw = (p[im] - p_im) / dt
        x[os_ + S_DPDT] += (raw - x[os_ + S_DPDT]) * min(dt / (0.5 * t_cyc), 1.0)
        x[os_ + S_MAF_F] += (q_air - x[os_ + S_MAF_F]) * dt / (P[P_MAF_TAU] + dt)
        x[os_ + S_TC1] = _tc_update(x[os_ + S_TC1], T[c1], wk[nc + 1], dt)
        x[os_ + S_TCCO] = _tc_update(x[os_ + S_TCCO], t_cout, wk[nc + 2], dt)
        x[os_ + S_TC2] = _tc_update(x[os_ + S_TC2], T[it2], wk[nc + 3], dt)
        x[os_ + S_TCIM] = _tc_update(x[os_ + S_TCIM], T[im], wk[nc + 4], dt)
        x[os_ + S_TCEM] = _tc_update(x[os_ + S_TCEM], T[iem], wk[nc + 5], dt)
        x[os_ + S_Q_AIR] = q_air
        x[os_ + S_Q_TH] = q_th
        x[os_ + S_Q_CYL] = q_cyl
        x[os_ + S_ETAV] = ev
        x[os_ + S_Q_T] = q_t
        x[os_ + S_Q_WG] = q_wg
        x[os_ + S_T_COUT] = t_cout
        x[os_ + S_PI_C] = pi_c
        x[os_ + S_P_C] = p_comp
        x[os_ + S_P_T] = p_turb
        x[os_ + S_STEPS] += 1.0
