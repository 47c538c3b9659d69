"""Flat numeric layout of an engine for the compiled hot loop.

The numba kernels work on plain float64 arrays; this module turns an
:class:`EngineDefinition` into them and names every index, so the kernels read
``P[P_DT]`` instead of digging in pydantic objects.

* ``P``: scalar parameters, indices ``P_*``.
* ``cells`` (n_cells x C_N): the finite volumes of the air path and exhaust manifold,
  columns ``C_*``. Order: intake cells (0 = filter box), boost cells (pipe 1, cooler,
  pipe 2), manifold plenum, runners (if resolved), exhaust manifold.
* ``links`` (n_links x L_N): inertial connections between neighbouring cells
  (gas inertia, 1-D momentum balance), the compressor being one of them.
* ``lay`` (int64): counts and the indices of the special cells.
* state ``x`` = [m (n_cells), E = m*T (n_cells), mdot of the links (n_links), scalars S_*].
"""

from __future__ import annotations

import math

import numpy as np

from simulator.engine_file import EngineDefinition

R_AIR = 287.05  # J/(kg K), specific gas constant of air, recorded in metadata
GAMMA_AIR = 1.4

# --- scalar parameters -------------------------------------------------------------------
(P_DT, P_PAMB, P_TAMB, P_VD, P_NCYL, P_RC, P_IDUR,
 P_FILT_CDA, P_FILT_LIN,
 P_C_NREF, P_C_QREF, P_C_HEAD, P_C_Q0, P_C_EMAX, P_C_EMIN, P_C_EQOPT, P_C_EQCURV,
 P_C_EUOPT, P_C_EUCURV, P_C_TREF, P_C_PREF,
 P_T_CDA, P_T_RAD, P_T_EMAX, P_T_BSR,
 P_J, P_KFR, P_WFLOOR,
 P_WG_AMAX, P_WG_TAU, P_WG_RATE,
 P_E_GAMMA, P_AFR, P_E_T0, P_E_TN, P_E_TP, P_E_KBP, P_E_HA, P_E_CW, P_E_HLOSS, P_E_QREF,
 P_TH_D, P_TH_CD, P_TH_A0, P_TH_LEAK, P_TH_TAU, P_TH_RATE,
 P_HT_ON, P_HT_QREF, P_HT_EXP, P_HT_FLOOR,
 P_EV_PEAK, P_EV_NPEAK, P_EV_NCURV, P_EV_IVC0, P_EV_IVCN, P_EV_IVCCURV, P_EV_OV,
 P_EV_TIMREF, P_EV_TEMREF, P_EV_TEMK, P_EV_TRANS, P_EV_LEAD,
 P_PW_ON, P_PW_TAU, P_PW_BASE, P_PW_RISE, P_PW_SENS, P_PW_NEXP, P_E_LAG,
 P_CAM_TAU, P_CAM_RATE, P_DY_TAU, P_DY_RATE,
 P_MAF_TAU, P_TC_QREF, P_TC_EXP,
 P_TC1_TAU, P_TC2_TAU, P_TCCO_TAU, P_TCIM_TAU, P_TCEM_TAU,
 # the cell profile (CellRealism): intercooler loop, port-heating load exponent, manifold
 # wall, catalyst, ECU enrichment, dyno speed variation
 P_ICL_ON, P_ICL_C, P_ICL_UA, P_PW_LEXP, P_IMW_FOLLOW,
 P_CAT_ON, P_CAT_C, P_CAT_HA, P_CAT_LOSS, P_CAT_TREF,
 P_ENR_ON, P_ENR_TTHR, P_ENR_SLOPE, P_ENR_LMIN, P_ENR_TAU, P_ENR_COOL, P_ENR_TDROP,
 P_DYN_VAR, P_PW_TEXP,
 P_N) = range(102)

# --- cell columns ------------------------------------------------------------------------
C_V, C_HA, C_TW, C_N = range(4)
# --- link columns: from-cell, to-cell, A/L [m], loss c: dp = c*mdot|mdot|/rho [1/m^4]
L_A, L_B, L_AOL, L_LOSS, L_N = range(5)

# --- lay (int64) -------------------------------------------------------------------------
(Y_NC, Y_NL, Y_OFF_E, Y_OFF_Q, Y_OFF_S, Y_C1, Y_C2, Y_COOL, Y_T2, Y_P2, Y_IM, Y_EM,
 Y_LCOMP, Y_IR, Y_N) = range(15)

