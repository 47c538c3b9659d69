"""The AEKF kernel against the textbook matrix form, and the chain on lumped-model data."""

import numpy as np
import pytest

from sweeps.observers.aekf import (AekfTuning, aekf_boost_volume, aekf_chain, aekf_step,
                                   compressible_flow_function, innovation_statistics, psi)
from sweeps.observers.lumped_model import lumped_sweep_recording


def matrix_aekf(x, P, F, fx, Q, H, R, y):
    """(4.18) written with numpy matrices, the way a textbook states it."""
    P = F @ P @ F.T + Q
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    nu = y - H @ fx
    return fx + K @ nu, (np.eye(2) - K @ H) @ P, nu, S


def test_scalar_kernel_equals_matrix_recursion():
    rng = np.random.default_rng(3)
    for _ in range(200):
        a = rng.normal(size=(2, 2))
        P = a @ a.T + 0.1 * np.eye(2)
        f00, f01 = rng.normal(1.0, 0.3), rng.normal(0.0, 0.5)
        F = np.array([[f00, f01], [0.0, 1.0]])
        m_pred, theta = rng.normal(), rng.normal()
        q_m, q_th, r, h0, y = rng.uniform(0, 0.1), rng.uniform(0, 0.1), rng.uniform(0.01, 1), rng.normal(2, 0.5), rng.normal()
        x_ref, P_ref, nu_ref, S_ref = matrix_aekf(None, P, F, np.array([m_pred, theta]), np.diag([q_m, q_th]),
                                                  np.array([[h0, 0.0]]), np.array([[r]]), np.array([y]))
        m, th, p00, p01, p11, nu, s = aekf_step(m_pred, theta, P[0, 0], P[0, 1], P[1, 1], f00, f01,
                                                q_m, q_th, y, h0, r)
        np.testing.assert_allclose([m, th], x_ref, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose([[p00, p01], [p01, p11]], P_ref, rtol=1e-9, atol=1e-12)
        assert nu == pytest.approx(nu_ref[0]) and s == pytest.approx(S_ref[0, 0])


def test_psi_choked_subsonic_and_closed():
    g = 1.4
    pr_crit = (2 / (g + 1)) ** (g / (g - 1))
    choked = np.sqrt(g) * (2 / (g + 1)) ** ((g + 1) / (2 * (g - 1)))
    v = psi(np.array([0.1, 0.3, pr_crit, pr_crit + 1e-9, 0.9, 1.0, 1.2]))
    assert v[0] == pytest.approx(choked) and v[1] == pytest.approx(choked)
    assert v[3] == pytest.approx(choked, rel=1e-6)  # continuous at the critical ratio
    assert 0 < v[4] < choked and v[5] == 0.0 and v[6] == 0.0
    for pr in (0.2, 0.6, 0.95):
        assert compressible_flow_function(pr, g) == pytest.approx(float(psi(np.array([pr]))[0]))


def _chain_inputs(df):
    m = df.attrs["metadata"]
    cols = [df[k].to_numpy() for k in ("mdot_maf_kg_s", "p1_pa", "t1_k", "p2_pa", "t2_k", "p_im_pa", "t_im_k",
                                       "speed_rpm")]
    return cols, m["volumes_m3"], m["displacement_m3"], m["gas_constant_j_kg_k"], 1.0 / m["sample_rate_hz"]


TUNING = (AekfTuning(0.0, 1e-8, 1.0), AekfTuning(0.0, 1e-10, 1.0), AekfTuning(0.0, 1e-6, 1.0))


@pytest.mark.parametrize("p_im_pa", [40e3, 95e3, 180e3])
def test_chain_on_steady_state_returns_true_eta_v(p_im_pa):
    df = lumped_sweep_recording(steady_p_im_pa=p_im_pa, duration_s=3.0)
    cols, vols, vd, r, ts = _chain_inputs(df)
    res = aekf_chain(*cols, vols, vd, r, ts, TUNING)
    true = df["true_eta_v"].to_numpy()
    np.testing.assert_allclose(res.eta_v[-1000:], true[-1000:], rtol=1e-6)
    np.testing.assert_allclose(res.mdot_c_kg_s[-1000:], df["true_mdot_c_kg_s"].to_numpy()[-1000:], rtol=1e-6)
    np.testing.assert_allclose(res.mdot_cyl_kg_s[-1000:], df["true_mdot_cyl_kg_s"].to_numpy()[-1000:], rtol=1e-6)


def test_chain_starting_off_steady_state_converges_to_true_eta_v():
    df = lumped_sweep_recording(steady_p_im_pa=80e3, duration_s=3.0)
    cols, vols, vd, r, ts = _chain_inputs(df)
    cols[0] = cols[0].copy()
    cols[0][:50] *= 1.3  # a wrong MAF at the start: every filter begins off the truth
    res = aekf_chain(*cols, vols, vd, r, ts, TUNING)
    true = df["true_eta_v"].to_numpy()
    assert abs(res.eta_v[40] / true[40] - 1) > 0.05
    assert abs(res.eta_v[-1] / true[-1] - 1) < 1e-4


def test_chain_tracks_eta_v_through_a_sweep():
    df = lumped_sweep_recording(t_ramp_s=10.0, t_low_s=2.0, t_high_s=2.0)
    cols, vols, vd, r, ts = _chain_inputs(df)
    res = aekf_chain(*cols, vols, vd, r, ts, TUNING)
    err = np.abs(res.eta_v / df["true_eta_v"].to_numpy() - 1) * 100
    assert err[100:].max() < 0.5, err[100:].max()
    # the throttle area estimate is the true one: mdot_th / (p2/sqrt(R T2) Psi(p3/p2))
    g = cols[3] / np.sqrt(r * cols[4]) * psi(cols[5] / cols[3])
    true_area = df["true_mdot_th_kg_s"].to_numpy() / g
    assert np.max(np.abs(res.throttle_area_m2[100:] / true_area[100:] - 1)) < 0.01


def test_smaller_q_theta_gives_smoother_estimate_on_noisy_steady_data():
    df = lumped_sweep_recording(steady_p_im_pa=100e3, duration_s=4.0, noise={"p2_pa": 50.0})
    cols, vols, vd, r, ts = _chain_inputs(df)
    p2, t2, p3, maf = cols[3], cols[4], cols[5], cols[0]
    spreads = []
    for q in (1e-12, 1e-11, 1e-10):
        _, area, _, _, _ = aekf_boost_volume(maf, p2, t2, t2, p3, vols[1], r, ts, 0.0, q, 50.0 ** 2, 1e-8, 1.4)
        spreads.append(np.std(area[1000:]))
    assert spreads[0] < spreads[1] < spreads[2]


def test_innovation_statistics_of_white_noise():
    rng = np.random.default_rng(0)
    s = np.full(20000, 4.0)
    nu = rng.normal(0, 2.0, s.size)
    mean, var, rho, rms = innovation_statistics(nu, s)
    assert abs(mean) < 0.03 and abs(var - 1) < 0.05 and abs(rho) < 0.03 and rms == pytest.approx(2.0, rel=0.03)
    # coloured innovations are flagged
    nu_c = np.convolve(nu, np.ones(5) / 5, mode="same")
    assert innovation_statistics(nu_c, s)[2] > 0.5


def test_rts_smoother_equals_filterpy_on_the_linear_intake_pipe_filter():
    """With no inflow the intake-pipe filter is linear: compare with filterpy's KF + RTS smoother."""
    from filterpy.kalman import KalmanFilter

    from sweeps.observers.aekf import aekf_intake_pipe

    rng = np.random.default_rng(5)
    n, ts, v1, gas_r = 400, 0.01, 3.5e-3, 287.05
    t1 = 300.0 + rng.normal(0, 1.0, n)  # time-varying H
    m_true = 4e-3 - 1e-4 * np.arange(n) * ts  # emptying at 1e-4 kg/s
    p1 = m_true * gas_r * t1 / v1 + rng.normal(0, 20.0, n)
    q_m, q_th, r, p0 = 1e-16, 1e-10, 400.0, 1e-6
    m_f, th_f, _, _ = aekf_intake_pipe(np.zeros(n), p1, t1, v1, gas_r, ts, q_m, q_th, r, p0, False)
    m_s, th_s, _, _ = aekf_intake_pipe(np.zeros(n), p1, t1, v1, gas_r, ts, q_m, q_th, r, p0, True)

    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.x = np.array([p1[0] * v1 / (gas_r * t1[0]), 0.0])
    kf.P = np.diag([0.0, p0])
    kf.F = np.array([[1.0, -ts], [0.0, 1.0]])
    kf.Q = np.diag([q_m, q_th])
    kf.R = np.array([[r]])
    xs, ps = [kf.x.copy()], [kf.P.copy()]
    for k in range(1, n):
        kf.predict()
        kf.update(np.array([p1[k]]), H=np.array([[gas_r * t1[k] / v1, 0.0]]))
        xs.append(kf.x.copy())
        ps.append(kf.P.copy())
    xs, ps = np.array(xs), np.array(ps)
    np.testing.assert_allclose(th_f, xs[:, 1], rtol=1e-6, atol=1e-10)
    xsm, _, _, _ = kf.rts_smoother(xs, ps)
    np.testing.assert_allclose(m_s, xsm[:, 0], rtol=1e-9)
    np.testing.assert_allclose(th_s, xsm[:, 1], rtol=1e-5, atol=1e-9)
    # and smoothing does help: the smoothed outflow is closer to the true 1e-4 kg/s
    assert np.sqrt(np.mean((th_s[50:] - 1e-4) ** 2)) < 0.7 * np.sqrt(np.mean((th_f[50:] - 1e-4) ** 2))


def test_smoothed_chain_removes_the_lag_on_a_noisy_sweep():
    df = lumped_sweep_recording(t_ramp_s=10.0, t_low_s=2.0, t_high_s=2.0, noise={"p_im_pa": 30.0, "p2_pa": 30.0})
    cols, vols, vd, r, ts = _chain_inputs(df)
    tun = (AekfTuning(0.0, 1e-9, 30.0 ** 2), AekfTuning(0.0, 1e-12, 30.0 ** 2), AekfTuning(0.0, 1e-8, 30.0 ** 2))
    true = df["true_eta_v"].to_numpy()
    err = {}
    for smooth in (False, True):
        res = aekf_chain(*cols, vols, vd, r, ts, tun, smooth=smooth)
        err[smooth] = np.sqrt(np.mean((res.eta_v[500:-500] / true[500:-500] - 1) ** 2)) * 100
    assert err[True] < 0.5 * err[False], err


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=15, deadline=None)
@given(p_im_pa=st.floats(25e3, 230e3), speed_rpm=st.floats(1000.0, 6500.0))
def test_property_chain_returns_true_eta_v_at_any_steady_point(p_im_pa, speed_rpm):
    df = lumped_sweep_recording(steady_p_im_pa=p_im_pa, speed_rpm=speed_rpm, duration_s=1.0, sample_rate_hz=200.0)
    cols, vols, vd, r, ts = _chain_inputs(df)
    for smooth in (False, True):
        res = aekf_chain(*cols, vols, vd, r, ts, TUNING, smooth=smooth)
        np.testing.assert_allclose(res.eta_v, df["true_eta_v"].to_numpy(), rtol=1e-6)


