"""Any actuator sequence within the ranges keeps the state physical (no blow-up, no NaN).

The examples are fixed (``derandomize=True``, which also means no example database), so
a local run, the whole suite and CI's fresh clone test exactly the same sequences; every
example starts from ``reset``, which rebuilds the state from scratch (checked below), so
the order of examples or of test modules cannot matter.
"""

import math

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from simulator import Actuators, EngineSimulator, load_engine
from simulator.engine_file import ENGINES_DIR

ENGINES = [load_engine(p) for p in sorted(ENGINES_DIR.glob("*.toml"))]
SIMS = [EngineSimulator(e, seed=0) for e in ENGINES]
KAPPA = (1.4 - 1.0) / 1.4
THROUGHFLOW_KG_S = 5e-3  # compressor flow above which its outlet gas is a real stream

step = st.tuples(st.floats(0.0, 90.0), st.floats(0.0, 1.0), st.floats(800.0, 6500.0),
                 st.floats(-20.0, 40.0), st.floats(-20.0, 40.0), st.floats(0.05, 2.0))

# wastegate closed at wide-open throttle and 6500 rpm (= the stuck-closed overboost fault),
# then the throttle slammed shut: the compressor runs towards its shut-off head
OVERBOOST_THEN_OVERRUN = [(90.0, 0.0, 6500.0, 0.0, 0.0, 2.0), (0.0, 0.0, 6500.0, 0.0, 0.0, 2.0)]


def check_physical(eng, s):
    """Assert the state ``s`` (state_summary) is physical; returns True if inside the map."""
    assert all(math.isfinite(v) for v in s.values()), s
    assert min(s["m1_kg"], s["m2_kg"], s["m3_kg"]) > 0.0, s
    assert 3e4 < s["p1_pa"] < 1.5e5, s
    assert s["p_im_pa"] > 1e3 and s["p2_pa"] > 5e4, s  # closed-throttle overrun: deep vacuum
    assert 200.0 < s["t_im_k"] < 500.0 and 250.0 < s["t_c_out_k"], s
    assert 300.0 < s["t_em_k"] < 1600.0, s
    assert 0.0 <= s["n_tc_rpm"] < 6e5, s
    assert s["mdot_cyl_kg_s"] >= 0.0, s
    # energy balance (3.8): the outlet can be no hotter than the map's head at the worst
    # efficiency makes it (2 % for the half-step between the map call and the read-out)
    if s["mdot_c_kg_s"] > 1e-3:
        head = max(s["pi_c"] ** KAPPA - 1.0, 0.0)
        assert s["t_c_out_k"] <= 1.02 * s["t1_k"] * (1.0 + head / eng.compressor.eta_min), s
    inside = s["n_tc_rpm"] <= eng.limits.turbo_speed_max_rpm
    if inside:
        # within the turbo's speed limit: the bounds of real operation
        assert s["p_im_pa"] < 6e5 and s["p2_pa"] < 6e5, s
        if s["mdot_c_kg_s"] > THROUGHFLOW_KG_S:
            assert s["t_c_out_k"] < 700.0, s
        # else: throttle shut on a spinning turbo (no blow-off valve, surge not modelled):
        # T_c,out is the temperature of a vanishing stream at the shut-off head, from an
        # inlet cell heated by the hot boost gas flowing back (~430 K); only the energy
        # balance above and the 1200 K bound below hold it
        assert s["t_c_out_k"] < 1200.0, s
    else:
        # A closed wastegate at high speed and load (commanded, or the stuck-closed fault)
        # is MEANT to overboost: the turbo overspeeds past the map (to ~1.9x its reference
        # speed, p2 up to ~7.5 bar, T_c,out up to ~960 K on the 1.0 l engine) where a
        # real engine's overboost cut or a burst wheel would end it, and the daemon stops
        # on limits.turbo_speed_max_rpm / boost_max_pa long before. The simulation must
        # stay finite and energy-consistent there; these bounds catch a blow-up only.
        # (Seen with the old normal-operation bounds: p2 672 kPa, T_c,out 705-840 K.)
        assert s["p_im_pa"] < 2e6 and s["p2_pa"] < 2e6, s
        assert s["t_c_out_k"] < 1200.0, s
    return inside


@settings(max_examples=150, deadline=None, derandomize=True, database=None)
@given(engine=st.integers(0, len(ENGINES) - 1), start=st.floats(0.25e5, 1.8e5),
       steps=st.lists(step, min_size=1, max_size=6))
@example(engine=0, start=1.8e5, steps=OVERBOOST_THEN_OVERRUN)
@example(engine=1, start=1.8e5, steps=OVERBOOST_THEN_OVERRUN)
# the two inputs that broke the old normal-operation bounds (p2 > 600 kPa; T_c,out 708 K
# with the throttle shut on a turbo at 248 krpm, the inlet heated to 413 K by backflow)
@example(engine=0, start=175292.0, steps=[(20.0, 0.0, 6500.0, 40.0, 40.0, 2.0),
                                          (1.0, 0.0, 800.0, 14.0, 40.0, 2.0)])
@example(engine=0, start=25000.0, steps=[(25.0, 0.0, 2240.0, 0.0, 0.0, 2.0),
                                         (0.0, 0.0, 800.0, 0.0, 0.0, 1.0)])
def test_random_actuator_steps_keep_the_state_physical(engine, start, steps):
    sim, eng = SIMS[engine], ENGINES[engine]
    sim.reset(speed_rpm=3000.0, p_im_pa=start)
    for throttle, wastegate, speed, ivo, evc, hold in steps:
        sim.command(Actuators(throttle_deg=throttle, wastegate=wastegate,
                              speed_demand_rpm=speed, ivo_deg=ivo, evc_deg=evc))
        for _ in range(int(hold / 0.05)):
            sim.advance(0.05)
            check_physical(eng, sim.state_summary())
    assert np.isfinite(list(sim.sensors().values())).all()


def test_the_overboost_corner_leaves_the_map_and_normal_operation_does_not():
    """The two branches of check_physical are both exercised (and for the right reason)."""
    eng, sim = ENGINES[0], SIMS[0]
    sim.reset(speed_rpm=3000.0, p_im_pa=1.8e5)
    inside = []
    for throttle, wastegate, speed, ivo, evc, hold in OVERBOOST_THEN_OVERRUN:
        sim.command(Actuators(throttle_deg=throttle, wastegate=wastegate,
                              speed_demand_rpm=speed, ivo_deg=ivo, evc_deg=evc))
        for _ in range(int(hold / 0.05)):
            sim.advance(0.05)
            inside.append(check_physical(eng, sim.state_summary()))
    assert not all(inside)
    sim.reset(speed_rpm=3000.0, p_im_pa=1.8e5)  # a settled full-load point is inside
    assert check_physical(eng, sim.state_summary())


def test_reset_forgets_the_history():
    """After reset the same commands give bit-identical states, whatever ran before."""
    sim = SIMS[0]

    def run():
        sim.reset(speed_rpm=3000.0, p_im_pa=1.2e5)
        sim.command(Actuators(throttle_deg=30.0, wastegate=0.2, speed_demand_rpm=4000.0))
        sim.advance(0.5)
        return np.array(list(sim.state_summary().values()))

    first = run()
    sim.reset(speed_rpm=5000.0, p_im_pa=0.4e5)
    sim.command(Actuators(throttle_deg=0.0, wastegate=0.0, speed_demand_rpm=6500.0))
    sim.advance(1.0)
    np.testing.assert_array_equal(run(), first)
