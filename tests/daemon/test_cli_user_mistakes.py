"""``cellctl plan/run`` user mistakes: a recording for a campaign, a file as state directory,
a failed pre-flight. Each is one line on stderr naming the culprit, exit code 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

CAMPAIGN = """\
name = "qa-mistakes"
cell_id = "qa"
[adapter]
kind = "sim"
[sweeps]
speeds_rpm = [2000, {speed}]
cam_points = [[10, 10]]
p_min_pa = 40000
p_max_pa = 100000
ramp_s = 8.0
[operator]
endpoints = ["tcp/127.0.0.1:7479"]
"""


def cli(*args):
    return subprocess.run([sys.executable, "-m", "cellctl.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=120)


def one_line_error(res, culprit):
    assert res.returncode == 2, (res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cellctl: error:"), res.stderr
    assert culprit in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from asammdf import MDF

    path = tmp_path_factory.mktemp("rec") / "sweep.mf4"
    MDF(version="4.10").save(path, overwrite=True)
    assert path.read_bytes()[:3] == b"MDF"
    return path


@pytest.mark.parametrize("command", ["plan", "run"])
def test_a_recording_given_as_campaign(recording, command, tmp_path):
    extra = ("--state-dir", tmp_path / "state") if command == "run" else ()
    line = one_line_error(cli(command, recording, *extra), "sweep.mf4")
    assert "MDF4 recording" in line
    assert not (tmp_path / "state").exists()


def test_run_with_a_file_as_state_directory(tmp_path):
    camp = tmp_path / "camp.toml"
    camp.write_text(CAMPAIGN.format(speed=3000))
    not_a_dir = tmp_path / "state"
    not_a_dir.write_text("I am a file")
    one_line_error(cli("run", camp, "--state-dir", not_a_dir, "--quiet"), str(not_a_dir))
    assert not_a_dir.read_text() == "I am a file"


def test_plan_that_fails_preflight_says_so_on_stderr(tmp_path):
    camp = tmp_path / "camp.toml"
    camp.write_text(CAMPAIGN.format(speed=9000))
    res = cli("plan", camp)
    line = one_line_error(res, "camp.toml")
    assert "9000 rpm" in line and "speeds_rpm[1]" in line
    assert "n9000" in res.stdout  # the sweep table is still shown


def test_run_with_a_malformed_listen_endpoint_names_it_before_creating_anything(tmp_path):
    camp = tmp_path / "camp.toml"
    camp.write_text(CAMPAIGN.format(speed=3000))
    state = tmp_path / "state"
    line = one_line_error(cli("run", camp, "--listen", "bogus", "--state-dir", state, "--quiet"), "--listen")
    assert "'bogus'" in line and ".cargo" not in line
    assert not state.exists()


def test_run_listen_obeys_the_campaigns_loopback_rule(tmp_path):
    """--listen cannot open the cell to other machines unless the campaign allows it."""
    camp = tmp_path / "camp.toml"
    camp.write_text(CAMPAIGN.format(speed=3000))
    state = tmp_path / "state"
    line = one_line_error(cli("run", camp, "--listen", "tcp/0.0.0.0:7479", "--state-dir", state, "--quiet"),
                          "--listen")
    assert "not loopback" in line and "allow_remote" in line
    assert not state.exists()


@pytest.mark.parametrize("argv", [
    ("status", "--cell", "qa", "--connect", "bogus", "--timeout", "1"),
    ("pause", "--cell", "qa", "--connect", "bogus", "--credential", "12345678", "--timeout", "1"),
    ("worker", "--cell", "qa", "--connect", "bogus", "--credential", "12345678", "--duration", "1"),
])
def test_a_malformed_connect_endpoint_is_one_line(argv):
    line = one_line_error(cli(*argv), "--connect")
    assert "'bogus'" in line and ".cargo" not in line


@pytest.mark.parametrize("content", ["garbage", "recording"])
@pytest.mark.parametrize("command", ["status", "run", "report"])
def test_a_journal_that_is_not_one(tmp_path, recording, content, command):
    state = tmp_path / "state"
    state.mkdir()
    journal = state / "journal.sqlite"
    journal.write_bytes(b"garbage\n" if content == "garbage" else recording.read_bytes())
    camp = tmp_path / "camp.toml"
    camp.write_text(CAMPAIGN.format(speed=3000))
    argv = {"status": ("status", "--state-dir", state), "report": ("report", state),
            "run": ("run", camp, "--state-dir", state, "--quiet")}[command]
    line = one_line_error(cli(*argv), "journal.sqlite")
    assert "not a cellctl journal" in line



@pytest.mark.parametrize("args", [("sim", "steady", "--profile", "real"),
                                  ("validate", "--profile", "bogus", "--speeds", "3000", "--ramps", "3"),
                                  ("sweep", "--profile", "Cel l", "--ramp", "3"),
                                  ("sim-xcp-ecu", "--profile", "real")])
def test_an_unknown_simulator_profile_is_one_line(args):
    one_line_error(cli(*args), "--profile must be one of cell, ideal")


def test_an_unknown_profile_in_a_campaign_file_is_one_line(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(CAMPAIGN.format(speed=3000).replace("[adapter]", '[engine]\nprofile = "real"\n[adapter]'))
    one_line_error(cli("plan", f), "engine.profile")