@pytest.mark.parametrize("smooth", [False, True])
def test_boost_filter_recovers_the_throttle_flow_while_the_volume_fills_and_empties(smooth):
    """Exact, noise-free mass balance: p2 rises and falls, the throttle flow is constant.

    The smoothed theta[k] belongs to the interval k -> k+1, whose outflow the model writes
    with g[k+1]; reporting theta[k] * g[k] instead misstated the storage by ~3 % (the
    observer's throttled-region residual on the single ramps of the simulated engine).
    """
    ts, n = 0.01, 9000
    t = np.arange(n) * ts
    v2, r_gas, temp = 0.006, 287.05, 300.0
    p2 = 1.0e5 + 0.5e5 * np.sin(np.pi * t / t[-1]) ** 2
    m2 = p2 * v2 / (r_gas * temp)
    mdot_th = np.full(n, 0.03)
    mdot_c = np.empty(n)
    mdot_c[:-1] = mdot_th[:-1] + np.diff(m2) / ts  # the discrete balance of the filter's model
    mdot_c[-1] = mdot_c[-2]
    temps = np.full(n, temp)
    _, _, flow, _, _ = aekf_boost_volume(mdot_c, p2, temps, temps, 0.8 * p2, v2, r_gas, ts, 0.0, 1e-10, 100.0,
                                         1e-8, 1.4, smooth)
    storage = np.abs(np.diff(m2) / ts)[1000:8000].mean()
    for part in (slice(1000, 4000), slice(5000, 8000)):  # filling, emptying
        assert abs((flow[part] - mdot_th[part]).mean()) < 1e-3 * storage
