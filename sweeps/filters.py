"""Zero-phase pre-processing filter for recorded sweeps (method.md 4.5, thesis Sec. 6.6).

A first-order low pass (6.23)-(6.25) run forwards and then backwards over the whole
recording: the phase shifts cancel (zero lag), the magnitude response is squared
(-6 dB at the cut-off instead of -3 dB). Offline only: it needs the whole record; the
online observer uses one forward pass, :func:`first_order_lowpass`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def lowpass_time_constant_s(cutoff_hz: float) -> float:
    """Time constant of the first-order low pass (6.25): ``tau_f = 1 / (2 pi f_c)`` [s]."""
    return 1.0 / (2.0 * math.pi * cutoff_hz)


def lowpass_coefficient(sample_time_s: float, cutoff_hz: float) -> float:
    """Smoothing coefficient (6.24): ``a = Ts / (tau_f + Ts)``, in (0, 1)."""
    _check_positive("sample_time_s", sample_time_s)
    _check_positive("cutoff_hz", cutoff_hz)
    return sample_time_s / (lowpass_time_constant_s(cutoff_hz) + sample_time_s)


@njit(cache=True, nogil=True)
def first_order_lowpass(y: np.ndarray, a: float, y_f_prev=None) -> np.ndarray:
    """One causal pass of (6.23): ``y_f[k] = a y[k] + (1 - a) y_f[k-1]``.

    Initialised at ``y_f[0] = y[0]`` (the filter starts settled at the first sample),
    which is what ``scipy.signal.lfilter`` does with ``zi = lfilter_zi(b, a) * y[0]``.
    ``y_f_prev``: the filter's output just before ``y[0]``, to go on from an earlier
    call (the online observer feeds a record chunk by chunk; the result is that of one
    call over the whole record).
    """
    n = y.shape[0]
    out = np.empty(n)
    if n == 0:
        return out
    if y_f_prev is None:
        acc = y[0]
    else:
        acc = float(y_f_prev)
    b = 1.0 - a
    for k in range(n):
        acc = a * y[k] + b * acc
        out[k] = acc
    return out


@njit(cache=True, nogil=True)
def _forward_backward(y: np.ndarray, a: float) -> np.ndarray:
    fwd = first_order_lowpass(y, a)
    return first_order_lowpass(fwd[::-1].copy(), a)[::-1].copy()


def zero_phase_lowpass(y: np.ndarray, sample_time_s: float, cutoff_hz: float) -> np.ndarray:
    """Zero-phase first-order low pass (6.23)-(6.25), forwards then backwards.

    .. math::
        y_f[k] = a\\,y[k] + (1-a)\\,y_f[k-1],\\quad a = \\frac{T_s}{\\tau_f + T_s},\\quad
        \\tau_f = \\frac{1}{2\\pi f_c}

    Steps (Sec. 6.6): filter, flip, filter again, flip back. The result has no phase
    lag and the squared magnitude response of (6.23).

    Parameters
    ----------
    y : array_like, shape (n,) or (n, m)
        Signal(s) sampled every ``sample_time_s``; 2-D arrays are filtered per column.
    sample_time_s : float
        Sample interval Ts [s], > 0.
    cutoff_hz : float
        Cut-off frequency f_c of one pass [Hz], > 0.

    Returns
    -------
    ndarray
        Filtered signal, same shape, float64.

    Raises
    ------
    ValueError
        For a non-positive ``sample_time_s`` / ``cutoff_hz`` or a non-finite sample
        (the recursion would smear a NaN over the whole record); the message names
        the first bad index.
    """
    a = lowpass_coefficient(sample_time_s, cutoff_hz)
    arr = np.asarray(y, dtype=float)
    if arr.ndim not in (1, 2):
        raise ValueError(f"zero_phase_lowpass: y must be 1-D or 2-D, got shape {arr.shape}")
    finite = np.isfinite(arr)
    if not finite.all():
        k = int(np.argwhere(~finite)[0][0])
        raise ValueError(f"zero_phase_lowpass: y has a non-finite sample at index {k}")
    if arr.ndim == 1:
        return _forward_backward(np.ascontiguousarray(arr), a)
    out = np.empty_like(arr)
    for j in range(arr.shape[1]):
        out[:, j] = _forward_backward(np.ascontiguousarray(arr[:, j]), a)
    return out


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float, np.floating)) and math.isfinite(value) and value > 0):
        raise ValueError(f"zero_phase_lowpass: {name}={value!r} must be a finite number > 0")
