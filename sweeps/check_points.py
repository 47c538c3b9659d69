"""Steady-state check points of a sweep: eta_v at held points, from sensor channels only.

Before a speed's first search sweep the cell can hold a few p_im levels until the thermal
state is steady (``[sweeps.auto_ramp] check_points``, :func:`cellctl.sweep_runner.run_sweep`);
the recording's metadata ``check_points`` holds each level's window means. At steady
state nothing is stored in the air path, so the cylinder flow is the MAF flow and eta_v
follows from (5.13) directly, with no observer. These points are what a steady-state
test cell measures; the ramp search uses them to tell a floor of error (curve right)
from a plateau (curve wrong), which no comparison of ramps can (docs/ramp-search.md).
"""

from __future__ import annotations

import math

from sweeps.observers.mass_uie import eta_v_from_cylinder_flow


def check_point_eta_v(mdot_maf_kg_s: float, mdot_maf_se_kg_s: float, p_im_pa: float, t_im_k: float,
                      speed_rpm: float, displacement_m3: float, gas_constant_j_kg_k: float,
                      drift_pct_per_min: float = 0.0, window_s: float = 0.0) -> tuple[float, float]:
    """eta_v of one steady-state point and its standard error, eq. (5.13) with the MAF flow.

    At steady state the manifold's mass does not change, so the cylinder flow equals the
    measured air flow and ``eta_v = mdot 120 R T_im / (p_im V_d n)`` (5.13), all the
    window's means.

    Parameters
    ----------
    mdot_maf_kg_s, mdot_maf_se_kg_s : float
        Mean MAF flow over the steady window and the standard error of that mean [kg/s].
    p_im_pa, t_im_k, speed_rpm : float
        Means of manifold pressure [Pa], manifold temperature [K] and speed [rpm].
    displacement_m3, gas_constant_j_kg_k : float
        Engine displacement [m^3] and the gas constant of air [J/(kg K)].
    drift_pct_per_min, window_s : float
        The air charge's drift over the steady window [%/min] and the window's length [s]
        (``SteadyStateWindow.last``): a point accepted while still drifting is not known
        better than the change over one window.

    Returns
    -------
    (eta_v, eta_v_se) [-]: eta_v is proportional to the flow, so the noise part of its
    standard error is ``eta_v * se / mdot`` (the means of p_im, T_im and speed are far more
    precise); the drift adds ``eta_v * |drift| * window_s / 60 / 100`` in quadrature (on the
    cell profile most points end at the 0.6 %/min limit: 0.2 %, against 0.01-0.1 % of noise).
    NaN where an input is missing or not finite.
    """
    vals = (mdot_maf_kg_s, p_im_pa, t_im_k, speed_rpm)
    if not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in vals):
        return math.nan, math.nan
    eta = float(eta_v_from_cylinder_flow(mdot_maf_kg_s, p_im_pa, t_im_k, speed_rpm, displacement_m3,
                                         gas_constant_j_kg_k))
    se = mdot_maf_se_kg_s if isinstance(mdot_maf_se_kg_s, (int, float)) else math.nan
    if not math.isfinite(se):
        return eta, math.nan
    moved = abs(drift_pct_per_min) * window_s / 60.0 / 100.0 if math.isfinite(drift_pct_per_min * window_s) else 0.0
    return eta, eta * math.hypot(float(se) / mdot_maf_kg_s, moved)


def check_points_from_metadata(points, displacement_m3: float, gas_constant_j_kg_k: float) -> list[dict]:
    """The recording's ``check_points`` metadata as eta_v points, one per held level.

    Parameters
    ----------
    points : list of dict
        ``metadata["check_points"]``: per level the window means of the sensor channels
        (``mdot_maf_kg_s``, ``mdot_maf_se_kg_s``, ``p_im_pa``, ``t_im_k``, ``speed_rpm``),
        ``level_pa``, ``steady``, ``hold_s`` and the drift figures ``steady_window_s``,
        ``steady_charge_drift_pct_per_min``. Anything else is ignored; an entry that is
        not a mapping is skipped (a recording is input, not trusted).
    displacement_m3, gas_constant_j_kg_k : float
        As the analysis uses them.

    Returns
    -------
    list of dict: ``p_im_pa`` (measured mean), ``level_pa``, ``eta_v``, ``eta_v_se``,
    ``steady`` (False also where eta_v could not be computed) and ``hold_s``.
    """
    out = []
    for cp in points if isinstance(points, list) else []:
        if not isinstance(cp, dict):
            continue
        num = {k: _number(cp.get(k)) for k in ("mdot_maf_kg_s", "mdot_maf_se_kg_s", "p_im_pa", "t_im_k",
                                               "speed_rpm", "level_pa", "hold_s", "steady_window_s",
                                               "steady_charge_drift_pct_per_min")}
        eta, se = check_point_eta_v(num["mdot_maf_kg_s"], num["mdot_maf_se_kg_s"], num["p_im_pa"], num["t_im_k"],
                                    num["speed_rpm"], displacement_m3, gas_constant_j_kg_k,
                                    num["steady_charge_drift_pct_per_min"], num["steady_window_s"])
        out.append({"p_im_pa": num["p_im_pa"], "level_pa": num["level_pa"], "eta_v": eta, "eta_v_se": se,
                    "steady": cp.get("steady") is True and math.isfinite(eta), "hold_s": num["hold_s"]})
    return out


def _number(v) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan
