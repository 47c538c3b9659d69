"""Property test: any sequence of journal transitions and crashes keeps the journal consistent.

A "crash" closes the connection mid-sequence (optionally after the recording file of
the running attempt was completed) and reopens with recover(), as a restarted daemon
does. After every step: at most one sweep runs, attempts are numbered 1..n without
gaps, a sweep is analysed exactly when it has its one result, the outbox holds exactly
the recorded-but-unanalysed sweeps, and no running attempt survives a recovery.
"""

import tempfile
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from cellctl.journal import Journal

N = 3
OPS = st.lists(st.sampled_from(["start", "record", "discard", "fail", "crash", "crash_after_file",
                                "result", "result_again", "retry"]), min_size=1, max_size=40)


def new(d: Path) -> Journal:
    j = Journal.open(d)
    j.init_campaign(name="p", cell_id="p", campaign_path="p", campaign_sha256="h", campaign_toml="",
                    engine_name=None, engine_sha256=None, software_version="0",
                    sweeps=[{"sweep_id": f"s{i}", "seq": i, "definition": {"speed_rpm": 1.0 + i,
                             "ivo_deg": 0.0, "evc_deg": 0.0}} for i in range(N)])
    return j


def check(j: Journal, recovered: bool) -> None:
    sweeps = j.sweeps()
    assert sum(s.status == "running" for s in sweeps) <= 1
    results = {r.sweep_id for r in j.results()}
    outbox = {e.sweep_id for e in j.outbox()}
    for s in sweeps:
        att = j.attempts(s.sweep_id)
        assert [a.attempt for a in att] == list(range(1, s.attempt + 1))
        assert (s.status == "analysed") == (s.sweep_id in results)
        assert (s.status == "recorded") == (s.sweep_id in outbox)
        if s.status in ("recorded", "analysed"):
            assert Path(s.recording_path).is_file()
        running = [a for a in att if a.outcome == "running"]
        assert len(running) == (1 if s.status == "running" else 0)
        if recovered:
            assert s.status != "running"
    assert len(j.events(kind="sweep_analysed")) == len(results)


@settings(max_examples=60, deadline=None)
@given(OPS)
def test_any_sequence_of_transitions_and_crashes_stays_consistent(ops):
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        j = new(d)
        running = None  # (sweep_id, attempt, path)
        for op in ops:
            recovered = False
            if op == "start" and running is None and j.next_pending() is not None:
                sid = j.next_pending().sweep_id
                n, path = j.start_attempt(sid, lambda a, sid=sid: str(d / f"{sid}.a{a}.mf4"))
                running = (sid, n, path)
            elif op == "record" and running:
                Path(running[2]).write_text("complete")
                j.finish_recorded(*running)
                running = None
            elif op == "discard" and running:
                j.discard_attempt(running[0], running[1], "pause")
                running = None
            elif op == "fail" and running:
                j.fail_sweep(running[0], running[1], "trip")
                running = None
            elif op in ("crash", "crash_after_file"):
                if op == "crash_after_file" and running:
                    Path(running[2]).write_text("complete")  # renamed, journal not told yet
                j.close()
                j = Journal.open(d)
                j.recover()
                running, recovered = None, True
            elif op in ("result", "result_again"):
                rec = [s for s in j.sweeps() if s.status in ("recorded", "analysed")]
                if rec:
                    s = rec[0] if op == "result" else rec[-1]
                    j.store_result(s.sweep_id, s.attempt, {"ok": 1}, None, "w")
            elif op == "retry" and running is None:
                j.retry_failed()
            check(j, recovered)
        j.close()
