"""Gain tuning: the pattern search improves bad gains and writes a file the controller loads."""

from __future__ import annotations

import pytest

from adapters.sim import SimAdapter
from cellctl.control.airpath import AirPathGains, load_gains
from cellctl.control.limits import LimitConfig
from cellctl.control.pid import PidGains
from cellctl.control.tuning import BOUNDS, save_gains, tune_gains
from sweeps.schedule import DualRampSweep
from tests.adapters.fake_sim import FakeSimulator

SWEEPS = [DualRampSweep(p_min_pa=40e3, p_max_pa=150e3, t_ramp_s=3.0, speed_rpm=2000.0, t_low_s=0.5,
                        t_high_s=0.5, p_ambient_pa=100e3)]


def make_cell(sw):
    return SimAdapter(simulator=FakeSimulator(seed=0), actuators_factory=lambda c: c,
                      speed_rpm=sw.speed_rpm, p_im_pa=sw.p_min_pa)


def test_pattern_search_improves_sluggish_gains_and_round_trips(tmp_path):
    sluggish = AirPathGains(PidGains(kp=0.02, ki=0.4), PidGains(kp=0.002, ki=0.006))
    res = tune_gains(make_cell, SWEEPS, limits=LimitConfig(), start=sluggish, budget=8)
    assert res.evaluations <= 8
    assert res.cost < 0.8 * res.start_cost  # the fake plant rewards a faster throttle loop
    assert res.gains.throttle.ki > sluggish.throttle.ki or res.gains.throttle.kp > sluggish.throttle.kp
    for (loop, name), (lo, hi) in BOUNDS.items():
        v = getattr(res.gains, f"preview_{name}_s") if loop == "preview" else getattr(getattr(res.gains, loop), name)
        assert lo <= v <= hi
    path = save_gains(res, tmp_path / "g.json", {"command": "test"})
    back = load_gains(path)
    assert back.throttle == res.gains.throttle and back.wastegate == res.gains.wastegate
    assert back.preview_wastegate_s == res.gains.preview_wastegate_s


def test_shipped_gains_file_loads_and_says_where_it_came_from():
    import json

    from cellctl.control.airpath import GAINS_FILE

    g = load_gains()
    assert g.source == str(GAINS_FILE)
    d = json.loads(GAINS_FILE.read_text())
    assert d["cost"] <= d["start_cost"] and "sweep-tune" in d["command"]


def test_bad_gains_file_is_an_error(tmp_path):
    (tmp_path / "g.json").write_text('{"throttle": {"kp": 1}}')
    with pytest.raises(ValueError, match="throttle and wastegate"):
        load_gains(tmp_path / "g.json")
    with pytest.raises(ValueError, match="not found"):
        load_gains(tmp_path / "missing.json")
