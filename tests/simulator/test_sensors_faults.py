"""Instruments (deterministic per seed, realistic dynamics) and injected faults."""

import math

import numpy as np
import pytest

from simulator import Actuators, EngineSimulator, FaultSpec
from simulator import layout as L


@pytest.fixture()
def sim(engine):
    s = EngineSimulator(engine, seed=11)
    s.reset(speed_rpm=3000.0, p_im_pa=1.6e5)
    return s


@pytest.fixture()
def quiet_sim(quiet_engine):
    s = EngineSimulator(quiet_engine, seed=11)
    s.reset(speed_rpm=3000.0, p_im_pa=1.6e5)
    return s


def readings(sim, n, dt=0.01, act=None):
    out = []
    for k in range(n):
        if act is not None and k == 0:
            sim.command(act)
        sim.advance(dt)
        out.append(sim.sensors())
    return out


def test_same_seed_same_readings_other_seed_other_readings(engine):
    a, b, c = (EngineSimulator(engine, seed=s) for s in (1, 1, 2))
    for s in (a, b, c):
        s.reset(speed_rpm=3000.0, p_im_pa=0.8e5)
    ra, rb, rc = (readings(s, 20, act=Actuators(throttle_deg=25.0)) for s in (a, b, c))
    assert ra == rb
    assert ra[-1]["p_im_pa"] != rc[-1]["p_im_pa"]


def test_a_reading_depends_on_time_not_on_how_often_it_is_read(engine):
    a, b = EngineSimulator(engine, seed=4), EngineSimulator(engine, seed=4)
    for s in (a, b):
        s.reset(speed_rpm=3000.0, p_im_pa=0.8e5)
    a.advance(0.05)
    for _ in range(5):
        b.advance(0.01)
        b.sensors()
    assert a.sensors() == b.sensors()


def test_pressures_are_absolute_and_noise_is_about_the_transducer_spec(sim, engine):
    r = readings(sim, 300)
    p_im = np.array([x["p_im_pa"] for x in r])
    p2 = np.array([x["p2_pa"] for x in r])
    true_p_im = sim.truth()["true_p_im_pa"]
    assert np.mean(p_im) == pytest.approx(true_p_im, rel=2e-3)
    assert np.mean(p2) == pytest.approx(1.6e5 + engine.control.dp_th_default_pa, rel=3e-3)
    span = engine.sensors.p_range_pa * engine.sensors.pressure_noise_frac_of_range
    assert 0.5 * span < np.std(p2) < 3.0 * span


def test_maf_meter_reaches_90_percent_within_its_t90(quiet_sim, quiet_engine):
    os_ = quiet_sim._ce.os
    quiet_sim._x[os_ + L.S_MAF_F] = 0.0  # a step from 0 to the settled flow
    true_flow = quiet_sim.state_summary()["mdot_maf_kg_s"]
    t90 = quiet_engine.sensors.maf_t90_s
    quiet_sim.advance(0.8 * t90)
    early = quiet_sim.sensors()["mdot_maf_kg_s"] / true_flow
    quiet_sim.advance(0.4 * t90)
    late = quiet_sim.sensors()["mdot_maf_kg_s"] / true_flow
    assert early < 0.9 < late


def test_bare_thermocouple_lags_about_0p1_s_shielded_much_slower(quiet_sim):
    os_ = quiet_sim._ce.os
    gas_im = quiet_sim.truth()["true_t_im_k"]
    gas_em = quiet_sim.state_summary()["t_em_k"]
    quiet_sim._x[os_ + L.S_TCIM] = gas_im + 10.0
    quiet_sim._x[os_ + L.S_TCEM] = gas_em + 10.0
    quiet_sim.advance(0.1)
    s = quiet_sim.sensors()
    left_bare = (s["t_im_k"] - gas_im) / 10.0
    left_shielded = (s["t_em_k"] - quiet_sim.state_summary()["t_em_k"]) / 10.0
    assert 0.2 < left_bare < 0.55  # exp(-1) for tau = 0.1 s
    assert left_shielded > 0.9


