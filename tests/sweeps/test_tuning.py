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


def test_tuning_reaches_the_desired_spread_of_eta_v(steady_manifold):
    run, eta_true = steady_manifold
    desired = (2e-3) ** 2  # std of eta_v 0.002
    res = tune_q_theta(run, desired, q_theta0=1e-9, discard=1000)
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
