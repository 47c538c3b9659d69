"""Open-loop law (6.17)-(6.20) and the 2-D feed-forward maps."""

import math

import numpy as np
import pandas as pd
import pytest

from cellctl.control.feedforward import (FeedForwardMaps, Map2D, OpenLoopLaw, maps_from_recording,
                                         maps_from_steady_state, open_loop_actuators)

LAW = OpenLoopLaw(p_min_pa=0.3e5, p_max_pa=2.0e5, p_ambient_pa=1.0e5, throttle_min_deg=8.0,
                  throttle_max_deg=88.0, wastegate_max=1.0, wastegate_min=0.1)


def test_open_loop_law_end_points_and_linearity():
    assert open_loop_actuators(0.3e5, LAW) == pytest.approx((8.0, 1.0))
    assert open_loop_actuators(0.65e5, LAW) == pytest.approx((48.0, 1.0))  # halfway: (6.17)
    assert open_loop_actuators(1.0e5, LAW) == pytest.approx((88.0, 1.0))
    assert open_loop_actuators(1.5e5, LAW) == pytest.approx((88.0, 0.55))  # halfway: (6.19)
    assert open_loop_actuators(2.0e5, LAW) == pytest.approx((88.0, 0.1))
    assert open_loop_actuators(5.0e5, LAW) == pytest.approx((88.0, 0.1))  # clamped to range


def test_open_loop_law_is_continuous_at_ambient():
    below = open_loop_actuators(1.0e5 - 1e-3, LAW)
    above = open_loop_actuators(1.0e5 + 1e-3, LAW)
    assert below == pytest.approx(above, abs=1e-5)


def test_open_loop_law_rejects_range_not_straddling_ambient():
    with pytest.raises(ValueError):
        OpenLoopLaw(p_min_pa=1.1e5, p_max_pa=2e5, p_ambient_pa=1e5, throttle_min_deg=5)


def test_map2d_bilinear_exact_for_bilinear_function():
    x = [1000.0, 2000.0, 4000.0]
    y = [0.3e5, 1.0e5, 2.0e5]
    f = lambda a, b: 2.0 + 1e-3 * a + 3e-5 * b + 1e-9 * a * b  # noqa: E731
    m = Map2D(x, y, [[f(a, b) for b in y] for a in x])
    for a, b in [(1500.0, 0.5e5), (3999.0, 1.99e5), (2000.0, 1.0e5), (1234.0, 1.7e5)]:
        assert m(a, b) == pytest.approx(f(a, b), rel=1e-12)
    # outside the grid: the edge value, never extrapolated
    assert m(500.0, 0.1e5) == pytest.approx(f(1000.0, 0.3e5))
    assert m(9000.0, 3e5) == pytest.approx(f(4000.0, 2e5))


def test_map2d_validates():
    with pytest.raises(ValueError):
        Map2D([1, 1], [1, 2], [[0, 0], [0, 0]])
    with pytest.raises(ValueError):
        Map2D([1, 2], [1, 2], [[0, math.nan], [0, 0]])


def fake_steady_curve(engine, n, p_grid, **kw):
    """A plausible steady curve: throttle opens with p_im until ambient, then the
    wastegate closes with boost; unreachable above 1.5 bar at 1000 rpm."""
    p = np.asarray(p_grid, float)
    th = np.where(p < 1.0e5, 5 + 80 * (p - 0.2e5) / 0.8e5, 88.0) + 1e-3 * n
    dp = kw.get("dp_th_pa", 0.0)
    p2 = np.maximum(p + dp, 1.0e5)
    wg = np.clip(1 - (p2 - 1.0e5) / 1.5e5 * (3000 / n) ** 0.5, 0, 1)
    df = pd.DataFrame({"p_im_pa": p, "throttle_deg": th, "p2_pa": p2, "wastegate": wg})
    if n < 1500:
        df.loc[p > 1.5e5, ["throttle_deg", "p2_pa", "wastegate"]] = np.nan
    return df


def test_maps_from_steady_state_reproduce_the_points_and_fill_gaps():
    grid = np.linspace(0.3e5, 2.0e5, 18)
    ff = maps_from_steady_state(object(), [1000, 3000], grid, dp_th_pa=0.0, p_ambient_pa=1.0e5,
                                steady_curve=fake_steady_curve)
    ref = fake_steady_curve(None, 3000.0, grid)
    for p, th, p2, wg in ref[["p_im_pa", "throttle_deg", "p2_pa", "wastegate"]].itertuples(index=False):
        assert ff.throttle(3000.0, p) == pytest.approx(th, abs=1e-9)
        assert ff.wastegate_opening(3000.0, p2) == pytest.approx(wg, abs=1e-6)
    assert ff.wastegate_opening(3000.0, 0.9e5) == 1.0  # throttled: wastegate open
    # 1000 rpm cannot reach 2 bar: the map holds the last reachable value, finite
    assert math.isfinite(ff.throttle(1000.0, 2.0e5))
    assert ff.wastegate_opening(1000.0, 2.0e5) == pytest.approx(
        ff.wastegate_opening(1000.0, 1.5e5), abs=1e-9)