# --- scalar states (offset lay[Y_OFF_S]) ---------------------------------------------------
(S_OMEGA, S_TH, S_WG, S_N, S_IVO, S_EVC,          # turbo [rad/s], actuator positions
 S_D_TH, S_D_WG, S_D_N, S_D_IVO, S_D_EVC,           # demands
 S_TW_EM, S_DPDT,                                   # exhaust wall [K], filtered dp_im/dt [Pa/s]
 S_MAF_F, S_TC1, S_TC2, S_TCCO, S_TCIM, S_TCEM,     # sensor dynamics
 S_Q_AIR, S_Q_TH, S_Q_CYL, S_ETAV, S_Q_T, S_Q_WG,   # algebraic flows of the last step (truth)
 S_T_COUT, S_P_ES, S_PI_C, S_P_C, S_P_T,
 S_STEPS, S_STUCK_TH, S_STUCK_WG, S_STUCK_N, S_STUCK_CAM, S_WG_FORCED_CLOSED,
 S_TW_PORT,                                         # port wall temperature [K]
 S_T_ICL, S_T_CAT, S_T_ECU_EM, S_LAMBDA, S_N_OSC,   # cell profile: intercooler loop [K],
                                                    # catalyst [K], ECU's T_em model [K],
                                                    # lambda [-], dyno speed ripple [rpm]
 S_N_SCALARS) = range(43)


def _heat_scale(enabled: bool, value: float) -> float:
    return value if enabled else 0.0


