"""Corrections of measured eta_v to the map's reference conditions (method.md 4.7, thesis (6.1)).

The map is eta_v(n, p_im, IVO, EVC) at a reference manifold temperature; the other
influences are handled the way the ECU handles them (thesis Sec. 6.1):

* Manifold temperature: eta_v grows with the square root of T_im (Heywood), so the
  ECU multiplies the map value by ``sqrt(T_im / T_ref)``; a measurement at T_im is
  brought back to the reference with the correction factor (6.1)
  ``CF = eta_v,ref / eta_v = (T_ref / T_im)^(1/2)``. A charge hotter than the reference
  (T_im > T_ref) therefore has its eta_v lowered.
* Exhaust back pressure: an engine-specific compensator ``f(p_em, p_ebp)`` known a
  priori (the thesis's was a proprietary Ford model). The ECU computes
  ``eta_v = f(p_em, p_ebp) * eta_v,map``; a measurement is normalised to the base
  map by dividing by f. Default: no compensation (f = 1).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


def temperature_correction_factor(t_im_k: np.ndarray | float,
                                  t_ref_k: float) -> np.ndarray | float:
    """Correction factor (6.1): ``CF = eta_v,ref / eta_v = (T_im,ref / T_im)^(1/2)``.

    Parameters
    ----------
    t_im_k : array_like
        Manifold temperature during the measurement [K], > 0.
    t_ref_k : float
        Reference manifold temperature of the map [K], > 0.
    """
    t = np.asarray(t_im_k, dtype=float)
    if not np.all(t > 0) or not t_ref_k > 0:
        raise ValueError("temperature correction: temperatures must be > 0 K "
                         f"(t_ref_k={t_ref_k!r}, min t_im_k={np.min(t) if t.size else None!r})")
    cf = np.sqrt(t_ref_k / t)
    return float(cf) if cf.ndim == 0 else cf


def temperature_correction(eta_v: np.ndarray | float, t_im_k: np.ndarray | float,
                           t_ref_k: float) -> np.ndarray | float:
    """eta_v measured at T_im, corrected to the reference temperature (6.1).

    .. math:: \\eta_{v,ref} = \\eta_v \\cdot CF = \\eta_v \\sqrt{T_{im,ref} / T_{im}}

    NaN in ``eta_v`` stays NaN. Inverse: :func:`eta_v_at_temperature`.
    """
    out = np.asarray(eta_v, dtype=float) * temperature_correction_factor(t_im_k, t_ref_k)
    return float(out) if np.ndim(out) == 0 else out


def eta_v_at_temperature(eta_v_ref: np.ndarray | float, t_im_k: np.ndarray | float,
                         t_ref_k: float) -> np.ndarray | float:
    """Map value at the reference temperature, predicted at T_im (the ECU's use of (6.1)).

    .. math:: \\eta_v = \\eta_{v,ref} / CF = \\eta_{v,ref} \\sqrt{T_{im} / T_{im,ref}}
    """
    out = np.asarray(eta_v_ref, dtype=float) / temperature_correction_factor(t_im_k, t_ref_k)
    return float(out) if np.ndim(out) == 0 else out


@runtime_checkable
class BackPressureCompensator(Protocol):
    """Engine-specific exhaust back-pressure model f(p_em, p_ebp) (Sec. 6.1), dimensionless.

    Called with arrays of exhaust manifold pressure and exhaust back pressure [Pa];
    returns the multiplicative factor on the base map, 1 at the reference condition.
    """

    def __call__(self, p_em_pa: np.ndarray, p_ebp_pa: np.ndarray) -> np.ndarray: ...


def no_back_pressure_compensation(p_em_pa: np.ndarray, p_ebp_pa: np.ndarray) -> np.ndarray:
    """The default compensator: f = 1 everywhere (no back-pressure effect modelled)."""
    return np.ones(np.broadcast(np.asarray(p_em_pa), np.asarray(p_ebp_pa)).shape)


def _factor(compensator: BackPressureCompensator | None, p_em_pa, p_ebp_pa) -> np.ndarray:
    f = (compensator or no_back_pressure_compensation)(np.asarray(p_em_pa, dtype=float),
                                                       np.asarray(p_ebp_pa, dtype=float))
    f = np.asarray(f, dtype=float)
    if not np.all(np.isfinite(f) & (f > 0)):
        raise ValueError("back-pressure compensator returned a non-finite or non-positive factor")
    return f


def apply_back_pressure_compensation(eta_v_map: np.ndarray | float, p_em_pa, p_ebp_pa,
                                     compensator: BackPressureCompensator | None = None):
    """The ECU's form ``eta_v = f(p_em, p_ebp) * eta_v,map`` (Sec. 6.1)."""
    return np.asarray(eta_v_map, dtype=float) * _factor(compensator, p_em_pa, p_ebp_pa)


def remove_back_pressure_effect(eta_v_measured: np.ndarray | float, p_em_pa, p_ebp_pa,
                                compensator: BackPressureCompensator | None = None):
    """Measured eta_v normalised to the base map: ``eta_v,map = eta_v / f(p_em, p_ebp)``.

    With the default (``compensator=None``) this is the identity.
    """
    return np.asarray(eta_v_measured, dtype=float) / _factor(compensator, p_em_pa, p_ebp_pa)
