"""Fidelity targets of issue 2, checked as properties of the simulation.

A dual-ramp sweep p_im 0.3 -> 2.0 bar at 3000 rpm (default engine, instruments
noise-free so the figures are the physics, not the noise), driven by the simulator's
feed-forward driver. What the thesis's 1-D reference model did:

* 3 s ramps: the MAF meter misses the cylinder flow by >= 10 % (thesis: up to 30 %),
  and even a mass-based observer with exact volumes and true temperatures keeps >= 2 %
  (thesis: up to 6 %) because of the gas dynamics it cannot see;
* the MAF error shrinks roughly in proportion to the ramp rate (30 s), and further at 120 s;
* 30 s ramps: the true (transient) eta_v, dual-ramp averaged, is within 0.05-0.5 % of the
  steady-state eta_v at its worst point, and worse at 1000 rpm than at 3000 rpm;
* method.md 2.4: on a single 30 s ramp at 3000 rpm the true eta_v is within ~0.3 % of
  steady state, rising sharply for shorter ramps and at low speed.
"""

import numpy as np
import pytest

from simulator import EngineSimulator, run_schedule
from simulator.drive import dual_ramp_driver
# one implementation of the figures: the same functions `cellctl sim fidelity` prints
from simulator.fidelity import dra_eta_v_error as dra_error
from simulator.fidelity import mass_observer_error, peak_maf_error
from simulator.fidelity import ramp_eta_v_errors as ramp_errors
from tests.simulator.conftest import with_changes


def sweep(eng, speed_rpm, p_max_pa, t_ramp_s, t_hold_s=10.0):
    drv, duration = dual_ramp_driver(eng, speed_rpm, 0.3e5, p_max_pa, t_ramp_s,
                                     t_low_s=t_hold_s, t_high_s=t_hold_s)
    sim = EngineSimulator(eng, seed=1)
    sim.reset(speed_rpm=speed_rpm, p_im_pa=0.3e5)
    return run_schedule(sim, duration, drv, 100.0)


GRID_3000 = np.linspace(0.35e5, 1.95e5, 17)
GRID_1000 = np.linspace(0.35e5, 0.9e5, 12)


@pytest.fixture(scope="module")
def runs(quiet_engine):
    return {t: sweep(quiet_engine, 3000.0, 2.0e5, t) for t in (3.0, 30.0, 120.0)}


def test_ramps_track_the_target(runs):
    for t_ramp, df in runs.items():
        err = (df["true_p_im_pa"] - df["p_im_target_pa"]).abs().max()
        assert err < 10e3, f"{t_ramp} s ramp: p_im off target by {err:.0f} Pa"
        assert df["true_p_im_pa"].max() > 1.95e5 and df["true_p_im_pa"].min() < 0.31e5


def test_3s_ramp_maf_misses_cylinder_flow_by_10_percent(runs):
    assert peak_maf_error(runs[3.0]) >= 0.10


def test_maf_error_shrinks_about_with_the_ramp_rate(runs):
    e3, e30, e120 = (peak_maf_error(runs[t]) for t in (3.0, 30.0, 120.0))
    # ten times slower: error between 1/30 and 1/3 of the fast one ("roughly in proportion")
    assert e3 / 30.0 < e30 < e3 / 3.0
    assert e120 < e30


def test_3s_ramp_mass_observer_with_exact_volumes_keeps_2_percent(runs, quiet_engine):
    assert mass_observer_error(runs[3.0], quiet_engine.volumes_m3) >= 0.02


def test_observer_residual_comes_from_the_unmodelled_gas_dynamics(quiet_engine):
    """Switching the cells off (lumped volumes) takes most of the observer residual away."""
    lumped = with_changes(quiet_engine, gas_dynamics={"enabled": False})
    e_lumped = mass_observer_error(sweep(lumped, 3000.0, 2.0e5, 3.0, t_hold_s=3.0), lumped.volumes_m3)
    e_cells = mass_observer_error(sweep(quiet_engine, 3000.0, 2.0e5, 3.0, t_hold_s=3.0),
                                  quiet_engine.volumes_m3)
    assert e_lumped < 0.6 * e_cells


