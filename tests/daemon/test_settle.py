"""`[control] settle_s` holds the cell at the sweep's p_min before the ramp (cellctl.cell).

The key was documented ("stabilise at the operating point before a ramp") and counted in
the plan's cell time, but the sweep attempt never received it: a campaign asking for a
60 s settle started every ramp 2 s after reaching p_min, with the walls the previous
sweep left (docs/ramp-search.md, "Settle before each sweep").
"""

from __future__ import annotations

import pytest

from cellctl.campaign import parse_campaign
from cellctl.cell import make_run_attempt, open_adapter
from cellctl.executor import SweepTask
from cellctl.preflight import limit_config_for, load_engine_for
from tests.daemon.sim_attempt import run_sim_attempt

CAMPAIGN = '''name = "settle"
cell_id = "settle"
[engine]
profile = "cell"
[adapter]
kind = "sim"
pace = "max"
[sweeps]
speeds_rpm = [3000]
p_min_kpa = 30
p_max_kpa = 80
ramp_s = 2
t_low_s = 1
t_high_s = 1
[control]
feedforward = "none"
{settle}
[operator]
endpoints = ["tcp/127.0.0.1:7447"]
'''


def _sweep_started_after_s(tmp_path, settle_line: str) -> float:
    from sweeps.schedule import DualRampSweep

    camp = parse_campaign(CAMPAIGN.format(settle=settle_line), "settle.toml")
    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=80e3, t_ramp_s=2.0, speed_rpm=3000.0, t_low_s=1.0,
                          t_high_s=1.0, sample_time_s=0.01)
    out, meta, _ = run_sim_attempt(tmp_path, camp, sweep.to_dict())
    assert out.status == "recorded", out.reason
    return float(meta["stability"]["after_s"])


def test_settle_s_holds_the_cell_at_p_min_before_the_ramp(tmp_path):
    assert _sweep_started_after_s(tmp_path, "settle_s = 12.0") >= 12.0 - 0.02


@pytest.mark.parametrize("settle_line", ["", "settle_s = 0.0"])
def test_default_and_zero_settle_keep_the_stability_rule(tmp_path, settle_line):
    after = _sweep_started_after_s(tmp_path, settle_line)
    assert 2.0 - 0.02 <= after < 12.0


def test_steady_settle_holds_until_the_air_charge_stops_drifting(tmp_path):
    """After a sweep the walls are hot; `settle = "steady"` waits them out, `fixed` does not."""
    from sweeps.recording_io import read_recording
    from sweeps.schedule import DualRampSweep

    steady = parse_campaign(CAMPAIGN.format(settle='settle = "steady"\nsettle_s = 0.0'), "s.toml")
    fixed = parse_campaign(CAMPAIGN.format(settle="settle_s = 0.0"), "f.toml")
    engine = load_engine_for(fixed)
    limits = limit_config_for(fixed, engine)
    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=150e3, t_ramp_s=5.0, speed_rpm=3000.0, t_low_s=1.0,
                          t_high_s=5.0, sample_time_s=0.01)
    adapter = open_adapter(fixed, "sim", "max", False, 3000.0)
    meta = {}
    try:
        for name, camp in (("heat", fixed), ("fixed", fixed), ("heat2", fixed), ("steady", steady)):
            run = make_run_attempt(adapter, camp, engine, limits, lambda *a: None, engine_file=engine)
            out = run(SweepTask(name, 1, sweep.to_dict(), str(tmp_path / f"{name}.mf4")), lambda: None,
                      lambda *a: None)
            assert out.status == "recorded", out.reason
            meta[name] = read_recording(tmp_path / f"{name}.mf4", validate=False)[1]["stability"]
    finally:
        adapter.close()
    assert "steady" not in meta["fixed"] and meta["fixed"]["after_s"] < 10.0
    st = meta["steady"]
    assert st["steady"] is True
    assert st["settle_s"] >= 20.0 - 0.02  # one full window of drift at least
    assert abs(st["steady_charge_drift_pct_per_min"]) <= 0.6
    assert st["after_s"] > meta["fixed"]["after_s"] + 15.0


def test_an_unknown_settle_rule_is_one_line_naming_the_key():
    from cellctl.errors import UserError

    with pytest.raises((UserError, ValueError)) as e:
        parse_campaign(CAMPAIGN.format(settle='settle = "sometimes"'), "bad.toml")
    assert "control.settle" in str(e.value)


def test_a_cell_that_never_settles_starts_the_ramp_at_settle_max_s_and_says_so(tmp_path):
    from sweeps.schedule import DualRampSweep

    # a drift limit no real sensor meets: the hold must end at settle_max_s, not hang
    camp = parse_campaign(CAMPAIGN.format(
        settle='settle = "steady"\nsettle_s = 0.0\nsettle_max_s = 25.0\nsettle_drift_pct_per_min = 1e-6'), "s.toml")
    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=80e3, t_ramp_s=2.0, speed_rpm=3000.0, t_low_s=1.0,
                          t_high_s=1.0, sample_time_s=0.01)
    events = []
    out, meta, _ = run_sim_attempt(tmp_path, camp, sweep.to_dict(), publish=lambda *a: events.append(a))
    assert out.status == "recorded", out.reason
    st = meta["stability"]
    assert st["steady"] is False and 25.0 - 0.02 <= st["settle_s"] < 26.0
    (ev,) = [e for e in events if e[0] == "settle_not_steady"]
    assert "still drifting" in ev[1] and "ramp started anyway" in ev[1]


def test_plan_counts_one_drift_window_for_a_steady_settle_and_says_how_long_it_may_take():
    from cellctl.preflight import build_plan, planned_settle_s

    fixed = parse_campaign(CAMPAIGN.format(settle="settle_s = 5.0"), "f.toml")
    steady = parse_campaign(CAMPAIGN.format(settle='settle_s = 5.0\nsettle = "steady"'), "s.toml")
    assert planned_settle_s(fixed) == 5.0 and planned_settle_s(steady) == 25.0
    f, s = build_plan(fixed), build_plan(steady)
    assert s.total_s == pytest.approx(f.total_s + 20.0 * len(f.sweeps))
