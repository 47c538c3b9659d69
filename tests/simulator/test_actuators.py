"""Actuators and dyno have physical limits and dynamics; the MAF gain error is what it says."""

import pytest

from simulator import Actuators, EngineSimulator
from tests.simulator.conftest import with_changes


@pytest.fixture()
def sim(quiet_engine):
    s = EngineSimulator(quiet_engine, seed=0)
    s.reset(speed_rpm=3000.0, p_im_pa=0.5e5)
    return s


def test_throttle_is_rate_limited_and_lags(sim, quiet_engine):
    start = sim.sensors()["throttle_deg"]
    sim.command(Actuators(throttle_deg=90.0))
    sim.advance(0.02)
    moved = sim.sensors()["throttle_deg"] - start
    assert 0.0 < moved <= quiet_engine.throttle.rate_deg_s * 0.02 + 1e-9
    sim.advance(0.5)
    assert sim.sensors()["throttle_deg"] == pytest.approx(90.0, abs=0.1)


def test_demands_are_clipped_to_the_physical_range(sim, quiet_engine):
    sim.command(Actuators(throttle_deg=140.0, wastegate=-3.0, ivo_deg=500.0))
    sim.advance(1.0)
    s = sim.sensors()
    assert s["throttle_deg"] == pytest.approx(90.0, abs=0.1)
    assert s["wastegate"] == pytest.approx(0.0, abs=1e-3)
    assert s["ivo_deg"] == pytest.approx(quiet_engine.cams.ivo_max_deg, abs=0.1)


def test_dyno_speed_follows_with_finite_response(sim, quiet_engine):
    sim.command(Actuators(speed_demand_rpm=3500.0))
    sim.advance(0.1)
    s = sim.sensors()
    assert s["speed_demand_rpm"] == 3500.0
    assert 3000.0 < s["speed_rpm"] < 3000.0 + quiet_engine.dyno.rate_rpm_s * 0.1 + 1.0
    sim.advance(3.0)
    assert sim.sensors()["speed_rpm"] == pytest.approx(3500.0, abs=5.0)


def test_cam_phasers_are_rate_limited(sim, quiet_engine):
    ivo0 = sim.sensors()["ivo_deg"]
    sim.command(Actuators(ivo_deg=ivo0 + 20.0, evc_deg=sim.sensors()["evc_deg"] - 20.0))
    sim.advance(0.02)
    assert 0.0 < sim.sensors()["ivo_deg"] - ivo0 <= quiet_engine.cams.rate_deg_s * 0.02 + 1e-9
    sim.advance(2.0)
    assert sim.sensors()["ivo_deg"] == pytest.approx(ivo0 + 20.0, abs=0.1)


def test_maf_gain_error_reads_high_by_that_fraction(quiet_engine):
    biased = with_changes(quiet_engine, sensors={"maf_gain_error": 0.01})
    sim = EngineSimulator(biased, seed=0)
    sim.reset(speed_rpm=3000.0, p_im_pa=0.8e5)
    sim.advance(0.1)
    ratio = sim.sensors()["mdot_maf_kg_s"] / sim.truth()["true_mdot_cyl_kg_s"]
    assert ratio == pytest.approx(1.01, abs=5e-4)


def test_a_non_finite_demand_is_refused_and_the_state_survives(sim):
    with pytest.raises(ValueError, match="non-finite"):
        sim.command(Actuators(throttle_deg=float("nan")))
    sim.advance(0.1)
    assert all(v == v for v in sim.sensors().values())