@pytest.fixture(scope="module")
def dra_3000(runs, quiet_engine):
    return dra_error(runs[30.0], quiet_engine, 3000.0, GRID_3000)


@pytest.fixture(scope="module")
def run_1000(quiet_engine):
    return sweep(quiet_engine, 1000.0, 0.95e5, 30.0)


def test_30s_ramp_dual_ramp_averaged_true_eta_v_is_near_steady_state(dra_3000):
    assert 0.0005 <= dra_3000 <= 0.005


def test_transient_eta_v_is_worse_at_1000_rpm(dra_3000, quiet_engine, run_1000):
    dra_1000 = dra_error(run_1000, quiet_engine, 1000.0, GRID_1000)
    assert dra_1000 > dra_3000
    assert dra_1000 <= 0.01


def test_single_30s_ramp_true_eta_v_within_about_0p3_percent_of_steady_state(runs, quiet_engine, run_1000):
    """method.md 2.4: ~0.3 % at 30 s ramps (3000 rpm), rising sharply below 30 s and at low speed.

    Measured (engine file as shipped): 0.21 % up / 0.35 % down at 30 s; 0.68 / 0.88 % at
    10 s; 0.81 / 0.94 % at 1000 rpm, 30 s. The previous calibration (port wall 40 K/bar,
    0.12/100 K, exponent 2, exhaust-temperature sensitivity 0.25, slope lead 0.25 cycle)
    gave 0.49 / 0.81 % at 30 s, so this fails on it.
    """
    e30 = ramp_errors(runs[30.0], quiet_engine, 3000.0, GRID_3000)
    single_30 = max(e30["up"], e30["down"])
    assert 0.001 <= single_30 <= 0.004, e30
    e10 = ramp_errors(sweep(quiet_engine, 3000.0, 2.0e5, 10.0), quiet_engine, 3000.0, GRID_3000)
    assert max(e10["up"], e10["down"]) > 2.0 * single_30, (e10, e30)
    e1000 = ramp_errors(run_1000, quiet_engine, 1000.0, GRID_1000)
    assert max(e1000["up"], e1000["down"]) > 2.0 * single_30, (e1000, e30)


def test_switching_the_transient_effects_off_leaves_a_quasi_steady_eta_v(quiet_engine, run_1000):
    """Without the lagging exhaust wall, port walls and slope term, eta_v ~ steady state.

    At 1000 rpm below the boost knee (so no turbo lag in p_em) these three are all of the
    transient eta_v: measured 0.28 % DRA / 0.94 % single ramp with them, 0.001 % / 0.07 %
    without. (At 3000 rpm the turbo's spool-up lag of p_em, 0.3-0.5 % on a single 30 s ramp
    at the throttled-to-boosted knee, remains and partly cancels against the thermal lags.)
    """
    below_knee = np.linspace(0.35e5, 0.85e5, 11)
    steady_like = with_changes(
        quiet_engine, exhaust={"wall_lag_enabled": False},
        volumetric_efficiency={"port_wall_enabled": False, "transient_enabled": False})
    on = ramp_errors(run_1000, quiet_engine, 1000.0, below_knee)
    off = ramp_errors(sweep(steady_like, 1000.0, 0.95e5, 30.0), steady_like, 1000.0, below_knee)
    assert off["dra"] < 0.2 * on["dra"], (on, off)
    assert max(off["up"], off["down"]) < 0.2 * max(on["up"], on["down"]), (on, off)


def test_the_internal_step_is_converged(quiet_engine):
    """A 4x finer step changes the 3 s-ramp figures by well under their own size."""
    fine = with_changes(quiet_engine, numerics={"dt_s": quiet_engine.numerics.dt_s / 4})
    a = sweep(quiet_engine, 3000.0, 2.0e5, 3.0, t_hold_s=3.0)
    b = sweep(fine, 3000.0, 2.0e5, 3.0, t_hold_s=3.0)
    assert peak_maf_error(a) == pytest.approx(peak_maf_error(b), rel=0.02)
    assert mass_observer_error(a, quiet_engine.volumes_m3) == pytest.approx(
        mass_observer_error(b, fine.volumes_m3), rel=0.1)