def test_manifold_pressure_carries_the_firing_frequency(engine):
    sim = EngineSimulator(engine, seed=2)
    sim.reset(speed_rpm=3000.0, p_im_pa=0.8e5)
    p = []
    for _ in range(1000):
        sim.advance(0.001)
        p.append(sim.sensors()["p_im_pa"])
    spec = np.abs(np.fft.rfft(np.asarray(p) - np.mean(p)))
    freq = np.fft.rfftfreq(len(p), 0.001)
    f_fire = engine.geometry.cylinders * 3000.0 / 120.0
    assert freq[np.argmax(spec[1:]) + 1] == pytest.approx(f_fire, abs=2.0)


def test_freeze_holds_the_reading_while_the_engine_moves(quiet_sim):
    quiet_sim.inject(FaultSpec(kind="freeze", channel="p_im_pa", start_s=0.0))
    first = quiet_sim.sensors()["p_im_pa"]
    r = readings(quiet_sim, 50, act=Actuators(throttle_deg=10.0))
    assert all(x["p_im_pa"] == first for x in r)
    assert quiet_sim.truth()["true_p_im_pa"] < 0.9 * first
    quiet_sim.clear_faults()
    assert quiet_sim.sensors()["p_im_pa"] != first


def test_spike_lasts_one_sample_and_drift_grows_linearly(quiet_sim):
    quiet_sim.inject(FaultSpec(kind="spike", channel="p2_pa", start_s=0.02, magnitude=50e3))
    quiet_sim.inject(FaultSpec(kind="drift", channel="t_im_k", start_s=0.0, magnitude=2.0))
    r = readings(quiet_sim, 100)
    p2 = np.array([x["p2_pa"] for x in r])
    assert np.sum(p2 > p2[0] + 40e3) == 1
    bias = r[-1]["t_im_k"] - quiet_sim.truth()["true_t_im_k"]
    assert bias == pytest.approx(2.0 * quiet_sim.time_s, abs=0.05)


def test_dropout_without_end_lasts_until_cleared(quiet_sim):
    quiet_sim.inject(FaultSpec(kind="dropout", channel="mdot_maf_kg_s", start_s=0.0))
    assert all(math.isnan(x["mdot_maf_kg_s"]) for x in readings(quiet_sim, 20))
    quiet_sim.clear_faults()
    assert math.isfinite(quiet_sim.sensors()["mdot_maf_kg_s"])


def test_stuck_throttle_ignores_commands(quiet_sim):
    before = quiet_sim.sensors()["throttle_deg"]
    quiet_sim.inject(FaultSpec(kind="stuck_actuator", channel="throttle_deg", start_s=0.0))
    r = readings(quiet_sim, 30, act=Actuators(throttle_deg=5.0))
    assert r[-1]["throttle_deg"] == pytest.approx(before)
    quiet_sim.clear_faults()
    assert readings(quiet_sim, 30)[-1]["throttle_deg"] == pytest.approx(5.0, abs=0.1)


def test_wastegate_stuck_closed_overboosts(quiet_sim, quiet_engine):
    quiet_sim.inject(FaultSpec(kind="wastegate_stuck_closed", start_s=0.1))
    r = readings(quiet_sim, 300, act=Actuators(wastegate=1.0))
    assert r[5]["wastegate"] > 0.5  # opening as commanded before the fault
    assert r[-1]["wastegate"] == 0.0
    target = 1.6e5 + quiet_engine.control.dp_th_default_pa
    assert max(x["p2_pa"] for x in r) > target + 30e3


def test_unknown_fault_channel_is_refused(sim):
    with pytest.raises(ValueError, match="unknown sensor channel"):
        sim.inject(FaultSpec(kind="freeze", channel="p9_pa"))
    with pytest.raises(ValueError, match="unknown actuator"):
        sim.inject(FaultSpec(kind="stuck_actuator", channel="p_im_pa"))