def build_arrays(eng: EngineDefinition):
    """Return ``(P, cells, links, lay)`` for the kernels (see the module docstring)."""
    g, v, gd = eng.geometry, eng.volumes, eng.gas_dynamics
    ht, ic, se = eng.heat_transfer, eng.intercooler, eng.sensors
    P = np.zeros(P_N)
    P[P_DT] = eng.numerics.dt_s
    P[P_PAMB], P[P_TAMB] = eng.ambient.p_amb_pa, eng.ambient.t_amb_k
    P[P_VD], P[P_NCYL], P[P_RC] = eng.displacement_m3, g.cylinders, g.compression_ratio
    P[P_IDUR] = g.intake_duration_deg
    P[P_FILT_CDA], P[P_FILT_LIN] = eng.air_filter.cd_area_m2, eng.air_filter.linear_below_pa
    c = eng.compressor
    P[P_C_NREF:P_C_PREF + 1] = [c.n_ref_rpm, c.q_ref_kg_s, c.head, c.zero_head_flow, c.eta_max,
                                c.eta_min, c.eta_flow_opt, c.eta_flow_curv, c.eta_speed_opt,
                                c.eta_speed_curv, c.t_ref_k, c.p_ref_pa]
    t = eng.turbine
    P[P_T_CDA:P_T_BSR + 1] = [t.cd_area_m2, t.wheel_radius_m, t.eta_max, t.bsr_opt]
    P[P_J], P[P_KFR] = eng.turbo.inertia_kg_m2, eng.turbo.friction_w_s2
    P[P_WFLOOR] = eng.turbo.speed_floor_rpm * math.pi / 30.0
    w = eng.wastegate
    P[P_WG_AMAX], P[P_WG_TAU], P[P_WG_RATE] = w.cd_area_max_m2, w.tau_s, w.rate_per_s
    e = eng.exhaust
    P[P_E_GAMMA:P_E_QREF + 1] = [e.gamma, e.afr, e.t_out_base_k, e.t_out_per_krpm_k,
                                 e.t_out_per_bar_k, e.backpressure_pa_s2_kg2, e.wall_heat_w_k,
                                 e.wall_capacity_j_k, e.wall_loss_w_k, e.ref_flow_kg_s]
    P[P_E_LAG] = 1.0 if e.wall_lag_enabled else 0.0
    th = eng.throttle
    P[P_TH_D:P_TH_RATE + 1] = [th.diameter_m, th.cd, math.radians(th.closed_plate_deg),
                               th.leak_area_m2, th.tau_s, th.rate_deg_s]
    P[P_HT_ON] = 1.0 if ht.enabled else 0.0
    P[P_HT_QREF], P[P_HT_EXP], P[P_HT_FLOOR] = ht.ref_flow_kg_s, ht.exponent, ht.floor_fraction
    ev = eng.volumetric_efficiency
    P[P_EV_PEAK:P_EV_LEAD + 1] = [ev.peak, ev.peak_speed_rpm, ev.speed_curv_per_krpm2,
                                  ev.ivc_opt_deg, ev.ivc_opt_per_krpm, ev.ivc_curv_per_10deg2,
                                  ev.overlap_backflow_per_10deg, ev.t_im_ref_k, ev.t_em_ref_k,
                                  ev.exhaust_temp_sensitivity,
                                  1.0 if ev.transient_enabled else 0.0, ev.slope_lead_cycles]
    P[P_PW_ON:P_PW_NEXP + 1] = [1.0 if ev.port_wall_enabled else 0.0, ev.port_wall_tau_s,
                                ev.port_wall_base_k, ev.port_wall_rise_k_per_bar,
                                ev.port_heating_per_100k, ev.port_heating_speed_exponent]
    P[P_CAM_TAU], P[P_CAM_RATE] = eng.cams.tau_s, eng.cams.rate_deg_s
    P[P_DY_TAU], P[P_DY_RATE] = eng.dyno.tau_s, eng.dyno.rate_rpm_s
    P[P_MAF_TAU] = se.maf_t90_s / math.log(10.0)
    P[P_TC_QREF], P[P_TC_EXP] = se.tc_ref_flow_kg_s, se.tc_flow_exponent
    tau = {"bare": se.tc_bare_tau_s, "shielded": se.tc_shielded_tau_s}
    P[P_TC1_TAU:P_TCEM_TAU + 1] = [tau[se.t1_type], tau[se.t2_type], tau[se.t_c_out_type],
                                   tau[se.t_im_type], tau[se.t_em_type]]
    P[P_CAT_TREF] = 850.0
    P[P_ENR_LMIN] = 1.0
    cr = eng.realism
    if cr is not None:
        _cell_profile_params(P, cr)

    # --- cells and links ---------------------------------------------------------------
    cells: list[list[float]] = []
    links: list[list[float]] = []
    f_d = gd.pipe_friction_factor
    k_minor = gd.minor_loss_per_link

    def pipe_loss(length, area):
        d = math.sqrt(4.0 * area / math.pi)
        return (f_d * length / d + k_minor) / (2.0 * area * area)

    def add_link(a, b, length, area, loss):
        links.append([a, b, area / length, loss])

    hot = ht.enabled
    if gd.enabled:
        v_box = v.intake_m3 * gd.intake_box_fraction
        v_pipe = v.intake_m3 - v_box
        a_in = v_pipe / gd.intake_pipe_length_m
        n_in = gd.intake_pipe_cells
        l_cell = gd.intake_pipe_length_m / n_in
        cells.append([v_box, _heat_scale(hot, ht.intake_w_k * v_box / v.intake_m3), ht.intake_wall_k])
        for _ in range(n_in):
            cells.append([v_pipe / n_in, _heat_scale(hot, ht.intake_w_k * v_pipe / n_in / v.intake_m3),
                          ht.intake_wall_k])
        add_link(0, 1, 0.5 * l_cell, a_in, pipe_loss(0.5 * l_cell, a_in))
        for i in range(1, n_in):
            add_link(i, i + 1, l_cell, a_in, pipe_loss(l_cell, a_in))
        n1 = 1 + n_in
    else:
        cells.append([v.intake_m3, _heat_scale(hot, ht.intake_w_k), ht.intake_wall_k])
        n1 = 1
    i_comp_link = len(links)
    links.append([n1 - 1, n1, gd.compressor_duct_area_m2 / gd.compressor_duct_length_m, 0.0])

    # intercooler loss: dp = c * q^2 / rho at the reference flow and density
    c_cool = ic.pressure_drop_pa * ic.pressure_drop_density_kg_m3 / ic.pressure_drop_flow_kg_s ** 2
    if gd.enabled:
        v1p = v.boost_m3 * gd.boost_pipe1_fraction
        v_cool = v.boost_m3 * gd.cooler_fraction
        v2p = v.boost_m3 - v1p - v_cool
        a1 = v1p / gd.boost_pipe1_length_m
        a2 = v2p / gd.boost_pipe2_length_m
        a_c = v_cool / gd.cooler_length_m
        k1, k2 = gd.boost_pipe1_cells, gd.boost_pipe2_cells
        l1, l2 = gd.boost_pipe1_length_m / k1, gd.boost_pipe2_length_m / k2
        start = n1
        for _ in range(k1):
            cells.append([v1p / k1, _heat_scale(hot, ht.boost_hot_w_k / k1), ht.boost_hot_wall_k])
        i_cool = len(cells)
        cells.append([v_cool, ic.heat_w_k, ic.coolant_k])
        for _ in range(k2):
            cells.append([v2p / k2, _heat_scale(hot, ht.boost_cold_w_k / k2), ht.boost_cold_wall_k])
        for i in range(k1 - 1):
            add_link(start + i, start + i + 1, l1, a1, pipe_loss(l1, a1))
        # pipe 1 -> cooler -> pipe 2: half a pipe cell plus half the core; the core's loss
        # is the intercooler pressure drop, split over its two faces
        inert_in = 0.5 * l1 / a1 + 0.5 * gd.cooler_length_m / a_c
        links.append([i_cool - 1, i_cool, 1.0 / inert_in, pipe_loss(0.5 * l1, a1) + 0.5 * c_cool])
        inert_out = 0.5 * gd.cooler_length_m / a_c + 0.5 * l2 / a2
        links.append([i_cool, i_cool + 1, 1.0 / inert_out, pipe_loss(0.5 * l2, a2) + 0.5 * c_cool])
        for i in range(k2 - 1):
            j = i_cool + 1 + i
            add_link(j, j + 1, l2, a2, pipe_loss(l2, a2))
        i_t2 = i_cool + 1
        i_p2 = len(cells) - 1
    else:
        # one lumped boost cell: the intercooler drop is carried by the compressor passage
        i_cool = i_t2 = i_p2 = len(cells)
        cells.append([v.boost_m3, ic.heat_w_k, ic.coolant_k])
        links[i_comp_link][L_LOSS] = c_cool
    # manifold: the plenum (p_im / T_im sensors, throttle inflow) and, with gas dynamics,
    # the runners + ports the cylinders draw from
    i_im = len(cells)
    f_run = gd.manifold_runner_fraction if gd.enabled else 0.0
    if f_run > 0.0:
        v_pl, v_run = v.manifold_m3 * (1.0 - f_run), v.manifold_m3 * f_run
        cells.append([v_pl, _heat_scale(hot, ht.manifold_w_k * (1.0 - f_run)), ht.manifold_wall_k])
        i_ir = len(cells)
        # its wall temperature is the port-wall state when that is modelled (integrator)
        cells.append([v_run, _heat_scale(hot, ht.runner_w_k), ht.manifold_wall_k])
        a_run = v_run / gd.runner_length_m
        add_link(i_im, i_ir, 0.5 * gd.runner_length_m, a_run, pipe_loss(0.5 * gd.runner_length_m, a_run))
    else:
        cells.append([v.manifold_m3, _heat_scale(hot, ht.manifold_w_k), ht.manifold_wall_k])
        i_ir = i_im
    i_em = len(cells)
    cells.append([v.exhaust_manifold_m3, 0.0, 0.0])  # exhaust wall is a state (S_TW_EM)

    cells_a = np.array(cells, dtype=np.float64)
    links_a = np.array(links, dtype=np.float64)
    nc, nl = len(cells), len(links)
    lay = np.zeros(Y_N, dtype=np.int64)
    lay[Y_NC], lay[Y_NL] = nc, nl
    lay[Y_OFF_E], lay[Y_OFF_Q], lay[Y_OFF_S] = nc, 2 * nc, 2 * nc + nl
    lay[Y_C1], lay[Y_C2], lay[Y_COOL], lay[Y_T2] = n1 - 1, n1, i_cool, i_t2
    lay[Y_P2], lay[Y_IM], lay[Y_EM], lay[Y_LCOMP] = i_p2, i_im, i_em, i_comp_link
    lay[Y_IR] = i_ir
    return P, cells_a, links_a, lay


