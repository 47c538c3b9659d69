"""An engine compiled for the kernels, and named read-outs of a state vector.

:class:`CompiledEngine` holds the flat arrays of :mod:`simulator.layout` for one
:class:`EngineDefinition`; :func:`compiled` caches them. ``initial_state`` builds a
cold-start state (everything at ambient), ``state_summary`` names the physical
quantities of a state (used by the truth channels and the steady-state points).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from simulator import layout as L
from simulator.engine_file import EngineDefinition


@dataclass(frozen=True)
class CompiledEngine:
    eng: EngineDefinition
    P: np.ndarray
    cells: np.ndarray
    links: np.ndarray
    lay: np.ndarray

    @property
    def nx(self) -> int:
        return L.state_size(self.lay)

    @property
    def os(self) -> int:
        return int(self.lay[L.Y_OFF_S])

    def new_work(self) -> np.ndarray:
        wk = np.zeros(int(self.lay[L.Y_NC]) + 8)
        wk[-1] = -1.0
        return wk

    def steps_for(self, dt_s: float) -> int:
        return int(round(dt_s / self.P[L.P_DT]))


_CACHE: dict[tuple[str, str], CompiledEngine] = {}


def compiled(eng: EngineDefinition) -> CompiledEngine:
    """The kernel arrays of ``eng`` (cached per file hash and content)."""
    key = (eng.sha256, eng.model_dump_json())
    ce = _CACHE.get(key)
    if ce is None:
        P, cells, links, lay = L.build_arrays(eng)
        ce = CompiledEngine(eng, P, cells, links, lay)
        _CACHE[key] = ce
    return ce


def initial_state(ce: CompiledEngine, speed_rpm: float, ivo_deg: float, evc_deg: float,
                  throttle_deg: float = 10.0, wastegate: float = 1.0) -> np.ndarray:
    """A cold state: every cell at ambient, turbo slow, actuators at the given positions."""
    eng = ce.eng
    nc = int(ce.lay[L.Y_NC])
    x = np.zeros(ce.nx)
    p0, t0 = eng.ambient.p_amb_pa, eng.ambient.t_amb_k
    t_ex = 900.0
    for i in range(nc):
        t = t_ex if i == ce.lay[L.Y_EM] else t0
        m = p0 * ce.cells[i, L.C_V] / (L.R_AIR * t)
        x[i] = m
        x[nc + i] = m * t
    s = ce.os
    x[s + L.S_OMEGA] = 5000.0
    x[s + L.S_N] = x[s + L.S_D_N] = speed_rpm
    x[s + L.S_IVO] = x[s + L.S_D_IVO] = ivo_deg
    x[s + L.S_EVC] = x[s + L.S_D_EVC] = evc_deg
    x[s + L.S_TH] = x[s + L.S_D_TH] = throttle_deg
    x[s + L.S_WG] = x[s + L.S_D_WG] = wastegate
    x[s + L.S_TW_EM] = t_ex
    x[s + L.S_P_ES] = p0
    for k in (L.S_TC1, L.S_TC2, L.S_TCCO, L.S_TCIM):
        x[s + k] = t0
    x[s + L.S_TCEM] = t_ex
    x[s + L.S_TW_PORT] = eng.volumetric_efficiency.port_wall_base_k
    x[s + L.S_T_ICL] = eng.intercooler.coolant_k
    x[s + L.S_T_CAT] = 800.0
    x[s + L.S_T_ECU_EM] = t_ex
    x[s + L.S_LAMBDA] = 1.0
    return x


def cell_pt(ce: CompiledEngine, x: np.ndarray):
    """Pressures [Pa] and temperatures [K] of all cells."""
    nc = int(ce.lay[L.Y_NC])
    m = x[:nc]
    e = x[nc:2 * nc]
    return L.R_AIR * e / ce.cells[:, L.C_V], e / m


def state_summary(ce: CompiledEngine, x: np.ndarray) -> dict[str, float]:
    """Named physical quantities of a state (true values, SI units)."""
    lay = ce.lay
    s = ce.os
    p, t = cell_pt(ce, x)
    nc = int(lay[L.Y_NC])
    c1, c2, im, em = (int(lay[k]) for k in (L.Y_C1, L.Y_C2, L.Y_IM, L.Y_EM))
    m = x[:nc]
    return {
        "speed_rpm": float(x[s + L.S_N] + x[s + L.S_N_OSC]),
        "ivo_deg": float(x[s + L.S_IVO]),
        "evc_deg": float(x[s + L.S_EVC]),
        "throttle_deg": float(x[s + L.S_TH]),
        "wastegate": float(x[s + L.S_WG]),
        "p1_pa": float(p[c1]),
        "t1_k": float(t[c1]),
        "p2_pa": float(p[int(lay[L.Y_P2])]),
        "t2_k": float(t[int(lay[L.Y_T2])]),
        "t_c_out_k": float(x[s + L.S_T_COUT]),
        "p_im_pa": float(p[im]),
        "t_im_k": float(t[im]),
        "p_em_pa": float(p[em]),
        "t_em_k": float(t[em]),
        "t_em_wall_k": float(x[s + L.S_TW_EM]),
        "t_port_wall_k": float(x[s + L.S_TW_PORT]),
        "t_intercooler_loop_k": float(x[s + L.S_T_ICL]),
        "t_catalyst_k": float(x[s + L.S_T_CAT]),
        "t_em_ecu_model_k": float(x[s + L.S_T_ECU_EM]),
        "lambda": float(x[s + L.S_LAMBDA]),
        "p_es_pa": float(x[s + L.S_P_ES]),
        "n_tc_rpm": float(x[s + L.S_OMEGA] * 30.0 / math.pi),
        "pi_c": float(x[s + L.S_PI_C]),
        "mdot_maf_kg_s": float(x[s + L.S_Q_AIR]),
        "mdot_c_kg_s": float(x[int(lay[L.Y_OFF_Q] + lay[L.Y_LCOMP])]),
        "mdot_th_kg_s": float(x[s + L.S_Q_TH]),
        "mdot_cyl_kg_s": float(x[s + L.S_Q_CYL]),
        "mdot_turbine_kg_s": float(x[s + L.S_Q_T]),
        "mdot_wastegate_kg_s": float(x[s + L.S_Q_WG]),
        "eta_v": float(x[s + L.S_ETAV]),
        "m1_kg": float(m[:c1 + 1].sum()),
        "m2_kg": float(m[c2:im].sum()),
        "m3_kg": float(m[im:int(lay[L.Y_IR]) + 1].sum()),
        "compressor_power_w": float(x[s + L.S_P_C]),
        "turbine_power_w": float(x[s + L.S_P_T]),
    }


TRUTH_CHANNELS = ("true_mdot_c_kg_s", "true_mdot_th_kg_s", "true_mdot_cyl_kg_s", "true_eta_v",
                  "true_m1_kg", "true_m2_kg", "true_m3_kg", "true_p_im_pa", "true_t_im_k",
                  "true_t1_k", "true_t2_k")


@njit(cache=True)
def read_truth(x, cells, lay, out):
    """Fill ``out`` (len(TRUTH_CHANNELS)) with the ground truth of state ``x``."""
    nc = lay[L.Y_NC]
    os_ = lay[L.Y_OFF_S]
    c1, c2, im, it2 = lay[L.Y_C1], lay[L.Y_C2], lay[L.Y_IM], lay[L.Y_T2]
    out[0] = x[lay[L.Y_OFF_Q] + lay[L.Y_LCOMP]]
    out[1] = x[os_ + L.S_Q_TH]
    out[2] = x[os_ + L.S_Q_CYL]
    out[3] = x[os_ + L.S_ETAV]
    m1 = 0.0
    for i in range(c1 + 1):
        m1 += x[i]
    m2 = 0.0
    for i in range(c2, im):
        m2 += x[i]
    out[4] = m1
    out[5] = m2
    m3 = 0.0
    for i in range(im, lay[L.Y_IR] + 1):
        m3 += x[i]
    out[6] = m3
    out[7] = L.R_AIR * x[nc + im] / cells[im, L.C_V]
    out[8] = x[nc + im] / x[im]
    out[9] = x[nc + c1] / x[c1]
    out[10] = x[nc + it2] / x[it2]
