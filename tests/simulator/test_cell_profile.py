"""The cell realism profile: slow thermal states that are equilibria at steady state,
lag the load during a ramp, and are sized for any engine."""

import math

import numpy as np
import pytest

from simulator import EngineSimulator, load_engine, steady_state
from simulator.engine_file import EngineFileError, default_engine_path, scaled_cell_realism


def test_unknown_profile_is_one_line():
    with pytest.raises(EngineFileError, match="unknown simulator profile 'real'"):
        load_engine(None, profile="real")


def test_profile_is_not_a_key_of_the_engine_file(tmp_path):
    p = tmp_path / "e.toml"
    p.write_text(default_engine_path().read_text() + '\nprofile = "cell"\n')
    with pytest.raises(EngineFileError, match="profile: unknown key"):
        load_engine(p)


def test_an_engine_without_a_cell_section_gets_defaults_sized_by_its_displacement(tmp_path):
    text = default_engine_path().read_text()
    start = text.index("[cell]")
    end = text.find("\n[", start + 1)
    p = tmp_path / "nocell.toml"
    p.write_text(text[:start] + (text[end:] if end > 0 else ""))
    eng = load_engine(p, profile="cell")
    assert eng.cell is None
    r = eng.realism
    assert r == scaled_cell_realism(eng.displacement_m3)
    assert load_engine(p, profile="ideal").realism is None


def test_steady_state_of_the_cell_profile_is_an_equilibrium_of_its_slow_states():
    eng = load_engine(None, profile="cell")
    pt = steady_state(eng, 3000.0, 150e3)
    assert pt.reached
    sim = EngineSimulator(eng, seed=0)
    sim.reset(speed_rpm=3000.0, p_im_pa=150e3)
    before = sim.state_summary()
    sim.advance(30.0)  # demands held: nothing may drift, though the states take minutes
    after = sim.state_summary()
    for key in ("t_intercooler_loop_k", "t_catalyst_k", "t_port_wall_k", "t_em_wall_k", "t_em_ecu_model_k"):
        assert abs(after[key] - before[key]) < 0.5, key
    assert after["p_im_pa"] == pytest.approx(before["p_im_pa"], rel=2e-3)


def _step_response(profile):
    eng = load_engine(None, profile=profile)
    sim = EngineSimulator(eng, seed=0)
    sim.reset(speed_rpm=3000.0, p_im_pa=40e3)
    hi = steady_state(eng, 3000.0, 180e3)
    from simulator import Actuators

    sim.command(Actuators(throttle_deg=hi.throttle_deg, wastegate=hi.wastegate))
    sim.advance(20.0)
    return sim.state_summary(), hi


def test_a_load_step_leaves_the_cell_walls_and_coolant_far_from_settled_after_20_s():
    now, settled = _step_response("cell")
    summ = settled.state
    from simulator.model import compiled, state_summary

    target = state_summary(compiled(load_engine(None, profile="cell")), summ)
    # the coolant loop and the catalyst take minutes: still > 30 % short of their rise
    for key in ("t_intercooler_loop_k", "t_catalyst_k"):
        lo = load_engine(None, profile="cell")
        start = steady_state(lo, 3000.0, 40e3).state
        start_v = state_summary(compiled(lo), start)[key]
        done = (now[key] - start_v) / (target[key] - start_v)
        assert 0.0 < done < 0.7, (key, done)


def test_the_ideal_profile_has_none_of_the_slow_states():
    now, settled = _step_response("ideal")
    eng = load_engine(None, profile="ideal")
    assert eng.realism is None
    assert now["t_intercooler_loop_k"] == pytest.approx(eng.intercooler.coolant_k)
    assert now["lambda"] == 1.0
