"""The journal: every transition is one transaction; recovery after a crash loses nothing."""

import sqlite3

import pytest

from cellctl.errors import UserError
from cellctl.journal import Journal


def new_journal(tmp_path, n=3) -> Journal:
    j = Journal.open(tmp_path)
    j.init_campaign(name="c", cell_id="x", campaign_path="c.toml", campaign_sha256="h1",
                    campaign_toml="", engine_name="e", engine_sha256=None, software_version="0",
                    sweeps=[{"sweep_id": f"s{i}", "seq": i, "est_duration_s": 10.0,
                             "definition": {"speed_rpm": 1000.0 * (i + 1), "ivo_deg": 10.0,
                                            "evc_deg": 10.0, "t_ramp_s": 30.0}} for i in range(n)])
    return j


def rec(tmp_path, sid, n):
    return str(tmp_path / f"{sid}.a{n}.mf4")


def test_wal_mode_and_read_only_reader(tmp_path):
    j = new_journal(tmp_path)
    assert j._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    r = Journal.open(tmp_path, readonly=True)
    assert [s.sweep_id for s in r.sweeps()] == ["s0", "s1", "s2"]
    with pytest.raises(sqlite3.OperationalError):
        r.add_event("x", "readers cannot write")
    with pytest.raises(UserError, match="no campaign journal"):
        Journal.open(tmp_path / "nowhere", readonly=True)


def test_lifecycle_and_idempotent_results(tmp_path):
    j = new_journal(tmp_path)
    n, path = j.start_attempt("s0", lambda a: rec(tmp_path, "s0", a))
    assert (n, j.sweep("s0").status) == (1, "running")
    j.finish_recorded("s0", n, path)
    assert j.sweep("s0").status == "recorded" and [e.sweep_id for e in j.outbox()] == ["s0"]
    assert j.store_result("s0", n, {"eta": 0.9}, "r.json", "w1") is True
    assert j.store_result("s0", n, {"eta": 0.1}, "r.json", "w2") is False  # duplicate ignored
    assert j.result("s0").summary == {"eta": 0.9} and j.result("s0").worker == "w1"
    assert j.outbox() == [] and j.sweep("s0").status == "analysed"
    assert len(j.events(kind="sweep_analysed")) == 1


def test_recovery_interrupted_attempt_becomes_new_attempt(tmp_path):
    j = new_journal(tmp_path)
    j.start_attempt("s0", lambda a: rec(tmp_path, "s0", a))
    j.close()  # the daemon dies here
    j = Journal.open(tmp_path)
    notes = j.recover()
    assert notes == ["s0: attempt 1 interrupted, will be re-run as attempt 2"]
    assert j.sweep("s0").status == "pending"
    n, _ = j.start_attempt("s0", lambda a: rec(tmp_path, "s0", a))
    assert n == 2
    assert [(a.attempt, a.outcome) for a in j.attempts("s0")] == [(1, "interrupted"), (2, "running")]


def test_recovery_adopts_a_complete_recording(tmp_path):
    """Killed after the recorder's rename but before the journal heard of it: keep the file."""
    j = new_journal(tmp_path)
    n, path = j.start_attempt("s1", lambda a: rec(tmp_path, "s1", a))
    open(path, "w").write("complete")
    j.close()
    j = Journal.open(tmp_path)
    assert j.recover() == ["s1: attempt 1 adopted (its recording is complete)"]
    assert j.sweep("s1").status == "recorded" and j.outbox()[0].recording_path == path


def test_discard_fail_skip_and_counts(tmp_path):
    j = new_journal(tmp_path)
    n, _ = j.start_attempt("s0", lambda a: rec(tmp_path, "s0", a))
    j.discard_attempt("s0", n, "paused by operator")
    assert j.sweep("s0").status == "pending" and "discarded" in j.sweep("s0").reason
    n, _ = j.start_attempt("s0", lambda a: rec(tmp_path, "s0", a))
    j.fail_sweep("s0", n, "limit trip: overboost")
    j.skip_sweep("s1", "operator")
    assert j.counts() == {"pending": 1, "running": 0, "recorded": 0, "analysed": 0, "failed": 1,
                          "skipped": 1}
    assert j.sweep("s0").reason == "limit trip: overboost" and j.next_pending().sweep_id == "s2"
    with pytest.raises(RuntimeError):
        j.start_attempt("s0", lambda a: "x")  # a failed sweep does not start again


def test_rerun_is_queued_right_behind_its_parent(tmp_path):
    j = new_journal(tmp_path)
    j.add_rerun("s0", "s0_q1", {"speed_rpm": 1000.0, "ivo_deg": 10.0, "evc_deg": 10.0,
                                "t_ramp_s": 60.0}, 20.0, "hysteresis")
    assert [s.sweep_id for s in j.sweeps()] == ["s0", "s0_q1", "s1", "s2"]
    assert j.sweep("s0").superseded_by == "s0_q1" and j.sweep("s0_q1").parent_id == "s0"
    assert j.sweep("s0_q1").t_ramp_s == 60.0


def test_changed_plan_is_refused_but_an_edited_file_with_the_same_plan_resumes(tmp_path):
    new_journal(tmp_path).close()
    j = Journal.open(tmp_path)
    with pytest.raises(UserError, match=r"plan changed \(sweep s\d removed\)"):
        j.init_campaign(name="c", cell_id="x", campaign_path="c.toml", campaign_sha256="OTHER",
                        campaign_toml="", engine_name=None, engine_sha256=None, software_version="0",
                        sweeps=[])
    same = [{"sweep_id": s.sweep_id, "seq": s.seq, "definition": s.definition} for s in j.sweeps()]
    changed = [dict(x) for x in same]
    changed[1] = {**changed[1], "definition": {**changed[1]["definition"], "t_ramp_s": 60.0}}
    with pytest.raises(UserError, match=r"sweep s1: t_ramp_s 30.0 -> 60.0"):
        j.init_campaign(name="c", cell_id="x", campaign_path="c.toml", campaign_sha256="OTHER",
                        campaign_toml="", engine_name=None, engine_sha256=None, software_version="0",
                        sweeps=changed)
    # a new credential or description: same plan, the file is accepted and noted
    assert j.init_campaign(name="c", cell_id="x", campaign_path="c.toml", campaign_sha256="EDITED",
                           campaign_toml="# edited", engine_name=None, engine_sha256=None,
                           software_version="0", sweeps=same) is False
    assert j.campaign().campaign_sha256 == "EDITED"
    assert len(j.events(kind="campaign_file_changed")) == 1


def test_retry_failed_runs_them_again_as_new_attempts(tmp_path):
    j = new_journal(tmp_path)
    n, path = j.start_attempt("s0", lambda a: rec(tmp_path, "s0", a))
    j.finish_recorded("s0", n, path)
    j.store_analysis_failure("s0", "RecordingError: p_im_pa has NaN", "w")
    n, _ = j.start_attempt("s1", lambda a: rec(tmp_path, "s1", a))
    j.fail_sweep("s1", n, "limit trip")
    assert j.retry_failed() == ["s0", "s1"]
    assert j.counts()["pending"] == 3
    n, path = j.start_attempt("s0", lambda a: rec(tmp_path, "s0", a))
    assert n == 2
    j.finish_recorded("s0", n, path)
    (entry,) = j.outbox()  # offered afresh, for the new attempt
    assert (entry.attempt, entry.offers, entry.acked_utc) == (2, 0, None)
