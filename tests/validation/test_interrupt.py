"""Ctrl-C during ``cellctl validate`` stops it, says so and how to --resume (issue 13, item 7).

Before: exit 130 after ~20 s (the pool waited for the running sweeps), no message.
Ctrl-C reaches the whole foreground process group, so the test signals the group.
"""

import os
import signal
import subprocess
import sys
import time

import pytest


@pytest.mark.skipif(sys.platform == "win32", reason="process groups")
def test_ctrl_c_stops_validate_with_a_resume_hint(tmp_path):
    out = tmp_path / "val"
    # one short case and one long one on two workers: the 1200 s ramp takes ~40 s of wall
    # time on a quiet machine, far longer than the short case even when the machine is
    # loaded, so the interrupt always lands while it runs (with 480 s a loaded machine
    # could finish both before the signal)
    cmd = [sys.executable, "-m", "cellctl.cli", "validate", "--speeds", "2000", "--ramps", "3,1200",
           "--no-extras", "--extend-max", "0", "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    log = out / "cases.jsonl"
    while time.monotonic() < deadline and not (log.is_file() and log.read_text().strip()):
        time.sleep(0.2)  # the 3 s case is done: one case is kept, the long one runs
    assert log.is_file(), proc.stderr.read() if proc.poll() is not None else "no case finished"
    os.killpg(proc.pid, signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=30)  # far less than the long case still has to run
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise AssertionError("validate did not stop on Ctrl-C")
    assert proc.returncode == 130
    assert "validate stopped (Ctrl-C); 1 finished case(s) kept" in err
    assert "--resume" in err and str(out) in err and "Traceback" not in err
    assert len(log.read_text().strip().splitlines()) == 1
