"""kill -9 the daemon at several points; restart; every sweep recorded and analysed exactly once.

The daemon subprocess runs on the fake cell and fake analysis (fake_cell_daemon.py), so
the kill points can be placed deterministically: mid-sweep, just after a recording,
while waiting for analysis. test_real_campaign.py repeats a mid-sweep kill with the
real simulator, sweep runner and analysis.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from cellctl.journal import Journal
from tests.daemon.daemon_process import kill_leftovers, wait_journal

ROOT = Path(__file__).resolve().parents[2]


def start(state_dir: Path, port: int, sweep_s: float, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tests.daemon.fake_cell_daemon", str(state_dir),
                             str(port), str(sweep_s), *extra], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def kill9(proc):
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)


def status_of(j, i):
    return j.sweeps()[i].status


def test_kill_9_at_several_points_loses_nothing_and_counts_nothing_twice(tmp_path, free_port):
    sd = tmp_path / "state"
    procs = []
    try:
        # 1: mid-sweep of the first sweep
        p = start(sd, free_port, 0.8)
        procs.append(p)
        wait_journal(sd, lambda j: status_of(j, 0) == "running", p)
        time.sleep(0.3)
        kill9(p)
        # 2: mid-sweep of the second one (the first is recorded by then)
        p = start(sd, free_port, 0.8)
        procs.append(p)
        wait_journal(sd, lambda j: status_of(j, 1) == "running", p)
        time.sleep(0.2)
        kill9(p)
        # 3: the moment the third sweep is recorded, before its analysis is stored
        p = start(sd, free_port, 0.8)
        procs.append(p)
        wait_journal(sd, lambda j: status_of(j, 2) in ("recorded", "analysed"), p, timeout=60)
        kill9(p)
        # 4: run to the end
        p = start(sd, free_port, 0.8)
        procs.append(p)
        out, _ = p.communicate(timeout=90)
        assert p.returncode == 0 and "OUTCOME completed" in out, out
    finally:
        kill_leftovers(procs)

    j = Journal.open(sd, readonly=True)
    sweeps = j.sweeps()
    assert len(sweeps) == 4 and all(s.status == "analysed" for s in sweeps)
    # interrupted attempts were re-run as new attempts, kept in the journal
    a0 = [(a.attempt, a.outcome) for a in j.attempts(sweeps[0].sweep_id)]
    assert a0 == [(1, "interrupted"), (2, "recorded")]
    a1 = [(a.attempt, a.outcome) for a in j.attempts(sweeps[1].sweep_id)]
    assert a1 == [(1, "interrupted"), (2, "recorded")]
    # exactly one result per sweep, one analysed event per sweep, one result file each
    assert sorted(r.sweep_id for r in j.results()) == sorted(s.sweep_id for s in sweeps)
    ev = [e.sweep_id for e in j.events(kind="sweep_analysed")]
    assert sorted(ev) == sorted(s.sweep_id for s in sweeps)
    files = sorted((sd / "results").glob("*.json"))
    assert [f.stem for f in files] == sorted(s.sweep_id for s in sweeps)
    # each result was computed from the attempt that was kept, and its file is complete
    for s in sweeps:
        res = json.loads((sd / "results" / f"{s.sweep_id}.json").read_text())
        assert res["result"]["recording_text"] == f"{s.sweep_id} attempt {s.attempt}\n"
        assert Path(s.recording_path).read_text() == res["result"]["recording_text"]
    assert not list((sd / "results").glob("*.part"))
    # kill 3 may also catch sweep 4 just started: every interruption is on record, none silent
    interrupted = [a for a in j.attempts() if a.outcome == "interrupted"]
    assert len(interrupted) >= 2 and len(j.events(kind="sweep_interrupted")) == len(interrupted)
    assert j.campaign().state == "completed"


def test_one_daemon_per_state_directory(tmp_path, free_port):
    import pytest

    from cellctl.daemon import Daemon
    from cellctl.errors import UserError
    from tests.daemon.fakes import fake_campaign

    camp = fake_campaign(tmp_path / "st", free_port)
    first = Daemon(camp)
    first.prepare()
    with pytest.raises(UserError, match=r"another daemon \(pid \d+\) is running"):
        Daemon(camp).prepare()
    first.release()
    second = Daemon(camp)
    second.prepare()  # free again once the first let go (or died)
    second.release()
