"""cellctl sweep: user mistakes are one line and exit 2; a real sweep prints the table and the path."""

import subprocess
import sys

import pytest


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "cellctl.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("args, needle", [
    (["--controller", "fuzzy"], "--controller"),
    (["--adapter", "serial"], "--adapter"),
    (["--ramp", "-3"], "--ramp"),
    (["--speed", "0"], "--speed"),
    (["--pace", "slow"], "pace"),
    (["--engine", "/no/such/engine.toml"], "no such file"),
    (["--ivo", "500"], "--ivo 500"),
    (["--evc", "-100"], "--evc -100"),
])
def test_bad_arguments_are_one_line_exit_2(tmp_path, args, needle):
    """Checked before the cell is opened, so nothing moves."""
    res = cli("sweep", "--out", str(tmp_path), *args)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    err = [line for line in res.stderr.strip().splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("cellctl: error:") and needle in err[0]


def test_an_out_that_is_a_file_is_one_line_exit_2(tmp_path):
    target = tmp_path / "a_file"
    target.write_text("")
    res = cli("sweep", "--out", str(target))
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert res.stderr.strip().startswith("cellctl: error: --out: cannot create")


@pytest.mark.slow
def test_sweep_on_sim_records_and_prints_the_tracking(tmp_path):
    res = cli("sweep", "--adapter", "sim", "--speed", "3000", "--ramp", "3", "--hold", "2",
              "--smoothing", "0.2", "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    assert "RMS tracking error" in res.stdout and "recorded" in res.stdout
    path = res.stdout.strip().splitlines()[-1]
    assert path.endswith(".mf4") and (tmp_path / path.split("/")[-1]).exists()


@pytest.mark.slow
def test_sweep_json_outcome(tmp_path):
    import json

    res = cli("sweep", "--ramp", "3", "--hold", "1", "--out", str(tmp_path), "--json")
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    assert d["status"] == "recorded" and d["tracking"]["rms_error_pct"] < 2.0
    assert d["recording_path"].endswith(".mf4") and d["trips"] == []


@pytest.mark.slow
def test_sweep_with_injected_overboost_fails_with_the_reason(tmp_path):
    res = cli("sweep", "--speed", "3000", "--ramp", "10", "--hold", "2", "--out", str(tmp_path),
              "--fault", "wastegate_stuck_closed@3")
    assert res.returncode == 1, res.stderr
    # caught as a stuck actuator or, where boost builds faster than the follow check's
    # persistence (the cell profile's hotter exhaust), as overboost: either way, with the reason
    assert ("wastegate_follow" in res.stdout or "p_boost_max_pa" in res.stdout) and "failed" in res.stdout
    assert list(tmp_path.glob("*.failed.mf4")) and not [p for p in tmp_path.glob("*.mf4")
                                                        if not p.name.endswith(".failed.mf4")]


def test_bad_fault_spec_is_a_user_error(tmp_path):
    res = cli("sweep", "--out", str(tmp_path), "--fault", "meltdown@x")
    assert res.returncode == 2 and "--fault" in res.stderr and "Traceback" not in res.stderr


def test_limits_file_errors_and_preflight_are_user_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("p_boost_max = 3\n")
    res = cli("sweep", "--out", str(tmp_path), "--limits", str(bad))
    assert res.returncode == 2 and "p_boost_max" in res.stderr and "Traceback" not in res.stderr
    tight = tmp_path / "tight.toml"
    tight.write_text("p_boost_max_pa = { warn = 1.5e5, abort_sweep = 1.6e5 }\n")
    res = cli("sweep", "--out", str(tmp_path), "--limits", str(tight))
    assert res.returncode == 2 and "p_boost_max_pa abort limit 160 kPa" in res.stderr
    res = cli("sweep", "--out", str(tmp_path), "--p-max", "240")
    assert res.returncode == 2 and "p_im_max_pa" in res.stderr
    assert not list(tmp_path.glob("*.mf4"))
