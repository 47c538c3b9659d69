"""The message-queue bridge: every recorded sweep is handed to analysis at once, over zenoh.

This is the thesis cell's automation-to-MATLAB message queue, made durable. The
daemon owns an *outbox* (a journal table); workers analyse.

Protocol (JSON payloads, all keys under ``cell/<id>/``)::

    sweeps/<sweep_id>/recorded   put, daemon -> workers   {sweep_id, attempt, recording_path,
                                                            analysis: {...}, reference: {...}|null}
    sweeps/<sweep_id>/claim      query, worker -> daemon  {worker} -> {granted: bool}
    sweeps/<sweep_id>/analysed   put, worker -> daemon    {sweep_id, attempt, worker, ok,
                                                            result: SweepResult.to_dict() | error}
    sweeps/<sweep_id>/acked      put, daemon -> workers   {sweep_id}  (result stored)
    outbox                       query, worker -> daemon  -> [recorded payloads not yet acked]
    sweeps/<sweep_id>/recording  query, worker -> daemon  -> the MDF4 file's bytes
    workers/<name>               liveliness token of each worker

Delivery is at-least-once: the daemon re-publishes every unacknowledged entry every
``reoffer_s`` seconds (and answers a worker's ``outbox`` query at start-up), so a
worker that is down only delays analysis. A claim is a lease: one worker analyses a
sweep while its lease lasts, so several workers share the work; when a worker's
liveliness token disappears (the process died) its claims are void at once and its
sweeps are offered again. An analysis that raises is retried on the next offers and
marked failed after ``max_analysis_tries``. A result is
acknowledged by storing it: :meth:`cellctl.journal.Journal.store_result` is
idempotent per sweep id, so a duplicate delivery never counts twice. A worker keeps
its recent results and re-sends one when the same sweep is offered again (the daemon
may have missed the first answer while restarting), without analysing it twice.

With a credential (the daemon always has one), every query and every ``analysed``
message of a worker carries, as its zenoh attachment, a MAC made with the credential
over key, timestamp, nonce and payload (:mod:`cellctl.auth`); the credential itself
never crosses the network. Unsigned, forged, stale or replayed requests and results are
refused, counted and reported at a bounded rate (``worker_refused``,
``result_refused``): a peer on the network cannot write into the map. Everything the
daemon sends (offers, acks, replies, recordings) is signed with the cell's Ed25519
key, so a worker analyses only sweeps the cell offered.

The worker side is :mod:`cellctl.worker`. The recording travels as a path; a worker that cannot read that path (another machine,
no shared filesystem) fetches the file's bytes from the daemon with the ``recording``
query, so a worker needs nothing but the zenoh network.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

from cellctl.auth import CellIdentity, RequestVerifier
from cellctl.journal import Journal, SweepRow, utc_now
from cellctl.refusals import RefusalCounter
from cellctl.safe_json import PayloadError, dumps_strict, loads_limited

log = logging.getLogger("cellctl.bridge")


def key(cell_id: str, *parts: str) -> str:
    return "/".join(["cell", cell_id, *parts])


def _sweep_id_of(key_expr: str) -> str | None:
    parts = str(key_expr).split("/")
    return parts[3] if len(parts) >= 5 and parts[2] == "sweeps" else None


MAX_REQUEST_BYTES = 4096  # claim, outbox and recording queries: {"worker": name}
MAX_RESULT_BYTES = 64 << 20  # an analysed message: the whole SweepResult with its curves


def _json(payload, max_bytes: int = MAX_RESULT_BYTES) -> dict | list | None:
    """Decoded JSON, or None if absent, too large, too deep or not JSON."""
    if payload is None:
        return None
    try:
        return loads_limited(payload.to_bytes(), max_bytes)
    except PayloadError:
        return None


def write_json_atomic(path: Path, data: dict) -> None:
    """Write, fsync, rename: a crash never leaves a half result file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".part")
    with open(tmp, "w") as fh:
        json.dump(data, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class Outbox:
    """Daemon side of the bridge: offers recorded sweeps, stores results, acknowledges.

    Parameters
    ----------
    session : zenoh.Session
    journal : Journal
    cell_id : str
    results_dir : Path
        ``results/<sweep_id>.json`` is written here, once per sweep.
    request_for : callable(SweepRow) -> dict
        Extra fields of the ``recorded`` message (``analysis`` options, ``reference``).
    on_result : callable(SweepRow, summary: dict) -> tuple[bool | None, str | None]
        Quality verdict of a new result (the quality gate); may queue a re-run.
    """

    def __init__(self, session, journal: Journal, cell_id: str, results_dir: Path, *,
                 request_for: Callable[[SweepRow], dict] | None = None,
                 on_result=None, on_stored: Callable[[str, dict], None] | None = None,
                 reoffer_s: float = 15.0, claim_lease_s: float = 600.0,
                 max_analysis_tries: int = 3, credential: str | None = None,
                 publish: Callable[[str, str, dict], None] | None = None,
                 identity: CellIdentity | None = None, refusals: RefusalCounter | None = None):
        self.session = session
        self.journal = journal
        self.cell_id = cell_id
        self.results_dir = Path(results_dir)
        self.request_for = request_for or (lambda row: {})
        self.on_result = on_result or (lambda row, summary: (None, None))
        self.on_stored = on_stored or (lambda sid, summary: None)
        self.reoffer_s = reoffer_s
        self.claim_lease_s = claim_lease_s
        self.max_analysis_tries = max_analysis_tries
        self.credential = credential
        self._verifier = RequestVerifier(credential, cell_id=cell_id) if credential is not None else None
        self.identity = identity or CellIdentity.generate()
        self._publish = publish or (lambda kind, msg, data: None)
        self._own_refusals = refusals is None
        self.refusals = refusals or RefusalCounter(self._publish)
        self._claims: dict[str, tuple[str, float]] = {}
        self._last_offer: dict[str, float] = {}
        self._lock = threading.Lock()
        self._store_lock = threading.Lock()
        self._kick = threading.Event()
        self._stop = threading.Event()
        self._decls: list = []
        self._thread: threading.Thread | None = None

    def start(self) -> "Outbox":
        s, c = self.session, self.cell_id
        self._decls = [
            s.declare_subscriber(key(c, "sweeps", "*", "analysed"), self._on_analysed),
            s.declare_queryable(key(c, "sweeps", "*", "claim"), self._on_claim),
            s.declare_queryable(key(c, "outbox"), self._on_outbox_query),
            s.declare_queryable(key(c, "sweeps", "*", "recording"), self._on_recording_query),
            s.liveliness().declare_subscriber(key(c, "workers", "*"), self._on_worker_liveliness),
        ]
        self._thread = threading.Thread(target=self._loop, name="outbox", daemon=True)
        self._thread.start()
        if self._own_refusals:
            self.refusals.start()
        self._kick.set()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._kick.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self._own_refusals:
            self.refusals.stop()
        for d in self._decls:
            try:
                d.undeclare()
            except Exception:  # session may already be closing
                pass
        self._decls = []

    def kick(self) -> None:
        """Offer new outbox entries now (called when a sweep was recorded)."""
        self._kick.set()

    def pending(self) -> int:
        return len(self.journal.outbox(pending_only=True))

    def wait_drained(self, timeout_s: float, should_stop: Callable[[], bool] = lambda: False) -> bool:
        """Wait until every recorded sweep is analysed; False on timeout."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.pending() == 0:
                with self._store_lock:  # the last result's on_stored hook (a gate re-run) is done too
                    return True
            if should_stop():
                return False
            time.sleep(0.05)
        return self.pending() == 0

    # -- offering ------------------------------------------------------------------
    def _message(self, row: SweepRow, entry) -> dict:
        return {"cell_id": self.cell_id, "sweep_id": row.sweep_id, "attempt": entry.attempt,
                "recording_path": entry.recording_path, "definition": row.definition,
                **self.request_for(row)}

    def _loop(self) -> None:
        while not self._stop.is_set():
            self._kick.wait(timeout=min(1.0, self.reoffer_s / 2))
            self._kick.clear()
            if self._stop.is_set():
                return
            now = time.monotonic()
            try:
                entries = self.journal.outbox(pending_only=True)
            except Exception as exc:  # journal closed during shutdown
                log.debug("outbox read failed: %s", exc)
                continue
            for e in entries:
                with self._lock:
                    last = self._last_offer.get(e.sweep_id)
                    claim = self._claims.get(e.sweep_id)
                    if last is not None and now - last < self.reoffer_s:
                        continue
                    if claim is not None and claim[1] > now:
                        continue  # a worker is on it; its lease has not run out
                    self._last_offer[e.sweep_id] = now
                try:
                    row = self.journal.sweep(e.sweep_id)
                    self._put_signed(key(self.cell_id, "sweeps", e.sweep_id, "recorded"),
                                     dumps_strict(self._message(row, e)))
                    self.journal.mark_offered(e.sweep_id)
                except Exception as exc:
                    log.warning("offering %s failed: %s", e.sweep_id, exc)

    def _put_signed(self, key_expr: str, body: bytes) -> None:
        self.session.put(key_expr, body, attachment=self.identity.attachment(key_expr, body))

    def _reply_signed(self, query, key_expr: str, body: bytes) -> None:
        from cellctl.status import request_nonce

        query.reply(key_expr, body, attachment=self.identity.attachment(key_expr, body, request_nonce(query)))

    def _refuse(self, query, what: str) -> bool:
        """Reply with an error (counted, reported at a bounded rate) unless the query is
        signed with the credential."""
        req = _json(query.payload, MAX_REQUEST_BYTES)
        why = "malformed" if not isinstance(req, dict) or not isinstance(req.get("worker"), str) else None
        if why is None and self._verifier is not None:
            why = self._verifier.check(query.key_expr, query.payload, query.attachment)
        if why is None:
            return False
        who = req.get("worker") if isinstance(req, dict) and isinstance(req.get("worker"), str) else None
        self.refusals.refuse("worker_refused", why, f"{what} refused: {why} (worker {who and who[:64]})",
                             {"what": what, "worker": who and who[:64]})
        self._reply_refusal(query, f"refused: {why}")
        return True

    def _reply_refusal(self, query, error: str) -> None:
        """A signed ``{"ok": false, "error"}`` reply: an unsigned reply_err could come from
        anyone, so a worker takes those as no answer from the cell."""
        self._reply_signed(query, str(query.key_expr), dumps_strict({"ok": False, "error": error}))

    def _on_outbox_query(self, query) -> None:
        if self._refuse(query, "outbox query"):
            return
        msgs = []
        for e in self.journal.outbox(pending_only=True):
            msgs.append(self._message(self.journal.sweep(e.sweep_id), e))
        self._reply_signed(query, key(self.cell_id, "outbox"), dumps_strict(msgs))

    def _on_recording_query(self, query) -> None:
        if self._refuse(query, "recording query"):
            return
        sid = _sweep_id_of(query.key_expr)
        try:
            row = self.journal.sweep(sid) if sid else None
        except KeyError:
            row = None
        if row is None or not row.recording_path or not Path(row.recording_path).is_file():
            self._reply_refusal(query, f"no recording for sweep {sid}")
            return
        self._reply_signed(query, str(query.key_expr), Path(row.recording_path).read_bytes())

    def _on_worker_liveliness(self, sample) -> None:
        import zenoh

        if sample.kind != zenoh.SampleKind.DELETE:
            return
        worker = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            lost = [sid for sid, (w, _) in self._claims.items() if w == worker]
            for sid in lost:
                del self._claims[sid]
                self._last_offer.pop(sid, None)  # offer again now, not after reoffer_s
        if lost:
            self._publish("worker_lost", f"worker {worker} gone; re-offering {', '.join(lost)}",
                          {"worker": worker, "sweeps": lost})
            self._kick.set()

    def _on_claim(self, query) -> None:
        sid = _sweep_id_of(query.key_expr)
        if self._refuse(query, f"claim of {sid}"):
            return
        worker = _json(query.payload, MAX_REQUEST_BYTES)["worker"]
        now = time.monotonic()
        with self._lock:
            pending = {e.sweep_id for e in self.journal.outbox(pending_only=True)}
            held = self._claims.get(sid)
            granted = sid in pending and (held is None or held[1] <= now or held[0] == worker)
            if granted:
                self._claims[sid] = (worker, now + self.claim_lease_s)
        self._reply_signed(query, str(query.key_expr), dumps_strict({"granted": granted}))

    # -- results -------------------------------------------------------------------
    def _on_analysed(self, sample) -> None:
        sid = _sweep_id_of(sample.key_expr)
        why = None
        if self._verifier is not None:  # before parsing: an unsigned flood costs one HMAC each
            why = self._verifier.check(sample.key_expr, sample.payload, sample.attachment)
        msg = _json(sample.payload) if why is None else None
        if why is None and (sid is None or not isinstance(msg, dict) or msg.get("sweep_id") != sid):
            why = "malformed"
        if why is not None:
            self.refusals.refuse("result_refused", why, f"{str(sid)[:64]}: result refused: {why}",
                                 {"sweep_id": sid and sid[:64]})
            return
        try:
            with self._store_lock:  # two deliveries of one result must not interleave
                self._store(sid, msg)
        except Exception as exc:  # never let one bad message kill the subscriber
            log.exception("storing the result of %s failed: %s", sid, exc)
        with self._lock:
            self._claims.pop(sid, None)

    def _store(self, sid: str, msg: dict) -> None:
        try:
            row = self.journal.sweep(sid)
        except KeyError:
            return
        worker = str(msg.get("worker", "?"))
        if row.status != "recorded" or self.journal.result(sid) is not None:
            self._ack(sid)  # a duplicate: already stored; tell the worker again
            return
        if not msg.get("ok"):
            reason = str(msg.get("error", "unknown error"))
            tries = 1 + len([e for e in self.journal.events(kind="analysis_error") if e.sweep_id == sid])
            if tries < self.max_analysis_tries:  # maybe the worker's trouble, not the recording's
                self.journal.add_event("analysis_error", f"{sid}: analysis try {tries} on {worker} "
                                       f"failed: {reason}", sid, {"reason": reason, "worker": worker})
                self._publish("analysis_error", f"{sid}: analysis failed on {worker} (try {tries} of "
                              f"{self.max_analysis_tries}): {reason}", {"sweep_id": sid})
                with self._lock:
                    self._last_offer.pop(sid, None)
                return
            if self.journal.store_analysis_failure(sid, reason, worker):
                self._publish("analysis_failed", f"{sid}: analysis failed: {reason}",
                              {"sweep_id": sid, "reason": reason})
            self._ack(sid)
            return
        summary = msg.get("summary") or {}
        verdict, why = self.on_result(row, summary)
        path = self.results_dir / f"{sid}.json"
        # No result is stored yet, so a file here is one a crash left before the commit: replace it.
        write_json_atomic(path, {"sweep_id": sid, "attempt": msg.get("attempt"), "worker": worker,
                                 "received_utc": utc_now(), "recording_path": row.recording_path,
                                 "summary": summary, "quality_ok": verdict,
                                 "quality_reason": why, "result": msg.get("result")})
        if self.journal.store_result(sid, int(msg.get("attempt") or row.attempt), summary, str(path),
                                     worker, verdict, why):
            self._publish("sweep_analysed", f"{sid}: analysed by {worker}",
                          {"sweep_id": sid, "summary": summary, "quality_ok": verdict})
            self.on_stored(sid, summary)
        self._ack(sid)

    def _ack(self, sid: str) -> None:
        """Tell the workers the result is stored. The result is in the journal already, so
        a session closed by shutdown (SIGTERM) loses nothing: the worker re-sends on the
        next offer and the duplicate is acknowledged then."""
        try:
            self._put_signed(key(self.cell_id, "sweeps", sid, "acked"), json.dumps({"sweep_id": sid}).encode())
        except Exception as exc:  # zenoh.ZError: session closed
            log.info("ack of %s not sent (%s); it is sent again on the next delivery", sid, exc)
