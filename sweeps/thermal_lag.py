"""Thermal-lag correction of a dual-ramp sweep, identified from its own up/down difference.

Beyond the thesis. Its real engine's remaining error after the observer is "thermal
transients and a difference in the exhaust back-pressure" (Sec. 9.4.3): walls that heat
the charge (ports, chamber, valves; and the residual gas they leave hotter) follow the
load with a lag, so at the same p_im the charge is heated less on the up-ramp than at
steady state and more on the down-ramp. Dual-ramp averaging cancels the part that is
antisymmetric, but not the start of the up-ramp (settled walls) against the end of the
down-ramp (hot walls), which is where the errors at low p_im come from (Fig. 9.18).

The model, per sweep, with the load as the measured manifold pressure p [bar]:

.. math::

    \\tau \\dot w = p - w, \\quad w(0) = p(0)          \\qquad \\text{(a wall state in load units)}

    \\eta_{v,ramp}(t) = \\eta_{v,ss}(p) \\, (1 + k(p)\\, x(t)), \\quad x = w - p,
    \\quad k(p) = a / p + b

(heating per kg of a small charge grows as 1/p). At one grid pressure the up- and
down-ramp see the same steady eta_v, so their difference identifies the model without
any steady-state reference:

.. math::

    h(p_g) = \\frac{\\bar\\eta_{up} - \\bar\\eta_{down}}{\\bar\\eta_{DRA}}
           \\approx k(p_g)\\,(\\bar x_{up}(p_g) - \\bar x_{down}(p_g))

For each tau of a logarithmic grid, (a, b) is a linear least-squares fit of h; the tau
with the smallest residual is kept. The corrected estimate is
``eta_v(t) / (1 + k(p) x(t))``. It uses p_im and the eta_v estimate only (sensor
channels), and is applied only when it explains most of the hysteresis with a plausible
model (see :func:`identify_thermal_lag`); otherwise the sweep is left as it is and the
reason is recorded.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

#: time constants searched [s]: from fast port walls to slow manifolds
TAU_GRID_S: tuple[float, ...] = tuple(float(x) for x in np.geomspace(1.0, 600.0, 48))
#: the correction is applied only if it removes at least this share of the hysteresis
MIN_HYSTERESIS_REDUCTION = 0.3
#: ... and never changes a sample by more than this relative amount
MAX_RELATIVE_CORRECTION = 0.25


@dataclass(frozen=True)
class ThermalLagFit:
    """The identified wall-lag model of one sweep.

    Attributes
    ----------
    applied : bool
        Whether the correction is used (the fit met the acceptance rules).
    reason : str
        Why not, when ``applied`` is False ("" otherwise).
    tau_s : float
        Identified time constant of the wall state [s].
    a_bar, b : float
        Sensitivity k(p) = a / p + b, p in bar [-].
    hysteresis_rms_pct, hysteresis_after_rms_pct : float
        RMS of the up/down difference relative to the DRA [%], before and after.
    """

    applied: bool
    reason: str
    tau_s: float = float("nan")
    a_bar: float = float("nan")
    b: float = float("nan")
    hysteresis_rms_pct: float = float("nan")
    hysteresis_after_rms_pct: float = float("nan")

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in asdict(self).items()}


def wall_state_lag(p_bar: np.ndarray, ts_s: float, tau_s: float) -> np.ndarray:
    """x = w - p of the first-order wall state ``tau dw/dt = p - w``, ``w(0) = p(0)``.

    Discretised as ``w[k] = w[k-1] + a (p[k] - w[k-1])``, ``a = Ts / (tau + Ts)``
    (backward Euler: the first-order low pass of (6.23),
    :func:`sweeps.filters.first_order_lowpass`, which starts settled at the first sample).

    Parameters
    ----------
    p_bar : ndarray
        Load signal, the measured manifold pressure [bar], uniformly sampled.
    ts_s : float
        Sample time [s].
    tau_s : float
        Time constant [s], > 0.
    """
    from sweeps.filters import first_order_lowpass

    p = np.ascontiguousarray(p_bar, dtype=float)
    return first_order_lowpass(p, ts_s / (tau_s + ts_s)) - p


def correction_factor(p_bar: np.ndarray, ts_s: float, fit: ThermalLagFit) -> np.ndarray:
    """``1 + k(p) x(t)``: divide a ramp's eta_v by it to refer it to settled walls."""
    return _factor(p_bar, ts_s, fit.tau_s, fit.a_bar, fit.b)


