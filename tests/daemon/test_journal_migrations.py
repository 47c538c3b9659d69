"""Journal upgrades (issue 12 item 13): the schema version is read, an older journal is
migrated forward in one transaction, a newer one is refused in one line, and a state
directory made by the previous release resumes with this code.

``fixtures/journal_schema_v1.sql`` is a dump of a journal written by the previous release
(schema 1, made by running its Journal on the fake campaign of fakes.py: sweep 1 analysed,
sweep 2 recorded after a discarded attempt, sweep 3 running when the process died); the
state directory's path in it is ``@STATE_DIR@``.
"""

import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from cellctl import journal as journal_module
from cellctl.daemon import Daemon
from cellctl.errors import UserError
from cellctl.journal import SCHEMA_VERSION, Journal
from tests.daemon.fakes import FakeCell, fake_analyze, fake_campaign

FIXTURE = Path(__file__).with_name("fixtures") / "journal_schema_v1.sql"


def v1_state_dir(tmp_path) -> Path:
    state = tmp_path / "state"
    (state / "recordings").mkdir(parents=True)
    (state / "results").mkdir()
    db = sqlite3.connect(state / "journal.sqlite")
    db.executescript(FIXTURE.read_text().replace("@STATE_DIR@", str(state)))
    # the recordings the previous release wrote (the fake cell's files)
    for sid, n, path in db.execute("SELECT sweep_id, attempt, recording_path FROM attempts "
                                   "WHERE outcome = 'recorded'"):
        Path(path).write_text(f"{sid} attempt {n}\n")
    db.close()
    return state


def schema_objects(path: Path) -> set[tuple[str, str]]:
    db = sqlite3.connect(path)
    try:
        return {(t, n) for t, n in db.execute("SELECT type, name FROM sqlite_master")}
    finally:
        db.close()


def stored_version(path: Path) -> str:
    db = sqlite3.connect(path)
    try:
        return db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()[0]
    finally:
        db.close()


def test_the_fixture_is_a_schema_1_journal(tmp_path):
    assert stored_version(v1_state_dir(tmp_path) / "journal.sqlite") == "1" and SCHEMA_VERSION > 1


def test_a_state_directory_of_the_previous_release_resumes_and_completes(tmp_path, free_port):
    state = v1_state_dir(tmp_path)
    cell = FakeCell(sweep_s=0.05)
    camp = fake_campaign(state, free_port)  # the same campaign; only the port is new
    d = Daemon(camp, run_attempt=cell.run_attempt, probe=cell.probe, analyze=fake_analyze)
    d.prepare()
    j = d.journal
    assert stored_version(state / "journal.sqlite") == str(SCHEMA_VERSION)
    (mig,) = j.events(kind="journal_migrated")
    assert mig.data == {"from": 1, "to": SCHEMA_VERSION}
    assert d.run() == "completed"
    rows = j.sweeps()
    assert [s.status for s in rows] == ["analysed"] * 3
    s0, s1, s2 = (s.sweep_id for s in rows)
    # what the previous release did is kept: its result, its attempts, its events
    assert j.result(s0).worker == "v1-worker" and [a.outcome for a in j.attempts(s0)] == ["recorded"]
    assert [a.outcome for a in j.attempts(s1)] == ["discarded", "recorded"]
    assert [a.outcome for a in j.attempts(s2)] == ["interrupted", "recorded"]  # the crash, then a re-run
    assert [sid for sid, _ in cell.attempts] == [s2]  # only the unfinished sweep ran again
    assert j.events(kind="note")[0].message.startswith("made by the previous release")
    assert j.results()[1].summary is not None and j.result(s1).worker != "v1-worker"


def test_a_new_journal_has_the_layout_of_a_migrated_one(tmp_path):
    Journal.open(tmp_path / "new").close()
    Journal.open(v1_state_dir(tmp_path)).close()
    assert schema_objects(tmp_path / "new" / "journal.sqlite") == schema_objects(
        tmp_path / "state" / "journal.sqlite")
    assert ("index", "events_by_kind") in schema_objects(tmp_path / "new" / "journal.sqlite")


def test_a_failing_migration_leaves_the_journal_unchanged(tmp_path, monkeypatch):
    state = v1_state_dir(tmp_path)
    before = schema_objects(state / "journal.sqlite")
    monkeypatch.setitem(journal_module._MIGRATIONS, SCHEMA_VERSION,
                        ("broken", ("CREATE INDEX half_done ON events (kind)", "SELECT * FROM no_such_table")))
    with pytest.raises(UserError, match="unchanged at schema 1"):
        Journal.open(state)
    assert stored_version(state / "journal.sqlite") == "1"
    assert schema_objects(state / "journal.sqlite") == before  # the first statement rolled back too


def test_a_journal_of_a_newer_release_is_refused_in_one_line(tmp_path):
    Journal.open(tmp_path).close()
    db = sqlite3.connect(tmp_path / "journal.sqlite")
    db.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION + 1),))
    db.commit()
    db.close()
    for readonly in (False, True):
        with pytest.raises(UserError, match=f"schema version {SCHEMA_VERSION + 1} was written by a newer"):
            Journal.open(tmp_path, readonly=readonly)
    assert stored_version(tmp_path / "journal.sqlite") == str(SCHEMA_VERSION + 1)  # untouched
    res = subprocess.run([sys.executable, "-m", "cellctl.cli", "report", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    lines = [x for x in res.stderr.splitlines() if x.strip()]
    assert res.returncode == 2 and len(lines) == 1 and "newer cellctl" in lines[0], res.stderr
