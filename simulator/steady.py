"""Steady-state reference: settled eta_v and all states at (speed, p_im, IVO, EVC, dp_th).

The actuator positions are found inside the dynamic model itself (integrator mode
"settle"): the throttle is set each step to the angle whose compressible-flow area
(3.2) passes the cylinder flow at the target p_im, trimmed by an integral term; the
wastegate is a PI controller on p2 towards the boost target (6.21)-(6.22)
``p2 = p_im + dp_th`` (wide open below ambient); the slow exhaust-wall temperature is
made algebraic. The point is accepted once the air flows and actuator positions have
stopped moving (relative change < TOL per 0.1 s, twice) and MAF flow equals cylinder flow
to TOL, so the state is an equilibrium of the dynamic model (``EngineSimulator.reset``
starts from it). The turbo speed is not tested itself: at light load it coasts for tens
of seconds with no effect on the flows beyond what the balance test sees.

A curve warm-starts every point from its neighbour, so 200 points take seconds.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd

from simulator import layout as L
from simulator.engine_file import EngineDefinition
from simulator.integrator import K_IWG, K_KI, K_KP, K_MODE, K_P2, K_PIM, N_CTL, advance_steps
from simulator.model import CompiledEngine, compiled, initial_state, state_summary

CHUNK_S = 0.1  # simulated time between convergence checks [s]
MAX_SETTLE_S = 60.0  # give up after this much simulated time [s]
TOL = 2e-5  # relative change per chunk, and MAF / cylinder flow balance, accepted as settled
# floors of the relative-change test: flows [kg/s], throttle [deg], wastegate, flow [kg/s]
_CHANGE_FLOOR = np.array([1e-3, 1e-3, 5.0, 0.2, 1e-3])
WG_GAINS = (8.0, 40.0)  # wastegate PI on the relative p2 error: (kp [-], ki [1/s])
# Without convergence after GAIN_BACKOFF_S, the wastegate gains drop (kp / 2, ki / 4): a
# big turbo on a big boost volume (slow shaft, slow p2) makes the first gains cycle
# around the point; every engine has gains small enough for its own lag, and this finds
# them without a model of the loop. The integral state is kept, so each retry starts
# from the cycle's mean position.
GAIN_BACKOFF_S = 6.0
GAIN_BACKOFF = (0.5, 0.25)
# ... and the turbo shaft inertia, used only here, drops by this factor at each backoff:
# the equilibrium does not depend on it (d omega/dt = 0), but a heavy shaft at light load
# coasts for minutes, and its slowly changing compressor restriction keeps MAF flow off
# the cylinder flow by more than TOL.
INERTIA_BACKOFF = 0.25


@dataclass
class SteadyPoint:
    """One settled operating point. Pressures [Pa], temperatures [K], flows [kg/s]."""

    speed_rpm: float
    p_im_pa: float
    p_im_target_pa: float
    ivo_deg: float
    evc_deg: float
    dp_th_pa: float
    p_boost_target_pa: float
    eta_v: float
    mdot_cyl_kg_s: float
    mdot_maf_kg_s: float
    mdot_c_kg_s: float
    mdot_th_kg_s: float
    throttle_deg: float
    wastegate: float
    p1_pa: float
    t1_k: float
    p2_pa: float
    t2_k: float
    t_c_out_k: float
    t_im_k: float
    p_em_pa: float
    t_em_k: float
    n_tc_rpm: float
    m1_kg: float
    m2_kg: float
    m3_kg: float
    reached: bool
    settle_time_s: float
    state: np.ndarray = field(repr=False, compare=False)

    def as_dict(self) -> dict:
        """All fields but the raw state vector (JSON-serialisable)."""
        d = asdict(self)
        d.pop("state")
        return d


def boost_target_pa(p_im_pa: float, dp_th_pa: float, p_amb_pa: float) -> float:
    """Boost target (6.21)-(6.22): p_im + dp_th when that exceeds ambient, else ambient."""
    tgt = p_im_pa + dp_th_pa
    return tgt if tgt > p_amb_pa else p_amb_pa


def _settle(ce: CompiledEngine, x: np.ndarray, p_im_pa: float, p2_tgt: float) -> tuple[bool, float]:
    """Run the settle mode on ``x`` in place; returns (converged, simulated seconds)."""
    ctl = np.zeros(N_CTL)
    ctl[K_MODE] = 1.0
    ctl[K_KP], ctl[K_KI] = WG_GAINS
    ctl[K_PIM] = p_im_pa
    ctl[K_P2] = p2_tgt
    s = ce.os
    ctl[K_IWG] = x[s + L.S_WG]
    wk = ce.new_work()
    n_chunk = ce.steps_for(CHUNK_S)
    P = ce.P.copy()
    prev = None
    t = 0.0
    calm = 0
    next_backoff_s = GAIN_BACKOFF_S
    while t < MAX_SETTLE_S:
        advance_steps(x, P, ce.cells, ce.links, ce.lay, n_chunk, ctl, wk)
        t += CHUNK_S
        if t >= next_backoff_s:
            ctl[K_KP] *= GAIN_BACKOFF[0]
            ctl[K_KI] *= GAIN_BACKOFF[1]
            P[L.P_J] *= INERTIA_BACKOFF
            next_backoff_s += GAIN_BACKOFF_S
        if not np.all(np.isfinite(x)):
            return False, t
        # the turbo speed itself is not tested: at light load it coasts down for tens of
        # seconds with no effect on the flows beyond what the balance test sees
        now = np.array([x[s + L.S_Q_AIR], x[s + L.S_Q_CYL], x[s + L.S_TH], x[s + L.S_WG],
                        x[s + L.S_Q_TH]])
        if prev is not None:
            change = np.abs(now - prev) / np.maximum(np.abs(prev), _CHANGE_FLOOR)
            balance = abs(now[0] - now[1]) / max(now[1], 1e-6)
            if change.max() < TOL and balance < TOL:
                calm += 1
                if calm >= 2:
                    return True, t
            else:
                calm = 0
        prev = now
    return False, t


def _sync_sensors(ce: CompiledEngine, x: np.ndarray) -> None:
    """Put the sensor dynamics (MAF filter, thermocouples) on their settled values."""
    s = ce.os
    summ = state_summary(ce, x)
    x[s + L.S_MAF_F] = summ["mdot_maf_kg_s"]
    x[s + L.S_TC1] = summ["t1_k"]
    x[s + L.S_TC2] = summ["t2_k"]
    x[s + L.S_TCCO] = summ["t_c_out_k"]
    x[s + L.S_TCIM] = summ["t_im_k"]
    x[s + L.S_TCEM] = summ["t_em_k"]
    x[s + L.S_DPDT] = 0.0


def _cams(eng: EngineDefinition, ivo_deg, evc_deg) -> tuple[float, float]:
    ivo = eng.cams.ivo_default_deg if ivo_deg is None else float(ivo_deg)
    evc = eng.cams.evc_default_deg if evc_deg is None else float(evc_deg)
    return ivo, evc


def _point(ce, x, speed, p_tgt, ivo, evc, dp_th, p2_tgt, ok, t_s) -> SteadyPoint:
    summ = state_summary(ce, x)
    reached = ok and abs(summ["p_im_pa"] - p_tgt) <= 1e-3 * p_tgt
    return SteadyPoint(
        speed_rpm=speed, p_im_pa=summ["p_im_pa"], p_im_target_pa=p_tgt, ivo_deg=ivo,
        evc_deg=evc, dp_th_pa=dp_th, p_boost_target_pa=p2_tgt,
        eta_v=summ["eta_v"], mdot_cyl_kg_s=summ["mdot_cyl_kg_s"],
        mdot_maf_kg_s=summ["mdot_maf_kg_s"], mdot_c_kg_s=summ["mdot_c_kg_s"],
        mdot_th_kg_s=summ["mdot_th_kg_s"], throttle_deg=summ["throttle_deg"],
        wastegate=summ["wastegate"], p1_pa=summ["p1_pa"], t1_k=summ["t1_k"],
        p2_pa=summ["p2_pa"], t2_k=summ["t2_k"], t_c_out_k=summ["t_c_out_k"],
        t_im_k=summ["t_im_k"], p_em_pa=summ["p_em_pa"], t_em_k=summ["t_em_k"],
        n_tc_rpm=summ["n_tc_rpm"], m1_kg=summ["m1_kg"], m2_kg=summ["m2_kg"],
        m3_kg=summ["m3_kg"], reached=bool(reached), settle_time_s=t_s, state=x.copy())


def steady_state(eng: EngineDefinition, speed_rpm: float, p_im_pa: float,
                 ivo_deg: float | None = None, evc_deg: float | None = None,
                 dp_th_pa: float | None = None, *, start: np.ndarray | None = None) -> SteadyPoint:
    """Settled operating point at (speed, p_im, IVO, EVC) with throttle reserve dp_th.

    Parameters
    ----------
    eng : engine definition.
    speed_rpm, p_im_pa : operating point [rpm], target manifold pressure [Pa].
    ivo_deg, evc_deg : cam timing [deg crank]; None -> the engine file's defaults.
    dp_th_pa : throttle pressure reserve (6.21) [Pa]; None -> ``control.dp_th_default_pa``.
    start : optional state vector to warm-start from (e.g. a neighbouring point).

    Returns
    -------
    SteadyPoint; ``reached`` is False when the target is outside what the engine can do
    (e.g. above full-load boost): the point then holds the closest settled state.
    """
    ce = compiled(eng)
    ivo, evc = _cams(eng, ivo_deg, evc_deg)
    dp_th = eng.control.dp_th_default_pa if dp_th_pa is None else float(dp_th_pa)
    p_amb = eng.ambient.p_amb_pa
    p2_tgt = boost_target_pa(p_im_pa, dp_th, p_amb)
    if start is None:
        x = initial_state(ce, speed_rpm, ivo, evc)
    else:
        x = start.copy()
        s = ce.os
        x[s + L.S_D_N] = speed_rpm
        x[s + L.S_D_IVO] = ivo
        x[s + L.S_D_EVC] = evc
    # p2 target 0 means: wastegate wide open (naturally aspirated operation)
    ok, t_s = _settle(ce, x, float(p_im_pa), p2_tgt if p2_tgt > p_amb else 0.0)
    _sync_sensors(ce, x)
    return _point(ce, x, float(speed_rpm), float(p_im_pa), ivo, evc, dp_th, p2_tgt, ok, t_s)


def steady_curve(eng: EngineDefinition, speed_rpm: float, p_im_pa_array,
                 ivo_deg: float | None = None, evc_deg: float | None = None,
                 dp_th_pa: float | None = None, progress=None) -> pd.DataFrame:
    """Steady-state points along p_im at one speed, one row per point (input order).

    Points are solved in increasing p_im, each warm-started from the previous one.
    ``progress(done, total)`` is called after each point, if given.
    """
    targets = np.asarray(p_im_pa_array, dtype=float).ravel()
    order = np.argsort(targets, kind="stable")
    rows: list[dict | None] = [None] * len(targets)
    prev = None
    for i in order:
        pt = steady_state(eng, speed_rpm, float(targets[i]), ivo_deg, evc_deg, dp_th_pa, start=prev)
        if np.all(np.isfinite(pt.state)):
            prev = pt.state
        rows[i] = pt.as_dict()
        if progress is not None:
            progress(sum(r is not None for r in rows), len(rows))
    return pd.DataFrame(rows)
