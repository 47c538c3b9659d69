"""Temperature correction (6.1) and the back-pressure compensator hook."""

import numpy as np
import pytest

from sweeps.corrections import (
    BackPressureCompensator,
    apply_back_pressure_compensation,
    eta_v_at_temperature,
    no_back_pressure_compensation,
    remove_back_pressure_effect,
    temperature_correction,
    temperature_correction_factor,
)


def test_direction_hotter_charge_is_corrected_down():
    # measured at 330 K, map reference 300 K: CF = sqrt(300/330) < 1
    assert temperature_correction_factor(330.0, 300.0) == pytest.approx(np.sqrt(300 / 330))
    assert temperature_correction(0.9, 330.0, 300.0) == pytest.approx(0.9 * np.sqrt(300 / 330))
    assert temperature_correction(0.9, 270.0, 300.0) > 0.9
    assert temperature_correction(0.9, 300.0, 300.0) == 0.9


def test_round_trip_and_nan():
    eta = np.array([0.8, np.nan, 0.95])
    t = np.array([310.0, 320.0, 290.0])
    ref = temperature_correction(eta, t, 298.15)
    assert np.isnan(ref[1])
    assert np.allclose(eta_v_at_temperature(ref, t, 298.15)[[0, 2]], eta[[0, 2]])


def test_sqrt_law_consistency():
    """Correcting two measurements of one engine at different T_im gives one map value."""
    eta_ref = 0.88
    for t_im in (280.0, 300.0, 340.0):
        measured = eta_ref * np.sqrt(t_im / 300.0)  # Heywood's square-root law
        assert temperature_correction(measured, t_im, 300.0) == pytest.approx(eta_ref)


def test_bad_temperature():
    with pytest.raises(ValueError, match="t_ref_k"):
        temperature_correction(0.9, 300.0, 0.0)
    with pytest.raises(ValueError, match="> 0 K"):
        temperature_correction([0.9], [-1.0], 300.0)


def test_back_pressure_identity_by_default():
    eta = np.array([0.8, 0.9])
    assert np.array_equal(remove_back_pressure_effect(eta, [1.2e5, 1.3e5], 1.1e5), eta)
    assert no_back_pressure_compensation(np.zeros(3), 1.0).shape == (3,)


def test_user_compensator_applied_multiplicatively_and_inverted():
    def f(p_em, p_ebp):
        return 1.0 - 0.2 * (p_em - p_ebp) / 1e5

    assert isinstance(f, BackPressureCompensator)
    eta_map = np.array([0.85, 0.9])
    p_em, p_ebp = np.array([1.3e5, 1.6e5]), 1.1e5
    measured = apply_back_pressure_compensation(eta_map, p_em, p_ebp, f)
    assert np.allclose(measured, eta_map * np.array([0.96, 0.9]))
    assert np.allclose(remove_back_pressure_effect(measured, p_em, p_ebp, f), eta_map)


def test_compensator_bad_output():
    with pytest.raises(ValueError, match="compensator"):
        remove_back_pressure_effect([0.9], [1e5], [1e5], lambda a, b: np.zeros_like(a))
