"""The online observer fed chunk by chunk (sweeps.online.CausalObserver) gives the values of
one run of the chain over the whole record (online_eta_v), whatever the chunks."""

from __future__ import annotations

import numpy as np
import pytest

from sweeps.analysis import AnalysisConfig
from sweeps.errors import RecordingError
from sweeps.online import CausalObserver, ObserverGeometry, online_eta_v

R_PA2 = (400.0, 900.0, 2500.0)


def noisy_record(n: int, seed: int, with_t_c_out: bool) -> dict[str, np.ndarray]:
    """A moving air path (a p_im ramp and back, flow following it) with sensor noise."""
    rng = np.random.default_rng(seed)
    t_s = np.arange(n) * 0.01
    p_im = 40e3 + 50e3 * np.interp(t_s, [0, 5, 15, 20, 30, 1e9], [0, 0, 1, 1, 0, 0]) + rng.normal(0, 100, n)
    raw = {"speed_rpm": 2000.0 + rng.normal(0, 1, n), "mdot_maf_kg_s": 0.03 * p_im / 1e5 + rng.normal(0, 5e-5, n),
           "p1_pa": 99e3 + rng.normal(0, 20, n), "t1_k": 300.0 + rng.normal(0, 0.1, n),
           "p2_pa": 98e3 + 0.1 * p_im + rng.normal(0, 200, n), "t2_k": 310.0 + rng.normal(0, 0.1, n),
           "p_im_pa": p_im, "t_im_k": 305.0 + rng.normal(0, 0.1, n)}
    if with_t_c_out:
        raw["t_c_out_k"] = 340.0 + rng.normal(0, 0.1, n)
    return raw


@pytest.mark.parametrize("hot_fraction, config", [
    (0.0, AnalysisConfig()),
    (0.3, AnalysisConfig()),  # two-zone boost volume: the compressor-outlet temperature too
    (0.0, AnalysisConfig(filter_cutoff_hz=None, reconstruct_temperatures=False)),
])
def test_chunk_by_chunk_gives_the_values_of_one_run_over_the_whole_record(hot_fraction, config):
    n = 4000
    raw = noisy_record(n, seed=3, with_t_c_out=hot_fraction > 0)
    geometry = ObserverGeometry(2e-3, (1e-3, 2e-3, 3e-3), 287.05, 0.01, hot_fraction)
    p_all, eta_all = online_eta_v(raw, geometry, R_PA2, config)
    rng = np.random.default_rng(7)
    # chunks of 1 to 40 samples (single samples too), the first of two
    cuts = np.unique(np.r_[0, 2, np.cumsum(rng.integers(1, 40, n // 10)), n])
    cuts = cuts[cuts <= n]
    chain = CausalObserver(geometry, R_PA2, config)
    parts = [chain.feed({k: v[a:b] for k, v in raw.items()}) for a, b in zip(cuts[:-1], cuts[1:])]
    p_chunks = np.concatenate([p for p, _ in parts])
    eta_chunks = np.concatenate([e for _, e in parts])
    assert chain.n_samples == n and eta_chunks.size == n
    assert np.all(np.isfinite(eta_chunks)) and np.ptp(eta_chunks[100:]) > 0.01  # the chain did move
    np.testing.assert_allclose(p_chunks, p_all, rtol=1e-12, atol=0)
    np.testing.assert_allclose(eta_chunks, eta_all, rtol=1e-12, atol=1e-15)


def test_the_first_chunk_needs_two_samples_and_bad_samples_are_refused():
    geometry = ObserverGeometry(2e-3, (1e-3, 2e-3, 3e-3), 287.05, 0.01, 0.0)
    raw = noisy_record(300, seed=1, with_t_c_out=False)
    chain = CausalObserver(geometry, R_PA2)
    with pytest.raises(ValueError, match="at least two"):
        chain.feed({k: v[:1] for k, v in raw.items()})
    assert [a.size for a in chain.feed({k: v[:0] for k, v in raw.items()})] == [0, 0]
    chain.feed({k: v[:30] for k, v in raw.items()})
    bad = {k: v[30:].copy() for k, v in raw.items()}
    bad["p_im_pa"][:] = -1.0  # a gauge pressure (the low pass follows it below zero)
    with pytest.raises(RecordingError, match="p_im_pa"):
        chain.feed(bad)


def test_the_chains_states_are_refused_with_the_offline_smoother():
    from sweeps.observers.aekf import AekfTuning, aekf_chain

    x = np.full(10, 1.0)
    tuning = (AekfTuning(1e-12, 1e-9, 1.0),) * 3
    with pytest.raises(ValueError, match="forward only"):
        aekf_chain(x, x * 1e5, x * 300, x * 1e5, x * 300, x * 5e4, x * 300, x * 2000, (1e-3, 2e-3, 3e-3), 2e-3,
                   287.05, 0.01, tuning, smooth=True, states=tuple(np.full(5, np.nan) for _ in range(3)))
