"""The sweep documents over zenoh: ``cell/<id>/sweep/...`` (keys in :mod:`cellctl.status`).

:class:`SweepPublisher` subscribes to the daemon's :class:`~cellctl.documents.DocumentBus`
and puts each document as JSON, signed with the cell's key like status and events:

* ``start`` and ``stop`` documents at once;
* ``progress`` and ``eta_v`` documents batched, at most one put of each (of each ramp,
  for eta_v) per ``min_interval_s`` of *wall* time: a batch is the latest progress
  document with the traces of all it replaces joined, or the eta_v points of one ramp
  joined. A fast simulated sweep thus sends a few puts a second, not hundreds;
* every put carries ``"seq"``, a counter from 0 per attempt, so a client sees a gap.

``cell/<id>/sweep/current`` answers a late joiner with the attempt so far
(:class:`~cellctl.documents.SweepView`). The bus's subscriber only appends to a deque:
encoding, signing and putting happen on the publisher's own thread, never in the
control loop. A stop document's ``recording_path`` goes out relative to the state
directory (``recordings/s0001.a1.mf4``): any peer may read these documents, and the
workers get the file from the bridge's offer, not from here.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque

from cellctl.documents import (TRACE_COLUMNS, Document, DocumentBus, LiveEtaV, SweepProgress, SweepStart,
                               SweepStop, SweepView)
from cellctl.peer_paths import peer_path
from cellctl.safe_json import finite_only
from cellctl.status import request_nonce

log = logging.getLogger("cellctl.sweep_publisher")

MIN_INTERVAL_S = 0.25


def encode(doc: dict) -> bytes:
    return json.dumps(finite_only(doc), allow_nan=False, default=str, separators=(",", ":")).encode()


class SweepPublisher:
    """Puts a cell's sweep documents on zenoh and answers ``sweep/current``.

    Parameters
    ----------
    session : zenoh.Session (the daemon's listening session)
    cell_id : str
    identity : CellIdentity that signs every put and reply
    bus : DocumentBus the documents come from
    min_interval_s : wall time between two batched puts of one kind
    state_dir : the daemon's state directory: paths under it go out relative to it
    """

    def __init__(self, session, cell_id: str, identity, bus: DocumentBus,
                 min_interval_s: float = MIN_INTERVAL_S, state_dir=None):
        self.session = session
        self.cell_id = cell_id
        self.identity = identity
        self.bus = bus
        self.min_interval_s = min_interval_s
        self.state_dir = state_dir
        self.view = SweepView()
        self._queue: deque[Document] = deque()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._unsubscribe = None
        self._queryable = None
        self._seq = 0
        self._attempt: tuple[str, int] | None = None  # the attempt "seq" counts for
        self._progress: SweepProgress | None = None  # the batch waiting to be put
        self._trace: dict[str, list] = {c: [] for c in TRACE_COLUMNS}
        self._eta: dict[str, LiveEtaV] = {}
        self._last_put: dict[str, float] = {}
        self.puts = 0

    def key(self, *parts: str) -> str:
        return "/".join(["cell", self.cell_id, "sweep", *parts])

    def start(self) -> "SweepPublisher":
        self._queryable = self.session.declare_queryable(self.key("current"), self._on_current)
        self._unsubscribe = self.bus.subscribe(self._on_document)
        self._thread = threading.Thread(target=self._loop, name="sweep-publisher", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self._queryable is not None:
            try:
                self._queryable.undeclare()
            except Exception:  # noqa: BLE001 - a closed session at shutdown
                pass

    # -- the bus side: the control loop's thread, must not wait -----------------------------
    def _on_document(self, doc: Document) -> None:
        self._queue.append(doc)
        self._wake.set()

    # -- the publisher's thread ---------------------------------------------------------------
    def _loop(self) -> None:
        while True:
            self._wake.wait(self.min_interval_s)
            self._wake.clear()
            stopping = self._stop.is_set()
            try:
                self._drain()
                self._flush(force=stopping)
            except Exception:  # noqa: BLE001 - a closed session must not kill the thread silently
                log.exception("sweep documents not published")
            if stopping:
                return

    def _drain(self) -> None:
        while self._queue:
            doc = self._queue.popleft()
            self.view.add(doc)
            if (doc.sweep_id, doc.attempt) != self._attempt:  # a new attempt (a stop may come alone)
                self._flush(force=True)  # what is left of the earlier attempt goes first
                self._attempt, self._seq = (doc.sweep_id, doc.attempt), 0
            if isinstance(doc, SweepStart):
                self._put("start", doc.to_dict())
            elif isinstance(doc, SweepProgress):
                for c in TRACE_COLUMNS:
                    self._trace[c].extend(doc.trace.get(c) or [])
                self._progress = doc
            elif isinstance(doc, LiveEtaV):
                old = self._eta.get(doc.ramp)
                self._eta[doc.ramp] = doc if old is None else LiveEtaV(
                    sweep_id=doc.sweep_id, attempt=doc.attempt, ramp=doc.ramp,
                    p_im_pa=[*old.p_im_pa, *doc.p_im_pa], eta_v=[*old.eta_v, *doc.eta_v],
                    n_total=doc.n_total, preliminary=doc.preliminary)
            elif isinstance(doc, SweepStop):
                self._flush(force=True)
                self._put("stop", self._for_peers(doc.to_dict()))

    def _flush(self, force: bool) -> None:
        now = time.monotonic()
        if self._progress is not None and (force or now - self._last_put.get("progress", -1e9)
                                           >= self.min_interval_s):
            body = {**self._progress.to_dict(), "trace": self._trace}
            self._progress, self._trace = None, {c: [] for c in TRACE_COLUMNS}
            self._last_put["progress"] = now
            self._put("progress", body)
        for ramp in list(self._eta):
            if force or now - self._last_put.get("eta_v/" + ramp, -1e9) >= self.min_interval_s:
                self._last_put["eta_v/" + ramp] = now
                self._put("eta_v", self._eta.pop(ramp).to_dict())

    def _put(self, kind: str, body: dict) -> None:
        key = self.key(kind)
        payload = encode({**body, "seq": self._seq})
        self._seq += 1
        self.session.put(key, payload, attachment=self.identity.attachment(key, payload))
        self.puts += 1

    def _for_peers(self, stop: dict) -> dict:
        """A stop document as peers see it: its recording path relative to the state directory."""
        path = stop.get("recording_path")
        return {**stop, "recording_path": peer_path(path, self.state_dir)} if path else stop

    # -- the late joiner ------------------------------------------------------------------------
    def _on_current(self, query) -> None:
        key = self.key("current")
        view = self.view.to_dict()
        if isinstance(view.get("stop"), dict):
            view["stop"] = self._for_peers(view["stop"])
        payload = encode(view)
        query.reply(key, payload, attachment=self.identity.attachment(key, payload, request_nonce(query)))