def _factor(p_bar, ts_s, tau_s, a_bar, b):
    return 1.0 + (a_bar / np.maximum(p_bar, 1e-3) + b) * wall_state_lag(p_bar, ts_s, tau_s)


def _binned(p_pa, y, is_up, is_down, grid_pa, min_coverage):
    """The DRA's binning of ``y`` per ramp on ``grid_pa`` (a DraCurve)."""
    from sweeps.dra import dual_ramp_average

    return dual_ramp_average(p_pa[is_up], y[is_up], p_pa[is_down], y[is_down], grid_pa,
                             min_coverage=min_coverage)


def identify_thermal_lag(p_im_pa: np.ndarray, eta_v: np.ndarray, is_up: np.ndarray, is_down: np.ndarray,
                         ts_s: float, grid_pa: np.ndarray, *, min_coverage: int = 5,
                         taus_s: tuple[float, ...] = TAU_GRID_S) -> ThermalLagFit:
    """Identify the wall-lag model of one sweep from its up/down difference (module docstring).

    Parameters
    ----------
    p_im_pa : ndarray
        Measured (filtered) manifold pressure of the whole recording [Pa].
    eta_v : ndarray
        The eta_v estimate to correct (e.g. the observer's), same samples.
    is_up, is_down : ndarray of bool
        Samples of the up- and the down-ramp.
    ts_s : float
        Sample time [s].
    grid_pa : ndarray
        The DRA grid [Pa].
    min_coverage : int
        Fewest samples per grid bin and ramp (as the DRA).
    taus_s : tuple of float
        Time constants searched [s].

    Returns
    -------
    ThermalLagFit
        ``applied`` only if the model removes at least ``MIN_HYSTERESIS_REDUCTION`` of the
        hysteresis RMS, its tau is inside the searched range, and no sample is corrected
        by more than ``MAX_RELATIVE_CORRECTION``.
    """
    from sweeps.dra import hysteresis_pct

    p_pa = np.asarray(p_im_pa, dtype=float)
    eta = np.asarray(eta_v, dtype=float)
    p_bar = p_pa / 1e5
    c = _binned(p_pa, eta, is_up, is_down, grid_pa, min_coverage)
    with np.errstate(invalid="ignore", divide="ignore"):
        h = (c.up - c.down) / c.dra  # signed: the fit needs which ramp is higher
    ok = c.valid & np.isfinite(h)
    if ok.sum() < 4:
        return ThermalLagFit(False, "fewer than 4 grid points covered by both ramps")
    h_rms = hysteresis_pct(c)[0]
    g_bar = np.asarray(grid_pa, dtype=float)[ok] / 1e5
    best = None
    for tau in taus_s:
        cx = _binned(p_pa, wall_state_lag(p_bar, ts_s, tau), is_up, is_down, grid_pa, min_coverage)
        dx = cx.up - cx.down  # h ~ k(p) (x_up - x_down)
        use = (cx.valid & np.isfinite(dx))[ok]
        if use.sum() < 4:
            continue
        d = dx[ok][use]
        A = np.column_stack([d / g_bar[use], d])
        coef, *_ = np.linalg.lstsq(A, h[ok][use], rcond=None)
        sse = float(np.sum((h[ok][use] - A @ coef) ** 2))
        if best is None or sse < best[0]:
            best = (sse, float(tau), float(coef[0]), float(coef[1]))
    if best is None:
        return ThermalLagFit(False, "no time constant gave a usable fit", hysteresis_rms_pct=h_rms)
    _, tau, a, b = best
    factor = _factor(p_bar, ts_s, tau, a, b)
    after = hysteresis_pct(_binned(p_pa, eta / factor, is_up, is_down, grid_pa, min_coverage))[0]
    worst = float(np.nanmax(np.abs(factor[is_up | is_down] - 1.0)))
    reason = ""
    if tau <= taus_s[0] or tau >= taus_s[-1]:
        reason = f"time constant at the edge of the searched {taus_s[0]:g}-{taus_s[-1]:g} s"
    elif not after <= (1.0 - MIN_HYSTERESIS_REDUCTION) * h_rms:
        reason = f"explains too little of the hysteresis ({h_rms:.2f} -> {after:.2f} % RMS)"
    elif not worst <= MAX_RELATIVE_CORRECTION:
        reason = f"would change eta_v by up to {100 * worst:.0f} %"
    return ThermalLagFit(not reason, reason, tau, a, b, h_rms, after)
