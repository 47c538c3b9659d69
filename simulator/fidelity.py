"""How far the simulated engine is from what a lumped observer assumes (``cellctl sim fidelity``).

The figures of issue 2's fidelity targets, measured on dual-ramp sweeps driven by
:class:`simulator.drive.FeedForwardDriver` with noise-free instruments (so the figures
are the physics, not the noise):

* peak |MAF - cylinder flow| / cylinder flow: what the MAF meter misses;
* peak error of the mass-based observer of method.md 3.1 (m = p V / (R T), backward
  Euler (4.6)) fed the exact lumped volumes and the true temperatures at the sensors:
  what the gas dynamics leave even to a perfect lumped observer;
* max |DRA(true eta_v) / steady-state eta_v - 1|: the transient volumetric efficiency
  that dual-ramp averaging does not cancel;
* the same on the single up- and down-ramps (the larger of the two): the transient
  volumetric efficiency itself (method.md 2.4: up to ~0.3 % at 30 s ramps).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import pandas as pd

from simulator.drive import dual_ramp_driver
from simulator.engine_file import EngineDefinition
from simulator.engine_sim import EngineSimulator
from simulator.layout import R_AIR
from simulator.recording import run_schedule
from simulator.steady import steady_curve


def noise_free(eng: EngineDefinition) -> EngineDefinition:
    """``eng`` with every random instrument error off (sensor dynamics kept)."""
    se = eng.sensors.model_copy(update=dict(
        maf_noise_frac=0.0, maf_pulsation_frac=0.0, cycle_variation_frac=0.0,
        firing_ripple_frac=0.0, pressure_noise_frac_of_range=0.0, p_amb_noise_pa=0.0,
        tc_noise_k=0.0, speed_noise_rpm=0.0, turbo_speed_noise_rpm=0.0))
    return eng.model_copy(update={"sensors": se, "sha256": eng.sha256 + "-noise-free"})


def sweep_recording(eng: EngineDefinition, speed_rpm: float, p_min_pa: float, p_max_pa: float,
                    t_ramp_s: float, t_hold_s: float = 10.0) -> pd.DataFrame:
    """A dual-ramp sweep recording (100 Hz) from a settled start at p_min."""
    drv, duration = dual_ramp_driver(eng, speed_rpm, p_min_pa, p_max_pa, t_ramp_s,
                                     t_low_s=t_hold_s, t_high_s=t_hold_s)
    sim = EngineSimulator(eng, seed=0)
    sim.reset(speed_rpm=speed_rpm, p_im_pa=p_min_pa)
    return run_schedule(sim, duration, drv, 100.0)


def peak_maf_error(df: pd.DataFrame) -> float:
    """max |MAF - cylinder flow| / cylinder flow [-]."""
    cyl = df["true_mdot_cyl_kg_s"]
    return float(((df["mdot_maf_kg_s"] - cyl) / cyl).abs().max())


def mass_observer_error(df: pd.DataFrame, volumes_m3) -> float:
    """Peak relative cylinder-flow error of the mass observer (5.7)-(5.13) with true T."""
    dt = float(np.diff(df["time_s"].to_numpy()).mean())
    v1, v2, v3 = volumes_m3
    cyl_obs = df["mdot_maf_kg_s"].to_numpy().copy()
    for p, t, v in (("p1_pa", "true_t1_k", v1), ("p2_pa", "true_t2_k", v2),
                    ("p_im_pa", "true_t_im_k", v3)):
        m = df[p].to_numpy() * v / (R_AIR * df[t].to_numpy())
        cyl_obs -= np.concatenate([[0.0], np.diff(m) / dt])
    cyl = df["true_mdot_cyl_kg_s"].to_numpy()
    return float(np.abs((cyl_obs - cyl) / cyl)[5:].max())


def ramp_eta_v_errors(df: pd.DataFrame, eng: EngineDefinition, speed_rpm: float,
                      grid_pa: np.ndarray) -> dict[str, float]:
    """max |true eta_v / steady-state eta_v - 1| on ``grid_pa``: up-ramp, down-ramp, DRA.

    Only grid points where the steady state settles are scored; ``reference_coverage``
    is their share of the grid (below 1 the figures describe part of the sweep).

    Both sides are referred to the same state: the truth channel ``true_eta_v`` and the
    steady-state eta_v are both referred to the plenum's mean gas p_im and T_im, and the
    steady state is solved at the sweep's own cams and throttle reserve dp_th (the
    driver's, recorded in the metadata), so the difference is the transient physics only.
    The sweep is split at the centre of the p_max plateau.
    """
    tgt = df["p_im_target_pa"].to_numpy()
    top = np.flatnonzero(tgt >= tgt.max() - 1.0)
    k = (top[0] + top[-1]) // 2

    def on_grid(part):
        p = part["true_p_im_pa"].to_numpy()
        order = np.argsort(p)
        return np.interp(grid_pa, p[order], part["true_eta_v"].to_numpy()[order])

    up, down = on_grid(df.iloc[:k]), on_grid(df.iloc[k:])
    sw = (df.attrs.get("metadata") or {}).get("sweep") or {}
    ss = steady_curve(eng, speed_rpm, grid_pa, sw.get("ivo_deg"), sw.get("evc_deg"), sw.get("dp_th_pa"))
    reached = ss["reached"].to_numpy(dtype=bool)  # a closest-settled state is no reference
    ref = np.where(reached, ss["eta_v"].to_numpy(), np.nan)
    out = {name: float(np.nanmax(np.abs(v / ref - 1.0))) if reached.any() else float("nan")
           for name, v in (("up", up), ("down", down), ("dra", 0.5 * (up + down)))}
    out["reference_coverage"] = float(reached.mean())
    return out


def dra_eta_v_error(df: pd.DataFrame, eng: EngineDefinition, speed_rpm: float,
                    grid_pa: np.ndarray) -> float:
    """max |dual-ramp average of the true eta_v / steady-state eta_v - 1| on ``grid_pa``."""
    return ramp_eta_v_errors(df, eng, speed_rpm, grid_pa)["dra"]


CASES = ((3000.0, 0.3e5, 2.0e5, 3.0), (3000.0, 0.3e5, 2.0e5, 10.0), (3000.0, 0.3e5, 2.0e5, 30.0),
         (3000.0, 0.3e5, 2.0e5, 120.0),
         (1000.0, 0.3e5, 0.95e5, 30.0))


def fidelity_table(eng: EngineDefinition, cases=CASES,
                   progress: Callable[[str], None] | None = None) -> list[dict]:
    """One row of figures per (speed, p_min, p_max, t_ramp) case."""
    quiet = noise_free(eng)
    rows = []
    for speed, p_min, p_max, t_ramp in cases:
        if progress is not None:
            progress(f"{speed:g} rpm, {t_ramp:g} s ramps")
        df = sweep_recording(quiet, speed, p_min, p_max, t_ramp)
        grid = np.linspace(p_min + 0.05e5, p_max - 0.05e5, 17)
        eta = ramp_eta_v_errors(df, quiet, speed, grid)
        rows.append({
            "speed_rpm": speed, "p_min_pa": p_min, "p_max_pa": p_max, "t_ramp_s": t_ramp,
            "maf_error_peak": peak_maf_error(df),
            "mass_observer_error_peak": mass_observer_error(df, quiet.volumes_m3),
            "dra_true_eta_v_error_max": eta["dra"],
            "single_ramp_true_eta_v_error_max": max(eta["up"], eta["down"]),
            "reference_coverage": eta["reference_coverage"],
            "p_im_tracking_error_max_pa": float((df["true_p_im_pa"] - df["p_im_target_pa"]).abs().max()),
        })
    return rows
