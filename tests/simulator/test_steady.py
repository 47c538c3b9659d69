"""Steady-state reference: a true equilibrium of the dynamic model, of realistic shape."""

import numpy as np
import pytest

from simulator import EngineSimulator, load_engine, steady_curve, steady_state
from simulator.engine_file import ENGINES_DIR
from simulator.steady import boost_target_pa
from tests.simulator.conftest import with_changes


@pytest.fixture(scope="module")
def curve(engine):
    return steady_curve(engine, 3000.0, np.arange(0.3, 2.01, 0.1) * 1e5)


def test_curve_reaches_every_point_and_maf_equals_cylinder_flow(curve):
    assert curve["reached"].all()
    np.testing.assert_allclose(curve["p_im_pa"], curve["p_im_target_pa"], rtol=1e-3)
    balance = (curve["mdot_maf_kg_s"] / curve["mdot_cyl_kg_s"] - 1.0).abs()
    assert balance.max() < 1e-3


def test_eta_v_has_a_realistic_shape(curve):
    ev = curve["eta_v"].to_numpy()
    assert 0.4 < ev.min() < 0.8 and 0.85 < ev.max() <= 1.05
    # throttled: residual gas shrinks as p_im rises, so eta_v rises steeply first
    assert np.all(np.diff(ev[:6]) > 0)


def test_boost_strategy_of_the_steady_points(curve, engine):
    p_amb = engine.ambient.p_amb_pa
    low = curve[curve["p_im_pa"] < 0.85e5]
    assert (low["wastegate"] == 1.0).all()
    high = curve[curve["p_im_pa"] > 1.05e5]
    dp_th = engine.control.dp_th_default_pa
    np.testing.assert_allclose(high["p2_pa"], high["p_im_pa"] + dp_th, rtol=2e-3)
    assert (high["wastegate"] < 1.0).all()
    assert boost_target_pa(0.5e5, dp_th, p_amb) == p_amb
    assert boost_target_pa(1.5e5, dp_th, p_amb) == 1.5e5 + dp_th


def test_a_reset_state_stays_put_and_its_maf_reading_matches_the_cylinder_flow(engine):
    sim = EngineSimulator(engine, seed=5)
    for p_im in (0.4e5, 1.6e5):
        sim.reset(speed_rpm=3000.0, p_im_pa=p_im)
        maf, cyl = [], []
        for _ in range(200):
            sim.advance(0.01)
            maf.append(sim.sensors()["mdot_maf_kg_s"])
            cyl.append(sim.truth()["true_mdot_cyl_kg_s"])
        assert abs(sim.truth()["true_p_im_pa"] / p_im - 1.0) < 1e-3
        # the mean reading over 2 s (noise, pulsation averaged) equals the cylinder flow
        assert abs(np.mean(maf) / np.mean(cyl) - 1.0) < 1e-3


def test_eta_v_depends_on_speed_cams_and_manifold_temperature(engine):
    base = steady_state(engine, 3000.0, 0.8e5)
    assert steady_state(engine, 1500.0, 0.8e5).eta_v != pytest.approx(base.eta_v, rel=5e-3)
    late = steady_state(engine, 3000.0, 0.8e5, ivo_deg=30.0, evc_deg=30.0)
    assert late.eta_v < base.eta_v - 0.01  # more overlap: more backflow at part load
    warm = with_changes(engine, heat_transfer={"manifold_wall_k": 380.0})
    hot = steady_state(warm, 3000.0, 0.8e5)
    assert hot.t_im_k > base.t_im_k + 1.0 and hot.eta_v != pytest.approx(base.eta_v, rel=1e-4)


def test_unreachable_boost_is_flagged_not_faked(engine):
    pt = steady_state(engine, 1000.0, 2.0e5)
    assert not pt.reached
    assert pt.p_im_pa < 1.6e5 and pt.wastegate == 0.0


def test_steady_state_does_not_depend_on_the_internal_step(engine):
    fine = with_changes(engine, numerics={"dt_s": 1e-4})
    a = steady_state(engine, 3000.0, 1.4e5)
    b = steady_state(fine, 3000.0, 1.4e5)
    assert a.eta_v == pytest.approx(b.eta_v, rel=2e-4)
    assert a.throttle_deg == pytest.approx(b.throttle_deg, rel=5e-3)


def test_curve_of_200_points_on_the_other_engine(engine):
    other = [p for p in sorted(ENGINES_DIR.glob("*.toml")) if p.name != "gtdi_1l0.toml"]
    eng2 = load_engine(other[0])
    df = steady_curve(eng2, 3000.0, np.linspace(0.3e5, 2.2e5, 200))
    assert len(df) == 200 and df["reached"].all()
    assert (df["mdot_maf_kg_s"] / df["mdot_cyl_kg_s"] - 1.0).abs().max() < 1e-3
    assert df["mdot_cyl_kg_s"].max() > 1.5 * steady_curve(engine, 3000.0, [2.2e5])["mdot_cyl_kg_s"][0]


@pytest.mark.parametrize("path", sorted(ENGINES_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_the_full_load_limit_curve_is_reachable(path):
    """A campaign inside [limits.full_load] can be run: every curve point settles."""
    eng = load_engine(path)
    fl = eng.limits.full_load
    for speed, p_max in zip(fl.speed_rpm, fl.p_im_max_pa):
        if speed > eng.limits.speed_max_rpm:
            continue
        pt = steady_state(eng, speed, p_max)
        assert pt.reached, f"{speed} rpm: {p_max} Pa not reached (got {pt.p_im_pa:.0f})"
        assert pt.n_tc_rpm <= eng.limits.turbo_speed_max_rpm
        assert pt.t_em_k <= eng.limits.t_exhaust_max_k
