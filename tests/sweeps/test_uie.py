"""Offline mass-based UIE (5.7)-(5.13) and the isothermal variant (5.2)-(5.3)."""

import numpy as np
import pytest

from sweeps.observers.isothermal import isothermal_error, isothermal_uie_chain
from sweeps.observers.lumped_model import lumped_sweep_recording
from sweeps.observers.mass_uie import (cylinder_flow_speed_density, eta_v_from_cylinder_flow,
                                       mass_uie_chain, volume_mass)
from sweeps.observers.unknown_input import backward_difference


@pytest.fixture(scope="module")
def fast_sweep():
    # 5 s ramps: strong filling and emptying, boost temperature changing quickly
    return lumped_sweep_recording(t_ramp_s=5.0, t_low_s=2.0, t_high_s=2.0, t_corner_s=1.0)


def _cols(df):
    m = df.attrs["metadata"]
    c = {k: df[k].to_numpy() for k in df.columns}
    return c, m["volumes_m3"], m["gas_constant_j_kg_k"], 1.0 / m["sample_rate_hz"], m["displacement_m3"]


def test_backward_difference_is_exact_on_a_line_and_keeps_length():
    y = 3.0 + 2.5 * np.arange(10) * 0.1
    d = backward_difference(y, 0.1)
    assert d.shape == y.shape
    np.testing.assert_allclose(d, 2.5)


def test_eta_v_and_speed_density_are_inverse():
    # 1.0 l engine at 3000 rpm, 1 bar, 300 K, eta_v 0.9: 0.9*1e5*1e-3*3000/(120*287*300) kg/s
    mdot = cylinder_flow_speed_density(0.9, 1e5, 300.0, 3000.0, 1e-3, 287.0)
    assert mdot == pytest.approx(0.9 * 1e5 * 1e-3 * 3000 / (120 * 287 * 300))
    assert eta_v_from_cylinder_flow(mdot, 1e5, 300.0, 3000.0, 1e-3, 287.0) == pytest.approx(0.9)


def test_mass_uie_recovers_every_flow_of_its_own_model(fast_sweep):
    c, vols, r, ts, vd = _cols(fast_sweep)
    fl = mass_uie_chain(c["mdot_maf_kg_s"], c["p1_pa"], c["t1_k"], c["p2_pa"], c["t2_k"], c["p_im_pa"],
                        c["t_im_k"], vols, r, ts)
    for est, true in ((fl.mdot_c_kg_s, "true_mdot_c_kg_s"), (fl.mdot_th_kg_s, "true_mdot_th_kg_s"),
                      (fl.mdot_cyl_kg_s, "true_mdot_cyl_kg_s")):
        err = np.abs(est[2:] / c[true][2:] - 1)
        assert err.max() < 2e-3, (true, err.max())
    np.testing.assert_allclose(fl.m_kg[2], c["true_m3_kg"], rtol=1e-12)
    # and the MAF flow is far from the cylinder flow on such a ramp: the observer matters
    assert np.max(np.abs(c["mdot_maf_kg_s"] / c["true_mdot_cyl_kg_s"] - 1)) > 0.05
    eta = eta_v_from_cylinder_flow(fl.mdot_cyl_kg_s, c["p_im_pa"], c["t_im_k"], c["speed_rpm"], vd, r)
    assert np.max(np.abs(eta[2:] / c["true_eta_v"][2:] - 1)) < 2e-3


def test_isothermal_observer_errs_by_eq_5_3_where_temperature_changes(fast_sweep):
    c, vols, r, ts, vd = _cols(fast_sweep)
    args = (c["mdot_maf_kg_s"], c["p1_pa"], c["t1_k"], c["p2_pa"], c["t2_k"], c["p_im_pa"], c["t_im_k"], vols, r, ts)
    mass, iso = mass_uie_chain(*args), isothermal_uie_chain(*args)
    true = c["true_mdot_th_kg_s"]
    err_mass = np.abs(mass.mdot_th_kg_s[2:] / true[2:] - 1).max()
    err_iso = np.abs(iso.mdot_th_kg_s[2:] / true[2:] - 1).max()
    assert err_iso > 5 * err_mass
    # the difference in the boost volume's outflow is the isothermal error (5.3), to first order
    e_iso_boost = isothermal_error(c["p2_pa"], c["t2_k"], vols[1], r, ts)
    diff = (iso.mdot_th_kg_s - iso.mdot_c_kg_s) - (mass.mdot_th_kg_s - mass.mdot_c_kg_s)
    scale = np.abs(e_iso_boost).max()
    assert scale > 1e-4
    assert np.abs(diff[2:] - e_iso_boost[2:]).max() < 0.02 * scale


