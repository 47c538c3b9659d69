"""Zero-phase first-order low pass (6.23)-(6.25)."""

import numpy as np
import pytest
import scipy.signal as ss

from sweeps.filters import (
    first_order_lowpass,
    lowpass_coefficient,
    lowpass_time_constant_s,
    zero_phase_lowpass,
)

TS = 1e-3


def test_coefficient_eq_6_24_6_25():
    tau = lowpass_time_constant_s(10.0)
    assert tau == pytest.approx(1 / (2 * np.pi * 10.0))
    assert lowpass_coefficient(TS, 10.0) == pytest.approx(TS / (tau + TS))


def test_single_pass_matches_lfilter_with_settled_start():
    y = np.random.default_rng(1).normal(size=2000).cumsum()
    a = lowpass_coefficient(TS, 20.0)
    b_, a_ = [a], [1.0, -(1.0 - a)]
    ref, _ = ss.lfilter(b_, a_, y, zi=ss.lfilter_zi(b_, a_) * y[0])
    assert np.max(np.abs(first_order_lowpass(y, a) - ref)) < 1e-10


def test_matches_scipy_filtfilt():
    y = np.random.default_rng(2).normal(size=20000) + np.sin(np.arange(20000) * TS * 2 * np.pi)
    a = lowpass_coefficient(TS, 5.0)
    ref = ss.filtfilt([a], [1.0, -(1.0 - a)], y, padtype=None)
    out = zero_phase_lowpass(y, TS, 5.0)
    assert np.max(np.abs(out - ref)) < 1e-10


def test_zero_phase_lag_on_a_sine_and_squared_magnitude():
    fc, f = 5.0, 2.0
    t = np.arange(0, 20, TS)
    y = np.sin(2 * np.pi * f * t)
    out = zero_phase_lowpass(y, TS, fc)
    core = slice(len(t) // 4, 3 * len(t) // 4)  # away from the ends
    # lag from the cross-correlation peak, resolved to a sample
    xc = np.correlate(out[core], y[core], mode="full")
    lag = np.argmax(xc) - (len(y[core]) - 1)
    assert lag == 0
    # a single causal pass does lag (sanity: the test can tell the difference)
    one = first_order_lowpass(y, lowpass_coefficient(TS, fc))
    xc1 = np.correlate(one[core], y[core], mode="full")
    assert np.argmax(xc1) - (len(y[core]) - 1) > 5
    # magnitude: |H|^2 of the discrete first-order filter at f
    a = lowpass_coefficient(TS, fc)
    z = np.exp(1j * 2 * np.pi * f * TS)
    h2 = abs(a / (1 - (1 - a) / z)) ** 2
    gain = np.std(out[core]) / np.std(y[core])
    assert gain == pytest.approx(h2, rel=2e-3)


def test_columns_filtered_independently():
    y = np.random.default_rng(3).normal(size=(500, 3))
    out = zero_phase_lowpass(y, TS, 50.0)
    for j in range(3):
        assert np.allclose(out[:, j], zero_phase_lowpass(y[:, j], TS, 50.0))


def test_constant_signal_is_unchanged():
    assert np.allclose(zero_phase_lowpass(np.full(100, 3.5), TS, 1.0), 3.5)


@pytest.mark.parametrize("kw, match", [
    (dict(sample_time_s=0.0), "sample_time_s"),
    (dict(cutoff_hz=-1.0), "cutoff_hz"),
    (dict(cutoff_hz=float("nan")), "cutoff_hz"),
])
def test_bad_parameters(kw, match):
    args = dict(sample_time_s=TS, cutoff_hz=10.0)
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        zero_phase_lowpass(np.zeros(10), **args)


def test_non_finite_sample_named_by_index():
    y = np.zeros(10)
    y[7] = np.nan
    with pytest.raises(ValueError, match="index 7"):
        zero_phase_lowpass(y, TS, 10.0)
