"""Any plausible engine file runs (finite states, a settled reference) or is refused in one line.

Issue 13, items 1-2: a third of plausible exhaust-manifold volumes divided by zero in the
turbine model, a large wastegate on a restrictive exhaust made the back pressure
oscillate to NaN, and a big turbo on a 10 l boost volume made the steady-state solver's
wastegate loop cycle without converging. The property test varies every geometry and map
parameter over wide plausible ranges (fixed examples: ``derandomize=True``).
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from simulator import Actuators, EngineSimulator, load_engine, steady_state
from simulator.components import turbine_efficiency
from simulator.errors import EngineFileError
from simulator.model import compiled
from tests.simulator.engine_variants import I6_3L0, write_variant


def _finite_point(pt):
    values = [v for k, v in pt.as_dict().items() if isinstance(v, float)]
    return all(math.isfinite(v) for v in values)


@pytest.mark.parametrize("v_em_l", np.linspace(0.2, 5.0, 13).round(3))
def test_every_exhaust_manifold_volume_settles(tmp_path, v_em_l):
    eng = load_engine(write_variant(tmp_path, "em", {"volumes.exhaust_manifold_m3": v_em_l * 1e-3}))
    for p_im_pa in (30e3, 90e3, 150e3):
        pt = steady_state(eng, 3000.0, p_im_pa)
        assert pt.reached and _finite_point(pt), (v_em_l, p_im_pa)


def test_turbine_efficiency_is_continuous_through_pressure_ratio_one(engine):
    P = compiled(engine).P
    omega = 60000.0 * math.pi / 30.0
    p_es = 101325.0
    # from well above to a rounding step above, exactly at and below the outlet pressure
    p_em = [1.3 * p_es, 1.15 * p_es, (1.0 + 1e-9) * p_es, math.nextafter(p_es, 2 * p_es),
            p_es, (1.0 - 1e-12) * p_es, 0.9 * p_es]
    out = [turbine_efficiency(omega, p, 900.0, p_es, P) for p in p_em]
    for eta, ex in out:
        assert math.isfinite(eta) and math.isfinite(ex) and 0.0 <= eta <= engine.turbine.eta_max
    # the power factor eta * expansion goes to 0 as pr -> 1 (no jump at 1)
    power = [eta * ex for eta, ex in out]
    assert power[0] > power[1] > 0.0
    assert power[2] == power[3] == power[4] == power[5] == power[6] == 0.0
    # a rounding step above the outlet: the expansion term is resolved, not rounded to 0
    assert out[2][1] > 0.0 and out[3][1] > 0.0
    # standstill: no blade speed, no efficiency, also at pr -> 1
    assert turbine_efficiency(0.0, math.nextafter(p_es, 2 * p_es), 900.0, p_es, P)[0] == 0.0


def test_big_turbo_on_a_big_boost_volume_settles_above_ambient(tmp_path):
    changes = dict(I6_3L0)
    changes.update({"compressor.n_ref_rpm": 100000.0, "compressor.q_ref_kg_s": 0.45,
                    "turbine.wheel_radius_m": 0.04})
    eng = load_engine(write_variant(tmp_path, "i6", changes, base="gtdi_2l0_i4.toml"))
    for p_im_pa in (130e3, 160e3, 200e3):
        pt = steady_state(eng, 2000.0, p_im_pa)
        assert pt.reached, (p_im_pa, pt.settle_time_s, pt.p_im_pa)


def test_wide_open_wastegate_on_a_restrictive_exhaust_stays_finite(tmp_path):
    eng = load_engine(write_variant(tmp_path, "i6", I6_3L0, base="gtdi_2l0_i4.toml"))
    pt = steady_state(eng, 2000.0, 60e3)
    assert pt.reached and _finite_point(pt)


# wide plausible ranges: 2..8 cylinders of 0.2..0.9 l, turbos from a 1 l to a 4 l engine's
GEOMETRY_AND_MAPS = {
    "geometry.cylinders": st.integers(2, 8),
    "geometry.bore_m": st.floats(0.065, 0.105),
    "geometry.stroke_m": st.floats(0.065, 0.105),
    "geometry.compression_ratio": st.floats(8.0, 14.0),
    "geometry.intake_duration_deg": st.floats(200.0, 290.0),
    "volumes.intake_m3": st.floats(0.001, 0.02),
    "volumes.boost_m3": st.floats(0.002, 0.02),
    "volumes.manifold_m3": st.floats(0.0005, 0.01),
    "volumes.exhaust_manifold_m3": st.floats(0.0002, 0.005),
    "air_filter.cd_area_m2": st.floats(0.0008, 0.005),
    "compressor.n_ref_rpm": st.floats(1.0e5, 2.6e5),
    "compressor.q_ref_kg_s": st.floats(0.05, 0.5),
    "compressor.head": st.floats(0.2, 0.6),
    "compressor.zero_head_flow": st.floats(1.0, 2.5),
    "compressor.eta_max": st.floats(0.65, 0.8),
    "turbine.cd_area_m2": st.floats(5e-5, 6e-4),
    "turbine.wheel_radius_m": st.floats(0.015, 0.04),
    "turbine.eta_max": st.floats(0.5, 0.75),
    "turbine.bsr_opt": st.floats(0.55, 0.8),
    "turbo.inertia_kg_m2": st.floats(2e-6, 5e-5),
    "wastegate.cd_area_max_m2": st.floats(1e-4, 1.5e-3),
    "exhaust.backpressure_pa_s2_kg2": st.floats(2e5, 5e6),
    "throttle.diameter_m": st.floats(0.035, 0.08),
    "ambient.p_amb_pa": st.floats(8.0e4, 1.03e5),
}


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(st.fixed_dictionaries(GEOMETRY_AND_MAPS))
def test_any_plausible_engine_runs_or_is_refused_in_one_line(tmp_path, changes):
    path = write_variant(tmp_path, "any", {k: float(v) if isinstance(v, float) else v
                                           for k, v in changes.items()})
    try:
        eng = load_engine(path)
    except EngineFileError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("any.toml: ")
        return
    for speed_rpm, p_im_pa in ((1500.0, 40e3), (3000.0, 90e3), (3000.0, 150e3)):
        pt = steady_state(eng, speed_rpm, p_im_pa)
        assert _finite_point(pt), (speed_rpm, p_im_pa, pt.as_dict())
        # a part-load point every engine reaches (above it, a turbo too small or too big
        # for the engine may honestly not get there: reached False, finite closest state)
        if p_im_pa < 0.5 * eng.ambient.p_amb_pa:
            assert pt.reached, (speed_rpm, p_im_pa, pt.settle_time_s, pt.p_im_pa)
    # and the dynamic model from there: a throttle tip-in with the wastegate shut
    sim = EngineSimulator(eng, seed=0)
    sim.reset(3000.0, p_im_pa=50e3)
    sim.command(Actuators(throttle_deg=90.0, wastegate=0.0))
    sim.advance(1.0)
    assert all(math.isfinite(v) for v in sim.state_summary().values())
