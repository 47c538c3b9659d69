"""A recording carries its engine; ``cellctl analyze`` scores against it (issue 13, item 3).

Before: without ``--engine`` the shipped engine was the reference of a recording made
on another engine (2.26 / 4.11 % instead of 0.33 / 0.66 %), with only a hash note.
"""

import hashlib
import json

import pytest

from adapters.sim import build_simulator, simulator_metadata
from cellctl.cli import main
from cellctl.recorder import read_metadata, write_recording
from simulator.engine_file import ENGINES_DIR
from sweeps.observers.lumped_model import lumped_sweep_recording

OTHER = ENGINES_DIR / "gtdi_2l0_i4.toml"
SHIPPED = ENGINES_DIR / "gtdi_1l0.toml"


def run(capsys, *args):
    with pytest.raises(SystemExit) as exc:
        main(list(args))
    out, err = capsys.readouterr()
    return exc.value.code or 0, out, err


def test_a_simulated_recording_carries_its_engine_file(tmp_path):
    eng, sim = build_simulator(OTHER)
    meta = simulator_metadata(sim, eng)
    assert hashlib.sha256(meta["engine_toml"].encode()).hexdigest() == eng.sha256
    df = lumped_sweep_recording(t_ramp_s=4.0, t_low_s=1.0, t_high_s=1.0, sample_rate_hz=200.0)
    path = write_recording(df, tmp_path / "r.mf4", {**df.attrs["metadata"], **meta})
    assert read_metadata(path)["engine_toml"] == OTHER.read_text()


@pytest.fixture(scope="module")
def other_engine_recording(tmp_path_factory):
    """A sweep "made on" the 2.0 l engine: its metadata names and carries that engine."""
    eng, sim = build_simulator(OTHER)
    df = lumped_sweep_recording(t_ramp_s=6.0, t_low_s=2.0, t_high_s=2.0, sample_rate_hz=500.0)
    meta = {**df.attrs["metadata"], **simulator_metadata(sim, eng)}
    meta["sweep"] = {**(df.attrs["metadata"].get("sweep") or {}), "dp_th_pa": 10e3}
    return write_recording(df, tmp_path_factory.mktemp("rec") / "other.mf4", meta)


def test_analyze_uses_the_engine_the_recording_carries(capsys, other_engine_recording):
    code, out, err = run(capsys, "analyze", str(other_engine_recording), "--json")
    assert code == 0, err
    assert "gtdi_2l0_i4" in json.loads(out)["reference"]["label"]


def test_another_engine_is_an_error_unless_overridden(capsys, other_engine_recording):
    code, out, err = run(capsys, "analyze", str(other_engine_recording), "--engine", str(SHIPPED))
    assert code == 2 and err.startswith("cellctl: error:") and len(err.strip().splitlines()) == 1
    assert "gtdi_2l0_i4" in err and "--engine-mismatch-ok" in err
    code, out, err = run(capsys, "analyze", str(other_engine_recording), "--engine", str(SHIPPED),
                         "--engine-mismatch-ok", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert "gtdi_1l0" in d["reference"]["label"] and "--engine-mismatch-ok" in d["note"]
    # the recorded engine's own file is no mismatch
    code, out, err = run(capsys, "analyze", str(other_engine_recording), "--engine", str(OTHER), "--json")
    assert code == 0, err


def test_an_old_recording_without_its_engine_is_not_scored_against_the_shipped_one(capsys, tmp_path):
    eng, sim = build_simulator(OTHER)
    df = lumped_sweep_recording(t_ramp_s=4.0, t_low_s=1.0, t_high_s=1.0, sample_rate_hz=200.0)
    meta = {**df.attrs["metadata"], **simulator_metadata(sim, eng)}
    del meta["engine_toml"]
    path = write_recording(df, tmp_path / "old.mf4", meta)
    code, out, err = run(capsys, "analyze", str(path))
    assert code == 2 and "pass --engine" in err and len(err.strip().splitlines()) == 1