def test_volume_mass_is_the_ideal_gas_law():
    assert volume_mass(1e5, 300.0, 1e-3, 287.0) == pytest.approx(1e5 * 1e-3 / (287 * 300))


def test_with_lagging_thermocouples_mass_observer_is_still_no_worse_than_isothermal():
    """(5.5)-(5.6): with a thermocouple lag the mass-based observer can only gain on the isothermal one."""
    df = lumped_sweep_recording(t_ramp_s=5.0, t_low_s=2.0, t_high_s=2.0, t_corner_s=1.0,
                                thermocouple_tau_s=(0.5, 0.5, 0.5))
    c, vols, r, ts, vd = _cols(df)
    args = (c["mdot_maf_kg_s"], c["p1_pa"], c["t1_k"], c["p2_pa"], c["t2_k"], c["p_im_pa"], c["t_im_k"], vols, r, ts)
    true = c["true_mdot_cyl_kg_s"]
    rms = lambda est: float(np.sqrt(np.mean((est[2:] / true[2:] - 1) ** 2)))  # noqa: E731
    err_mass = rms(mass_uie_chain(*args).mdot_cyl_kg_s)
    err_iso = rms(isothermal_uie_chain(*args).mdot_cyl_kg_s)
    assert err_mass <= err_iso
    # and with ideal sensors the gap is large: the lag is what the reconstruction (5.21) must remove
    ideal = lumped_sweep_recording(t_ramp_s=5.0, t_low_s=2.0, t_high_s=2.0, t_corner_s=1.0)
    ci, *_ = _cols(ideal)
    args_i = (ci["mdot_maf_kg_s"], ci["p1_pa"], ci["t1_k"], ci["p2_pa"], ci["t2_k"], ci["p_im_pa"], ci["t_im_k"],
              vols, r, ts)
    assert rms(mass_uie_chain(*args_i).mdot_cyl_kg_s) < 0.2 * err_mass


def test_boost_volume_temperature_is_the_mass_mean_of_two_zones():
    from sweeps.observers.mass_uie import boost_volume_temperature

    t2, tc = np.array([300.0, 310.0]), np.array([400.0, 450.0])
    np.testing.assert_array_equal(boost_volume_temperature(t2, tc, 0.0), t2)
    tm = boost_volume_temperature(t2, tc, 0.25)
    # the two zones hold the mass p V2/(R T_m) together
    np.testing.assert_allclose(1.0 / tm, 0.25 / tc + 0.75 / t2)
    assert np.all((tm > t2) & (tm < tc))
    with pytest.raises(ValueError, match="hot_fraction"):
        boost_volume_temperature(t2, tc, 1.0)


def test_two_zone_boost_mass_follows_the_simulated_engines_stored_mass():
    """Where it matters, the rate of change of m2 on a boosted ramp: one temperature (the
    cooled T2) for V2 overstates it; the two zones follow the simulator's true mass."""
    simulator = pytest.importorskip("simulator")
    drive = pytest.importorskip("simulator.drive")
    from sweeps.observers.mass_uie import boost_volume_temperature

    eng = simulator.load_engine()
    drv, duration = drive.dual_ramp_driver(eng, 3000.0, 1.0e5, 2.0e5, 10.0, smoothing=0.2)
    sim = simulator.EngineSimulator(eng, seed=0)
    sim.reset(speed_rpm=3000.0, p_im_pa=1.0e5)
    df = simulator.run_schedule(sim, duration, drv, sample_rate_hz=100.0)
    md = df.attrs["metadata"]
    v2, r = md["volumes_m3"][1], md["gas_constant_j_kg_k"]
    assert 0 < md["boost_hot_volume_m3"] < v2
    p2, t2 = df["p2_pa"].to_numpy(), df["true_t2_k"].to_numpy()
    true_rate = np.gradient(df["true_m2_kg"].to_numpy(), 0.01)
    busy = np.abs(true_rate) > 0.3 * np.abs(true_rate).max()

    def rate_ratio(hot_fraction):
        tm = boost_volume_temperature(t2, df["t_c_out_k"].to_numpy(), hot_fraction)
        rate = np.gradient(volume_mass(p2, tm, v2, r), 0.01)
        return float(np.median(rate[busy] / true_rate[busy]))

    assert rate_ratio(0.0) > 1.08
    assert rate_ratio(md["boost_hot_volume_m3"] / v2) == pytest.approx(1.0, abs=0.04)
