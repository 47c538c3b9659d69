"""Any actuator sequence within the ranges keeps the state physical (no blow-up, no NaN)."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from simulator import Actuators, EngineSimulator, load_engine
from simulator.engine_file import ENGINES_DIR

ENGINES = [load_engine(p) for p in sorted(ENGINES_DIR.glob("*.toml"))]
SIMS = [EngineSimulator(e, seed=0) for e in ENGINES]

step = st.tuples(st.floats(0.0, 90.0), st.floats(0.0, 1.0), st.floats(800.0, 6500.0),
                 st.floats(-20.0, 40.0), st.floats(-20.0, 40.0), st.floats(0.05, 2.0))


@settings(max_examples=25, deadline=None, derandomize=True)
@given(engine=st.integers(0, len(ENGINES) - 1), start=st.floats(0.25e5, 1.8e5),
       steps=st.lists(step, min_size=1, max_size=6))
def test_random_actuator_steps_keep_the_state_physical(engine, start, steps):
    sim = SIMS[engine]
    sim.reset(speed_rpm=3000.0, p_im_pa=start)
    for throttle, wastegate, speed, ivo, evc, hold in steps:
        sim.command(Actuators(throttle_deg=throttle, wastegate=wastegate,
                              speed_demand_rpm=speed, ivo_deg=ivo, evc_deg=evc))
        for _ in range(int(hold / 0.05)):
            sim.advance(0.05)
            s = sim.state_summary()
            assert all(math.isfinite(v) for v in s.values()), s
            # closed throttle at high speed pulls a deep vacuum; a closed wastegate overboosts
            assert 1e3 < s["p_im_pa"] < 6e5 and 5e4 < s["p2_pa"] < 6e5
            assert 200.0 < s["t_im_k"] < 500.0 and 250.0 < s["t_c_out_k"] < 700.0
            assert 300.0 < s["t_em_k"] < 1600.0
            assert 0.0 <= s["n_tc_rpm"] < 4e5
            assert s["mdot_cyl_kg_s"] >= 0.0
    assert np.isfinite(list(sim.sensors().values())).all()
