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

from sweeps.observers.aekf import P0_THETA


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
                 max_iter: int = 60, discard: int = 0, log_space: bool = True) -> TuningResult:
    """Tune q_theta so that var(theta_hat) on steady-state data is ``desired_variance``, eq. (6.3).

    q_theta[j] = q_theta[j-1] + K_cov * (s^2_desired - s^2[j])     until |dq| <= threshold

    With ``log_space=True`` (default) the same fixed-point iteration runs on
    log q_theta and log s^2: s^2 grows like a power of q_theta, so a fixed K_cov on
    the linear scale either crawls or overshoots across the decades q_theta spans,
    while in log space K_cov ~ 1 / (d log s^2 / d log q) works from any start.
    ``log_space=False`` is the literal thesis form.

    Parameters
    ----------
    run_filter : callable
        ``run_filter(q_theta) -> theta_hat`` on the steady-state data set.
    desired_variance : float
        s^2_desired of theta_hat (units of theta squared).
    q_theta0 : float
        Starting value, > 0.
    k_cov : float, optional
        Gain K_cov of (6.3). Default: log space 1.5; linear ``q_theta0 / s^2(q_theta0)``.
    threshold : float, optional
        Convergence threshold on |q[j] - q[j-1]|; default ``1e-3 * q[j]`` (relative,
        since q_theta spans orders of magnitude between filters).
    max_iter : int
        Iterations before giving up (``converged=False``, e.g. a spread the data
        cannot reach: then s^2 stops responding to q_theta).
    discard : int
        Leading samples of theta_hat ignored (filter start-up).
    """
    if not (q_theta0 > 0 and desired_variance > 0):
        raise ValueError("tune_q_theta: q_theta0 and desired_variance must be > 0")
    q = float(q_theta0)
    s2 = parameter_sample_variance(run_filter(q)[discard:])
    history = [(q, s2)]
    if k_cov is None:
        k_cov = 1.5 if log_space else (q / s2 if s2 > 0 else 1.0)
    for _ in range(max_iter):
        if log_space:
            if not s2 > 0:
                return TuningResult(q, s2, False, history)
            # (6.3) on the log scale; steps limited to a factor 100 per iteration
            step_log = float(np.clip(k_cov * (np.log(desired_variance) - np.log(s2)), -4.6, 4.6))
            q_new = q * float(np.exp(step_log))
        else:
            q_new = q + k_cov * (desired_variance - s2)  # (6.3)
            if q_new <= 0.0:  # (6.3) can step below zero far above the target: halve instead
                q_new = 0.5 * q
        step = abs(q_new - q)
        q_old, s2_old = q, s2
        q = q_new
        s2 = parameter_sample_variance(run_filter(q)[discard:])
        history.append((q, s2))
        if abs(np.log(q / q_old)) > 2.0 and abs(np.log(s2 / s2_old)) < 0.01:
            # a factor e^2 in q_theta moved s^2 by < 1 %: the spread is set by the data
            # (input noise, real variation), not by q_theta; the target is out of reach
            return TuningResult(q_old, s2_old, False, history)
        if step <= (threshold if threshold is not None else 1e-3 * q):
            return TuningResult(q, s2, True, history)
    return TuningResult(q, s2, False, history)


def tune_aekf_chain(mdot_maf_kg_s, p1_pa, t1_k, p2_pa, t2_k, p_im_pa, t_im_k, speed_rpm, volumes_m3,
                    displacement_m3: float, gas_constant_j_kg_k: float, sample_time_s: float,
                    r_pa2: tuple[float, float, float], desired_rel_std: tuple[float, float, float] = (5e-3, 5e-3, 2e-3),
                    q_theta0: tuple[float, float, float] = (1e-8, 1e-10, 1e-6), discard_s: float = 1.0,
                    q_mass: tuple[float, float, float] = (0.0, 0.0, 0.0)):
    """Tune q_theta of the three AEKFs of the chain on one steady-state record (6.2)-(6.3).

    Signals are those the analysis feeds the chain (filtered, gas temperatures). The
    filters are tuned in series order, each on the tuned outflow of the one before,
    so the desired spread (relative std of theta_hat: compressor flow, throttle area,
    eta_v) holds for the chain as it runs. Returns (tuple of AekfTuning, tuple of
    TuningResult).
    """
    from sweeps.observers.aekf import AekfTuning, aekf_boost_volume, aekf_intake_pipe, aekf_manifold

    c = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731
    maf, p1, t1, p2, t2, p3, t3, n = map(c, (mdot_maf_kg_s, p1_pa, t1_k, p2_pa, t2_k, p_im_pa, t_im_k, speed_rpm))
    v1, v2, v3 = (float(v) for v in volumes_m3)
    gr, ts, vd = float(gas_constant_j_kg_k), float(sample_time_s), float(displacement_m3)
    k0 = int(round(discard_s / ts))
    def tune(run, i):
        first = run(q_theta0[i])
        desired = (desired_rel_std[i] * float(np.mean(first[k0:]))) ** 2
        return tune_q_theta(run, desired, q_theta0[i], discard=k0)

    # in series: 1 intake pipe (theta1 = mdot_c), 2 boost volume (Cd*A_th), 3 manifold (eta_v)
    res1 = tune(lambda q: aekf_intake_pipe(maf, p1, t1, v1, gr, ts, q_mass[0], q, r_pa2[0], P0_THETA[0])[1], 0)
    mdot_c = aekf_intake_pipe(maf, p1, t1, v1, gr, ts, q_mass[0], res1.q_theta, r_pa2[0], P0_THETA[0])[1]
    boost = lambda q: aekf_boost_volume(mdot_c, p2, t2, t2, p3, v2, gr, ts, q_mass[1], q, r_pa2[1], P0_THETA[1], 1.4)  # noqa: E731
    res2 = tune(lambda q: boost(q)[1], 1)
    mdot_th = boost(res2.q_theta)[2]
    res3 = tune(lambda q: aekf_manifold(mdot_th, p3, t3, n, v3, vd, gr, ts, q_mass[2], q, r_pa2[2], P0_THETA[2])[1], 2)
    results = (res1, res2, res3)
    tunings = tuple(AekfTuning(qm, res.q_theta, r, p0_theta=p) for qm, res, r, p in zip(q_mass, results, r_pa2, P0_THETA))
    return tunings, results
