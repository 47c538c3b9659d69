"""Executor state machine and suspenders, on the fake cell of fakes.py.

The sweep runner and the cell are replaced by ``FakeCell`` (injected ``run_attempt`` and
``probe``): legitimate here because these tests are about the state machine, the
journal transitions and the suspenders, not about the physics.
"""

import threading
import time

from cellctl.executor import AttemptOutcome, Executor, State
from cellctl.journal import Journal
from cellctl.suspenders import (LimitWarning, Observation, OperatorLock, SensorStale,
                                SuspenderSet)
from tests.daemon.fakes import FakeCell


def make(tmp_path, cell, n=3, settle_s=0.3, extra_suspenders=()):
    j = Journal.open(tmp_path)
    j.init_campaign(name="c", cell_id="x", campaign_path="c", campaign_sha256="h", campaign_toml="",
                    engine_name=None, engine_sha256=None, software_version="0",
                    sweeps=[{"sweep_id": f"s{i}", "seq": i, "est_duration_s": 1.0,
                             "definition": {"speed_rpm": 1000.0 + i, "ivo_deg": 0.0, "evc_deg": 0.0}}
                            for i in range(n)])
    events = []
    sus = SuspenderSet([SensorStale(), *extra_suspenders], settle_s=settle_s,
                       publish=lambda k, m, d: events.append((k, m, d)))
    ex = Executor(j, cell.run_attempt, probe=cell.probe, suspenders=sus,
                  publish=lambda k, m, d: events.append((k, m, d)), paused_poll_s=0.01,
                  recording_path_for=lambda sid, a: str(tmp_path / f"{sid}.a{a}.mf4"))
    return j, ex, events


def run_in_thread(ex):
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("outcome", ex.run()), daemon=True)
    t.start()
    return t, out


