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
    from sweeps.recording_io import read_recording
    from sweeps.schedule import DualRampSweep

    camp = parse_campaign(CAMPAIGN.format(settle=settle_line), "settle.toml")
    engine = load_engine_for(camp)
    limits = limit_config_for(camp, engine)
    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=80e3, t_ramp_s=2.0, speed_rpm=3000.0, t_low_s=1.0,
                          t_high_s=1.0, sample_time_s=0.01)
    adapter = open_adapter(camp, "sim", "max", False, 3000.0)
    try:
        run = make_run_attempt(adapter, camp, engine, limits, lambda *a: None, engine_file=engine)
        out = run(SweepTask("s", 1, sweep.to_dict(), str(tmp_path / "s.mf4")), lambda: None, lambda *a: None)
    finally:
        adapter.close()
    assert out.status == "recorded", out.reason
    _, meta = read_recording(tmp_path / "s.mf4", validate=False)
    return float(meta["stability"]["after_s"])


def test_settle_s_holds_the_cell_at_p_min_before_the_ramp(tmp_path):
    assert _sweep_started_after_s(tmp_path, "settle_s = 12.0") >= 12.0 - 0.02


@pytest.mark.parametrize("settle_line", ["", "settle_s = 0.0"])
def test_default_and_zero_settle_keep_the_stability_rule(tmp_path, settle_line):
    after = _sweep_started_after_s(tmp_path, settle_line)
    assert 2.0 - 0.02 <= after < 12.0
