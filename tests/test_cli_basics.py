"""The CLI's contract with the user: help works, user mistakes are one line and exit 2."""

import subprocess
import sys


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cellctl.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_help_lists_commands():
    res = run_cli("--help")
    assert res.returncode == 0, res.stderr
    assert "sim" in res.stdout


def test_unknown_command_is_a_usage_error_not_a_traceback():
    res = run_cli("no-such-command")
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