def wait_for(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    raise AssertionError("condition not reached within timeout")


def test_all_sweeps_run_in_order(tmp_path):
    cell = FakeCell(sweep_s=0.02)
    j, ex, _ = make(tmp_path, cell)
    assert ex.state is State.IDLE
    assert ex.run() == "completed" and ex.state is State.DONE
    assert cell.attempts == [("s0", 1), ("s1", 1), ("s2", 1)]
    assert j.counts()["recorded"] == 3 and j.campaign().state == "completed"


def test_pause_mid_sweep_discards_attempt_and_reruns_on_resume(tmp_path):
    cell = FakeCell(sweep_s=0.5)
    j, ex, events = make(tmp_path, cell)
    t, out = run_in_thread(ex)
    wait_for(cell.started.is_set)
    assert ex.request_pause("tea break")[0]
    wait_for(lambda: ex.state is State.PAUSED)
    a = j.attempts("s0")
    assert [(x.attempt, x.outcome) for x in a] == [(1, "discarded")]
    assert "paused by operator (tea break)" in a[0].reason
    assert j.campaign().state == "paused"  # a pause is a pause, not a failure
    assert j.counts()["failed"] == 0
    time.sleep(0.1)
    assert cell.attempts == [("s0", 1)]  # nothing runs while paused
    assert ex.request_resume() == (True, "resuming")
    t.join(timeout=10)
    assert out["outcome"] == "completed"
    assert cell.attempts[:2] == [("s0", 1), ("s0", 2)]
    assert j.sweep("s0").status == "recorded" and j.sweep("s0").attempt == 2
    kinds = [(k, d.get("to")) for k, m, d in events if k == "state"]
    assert ("state", "pausing") in kinds and ("state", "paused") in kinds


def test_skip_and_abort(tmp_path):
    cell = FakeCell(sweep_s=0.5)
    j, ex, _ = make(tmp_path, cell, n=4)
    t, out = run_in_thread(ex)
    wait_for(cell.started.is_set)
    ok, msg = ex.request_skip("operator")
    assert ok and msg == "skipping s0"
    wait_for(lambda: j.sweep("s0").status == "skipped")
    wait_for(lambda: j.sweep("s1").status == "running")
    assert ex.request_abort("end of shift")[0]
    t.join(timeout=10)
    assert out["outcome"] == "aborted" and ex.state is State.DONE
    assert j.sweep("s1").status == "pending"  # discarded, will run when the campaign resumes
    assert j.attempts("s1")[0].outcome == "discarded"
    assert j.campaign().state == "aborted"
    assert ex.request_pause()[0] is False  # nothing to pause any more


def test_failed_sweep_continues_but_stop_campaign_stops(tmp_path):
    cell = FakeCell(sweep_s=0.01, fail_ids={"s0"}, stop_campaign_ids={"s1"})
    j, ex, _ = make(tmp_path, cell)
    assert ex.run() == "failed" and ex.state is State.FAILED
    assert j.sweep("s0").status == "failed" and j.sweep("s0").reason == "limit trip: overboost"
    assert j.sweep("s1").status == "failed" and j.sweep("s2").status == "pending"


def test_stale_sensor_suspends_at_checkpoint_and_resumes_after_settle(tmp_path):
    cell = FakeCell(sweep_s=0.2)
    j, ex, events = make(tmp_path, cell, settle_s=0.5)
    cell.stale = True  # already true before the run: the install-time check must see it
    t, out = run_in_thread(ex)
    wait_for(lambda: ex.state is State.PAUSED)
    time.sleep(0.1)
    assert cell.attempts == []
    assert ex.pause_reasons == ["sensor stale: p_im_pa"]
    assert ex.request_resume()[0] is False  # an operator cannot override a suspender
    t_clear = cell.t
    cell.stale = False
    t.join(timeout=10)
    assert out["outcome"] == "completed"
    trans = [d["transition"] for k, m, d in events if k == "suspender"]
    assert trans == ["tripped", "suspended", "cleared", "settling", "released"]
    released = next(d for k, m, d in events if k == "suspender" and d["transition"] == "released")
    assert released["time_s"] - t_clear >= 0.5 - 1e-9  # settle time on the cell's clock


def test_stale_between_sweeps_pauses_and_next_sweep_waits(tmp_path):
    cell = FakeCell(sweep_s=0.3)
    j, ex, events = make(tmp_path, cell, settle_s=0.2)
    t, out = run_in_thread(ex)
    wait_for(cell.started.is_set)
    cell.stale = True  # goes stale during s0: seen at the next checkpoint
    wait_for(lambda: ex.state is State.PAUSED)
    assert j.sweep("s0").status == "recorded" and j.sweep("s1").status == "pending"
    cell.stale = False
    t.join(timeout=10)
    assert out["outcome"] == "completed" and j.counts()["recorded"] == 3


def test_limit_warning_has_hysteresis():
    w = LimitWarning("p_im_pa", 200e3, warn_fraction=0.95, hysteresis_fraction=0.05)
    assert w.check(Observation(0, {"p_im_pa": 189e3}), active=False) is None
    assert w.check(Observation(0, {"p_im_pa": 191e3}), active=False) is not None
    # once tripped it clears only below 90 % of the limit
    assert w.check(Observation(0, {"p_im_pa": 185e3}), active=True) is not None
    assert w.check(Observation(0, {"p_im_pa": 179e3}), active=True) is None


def test_settle_restarts_when_a_condition_returns(tmp_path):
    lock = tmp_path / "operator.lock"
    s = SuspenderSet([OperatorLock(lock)], settle_s=1.0)
    lock.write_text("alice in the cell")
    assert s.update(Observation(0.0)) and s.reasons == ["operator lock operator.lock (alice in the cell)"]
    lock.unlink()
    assert s.update(Observation(0.5))  # clear, settling
    lock.write_text("back")
    assert s.update(Observation(0.9))
    lock.unlink()
    assert s.update(Observation(1.0)) and s.update(Observation(1.9))
    assert not s.update(Observation(2.0))  # 1.0 s after the *last* clear


def test_attempt_failing_because_its_sensor_went_stale_is_rerun_not_failed(tmp_path):
    cell = FakeCell(sweep_s=0.05)
    real = cell.run_attempt

    def stale_mid_sweep(task, should_abort, emit):
        if task.sweep_id == "s1" and task.attempt == 1:
            cell.stale = True  # the limit monitor trips on the frozen sensor
            return AttemptOutcome("failed", "limit trip: p_im_pa stale for 0.25 s")
        return real(task, should_abort, emit)
    j, ex, events = make(tmp_path, cell, settle_s=0.2)
    ex.run_attempt = stale_mid_sweep
    t, out = run_in_thread(ex)
    wait_for(lambda: ex.state is State.PAUSED)
    cell.stale = False
    t.join(timeout=10)
    assert out["outcome"] == "completed" and j.counts()["recorded"] == 3
    a = j.attempts("s1")
    assert [(x.attempt, x.outcome) for x in a] == [(1, "discarded"), (2, "recorded")]
    assert "suspended: sensor stale: p_im_pa" in a[0].reason


def test_a_fault_that_returns_with_every_attempt_fails_the_sweep_after_a_few_reruns(tmp_path):
    cell = FakeCell(sweep_s=0.01)
    probes_since_fault = {"n": 0}
    real_probe = cell.probe

    def probe():
        probes_since_fault["n"] += 1
        if probes_since_fault["n"] > 3:
            cell.stale = False  # clears while paused ...
        return real_probe()

    def always_goes_stale(task, should_abort, emit):
        if task.sweep_id != "s0":
            return FakeCell.run_attempt(cell, task, should_abort, emit)
        cell.stale = True  # ... and comes back with every attempt of s0
        probes_since_fault["n"] = 0
        return AttemptOutcome("failed", "limit trip: p_im_pa stale")
    j, ex, _ = make(tmp_path, cell, settle_s=0.0)
    ex.run_attempt, ex.probe = always_goes_stale, probe
    assert ex.run() == "completed"
    outcomes = [a.outcome for a in j.attempts("s0")]
    assert outcomes == ["discarded"] * 3 + ["failed"]  # max_cell_reruns = 3, then give up
    assert j.sweep("s0").status == "failed" and j.counts()["recorded"] == 2


def test_a_skip_that_comes_too_late_does_not_skip_the_next_sweep(tmp_path):
    cell = FakeCell(sweep_s=0.05)
    real = cell.run_attempt
    ex_box = {}

    def finishes_despite_skip(task, should_abort, emit):
        if task.sweep_id == "s0":
            ex_box["ex"].request_skip("late")  # arrives as s0 is being written
            write = real(task, lambda: None, emit)
            return write
        return real(task, should_abort, emit)
    j, ex, _ = make(tmp_path, cell)
    ex_box["ex"] = ex
    ex.run_attempt = finishes_despite_skip
    assert ex.run() == "completed"
    assert [s.status for s in j.sweeps()] == ["recorded"] * 3  # s1 was not skipped instead
