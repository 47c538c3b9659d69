"""Augmented extended Kalman filters (AEKF): joint state and parameter estimation.

Every filter here has the same two-state structure (thesis Sec. 4.3.3): the state
x = [m, theta] is a mass-like state ``m`` plus an unknown parameter ``theta`` that
follows a random walk, and the measurement is linear in ``m``: y = H0 * m (H0 = R*T/V
for a volume, i.e. y is the pressure). The state transition is

    m[k]     = f(m[k-1], theta[k-1], u[k-1])         F = [[df/dm, df/dtheta],
    theta[k] = theta[k-1] + w_theta                        [0,     1       ]]

so one scalar kernel, :func:`aekf_step`, carries the Kalman recursion (4.18) with
Q = diag(q_m, q_theta) (4.19) for all of them, and each filter is a short numba loop
that only supplies f and its Jacobian. Scalar form (no small-matrix numpy calls)
because a 1 kHz sweep has ~3e5 samples per filter.

Filters:

* :func:`aekf_case_study` - the chapter-4 example x' = x*theta + u (4.23);
* :func:`aekf_intake_pipe` - volume 1, theta1 = compressor flow (5.14)-(5.15);
* :func:`aekf_boost_volume` - volume 2, theta2 = Cd*A_th (5.16)-(5.17), Psi (3.3)-(3.4);
* :func:`aekf_manifold` - volume 3, theta3 = eta_v (5.18)-(5.19);
* :func:`aekf_chain` - the three in series, each one's outflow the next one's inflow;
* :func:`rts_smooth` - the backward Rauch-Tung-Striebel pass for offline use (the
  whole record is known), which removes the random-walk parameter's lag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

GAMMA_AIR = 1.4
#: initial variance of theta of the chain's filters: (kg/s)^2, m^4, (-)^2 (order of theta squared)
P0_THETA = (1e-6, 1e-8, 1e-2)


# --------------------------------------------------------------------------- kernel
@njit(cache=True, inline="always")
def aekf_step(m_pred, theta, p00, p01, p11, f00, f01, q_m, q_theta, y, h0, r):
    """One AEKF predict/update of a 2-state [m, theta] filter, eq. (4.18)-(4.19).

    Parameters
    ----------
    m_pred : float
        Predicted mass-like state f(x[k-1|k-1], u[k-1]).
    theta : float
        theta[k-1|k-1] (random walk: its prediction is itself).
    p00, p01, p11 : float
        Covariance P[k-1|k-1] (symmetric; p10 = p01).
    f00, f01 : float
        Jacobian entries df/dm and df/dtheta at x[k-1|k-1]; row 2 of F is [0, 1].
    q_m, q_theta : float
        Process variances Q = diag(q_m, q_theta) (4.19).
    y : float
        Measurement at k.
    h0 : float
        Measurement matrix H = [h0, 0] (y = h0 * m).
    r : float
        Measurement variance R.

    Returns
    -------
    m, theta, p00, p01, p11, nu, s : float
        Updated state and covariance P[k|k], the innovation nu = y - h0*m_pred and
        its variance s = H P[k|k-1] H' + R.
    """
    # P[k|k-1] = F P F' + Q
    a00 = f00 * p00 + f01 * p01
    a01 = f00 * p01 + f01 * p11
    pp00 = a00 * f00 + a01 * f01 + q_m
    pp01 = a01
    pp11 = p11 + q_theta
    nu = y - h0 * m_pred
    s = h0 * h0 * pp00 + r
    if not s > 0.0:  # degenerate (noise-free data, zero gradient): predict only
        return m_pred, theta, pp00, pp01, pp11, nu, s
    # K = P H' / S
    k0 = pp00 * h0 / s
    k1 = pp01 * h0 / s
    # P[k|k] = (I - K H) P[k|k-1]
    c = 1.0 - k0 * h0
    return (m_pred + k0 * nu, theta + k1 * nu,
            c * pp00, c * pp01, pp11 - k1 * h0 * pp01, nu, s)


@njit(cache=True, inline="always")
def _psi_fast(pr, inv_g, gm1_over_g, coef, pr_crit, psi_choked):
    """Psi of (3.3)-(3.4) with the gamma constants precomputed; one log, two exp."""
    if pr <= pr_crit:
        return psi_choked
    if pr >= 1.0:
        return 0.0
    lp = math.log(pr)
    return math.exp(lp * inv_g) * math.sqrt(coef * (1.0 - math.exp(lp * gm1_over_g)))


@njit(cache=True, inline="always")
def _psi_constants(gamma):
    pr_crit = (2.0 / (gamma + 1.0)) ** (gamma / (gamma - 1.0))
    psi_choked = math.sqrt(gamma) * (2.0 / (gamma + 1.0)) ** ((gamma + 1.0) / (2.0 * (gamma - 1.0)))
    return 1.0 / gamma, (gamma - 1.0) / gamma, 2.0 * gamma / (gamma - 1.0), pr_crit, psi_choked


@njit(cache=True)
def compressible_flow_function(pr, gamma):
    """Psi(pr) of the compressible restriction flow, eq. (3.3)-(3.4).

    mdot = Cd*A * p_in / sqrt(R*T_in) * Psi(p_out/p_in); choked below the critical
    pressure ratio (2/(g+1))^(g/(g-1)). Reverse flow (pr >= 1) is treated as zero flow.
    """
    inv_g, gm1_g, coef, pr_crit, psi_choked = _psi_constants(gamma)
    return _psi_fast(pr, inv_g, gm1_g, coef, pr_crit, psi_choked)


def psi(pr: np.ndarray, gamma: float = GAMMA_AIR) -> np.ndarray:
    """Vectorised :func:`compressible_flow_function` (3.3)-(3.4) for arrays of pr."""
    pr = np.asarray(pr, dtype=float)
    pr_crit = (2.0 / (gamma + 1.0)) ** (gamma / (gamma - 1.0))
    prc = np.clip(pr, pr_crit, 1.0)
    sub = prc ** (1.0 / gamma) * np.sqrt(2.0 * gamma / (gamma - 1.0) * (1.0 - prc ** ((gamma - 1.0) / gamma)))
    return np.where(pr >= 1.0, 0.0, sub)


# --------------------------------------------------------------------------- filters
@dataclass(frozen=True)
class AekfTuning:
    """Covariances of one 2-state filter: Q = diag(q_m, q_theta) (4.19), R, and P0."""

    q_m: float
    q_theta: float
    r: float
    p0_m: float = 0.0
    p0_theta: float = 1.0


@njit(cache=True)
def aekf_case_study(u, y, ts, q_x, q_theta, r, x0, theta0, p0_theta):
    """AEKF of the chapter-4 example x' = x*theta + u, eq. (4.23) with (4.18).

    x[k] = x[k-1] + Ts*(x[k-1]*theta[k-1] + u[k-1]),  theta a random walk, y = x.
    Returns (x_hat, theta_hat, nu, s).
    """
    n = y.shape[0]
    xs = np.empty(n)
    th = np.empty(n)
    nus = np.zeros(n)
    ss = np.zeros(n)
    x, t = x0, theta0
    p00, p01, p11 = 0.0, 0.0, p0_theta
    xs[0], th[0] = x, t
    for k in range(1, n):
        m_pred = x + ts * (x * t + u[k - 1])
        x, t, p00, p01, p11, nus[k], ss[k] = aekf_step(
            m_pred, t, p00, p01, p11, 1.0 + ts * t, ts * x, q_x, q_theta, y[k], 1.0, r)
        xs[k], th[k] = x, t
    return xs, th, nus, ss


@njit(cache=True, nogil=True)
def rts_smooth(ms, th, p00, p01, p11, m_pred, f00, f01, q_m, q_theta):
    """Rauch-Tung-Striebel fixed-interval smoother for the 2-state [m, theta] filters.

    Offline the whole record is available, so the forward AEKF (4.18) can be followed
    by the backward RTS pass: C[k] = P[k|k] F[k+1]' P[k+1|k]^-1,
    x[k|N] = x[k|k] + C[k] (x[k+1|N] - x[k+1|k]). It removes the lag of the random-walk
    parameter (the forward filter's theta trails a changing outflow) without adding
    noise. Inputs are the forward pass's updated states and covariances, its predicted
    mass m[k|k-1] and the Jacobian entries used at each step (theta[k|k-1] = theta[k-1|k-1]).
    Returns (m_smoothed, theta_smoothed).
    """
    n = ms.shape[0]
    m_s = ms.copy()
    t_s = th.copy()
    for k in range(n - 2, -1, -1):
        a, b, d = p00[k], p01[k], p11[k]
        g0, g1 = f00[k + 1], f01[k + 1]
        # P[k+1|k] = F P F' + Q
        a00 = g0 * a + g1 * b
        a01 = g0 * b + g1 * d
        q00 = a00 * g0 + a01 * g1 + q_m
        q01 = a01
        q11 = d + q_theta
        det = q00 * q11 - q01 * q01
        if not det > 0.0:
            continue
        # P F' and C = P F' inv(P[k+1|k])
        h00 = a * g0 + b * g1
        h10 = b * g0 + d * g1
        c00 = (h00 * q11 - b * q01) / det
        c01 = (b * q00 - h00 * q01) / det
        c10 = (h10 * q11 - d * q01) / det
        c11 = (d * q00 - h10 * q01) / det
        dm = m_s[k + 1] - m_pred[k + 1]
        dt = t_s[k + 1] - th[k]
        m_s[k] = ms[k] + c00 * dm + c01 * dt
        t_s[k] = th[k] + c10 * dm + c11 * dt
    return m_s, t_s


@njit(cache=True, nogil=True)
def aekf_intake_pipe(mdot_maf, p1, t1, v1, gas_r, ts, q_m, q_theta, r, p0_theta, smooth=False, state=None):
    """Intake-pipe AEKF (5.14)-(5.15): theta1 = compressor flow mdot_c [kg/s].

    m1[k] = m1[k-1] + Ts*(mdot_MAF[k-1] - theta1[k-1]),  y = p1 = m1*R*T1/V1.
    ``smooth``: follow with :func:`rts_smooth` (offline). ``state``: see :func:`aekf_chain`
    (forward only). Returns (m1_hat, theta1_hat = mdot_c, nu, s); nu, s always from the
    forward pass.
    """
    n = p1.shape[0]
    ms = np.empty(n)
    th = np.empty(n)
    nus = np.zeros(n)
    ss = np.zeros(n)
    c00, c01, c11, mp, fa, fb = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    m = p1[0] * v1 / (gas_r * t1[0])
    t = mdot_maf[0]  # start from steady state: outflow = inflow
    p00, p01, p11 = 0.0, 0.0, p0_theta
    if state is not None:
        if not math.isnan(state[0]):
            m, t, p00, p01, p11 = state[0], state[1], state[2], state[3], state[4]
    ms[0], th[0], c00[0], c01[0], c11[0], mp[0], fa[0], fb[0] = m, t, p00, p01, p11, m, 1.0, -ts
    for k in range(1, n):
        m_pred = m + ts * (mdot_maf[k - 1] - t)
        m, t, p00, p01, p11, nus[k], ss[k] = aekf_step(
            m_pred, t, p00, p01, p11, 1.0, -ts, q_m, q_theta, p1[k], gas_r * t1[k] / v1, r)
        ms[k], th[k], c00[k], c01[k], c11[k], mp[k], fa[k], fb[k] = m, t, p00, p01, p11, m_pred, 1.0, -ts
    if state is not None:
        state[0], state[1], state[2], state[3], state[4] = m, t, p00, p01, p11
    if smooth:
        ms, th = rts_smooth(ms, th, c00, c01, c11, mp, fa, fb, q_m, q_theta)
    return ms, th, nus, ss


@njit(cache=True, nogil=True)
def aekf_boost_volume(mdot_c, p2, t2, t2_mass, p3, v2, gas_r, ts, q_m, q_theta, r, p0_theta, gamma,
                      smooth=False, state=None):
    """Boost-volume AEKF (5.16)-(5.17): theta2 = effective throttle area Cd*A_th [m^2].

    m2[k] = m2[k-1] + Ts*(mdot_c[k-1] - theta2[k-1] * p2[k]/sqrt(R*T2[k]) * Psi(p3[k]/p2[k])),
    y = p2 = m2*R*T_m/V2. ``mdot_c`` is the intake-pipe filter's theta1. ``t2`` is the
    gas temperature at the throttle (its flow law); ``t2_mass`` the mass-mean temperature
    of the volume (:func:`sweeps.observers.mass_uie.boost_volume_temperature`; pass
    ``t2`` again for the single-zone volume of (5.17)).
    Returns (m2_hat, theta2_hat, mdot_th_hat, nu, s); mdot_th_hat = theta2[k|k] * g[k]
    (forward), or theta2[k|N] * g[k+1] with ``smooth`` (the smoothed parameter belongs to
    the interval k -> k+1). ``state``: see :func:`aekf_chain` (forward only).
    """
    n = p2.shape[0]
    ms = np.empty(n)
    th = np.empty(n)
    gs = np.empty(n)
    nus = np.zeros(n)
    ss = np.zeros(n)
    c00, c01, c11, mp, fa, fb = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    inv_g, gm1_g, coef, pr_crit, psi_choked = _psi_constants(gamma)
    g = p2[0] / math.sqrt(gas_r * t2[0]) * _psi_fast(p3[0] / p2[0], inv_g, gm1_g, coef, pr_crit, psi_choked)
    m = p2[0] * v2 / (gas_r * t2_mass[0])
    t = mdot_c[0] / g if g > 0.0 else 0.0
    p00, p01, p11 = 0.0, 0.0, p0_theta
    if state is not None:
        if not math.isnan(state[0]):
            m, t, p00, p01, p11 = state[0], state[1], state[2], state[3], state[4]
    ms[0], th[0], gs[0], c00[0], c01[0], c11[0], mp[0], fa[0], fb[0] = m, t, g, p00, p01, p11, m, 1.0, -ts * g
    for k in range(1, n):
        g = p2[k] / math.sqrt(gas_r * t2[k]) * _psi_fast(p3[k] / p2[k], inv_g, gm1_g, coef, pr_crit, psi_choked)
        m_pred = m + ts * (mdot_c[k - 1] - t * g)
        m, t, p00, p01, p11, nus[k], ss[k] = aekf_step(
            m_pred, t, p00, p01, p11, 1.0, -ts * g, q_m, q_theta, p2[k], gas_r * t2_mass[k] / v2, r)
        ms[k], th[k], gs[k], c00[k], c01[k], c11[k], mp[k], fa[k], fb[k] = m, t, g, p00, p01, p11, m_pred, 1.0, -ts * g
    if state is not None:
        state[0], state[1], state[2], state[3], state[4] = m, t, p00, p01, p11
    if not smooth:
        return ms, th, th * gs, nus, ss
    ms, th = rts_smooth(ms, th, c00, c01, c11, mp, fa, fb, q_m, q_theta)
    # The smoothed theta[k] is the parameter of the interval k -> k+1, whose outflow the
    # model writes with g[k+1]; th[k] * g[k] would lag the flow by one sample of g and,
    # while p2 moves, misstate the storage by ~3 % (tests/sweeps/test_aekf.py).
    flow = np.empty(n)
    for k in range(n - 1):
        flow[k] = th[k] * gs[k + 1]
    flow[n - 1] = th[n - 1] * gs[n - 1]
    return ms, th, flow, nus, ss


@njit(cache=True, nogil=True)
def aekf_manifold(mdot_th, p3, t3, speed_rpm, v3, v_d, gas_r, ts, q_m, q_theta, r, p0_theta, smooth=False,
                  state=None):
    """Manifold AEKF (5.18)-(5.19): theta3 = volumetric efficiency eta_v [-].

    m3[k] = m3[k-1] + Ts*(mdot_th[k-1] - eta_v[k-1] * m3[k-1] * V_d*n[k-1]/(120*V3)),
    y = p3 = m3*R*T3/V3. ``mdot_th`` is the boost-volume filter's throttle flow.
    Returns (m3_hat, eta_v_hat, mdot_cyl_hat, nu, s); mdot_cyl_hat is (3.43) with
    the filtered mass, eta_v * m3 * V_d * n / (120 * V3). ``state``: see :func:`aekf_chain`
    (forward only).
    """
    n = p3.shape[0]
    ms = np.empty(n)
    th = np.empty(n)
    nus = np.zeros(n)
    ss = np.zeros(n)
    c00, c01, c11, mp, fa, fb = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    m = p3[0] * v3 / (gas_r * t3[0])
    c = v_d * speed_rpm[0] / (120.0 * v3)
    t = mdot_th[0] / (m * c) if m * c > 0.0 else 0.0
    p00, p01, p11 = 0.0, 0.0, p0_theta
    if state is not None:
        if not math.isnan(state[0]):
            m, t, p00, p01, p11 = state[0], state[1], state[2], state[3], state[4]
    ms[0], th[0], c00[0], c01[0], c11[0], mp[0], fa[0], fb[0] = m, t, p00, p01, p11, m, 1.0, 0.0
    for k in range(1, n):
        c = v_d * speed_rpm[k - 1] / (120.0 * v3)
        m_pred = m + ts * (mdot_th[k - 1] - t * m * c)
        f0, f1 = 1.0 - ts * t * c, -ts * m * c
        m, t, p00, p01, p11, nus[k], ss[k] = aekf_step(
            m_pred, t, p00, p01, p11, f0, f1, q_m, q_theta, p3[k], gas_r * t3[k] / v3, r)
        ms[k], th[k], c00[k], c01[k], c11[k], mp[k], fa[k], fb[k] = m, t, p00, p01, p11, m_pred, f0, f1
    if state is not None:
        state[0], state[1], state[2], state[3], state[4] = m, t, p00, p01, p11
    if smooth:
        ms, th = rts_smooth(ms, th, c00, c01, c11, mp, fa, fb, q_m, q_theta)
    flow = np.empty(n)
    for k in range(n):
        flow[k] = th[k] * ms[k] * v_d * speed_rpm[k] / (120.0 * v3)
    return ms, th, flow, nus, ss


# --------------------------------------------------------------------------- the chain
@dataclass
class AekfChainResult:
    """Outputs of :func:`aekf_chain`: the three filters in series.

    ``innovation_*`` are nu[k] (Pa), ``innovation_var_*`` their predicted variance
    s[k] (Pa^2); sample 0 carries no innovation (nu = s = 0).
    """

    mdot_c_kg_s: np.ndarray
    throttle_area_m2: np.ndarray
    mdot_th_kg_s: np.ndarray
    eta_v: np.ndarray
    mdot_cyl_kg_s: np.ndarray
    m_kg: tuple[np.ndarray, np.ndarray, np.ndarray]
    innovation: dict[str, np.ndarray]
    innovation_var: dict[str, np.ndarray]


def aekf_chain(mdot_maf_kg_s, p1_pa, t1_k, p2_pa, t2_k, p_im_pa, t_im_k, speed_rpm,
               volumes_m3, displacement_m3, gas_constant_j_kg_k, sample_time_s,
               tuning: tuple[AekfTuning, AekfTuning, AekfTuning],
               gamma: float = GAMMA_AIR, smooth: bool = False, t2_mass_k=None,
               states=None) -> AekfChainResult:
    """The online air-path observer (5.14)-(5.19): three AEKFs in series.

    Intake pipe -> boost volume -> manifold; the estimated outflow of each is the
    inflow of the next. Each filter has its own ``AekfTuning`` (Q, R, P0).

    Parameters
    ----------
    mdot_maf_kg_s, p1_pa, t1_k, p2_pa, t2_k, p_im_pa, t_im_k, speed_rpm : array_like
        Sampled signals (gas temperatures, i.e. after thermocouple reconstruction).
    volumes_m3 : (V1, V2, V3)
    displacement_m3, gas_constant_j_kg_k, sample_time_s : float
    tuning : three AekfTuning, in chain order
    smooth : bool
        Offline: follow each filter by the RTS smoother (:func:`rts_smooth`) before
        its outflow feeds the next one. Removes the random-walk lag; innovations
        (and so the consistency checks) stay those of the forward filters.
    t2_mass_k : array_like, optional
        Mass-mean temperature of the boost volume (two zones,
        :func:`sweeps.observers.mass_uie.boost_volume_temperature`); default ``t2_k``.
    states : three float arrays of shape (5,), optional
        To feed a record chunk by chunk (the online observer; forward only, not with
        ``smooth``): each filter's [m, theta, P00, P01, P11], updated in place to those
        at this call's last sample. All NaN (``np.full(5, np.nan)``) on the first call:
        the filters start at the first sample as without ``states``. On a later call
        the signals' first sample is the earlier call's last one (its inputs drive the
        step to the next sample; its outputs repeat the earlier call's last ones). The
        results are those of one call over the whole record.
    """
    # the filters release the GIL (nogil): the online observer runs them on a thread of its
    # own beside a 100 Hz control loop, which must not wait for them
    f = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    maf, p1, t1, p2, t2, p3, t3, n = map(f, (mdot_maf_kg_s, p1_pa, t1_k, p2_pa, t2_k,
                                             p_im_pa, t_im_k, speed_rpm))
    t2m = t2 if t2_mass_k is None else f(t2_mass_k)
    v1, v2, v3 = (float(v) for v in volumes_m3)
    gr, ts = float(gas_constant_j_kg_k), float(sample_time_s)
    a, b, c = tuning
    sm = bool(smooth)
    if states is not None and sm:
        raise ValueError("aekf_chain: states (chunk by chunk) is forward only, not with smooth=True")
    s_1, s_2, s_3 = (None, None, None) if states is None else states
    m1, mdot_c, nu1, s1 = aekf_intake_pipe(maf, p1, t1, v1, gr, ts, a.q_m, a.q_theta, a.r, a.p0_theta, sm,
                                           s_1)
    m2, area, mdot_th, nu2, s2 = aekf_boost_volume(mdot_c, p2, t2, t2m, p3, v2, gr, ts, b.q_m, b.q_theta,
                                                   b.r, b.p0_theta, float(gamma), sm, s_2)
    m3, eta, mdot_cyl, nu3, s3 = aekf_manifold(mdot_th, p3, t3, n, v3, float(displacement_m3), gr, ts,
                                               c.q_m, c.q_theta, c.r, c.p0_theta, sm, s_3)
    names = ("intake_pipe", "boost_volume", "manifold")
    return AekfChainResult(mdot_c, area, mdot_th, eta, mdot_cyl, (m1, m2, m3),
                           dict(zip(names, (nu1, nu2, nu3))), dict(zip(names, (s1, s2, s3))))


@njit(cache=True)
def _innovation_sums(nu, s, skip):
    # one pass: normalised innovation z = nu/sqrt(s); sums for mean, variance, lag-1
    n = 0
    sz = szz = szl = snn = 0.0
    z_prev = 0.0
    have_prev = False
    sz_first = sz_last = 0.0
    for k in range(skip, nu.shape[0]):
        if s[k] > 0.0:
            z = nu[k] / math.sqrt(s[k])
            if have_prev:
                szl += z * z_prev
            else:
                sz_first = z
            n += 1
            sz += z
            szz += z * z
            snn += nu[k] * nu[k]
            z_prev = z
            sz_last = z
            have_prev = True
    return n, sz, szz, szl, snn, sz_first, sz_last


def innovation_statistics(nu: np.ndarray, s: np.ndarray, skip: int = 1) -> tuple[float, float, float, float]:
    """Mean, variance and lag-1 autocorrelation of z = nu/sqrt(s), and RMS of nu.

    A consistent filter has white normalised innovations: mean ~0, variance ~1,
    lag-1 autocorrelation ~0 (the usual chi-square / whiteness checks).
    """
    n, sz, szz, szl, snn, z0, zn = _innovation_sums(np.ascontiguousarray(nu, dtype=float),
                                                    np.ascontiguousarray(s, dtype=float), int(skip))
    if n < 3:
        return (float("nan"),) * 4
    mean = sz / n
    var = szz / n - mean * mean
    den = szz - n * mean * mean
    # sum (z_k - m)(z_{k-1} - m) over the n-1 adjacent pairs
    num = szl - mean * (2.0 * sz - z0 - zn) + (n - 1) * mean * mean
    rho = num / den if den > 0 else float("nan")
    return float(mean), float(var), float(rho), float(math.sqrt(snn / n))
