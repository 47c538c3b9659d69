"""Automatic covariance tuning of an AEKF on steady-state data (6.2)-(6.3), thesis Sec. 6.3.1.

On steady-state data the true parameter is constant, so the spread of the estimate
theta_hat is what q_theta lets through from the measurement noise. The tuner runs
the filter, measures that spread (6.2) and moves q_theta towards the spread the
user asked for (6.3), until q_theta stops moving.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np


def parameter_sample_variance(theta_hat) -> float:
    """Sample variance of the identified parameter, eq. (6.2).

    s^2 = 1/N sum theta_i^2 - (1/N sum theta_i)^2
    """
    th = np.asarray(theta_hat, dtype=float)
    th = th[np.isfinite(th)]
    if th.size == 0:
        return float("nan")
    c = th - th.mean()  # the centred form of (6.2): same value, no cancellation
    return float(np.mean(c * c))


@dataclass
class TuningResult:
    """Outcome of :func:`tune_q_theta`.

    Attributes
    ----------
    q_theta : float
        Tuned random-walk variance.
    variance : float
        s^2 of theta_hat at ``q_theta`` (6.2).
    converged : bool
        |q[j] - q[j-1]| <= threshold reached within ``max_iter``.
    history : list of (q_theta, s^2)
    """

    q_theta: float
    variance: float
    converged: bool
    history: list[tuple[float, float]] = field(default_factory=list)


def tune_q_theta(run_filter: Callable[[float], np.ndarray], desired_variance: float,
                 q_theta0: float, *, k_cov: float | None = None, threshold: float | None = None,
                 max_iter: int = 60, discard: int = 0) -> TuningResult:
    """Tune q_theta so that var(theta_hat) on steady-state data is ``desired_variance``, eq. (6.3).

    q_theta[j] = q_theta[j-1] + K_cov * (s^2_desired - s^2[j])     until |dq| <= threshold

    Parameters
    ----------
    run_filter : callable
        ``run_filter(q_theta) -> theta_hat`` on the steady-state data set.
    desired_variance : float
        s^2_desired of theta_hat (units of theta squared).
    q_theta0 : float
        Starting value, > 0.
    k_cov : float, optional
        Gain K_cov of (6.3). Default ``q_theta0 / s^2(q_theta0)``, the secant
        slope through the origin: s^2 grows sub-linearly in q_theta, so this gain
        is conservative above q_theta0 and the iteration does not overshoot there.
    threshold : float, optional
        Convergence threshold on |q[j] - q[j-1]|; default ``1e-3 * q[j]`` (relative,
        since q_theta spans orders of magnitude between filters).
    max_iter : int
        Iterations before giving up (``converged=False``).
    discard : int
        Leading samples of theta_hat ignored (filter start-up).
    """
    if not (q_theta0 > 0 and desired_variance > 0):
        raise ValueError("tune_q_theta: q_theta0 and desired_variance must be > 0")
    q = float(q_theta0)
    s2 = parameter_sample_variance(run_filter(q)[discard:])
    history = [(q, s2)]
    if k_cov is None:
        k_cov = q / s2 if s2 > 0 else 1.0
    for _ in range(max_iter):
        q_new = q + k_cov * (desired_variance - s2)  # (6.3)
        if q_new <= 0.0:  # (6.3) can step below zero far above the target: halve instead
            q_new = 0.5 * q
        step = abs(q_new - q)
        q = q_new
        s2 = parameter_sample_variance(run_filter(q)[discard:])
        history.append((q, s2))
        if step <= (threshold if threshold is not None else 1e-3 * q):
            return TuningResult(q, s2, True, history)
    return TuningResult(q, s2, False, history)
