"""The journal's commits are durable (issue 12 item 16): ``synchronous = FULL`` on the
connection the journal writes with, and what it guarantees in WAL mode: every commit is
fsynced to the WAL before it returns, so a committed transition survives power loss, not
only ``kill -9``. With ``NORMAL`` a WAL commit is not synced (only checkpoints are)."""

import os
import shutil
import subprocess
import sys
import textwrap

import pytest

from cellctl.journal import Journal

SQLITE_SYNCHRONOUS_FULL = 2  # PRAGMA synchronous: 0 OFF, 1 NORMAL, 2 FULL, 3 EXTRA


def test_the_writing_connection_uses_synchronous_full(tmp_path):
    j = Journal.open(tmp_path)
    try:
        assert j._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert j._db.execute("PRAGMA synchronous").fetchone()[0] >= SQLITE_SYNCHRONOUS_FULL
        j.add_event("x", "a commit does not change it")
        assert j._db.execute("PRAGMA synchronous").fetchone()[0] >= SQLITE_SYNCHRONOUS_FULL
    finally:
        j.close()
    j = Journal.open(tmp_path)  # re-opening an existing journal sets it again
    try:
        assert j._db.execute("PRAGMA synchronous").fetchone()[0] >= SQLITE_SYNCHRONOUS_FULL
    finally:
        j.close()


COMMITS = 5
SCRIPT = textwrap.dedent(f"""
    import os, sys
    from cellctl.journal import Journal
    j = Journal.open(sys.argv[1])
    for i in range({COMMITS}):
        j.add_event("x", f"commit {{i}}")
    os._exit(0)  # no close, no checkpoint: only what each commit itself synced is on disk
""")


@pytest.mark.skipif(shutil.which("strace") is None, reason="needs strace to see the fsync calls")
def test_every_commit_is_fsynced_to_the_wal(tmp_path):
    Journal.open(tmp_path).close()  # created (schema, first checkpoint) before tracing
    trace = tmp_path / "strace.txt"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    res = subprocess.run(["strace", "-f", "-y", "-e", "trace=fsync,fdatasync", "-o", str(trace),
                          sys.executable, "-c", SCRIPT, str(tmp_path)], capture_output=True, text=True,
                         timeout=60, env=env)
    if res.returncode != 0 and "ptrace" in res.stderr:
        pytest.skip(f"strace not permitted here: {res.stderr.strip()[:200]}")
    assert res.returncode == 0, res.stderr
    wal_syncs = [line for line in trace.read_text().splitlines() if "journal.sqlite-wal>" in line]
    assert len(wal_syncs) >= COMMITS, trace.read_text()[-2000:]
    # and the commits are there after the process died without closing
    assert len(Journal.open(tmp_path, readonly=True).events(kind="x")) == COMMITS