def _cell_profile_params(P: np.ndarray, cr) -> None:
    """The ``cell`` profile's parameters (:class:`simulator.engine_file.CellRealism`);
    its port-wall and exhaust-wall values replace the ideal ones."""
    P[P_ICL_ON] = 1.0 if cr.intercooler_loop_enabled else 0.0
    P[P_ICL_C], P[P_ICL_UA] = cr.intercooler_loop_capacity_j_k, cr.intercooler_loop_ua_w_k
    P[P_PW_ON] = 1.0
    P[P_PW_TAU], P[P_PW_RISE] = cr.port_wall_tau_s, cr.port_wall_rise_k_per_bar
    P[P_PW_SENS], P[P_PW_NEXP] = cr.port_heating_per_100k, cr.port_heating_speed_exponent
    P[P_PW_LEXP] = cr.port_heating_load_exponent
    P[P_PW_TEXP] = cr.port_wall_tau_speed_exponent
    P[P_IMW_FOLLOW] = cr.manifold_wall_follows_port
    P[P_E_LAG] = 1.0
    P[P_E_CW] = cr.exhaust_wall_capacity_j_k
    P[P_EV_TEMK] = cr.exhaust_temp_sensitivity
    P[P_CAT_ON] = 1.0 if cr.catalyst_enabled else 0.0
    P[P_CAT_C:P_CAT_TREF + 1] = [cr.catalyst_capacity_j_k, cr.catalyst_heat_w_k,
                                 cr.catalyst_loss_w_k, cr.catalyst_ref_k]
    P[P_ENR_ON] = 1.0 if cr.enrichment_enabled else 0.0
    P[P_ENR_TTHR:P_ENR_TDROP + 1] = [cr.enrichment_threshold_k, cr.enrichment_lambda_per_100k / 100.0,
                                     cr.enrichment_lambda_min, cr.enrichment_model_tau_s,
                                     cr.charge_cooling_per_rich, cr.enrichment_t_exhaust_drop_k]
    P[P_DYN_VAR] = cr.dyno_speed_variation_at_1000rpm


def state_size(lay: np.ndarray) -> int:
    return int(lay[Y_OFF_S]) + S_N_SCALARS
