"""Covariance auto-tuning (6.2)-(6.3) on steady-state data."""

import numpy as np
import pytest

from sweeps.observers.aekf import aekf_manifold
from sweeps.observers.lumped_model import lumped_sweep_recording
from sweeps.observers.tuning import parameter_sample_variance, tune_q_theta


def test_sample_variance_is_eq_6_2():
    x = np.array([1.0, 2.0, 4.0, 7.0])
    assert parameter_sample_variance(x) == pytest.approx(np.mean(x ** 2) - np.mean(x) ** 2)


@pytest.fixture(scope="module")
def steady_manifold():
    df = lumped_sweep_recording(steady_p_im_pa=70e3, duration_s=5.0, noise={"p_im_pa": 30.0}, seed=4)
    m = df.attrs["metadata"]
    c = {k: df[k].to_numpy() for k in ("true_mdot_th_kg_s", "p_im_pa", "t_im_k", "speed_rpm")}

    def run(q_theta):
        return aekf_manifold(c["true_mdot_th_kg_s"], c["p_im_pa"], c["t_im_k"], c["speed_rpm"], m["volumes_m3"][2],
                             m["displacement_m3"], m["gas_constant_j_kg_k"], 1.0 / m["sample_rate_hz"], 0.0,
                             q_theta, 30.0 ** 2, 1e-4)[1]
    return run, float(df["true_eta_v"].iloc[0])


@pytest.mark.parametrize("log_space", [True, False])
def test_tuning_reaches_the_desired_spread_of_eta_v(steady_manifold, log_space):
    run, eta_true = steady_manifold
    desired = (2e-3) ** 2  # std of eta_v 0.002
    res = tune_q_theta(run, desired, q_theta0=1e-9, discard=1000, log_space=log_space)
    assert res.converged
    assert res.variance == pytest.approx(desired, rel=0.1)
    theta = run(res.q_theta)[1000:]
    assert np.mean(theta) == pytest.approx(eta_true, rel=2e-3)  # unbiased on steady data
    # a tighter spread needs a smaller q_theta
    tighter = tune_q_theta(run, desired / 4, q_theta0=res.q_theta, discard=1000)
    assert tighter.q_theta < res.q_theta


def test_tuning_rejects_nonsense():
    with pytest.raises(ValueError):
        tune_q_theta(lambda q: np.zeros(3), -1.0, 1e-6)


def test_chain_tuning_on_simulated_steady_state_hits_each_desired_spread():
    """(6.2)-(6.3) as the thesis uses it: once per engine, on steady-state data from the cell."""
    simulator = pytest.importorskip("simulator")
    from sweeps.filters import zero_phase_lowpass
    from sweeps.observers.aekf import AekfTuning, aekf_chain
    from sweeps.observers.tuning import tune_aekf_chain

    eng = simulator.load_engine()
    sp = simulator.steady_state(eng, 3000.0, 70e3)
    sim = simulator.EngineSimulator(eng, seed=2)
    sim.reset(speed_rpm=3000.0, p_im_pa=70e3)
    hold = simulator.Actuators(throttle_deg=sp.throttle_deg, wastegate=sp.wastegate, speed_demand_rpm=3000.0,
                               ivo_deg=sp.ivo_deg, evc_deg=sp.evc_deg)
    df = simulator.run_schedule(sim, 8.0, lambda t, s: hold, sample_rate_hz=100.0)
    m, ts = df.attrs["metadata"], 0.01
    names = ("mdot_maf_kg_s", "p1_pa", "t1_k", "p2_pa", "t2_k", "p_im_pa", "t_im_k", "speed_rpm")
    f = [zero_phase_lowpass(df[k].to_numpy(), ts, 5.0) for k in names]
    r_pa2 = (100.0, 1e4, 1e4)
    rel = (3e-4, 2e-3, 1e-3)
    tunings, results = tune_aekf_chain(*f, m["volumes_m3"], m["displacement_m3"], m["gas_constant_j_kg_k"], ts,
                                       r_pa2=r_pa2, desired_rel_std=rel)
    assert all(res.converged for res in results)
    chain = aekf_chain(*f, m["volumes_m3"], m["displacement_m3"], m["gas_constant_j_kg_k"], ts, tunings)
    k0 = 100
    for theta, want in ((chain.mdot_c_kg_s, rel[0]), (chain.throttle_area_m2, rel[1]), (chain.eta_v, rel[2])):
        got = np.std(theta[k0:]) / np.mean(theta[k0:])
        assert got == pytest.approx(want, rel=0.15), (got, want)
    assert np.mean(chain.eta_v[k0:]) == pytest.approx(float(df["true_eta_v"].mean()), rel=5e-3)
    assert isinstance(tunings[2], AekfTuning) and tunings[2].r == r_pa2[2]
    # a spread far above what q_theta can produce (the estimate already follows the data) is reported, not chased
    _, results = tune_aekf_chain(*f, m["volumes_m3"], m["displacement_m3"], m["gas_constant_j_kg_k"], ts,
                                 r_pa2=r_pa2, desired_rel_std=(5e-2, 2e-3, 1e-3))
    assert not results[0].converged and len(results[0].history) < 10
