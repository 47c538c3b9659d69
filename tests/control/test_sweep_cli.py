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
])
def test_bad_arguments_are_one_line_exit_2(tmp_path, args, needle):
    res = cli("sweep", "--out", str(tmp_path), *args)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    err = [line for line in res.stderr.strip().splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("cellctl: error:") and needle in err[0]
