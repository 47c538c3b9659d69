"""The stepping API of docs/architecture.md works end to end on the default engine."""

import math

import pytest

from simulator import (Actuators, EngineSimulator, FaultSpec, load_engine, run_schedule,
                       steady_state)
from sweeps import schema


@pytest.fixture(scope="module")
def eng():
    return load_engine()


@pytest.fixture(scope="module")
def sim(eng):
    return EngineSimulator(eng, seed=3)


def test_engine_geometry_matches_the_thesis_engine(eng):
    assert eng.displacement_m3 == pytest.approx(998e-6, rel=2e-3)
    assert eng.volumes_m3[1:] == (0.006, 0.00125)


def test_sensor_and_truth_channels_are_the_schema_channels(sim):
    s = sim.sensors()
    assert set(s) == set(schema.SENSORS) | set(schema.ACTUATORS)
    assert set(sim.truth()) == set(schema.TRUTH)
    assert all(math.isfinite(v) for v in s.values())


def test_reset_settles_at_the_requested_manifold_pressure(sim):
    sim.reset(speed_rpm=2000.0, p_im_pa=70e3)
    assert sim.time_s == 0.0
    assert sim.truth()["true_p_im_pa"] == pytest.approx(70e3, rel=1e-3)
    sim.advance(0.5)
    assert sim.time_s == pytest.approx(0.5)
    assert sim.truth()["true_p_im_pa"] == pytest.approx(70e3, rel=2e-3)


def test_opening_the_throttle_raises_manifold_pressure_and_flow(sim):
    sim.reset(speed_rpm=3000.0, p_im_pa=50e3)
    before = sim.truth()
    sim.command(Actuators(throttle_deg=sim.sensors()["throttle_deg"] + 5.0))
    for _ in range(100):
        sim.advance(0.01)
    after = sim.truth()
    assert after["true_p_im_pa"] > before["true_p_im_pa"] * 1.1
    assert after["true_mdot_cyl_kg_s"] > before["true_mdot_cyl_kg_s"] * 1.1


def test_dropout_fault_reads_nan_then_recovers(sim):
    sim.reset(speed_rpm=3000.0, p_im_pa=50e3)
    sim.inject(FaultSpec(kind="dropout", channel="p_im_pa", start_s=0.05, end_s=0.1))
    sim.advance(0.06)
    assert math.isnan(sim.sensors()["p_im_pa"])
    sim.advance(0.06)
    assert math.isfinite(sim.sensors()["p_im_pa"])


def test_run_schedule_records_a_schema_recording(eng):
    sim = EngineSimulator(eng, seed=0)
    pt = steady_state(eng, 3000.0, 60e3)
    sim.reset(speed_rpm=3000.0, p_im_pa=60e3)
    df = run_schedule(sim, 0.5, lambda t, s: Actuators(throttle_deg=pt.throttle_deg), 100.0)
    assert len(df) == 50
    assert df["time_s"].iloc[1] == pytest.approx(0.01)
    meta = df.attrs["metadata"]
    for key in ("displacement_m3", "volumes_m3", "gas_constant_j_kg_k", "sample_rate_hz",
                "engine_name", "engine_file_sha256", "producer"):
        assert key in meta
    assert set(schema.REQUIRED) <= set(df.columns)


def test_air_mass_is_conserved_through_a_transient(eng):
    """sum of the volume masses changes by exactly (MAF flow - cylinder flow) * dt, step by step."""
    sim = EngineSimulator(eng, seed=0)
    sim.reset(speed_rpm=3000.0, p_im_pa=60e3)
    sim.command(Actuators(throttle_deg=40.0, wastegate=0.2))
    dt = sim.dt_internal_s
    t = sim.truth()
    mass = t["true_m1_kg"] + t["true_m2_kg"] + t["true_m3_kg"]
    for _ in range(1000):
        sim.advance(dt)
        s, t = sim.state_summary(), sim.truth()
        new = t["true_m1_kg"] + t["true_m2_kg"] + t["true_m3_kg"]
        assert new - mass == pytest.approx(dt * (s["mdot_maf_kg_s"] - s["mdot_cyl_kg_s"]),
                                           rel=1e-6, abs=1e-12)
        mass = new
    assert sim.truth()["true_p_im_pa"] > 90e3  # it was a real transient
