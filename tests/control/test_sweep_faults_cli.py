"""cellctl sweep --fault: magnitudes of spike and drift, refused specs, strict JSON (issue 12
items 8, 9 and 12)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from cellctl.commands.sweep import _fault_spec
from cellctl.errors import UserError


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "cellctl.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("text, kind, channel, start_s, magnitude", [
    ("spike:p_im_pa@20:+60kPa", "spike", "p_im_pa", 20.0, 60e3),
    ("spike:p_im_pa@20:-0.5bar", "spike", "p_im_pa", 20.0, -0.5e5),
    ("spike:t_em_k@3:+200K", "spike", "t_em_k", 3.0, 200.0),
    ("drift:p_im_pa@10:500Pa/s", "drift", "p_im_pa", 10.0, 500.0),
    ("drift:mdot_maf_kg_s@1:-0.5g/s/s", "drift", "mdot_maf_kg_s", 1.0, -0.5e-3),
    ("drift:p2_pa@0:250", "drift", "p2_pa", 0.0, 250.0),  # no unit: the channel's SI unit
    ("wastegate_stuck_closed@30", "wastegate_stuck_closed", "", 30.0, 0.0),
])
def test_fault_specs_with_magnitudes(text, kind, channel, start_s, magnitude):
    f = _fault_spec(text)
    assert (f.kind, f.channel, f.start_s) == (kind, channel, start_s)
    assert f.magnitude == pytest.approx(magnitude)


@pytest.mark.parametrize("text", ["wastegate_stuck_closed@nan", "wastegate_stuck_closed@-5",
                                  "wastegate_stuck_closed@inf", "dropout:t_em_k@-0.01",
                                  "spike:p_im_pa@20", "drift:p_im_pa@10", "spike:p_im_pa@20:0kPa",
                                  "spike:p_im_pa@20:+60K", "drift:p_im_pa@10:500Pa",
                                  "spike:p_im_pa@20:1e999Pa", "dropout:t_em_k@3:5K",
                                  "spike:nosuch@3:5"])
def test_bad_fault_specs_are_refused(text):
    with pytest.raises(UserError) as e:
        _fault_spec(text)
    assert "\n" not in str(e.value) and text in str(e.value)


def test_fault_spec_itself_refuses_non_finite_or_negative_times():
    """The campaign file and zenoh inject requests build FaultSpec directly."""
    from simulator import FaultSpec

    for kw in ({"start_s": math.nan}, {"start_s": -1.0}, {"start_s": 1.0, "end_s": 0.5},
               {"magnitude": math.inf}, {"start_s": True}):
        with pytest.raises(ValueError):
            FaultSpec(kind="spike", channel="p_im_pa", **kw)


def test_campaign_fault_with_nan_start_is_one_line(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('name = "x"\n[sweeps]\nspeeds_rpm = [3000]\n'
                 '[adapter.options]\nfaults = [{kind = "wastegate_stuck_closed", start_s = nan}]\n')
    res = cli("run", str(f), "--state-dir", str(tmp_path / "state"), timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert "start_s" in res.stderr


@pytest.mark.slow
def test_a_single_p_im_spike_does_not_end_the_sweep_and_the_spike_is_in_the_recording(tmp_path):
    """Issue 12 item 8: one 10 ms +60 kPa glitch tripped the stop-campaign level."""
    from sweeps.recording_io import read_recording

    res = cli("sweep", "--speed", "3000", "--ramp", "10", "--out", str(tmp_path), "--json",
              "--fault", "spike:p_im_pa@26:+60kPa")
    assert res.returncode == 0, res.stdout + res.stderr
    d = json.loads(res.stdout)
    assert d["status"] == "recorded" and not d["stop_campaign"]
    df, _ = read_recording(d["recording_path"])
    jump = np.diff(df["p_im_pa"].to_numpy())
    assert jump.max() > 50e3  # the spike is there (was a no-op without a magnitude)


@pytest.mark.slow
def test_a_drift_moves_the_reading_at_its_rate(tmp_path):
    from sweeps.recording_io import read_recording

    res = cli("sweep", "--speed", "3000", "--ramp", "5", "--hold", "3", "--out", str(tmp_path), "--json",
              "--fault", "drift:p_amb_pa@0:100Pa/s")
    d = json.loads(res.stdout)
    df, _ = read_recording(d["recording_path"])
    slope = np.polyfit(df["time_s"], df["p_amb_pa"], 1)[0]
    assert slope == pytest.approx(100.0, rel=0.1)


def _strict_loads(text):
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")
    return json.loads(text, parse_constant=refuse)


def test_sweep_json_is_strict_json_with_nulls_explained(tmp_path):
    """Issue 12 item 12: --json printed a literal NaN, which strict parsers reject."""
    res = cli("sweep", "--ramp", "3", "--hold", "1", "--out", str(tmp_path), "--json")
    assert res.returncode == 0, res.stderr
    d = _strict_loads(res.stdout)
    assert d["status"] == "recorded"
    nulls = d.get("null_fields", {})
    # every null of the outcome is named and explained, and every named one is null
    for path in nulls:
        node = d
        for part in path.split("."):
            node = node[part]
        assert node is None and "not a finite number" in nulls[path]
    assert d["tracking"]["transition_p_im_mean_pa"] is None  # no stall: no mean pressure
