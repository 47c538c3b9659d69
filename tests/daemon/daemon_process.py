"""Daemon (and worker) subprocesses in tests: wait on their journal, kill what is left.

Shared by the crash and real-campaign tests.
"""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path

from cellctl.journal import Journal


def wait_journal(state_dir: Path, cond, proc, timeout: float = 60.0) -> None:
    """Poll the journal read-only until ``cond(journal)`` holds; fail with its last events.

    Fails at once if the daemon process ``proc`` exits first.
    """
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if (state_dir / "journal.sqlite").exists():
            j = Journal.open(state_dir, readonly=True)
            try:
                if cond(j):
                    return
            except (sqlite3.OperationalError, IndexError):
                pass  # the daemon is still creating the journal
            finally:
                j.close()
        if proc.poll() is not None:
            raise AssertionError(f"daemon exited early ({proc.returncode}):\n{proc.stdout.read()}")
        time.sleep(0.01)
    try:
        j = Journal.open(state_dir, readonly=True)
        tail = "\n".join(f"{e.kind}: {e.message}" for e in j.events()[-12:])
    except Exception as exc:
        tail = f"(no journal: {exc})"
    raise AssertionError(f"journal condition not reached; last events:\n{tail}")


def kill_leftovers(procs) -> None:
    """SIGKILL every process of ``procs`` still running (a test's ``finally``)."""
    for q in procs:
        if q.poll() is None:
            q.kill()
            q.wait(timeout=10)
