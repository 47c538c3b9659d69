"""The campaign executor: a small RunEngine-like state machine over the journal's sweeps.

States (bluesky's RunEngine, reduced to what a test cell needs)::

    idle --run()--> running --pause / suspender--> pausing --> paused --resume / cleared--> running
                    running --abort--> stopping --> done (campaign "aborted")
                    running --all sweeps finished--> done (campaign "completed")
                    running --limit trip with on_trip = stop_campaign--> failed

Sweep boundaries are the checkpoints: suspenders and operator requests are acted on
there. An attempt that fails while the cell has lost a sensor or its link (a suspender
condition) is discarded and re-run after the condition clears, up to
``max_cell_reruns`` times; a limit trip is a failure of the sweep. A dual ramp is atomic: a pause, suspender, skip or abort *during* a sweep stops
that attempt (``should_abort`` is polled by the sweep runner every control period),
the attempt is kept in the journal as ``discarded`` and the sweep is re-run from the
start on resume (skip: marked skipped instead).

The executor knows nothing of adapters or analysis. It is given

* ``run_attempt(task, should_abort, emit) -> SweepStop``: run one attempt of one sweep
  (the daemon wires this to ``cellctl.sweep_runner.run_sweep``); ``should_abort() ->
  str | None`` as there, ``emit`` the executor's :class:`~cellctl.documents.DocumentBus`,
  to which the attempt's documents go (:mod:`cellctl.documents`). The executor's
  ``progress`` subscribes to it; whatever ``run_attempt`` does, the attempt's last
  document on the bus is its :class:`~cellctl.documents.SweepStop` (the executor emits
  the returned one if the runner did not, e.g. a fake cell or a set-up failure);
* ``probe() -> Observation``: one look at the cell while not sweeping (for the
  suspenders; on a simulated cell it also advances the virtual clock);
* ``on_recorded(sweep_id)``: a sweep was recorded (the bridge offers it at once);
* ``publish(kind, message, data)``: events for the status server.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import Enum

from cellctl.documents import Document, DocumentBus, SweepProgress, SweepStop
from cellctl.journal import Journal, SweepRow
from cellctl.suspenders import Observation, SuspenderSet


class State(str, Enum):
    IDLE = "idle"
    RUNNING = "running"
    PAUSING = "pausing"
    PAUSED = "paused"
    STOPPING = "stopping"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class SweepTask:
    """One attempt of one sweep, as handed to ``run_attempt``."""

    sweep_id: str
    attempt: int
    definition: dict  # DualRampSweep fields
    recording_path: str  # where the attempt's MDF4 file must end up (complete files only)
    est_duration_s: float = 0.0  # the plan's estimate, approach and settling included


#: How an attempt ended: the stop document (the name the executor's callers knew).
AttemptOutcome = SweepStop


@dataclass
class Progress:
    sweep_id: str | None = None
    attempt: int = 0
    phase: str = ""
    fraction: float = 0.0  # of the current sweep
    started_monotonic: float = 0.0


@dataclass
class _Requests:
    pause: str | None = None  # reason of an operator pause
    abort: str | None = None
    skip: str | None = None
    skip_target: str | None = None  # the sweep a skip is meant for (not the one after it)


Publish = Callable[[str, str, dict], None]

#: Suspenders whose condition explains a failed attempt (the cell's fault, not the sweep's).
RERUN_SUSPENDERS = ("sensor_stale", "adapter_link")


class Executor:
    """Runs the pending sweeps of a journal, one attempt at a time, with checkpoints."""

    def __init__(self, journal: Journal, run_attempt, *, probe: Callable[[], Observation] | None = None,
                 suspenders: SuspenderSet | None = None, on_recorded: Callable[[str], None] | None = None,
                 publish: Publish | None = None, on_pause: Callable[[], None] | None = None,
                 on_resume: Callable[[], None] | None = None, paused_poll_s: float = 0.05,
                 after_sweep: Callable[[SweepRow], None] | None = None,
                 recording_path_for: Callable[[str, int], str] | None = None,
                 max_cell_reruns: int = 3, hold: Callable[[], str | None] | None = None,
                 next_sweep: Callable[[], SweepRow | None] | None = None,
                 bus: DocumentBus | None = None):
        self.journal = journal
        self.run_attempt = run_attempt
        self.probe = probe
        self.suspenders = suspenders or SuspenderSet([])
        self.on_recorded = on_recorded or (lambda sid: None)
        self._publish = publish or (lambda kind, msg, data: None)
        self.on_pause = on_pause or (lambda: None)
        self.on_resume = on_resume or (lambda: None)
        self.paused_poll_s = paused_poll_s
        self.after_sweep = after_sweep or (lambda row: None)
        self.recording_path_for = recording_path_for or (lambda sid, n: f"{sid}.a{n}.mf4")
        self.max_cell_reruns = max_cell_reruns
        # no sweep can run but the campaign is not finished (a ramp search waits for an
        # analysis): the reason, or None
        self.hold = hold or (lambda: None)
        self.next_sweep = next_sweep or journal.next_pending  # which pending sweep runs next
        self.holding: str | None = None
        self._probe_failing = False
        self._lock = threading.RLock()
        self._req = _Requests()
        self._state = State.IDLE
        self.outcome: str | None = None  # completed | aborted | failed, once finished
        self.progress = Progress()
        self.pause_reasons: list[str] = []
        self.change_counter = 0
        self.bus = bus or DocumentBus()
        self._last_stop: tuple[str, int] | None = None  # (sweep_id, attempt) of the last stop seen
        self.bus.subscribe(self._on_document)

    # -- state ---------------------------------------------------------------------
    @property
    def state(self) -> State:
        return self._state

    def _set_state(self, state: State, message: str, **data) -> None:
        with self._lock:
            if state is self._state:
                return
            old, self._state = self._state, state
            self.change_counter += 1
        self._publish("state", message, {"from": old.value, "to": state.value, **data})

    def _bump(self) -> None:
        with self._lock:
            self.change_counter += 1

    # -- operator requests (thread-safe; called by the status server) --------------------
    def request_pause(self, reason: str = "operator") -> tuple[bool, str]:
        with self._lock:
            if self._state in (State.DONE, State.FAILED, State.STOPPING):
                return False, f"cannot pause: campaign is {self._state.value}"
            if self._req.pause is not None:
                return True, "already paused"
            self._req.pause = reason
            if self._state is State.RUNNING:
                self._set_state(State.PAUSING, f"pausing ({reason})", reason=reason)
            self._bump()
            return True, "pause requested: the current sweep attempt stops and re-runs on resume"

    def request_resume(self) -> tuple[bool, str]:
        with self._lock:
            if self._req.pause is None:
                if self.suspenders.suspended:
                    return False, "not paused by an operator; suspended by: " + "; ".join(
                        self.suspenders.reasons)
                return False, f"not paused (campaign is {self._state.value})"
            self._req.pause = None
            self._bump()
            if self.suspenders.suspended:
                return True, "operator pause lifted; still suspended by: " + "; ".join(
                    self.suspenders.reasons)
            return True, "resuming"

    def request_abort(self, reason: str = "operator") -> tuple[bool, str]:
        with self._lock:
            if self._state in (State.DONE, State.FAILED):
                return False, f"campaign already {self._state.value}"
            self._req.abort = reason
            self._set_state(State.STOPPING, f"stopping ({reason})", reason=reason)
            return True, "abort requested: the current attempt is discarded, the campaign stops"

    def request_skip(self, reason: str = "operator") -> tuple[bool, str]:
        with self._lock:
            if self.progress.sweep_id is None or self._state not in (State.RUNNING, State.PAUSING):
                nxt = self.journal.next_pending()
                if nxt is None:
                    return False, "no sweep to skip"
                self.journal.skip_sweep(nxt.sweep_id, f"skipped by {reason}")
                self._publish("sweep_skipped", f"{nxt.sweep_id} skipped", {"sweep_id": nxt.sweep_id})
                self._bump()
                return True, f"skipped {nxt.sweep_id}"
            self._req.skip, self._req.skip_target = reason, self.progress.sweep_id
            self._bump()
            return True, f"skipping {self.progress.sweep_id}"

    def should_abort(self) -> str | None:
        """Polled by the sweep runner every control period: a reason to stop the attempt, or None."""
        r = self._req
        if r.abort is not None:
            return f"campaign aborted ({r.abort})"
        if r.skip is not None and r.skip_target == self.progress.sweep_id:
            return f"sweep skipped ({r.skip})"
        if r.pause is not None:
            return f"paused by operator ({r.pause})"
        if self.suspenders.suspended:
            return "suspended: " + "; ".join(self.suspenders.reasons)
        return None

    def _on_document(self, doc: Document) -> None:
        """The attempt's documents: the progress shown in the status snapshot."""
        if isinstance(doc, SweepProgress) and doc.sweep_id in ("", self.progress.sweep_id):
            self.progress.phase = doc.phase
            self.progress.fraction = float(doc.fraction)
        elif isinstance(doc, SweepStop):
            self._last_stop = (doc.sweep_id, doc.attempt)

    # -- main loop -------------------------------------------------------------------
    def run(self) -> str:
        """Run until every sweep is finished, the campaign is aborted or fails; returns the outcome."""
        self._set_state(State.RUNNING, "campaign running")
        self.journal.set_campaign_state("running")
        self._observe()  # install-time check: a condition that is already true counts
        while True:
            if self._req.abort is not None:
                return self._finish("aborted", State.DONE, f"aborted ({self._req.abort})")
            # while holding for an analysis the cell is looked at once per hold, not once per
            # poll: a simulated cell's probe advances its clock, and a clock that ran as long
            # as the analysis took on this machine made pace-max campaigns irreproducible
            # (the next sweep met other noise). A pause or abort is still seen at every poll.
            if not self._checkpoint(observe=self.holding is None):
                continue
            row = self.next_sweep()
            if row is None:
                why = self.hold()
                if why is None:
                    return self._finish("completed", State.DONE, "all sweeps finished")
                if why != self.holding:
                    self.holding = why
                    self._bump()
                    self._publish("holding", why, {"reason": why})
                time.sleep(self.paused_poll_s)
                continue
            self.holding = None
            outcome = self._run_one(row)
            if outcome is not None and outcome.stop_campaign:
                return self._finish("failed", State.FAILED, f"stopped by {row.sweep_id}: {outcome.reason}")

    def _finish(self, outcome: str, state: State, message: str) -> str:
        self.outcome = outcome
        self.progress = Progress()
        self.journal.set_campaign_state(outcome, message)
        self._set_state(state, message, outcome=outcome)
        return outcome

    def _observe(self) -> bool:
        if self.probe is None:
            return self.suspenders.suspended
        try:
            obs = self.probe()
            self._probe_failing = False
        except Exception as exc:  # a probe that raises means the link is gone
            obs = Observation(time_s=time.monotonic(), link_ok=False)
            if not self._probe_failing:  # once per outage, not every poll all night
                self._publish("probe_error", f"adapter probe failed: {exc}", {})
            self._probe_failing = True
        return self.suspenders.update(obs)

    def _checkpoint(self, observe: bool = True) -> bool:
        """At a sweep boundary: True to go on, False after a pause (loop re-checks).

        ``observe=False``: judge the suspenders on the last observation (a hold's polls)."""
        suspended = self._observe() if observe else self.suspenders.suspended
        if self._req.pause is None and not suspended:
            if self._state is not State.RUNNING:
                self._set_state(State.RUNNING, "campaign running")
            return True
        reasons = ([f"operator: {self._req.pause}"] if self._req.pause is not None else []) + \
            self.suspenders.reasons
        self.pause_reasons = reasons
        # the journal first: whoever sees the state change finds it recorded
        self.journal.set_campaign_state("paused", "paused: " + "; ".join(reasons))
        self._set_state(State.PAUSED, "paused: " + "; ".join(reasons), reasons=reasons)
        self.on_pause()
        while self._req.abort is None:
            suspended = self._observe()
            reasons = ([f"operator: {self._req.pause}"] if self._req.pause is not None else []) + \
                self.suspenders.reasons
            if reasons != self.pause_reasons:
                self.pause_reasons = reasons
                self._bump()
            if self._req.pause is None and not suspended:
                break
            time.sleep(self.paused_poll_s)
        self.pause_reasons = []
        if self._req.abort is not None:
            return False
        self.on_resume()  # bluesky users' bug: devices were never told about the resume
        self.journal.set_campaign_state("running", "resumed")
        self._set_state(State.RUNNING, "resumed")
        return False

    def _run_one(self, row: SweepRow) -> AttemptOutcome | None:
        attempt, rec = self.journal.start_attempt(
            row.sweep_id, lambda n: self.recording_path_for(row.sweep_id, n))
        self.progress = Progress(row.sweep_id, attempt, "starting", 0.0, time.monotonic())
        self._bump()
        self._publish("sweep_started", f"{row.sweep_id}: attempt {attempt} started",
                      {"sweep_id": row.sweep_id, "attempt": attempt})
        task = SweepTask(row.sweep_id, attempt, row.definition, rec, row.est_duration_s or 0.0)
        outcome = self._attempt(task)
        self.progress = Progress()
        self._bump()
        with self._lock:
            if self._req.skip_target == row.sweep_id:  # too late or done: do not skip the next one
                skip_now = self._req.skip
                self._req.skip = self._req.skip_target = None
            else:
                skip_now = None
        if outcome.status == "recorded":
            path = outcome.recording_path or rec
            self.journal.finish_recorded(row.sweep_id, attempt, path)
            self._publish("sweep_recorded", f"{row.sweep_id}: recorded", {"sweep_id": row.sweep_id,
                          "attempt": attempt, "recording_path": path})
            self.on_recorded(row.sweep_id)
            self.after_sweep(self.journal.sweep(row.sweep_id))
        elif outcome.status == "aborted":
            skip = skip_now
            if skip is not None:
                self.journal.skip_sweep(row.sweep_id, f"skipped by {skip}")
                self._publish("sweep_skipped", f"{row.sweep_id}: skipped", {"sweep_id": row.sweep_id})
            else:
                why = self._abort_reason()
                self.journal.discard_attempt(row.sweep_id, attempt, why)
                self._publish("sweep_discarded", f"{row.sweep_id}: attempt {attempt} discarded ({why})",
                              {"sweep_id": row.sweep_id, "attempt": attempt, "reason": why})
        elif not outcome.stop_campaign and self._failed_for_the_cell(row.sweep_id):
            # The attempt failed *because* the cell lost a sensor or its link (a suspender
            # condition): that is the cell's pause, not the sweep's failure. Re-run it later.
            why = f"{outcome.reason or 'failed'}; suspended: " + "; ".join(self.suspenders.reasons)
            self.journal.discard_attempt(row.sweep_id, attempt, why)
            self._publish("sweep_discarded", f"{row.sweep_id}: attempt {attempt} discarded ({why})",
                          {"sweep_id": row.sweep_id, "attempt": attempt, "reason": why})
        else:
            reason = outcome.reason or "failed"
            self.journal.fail_sweep(row.sweep_id, attempt, reason)
            self._publish("sweep_failed", f"{row.sweep_id}: failed: {reason}",
                          {"sweep_id": row.sweep_id, "attempt": attempt, "reason": reason})
        return outcome

    def _attempt(self, task: SweepTask) -> SweepStop:
        """Run one attempt; its stop document, named, and on the bus whatever happened."""
        self._last_stop = None
        try:
            outcome = self.run_attempt(task, self.should_abort, self.bus)
        except Exception as exc:  # an unexpected error fails this sweep, not the daemon
            outcome = SweepStop("failed", f"{type(exc).__name__}: {exc}")
        if (outcome.sweep_id, outcome.attempt) != (task.sweep_id, task.attempt):
            outcome = replace(outcome, sweep_id=task.sweep_id, attempt=task.attempt)
        if self._last_stop != (task.sweep_id, task.attempt):
            self.bus.emit(outcome)
        return outcome

    def _failed_for_the_cell(self, sweep_id: str) -> bool:
        """True if a failed attempt is explained by a lost sensor or link (re-run it, a few times).

        A limit warning does not count: a sweep that trips a limit has failed, and re-running
        it would only trip again. Nor does a fault that persists: after
        ``max_cell_reruns`` such attempts the sweep fails.
        """
        self._observe()
        if not any(n in RERUN_SUSPENDERS for n in self.suspenders.active):
            return False
        earlier = [a for a in self.journal.attempts(sweep_id)
                   if a.outcome == "discarded" and "; suspended: " in (a.reason or "")]
        return len(earlier) < self.max_cell_reruns

    def _abort_reason(self) -> str:
        return self.should_abort() or "stopped by the sweep runner"
