"""Unknown-input estimation (UIE) building blocks, thesis Sec. 4.2.

For a first-order system x' = d + u with measured x and u, the unknown input d is
estimated either by model inversion with the backward-Euler derivative (4.4)-(4.6),
exact on noise-free data but noise-amplifying, or by Kolmanovsky's high-gain unknown
input observer (4.7)-(4.8), smoother but lagging with time constant 1/L.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def backward_difference(y: np.ndarray, sample_time_s: float) -> np.ndarray:
    """Backward-Euler derivative dy/dt[k] = (y[k] - y[k-1]) / Ts, eq. (4.5)-(4.6).

    The first sample has no predecessor; it repeats the second one's derivative
    so the output keeps the input's length.
    """
    y = np.asarray(y, dtype=float)
    d = np.empty_like(y)
    if y.size < 2:
        d[:] = 0.0
        return d
    np.subtract(y[1:], y[:-1], out=d[1:])
    d[1:] /= sample_time_s
    d[0] = d[1]
    return d


def model_inversion_input(x: np.ndarray, u: np.ndarray, sample_time_s: float,
                          input_held: bool = False) -> np.ndarray:
    """Unknown input by direct model inversion, d_hat = dx/dt - u, eq. (4.4).

    dx/dt is the backward difference (4.6) over [k-1, k]. ``input_held=True`` pairs
    it with u[k-1], the input that acted over that interval when u is applied
    zero-order hold (a digital controller's output); with ``False`` (the thesis's
    form) u[k] is used, which errs for one sample at every step of u.
    """
    u = np.asarray(u, dtype=float)
    if input_held and u.size > 1:
        u = np.concatenate((u[:1], u[:-1]))
    return backward_difference(x, sample_time_s) - u


@njit(cache=True)
def _uio_loop(x, u, ts, gain):
    n = x.shape[0]
    d = np.empty(n)
    # start at rest: d_hat[0] = 0, i.e. z[0] = L*x[0]
    z = gain * x[0]
    d[0] = 0.0
    for k in range(1, n):
        # z' = L^2 x - L z + L u  (4.7), forward Euler
        z += ts * (gain * gain * x[k - 1] - gain * z + gain * u[k - 1])
        d[k] = gain * x[k] - z  # (4.8)
    return d


def high_gain_uio_input(x: np.ndarray, u: np.ndarray, sample_time_s: float, gain: float) -> np.ndarray:
    """Kolmanovsky's unknown input observer, eq. (4.7)-(4.8), discretised by forward Euler.

    z' = L^2 x - L z + L u,   d_hat = L x - z,

    so that d_hat' = L (d - d_hat): the estimate follows the true input through a
    first-order lag of time constant 1/L, and measurement noise on x reaches d_hat
    multiplied by L.
    """
    return _uio_loop(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(u, dtype=float),
                     float(sample_time_s), float(gain))