def test_save_load_round_trip(tmp_path):
    ff = maps_from_steady_state(object(), [2000, 4000], np.linspace(0.3e5, 2e5, 5),
                                p_ambient_pa=1e5, steady_curve=fake_steady_curve)
    back = FeedForwardMaps.load(ff.save(tmp_path / "ff.json"))
    assert back.throttle(3100, 0.77e5) == ff.throttle(3100, 0.77e5)
    assert back.wastegate_opening(2500, 1.6e5) == ff.wastegate_opening(2500, 1.6e5)
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="bad.json"):
        FeedForwardMaps.load(tmp_path / "bad.json")


def test_maps_from_recording_recover_the_actuator_law():
    rng = np.random.default_rng(0)
    rows = []
    for n in (2000.0, 3000.0):
        p = rng.uniform(0.3e5, 2.0e5, 4000)
        d = fake_steady_curve(None, n, p)
        d["speed_rpm"] = n + rng.normal(0, 5, len(d))
        d["p_amb_pa"] = 1.0e5
        rows.append(d)
    ff = maps_from_recording(pd.concat(rows, ignore_index=True), p_bin_pa=5e3)
    for p in (0.5e5, 0.8e5, 1.2e5, 1.8e5):
        exp = fake_steady_curve(None, 3000.0, [p])
        assert ff.throttle(3000.0, p) == pytest.approx(exp.throttle_deg[0], abs=2.0)
        assert ff.wastegate_opening(3000.0, exp.p2_pa[0]) == pytest.approx(exp.wastegate[0], abs=0.03)
    with pytest.raises(ValueError, match="wastegate"):
        maps_from_recording(pd.DataFrame({"speed_rpm": [1.0], "p_im_pa": [1.0], "p2_pa": [1.0],
                                          "throttle_deg": [1.0]}))


def knee_steady_curve(engine, n, p_grid, **kw):
    """A steady strategy with the kink of (6.21)-(6.22) at p_im = p_amb - dp_th: below it the
    throttle opens with p_im and the wastegate is open; above it the throttle holds the reserve
    and the wastegate closes, steeply at first (square-root law, as on the simulated engine)."""
    p = np.asarray(p_grid, float)
    dp = kw.get("dp_th_pa", 0.0)
    knee = 1.0e5 - dp
    th = np.where(p < knee, 5 + 20 * (p - 0.2e5) / (knee - 0.2e5), 25 + 1e-5 * (p - knee))
    p2 = np.maximum(p + dp, 1.0e5)
    wg = 1 - 0.5 * np.sqrt((p2 - 1.0e5) / 1.0e5)
    return pd.DataFrame({"p_im_pa": p, "throttle_deg": th, "p2_pa": p2, "wastegate": wg})


def test_maps_are_exact_at_the_throttled_to_boosted_knee():
    """A coarse grid cell across the knee must not smear the kink: the map has points there.

    With the 24-point grid alone the knee sits inside a ~8 kPa cell and the map reads this
    curve's throttle 0.17 deg low at the knee (measured; the simulated engine: 1.4 deg)."""
    dp_th = 10e3
    grid = np.linspace(0.25e5, 2.1e5, 24)
    ff = maps_from_steady_state(object(), [3000], grid, dp_th_pa=dp_th, p_ambient_pa=1.0e5,
                                steady_curve=knee_steady_curve)
    knee = 1.0e5 - dp_th
    ref = knee_steady_curve(None, 3000.0, [knee - 1e3, knee, knee + 500.0, knee + 1e3, knee + 2e3],
                            dp_th_pa=dp_th)
    for p, th, p2, wg in ref[["p_im_pa", "throttle_deg", "p2_pa", "wastegate"]].itertuples(index=False):
        assert ff.throttle(3000.0, p) == pytest.approx(th, abs=0.02), p
        assert ff.wastegate_opening(3000.0, p2) == pytest.approx(wg, abs=0.005), p
    # the grid the caller gave is kept; nothing is added outside its range
    assert set(grid) <= set(ff.throttle_deg.y) and min(ff.throttle_deg.y) == grid[0]
    narrow = maps_from_steady_state(object(), [3000], np.linspace(0.3e5, 0.8e5, 6), dp_th_pa=dp_th,
                                    p_ambient_pa=1.0e5, steady_curve=knee_steady_curve)
    assert len(narrow.throttle_deg.y) == 6
