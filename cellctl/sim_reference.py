"""The simulated engine as the reference of an analysis: its steady state and its sensors.

When a recording came from the simulated engine (metadata ``producer`` names the
simulator), the simulator's own steady-state eta_v curve at the recording's speed and
cams is the reference the eta_v errors (8.5)-(8.7) are scored against, as in the
thesis's simulation study (Sec. 8.1.1); and the thermocouple time constants a real cell
identifies once (thesis Sec. 5.4) are read from the engine file. ``cellctl analyze`` and
``cellctl validate`` both configure their analysis with these functions.
Heavy imports stay inside the functions so ``cellctl --help`` is fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional


def simulator_reference(meta: dict, speed_rpm: float, ivo_deg: float, evc_deg: float, p_im_pa,
                        engine_path: Optional[Path] = None, engine=None):
    """The simulator's steady-state eta_v at the recording's operating point, or ``None``.

    Returns ``(ReferenceCurve, note)``; ``note`` says why there is no reference or
    warns when the engine file's hash differs from the one recorded. ``engine``: an
    ``EngineDefinition`` to use instead of loading ``engine_path`` (a perturbed engine
    of ``cellctl validate --perturb``).
    """
    import numpy as np

    from simulator import load_engine, steady_curve
    from sweeps.analysis import ReferenceCurve

    # the reference is the engine the recording was made on: same file, same realism
    eng = engine if engine is not None else load_engine(
        engine_path, profile=meta.get("simulator_profile") or "ideal")
    note = ""
    recorded = meta.get("engine_file_sha256")
    current = getattr(eng, "file_sha256", None) or getattr(eng, "sha256", None)
    if recorded and current and recorded != current:
        note = "engine file differs from the one recorded (hash mismatch); reference may not match"
    sweep = meta.get("sweep") or {}
    kw = {}
    if sweep.get("dp_th_pa") is not None:
        kw["dp_th_pa"] = float(sweep["dp_th_pa"])
    p = np.asarray(p_im_pa, dtype=float)
    curve = steady_curve(eng, float(speed_rpm), p, ivo_deg=float(ivo_deg), evc_deg=float(evc_deg), **kw)
    ok = np.isfinite(curve["eta_v"].to_numpy(dtype=float))
    if "reached" in curve.columns:  # a target the engine cannot hold is not a reference point
        ok &= curve["reached"].to_numpy(dtype=bool)
    if ok.sum() < 2:
        return None, "simulator steady state failed on the sweep's p_im range"
    return ReferenceCurve(curve["p_im_pa"].to_numpy(dtype=float)[ok], curve["eta_v"].to_numpy(dtype=float)[ok],
                          f"steady state ({eng.name}, simulator)"), note


def simulator_sensor_config(cfg, engine_path: Optional[Path] = None):
    """``cfg`` with the thermocouple time constants of the simulated engine's sensors.

    A real cell identifies tau(mdot) of its thermocouples once (thesis Sec. 5.4);
    for the simulated engine they are in its engine file.
    """
    from dataclasses import replace

    from simulator import load_engine

    s = load_engine(engine_path).sensors
    tau = {"bare": s.tc_bare_tau_s, "shielded": s.tc_shielded_tau_s}
    return replace(cfg, thermocouple_tau_s=(tau[s.t1_type], tau[s.t2_type], tau[s.t_im_type]),
                   thermocouple_tau_c_out_s=tau[s.t_c_out_type],
                   thermocouple_mdot_ref_kg_s=s.tc_ref_flow_kg_s, thermocouple_flow_exponent=s.tc_flow_exponent)
