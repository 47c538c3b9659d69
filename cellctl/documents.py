"""The documents of one sweep attempt, and the bus that delivers them.

As bluesky's RunEngine emits documents that any callback subscribes to, the sweep
runner (:func:`cellctl.sweep_runner.run_sweep`) is the one producer of what happens
during a sweep; everything that shows or keeps it subscribes to a :class:`DocumentBus`:
the executor's progress (hence the status snapshot), the zenoh publisher
(:mod:`cellctl.sweep_publisher`, keys ``cell/<id>/sweep/...``), the CLI progress bars and
the console. One attempt emits, in this order::

    SweepStart                 once, when the attempt starts
    SweepProgress / LiveEtaV   any number, interleaved (phase, fraction, decimated trace;
                               the online observer's preliminary eta_v points)
    SweepStop                  once, last: how the attempt ended

:class:`SweepStop` is also what the sweep runner returns to the executor (through
``run_attempt``), so the outcome of an attempt exists in one type only. The interface
to the console (field names, order, zenoh keys) is fixed in the issue-15 contract; every
field carries its unit in its name.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import Any, ClassVar, Union

log = logging.getLogger("cellctl.documents")

#: Columns of a progress document's ``trace`` (actuators named as in :mod:`sweeps.schema`).
TRACE_COLUMNS = ("t_s", "p_im_target_pa", "p_im_pa", "throttle_deg", "wastegate")
PHASES = ("check_point", "approach", "stabilise", "sweep", "write")
STATUSES = ("recorded", "aborted", "failed")
RAMPS = ("up", "down")


class _Document:
    kind: ClassVar[str]

    def to_dict(self) -> dict:
        """The JSON-able form, ``"kind"`` included."""
        return {"kind": self.kind, **asdict(self)}

    @classmethod
    def from_dict(cls, data: dict):
        """The document of :meth:`to_dict` (unknown keys, e.g. the publisher's ``seq``, ignored)."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


@dataclass(frozen=True)
class SweepStart(_Document):
    """An attempt started. ``reference``: the simulator's steady-state eta_v curve
    ``{"p_im_pa": [...], "eta_v": [...]}`` (None entries where unreached) on a simulated
    cell, None on a real one."""

    kind: ClassVar[str] = "start"
    sweep_id: str
    attempt: int
    speed_rpm: float
    ivo_deg: float
    evc_deg: float
    t_ramp_s: float
    p_min_pa: float
    p_max_pa: float
    est_duration_s: float
    time_utc: str
    reference: dict | None = None


@dataclass(frozen=True)
class SweepProgress(_Document):
    """Where the attempt is: ``phase`` (one of PHASES), ``fraction`` of the sweep 0..1,
    ``cell_time_s`` since the attempt started, and ``trace``: the decimated samples since
    the previous progress document (columns TRACE_COLUMNS, equal lengths)."""

    kind: ClassVar[str] = "progress"
    sweep_id: str
    attempt: int
    phase: str
    fraction: float
    cell_time_s: float
    trace: dict = field(default_factory=dict)


@dataclass(frozen=True)
class LiveEtaV(_Document):
    """New points of the online observer's eta_v(p_im) curve of one ramp ("up"/"down"),
    since the previous such document. Preliminary: the offline analysis is the result of
    record. ``n_total``: points of this attempt so far (both ramps)."""

    kind: ClassVar[str] = "eta_v"
    sweep_id: str
    attempt: int
    ramp: str
    p_im_pa: list = field(default_factory=list)
    eta_v: list = field(default_factory=list)
    n_total: int = 0
    preliminary: bool = True


@dataclass(frozen=True)
class SweepStop(_Document):
    """How an attempt ended; the last document of an attempt and the outcome the executor acts on.

    ``status``: ``recorded`` (a complete file at ``recording_path``), ``aborted``
    (should_abort said stop; the attempt is discarded) or ``failed`` (limit trip, cell
    fault). ``recording_path``: the file written (for aborted/failed attempts the partial
    ``<stem>.<status>.mf4``), or None. ``stop_campaign``: a limit reaction that stops the
    whole campaign. ``tracking``: the tracking figures (may be empty). The field order keeps
    the old ``AttemptOutcome(status, reason, recording_path, stop_campaign)`` calls valid.
    """

    kind: ClassVar[str] = "stop"
    status: str
    reason: str | None = None
    recording_path: str | None = None
    stop_campaign: bool = False
    sweep_id: str = ""
    attempt: int = 0
    tracking: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "reason", self.reason or None)  # "" and None: no reason

    def to_dict(self) -> dict:
        return {"kind": self.kind, "sweep_id": self.sweep_id, "attempt": self.attempt,
                "status": self.status, "reason": self.reason or "", "tracking": dict(self.tracking),
                "recording_path": self.recording_path, "stop_campaign": self.stop_campaign}


Document = Union[SweepStart, SweepProgress, LiveEtaV, SweepStop]
DOCUMENT_TYPES: dict[str, type] = {c.kind: c for c in (SweepStart, SweepProgress, LiveEtaV, SweepStop)}


def document_from_dict(data: dict) -> Document:
    """The document of a ``to_dict()`` (by its ``kind``); ValueError for an unknown kind."""
    cls = DOCUMENT_TYPES.get(data.get("kind") if isinstance(data, dict) else None)
    if cls is None:
        raise ValueError(f"not a sweep document: kind {data.get('kind') if isinstance(data, dict) else data!r}")
    return cls.from_dict(data)


Subscriber = Callable[[Document], None]


class DocumentBus:
    """Delivers every emitted document to every subscriber, in order, on the emitter's thread.

    Subscribers must be quick (the sweep runner emits from the control loop): one that has
    real work to do hands the document to its own thread. A subscriber that raises is
    logged (its first error in full, then counted in ``errors``) and never stops the
    producer or the other subscribers.
    """

    def __init__(self) -> None:
        self._subscribers: list[Subscriber] = []
        self._lock = threading.Lock()
        self.errors: dict[str, int] = {}

    def subscribe(self, callback: Subscriber) -> Callable[[], None]:
        """Deliver documents to ``callback``; returns the function that unsubscribes it."""
        with self._lock:
            self._subscribers = [*self._subscribers, callback]

        def unsubscribe() -> None:
            with self._lock:
                self._subscribers = [s for s in self._subscribers if s is not callback]
        return unsubscribe

    def emit(self, doc: Document) -> None:
        for callback in self._subscribers:  # a copy-on-write list: no lock while calling out
            try:
                callback(doc)
            except Exception:  # noqa: BLE001 - a display must never cost a sweep
                name = getattr(callback, "__qualname__", repr(callback))
                self.errors[name] = self.errors.get(name, 0) + 1
                if self.errors[name] == 1:
                    log.exception("document subscriber %s failed on a %s document (further "
                                  "failures are counted only)", name, doc.kind)

    __call__ = emit


MAX_TRACE_ROWS = 2000


class SweepView:
    """The state of the current attempt folded from its documents, for a late joiner.

    ``to_dict()`` is the ``cell/<id>/sweep/current`` reply: the start, the latest
    progress and the stop document, the whole trace so far (at most MAX_TRACE_ROWS rows:
    when full, every other row is dropped, so the trace stays evenly decimated) and the
    eta_v curve of each ramp so far. A new start document resets it, and so does any
    document of another attempt (a stop alone, when an attempt failed before it started).
    """

    def __init__(self, max_rows: int = MAX_TRACE_ROWS) -> None:
        self.max_rows = max_rows
        self._lock = threading.Lock()
        self._key: tuple[str, int] | None = None  # the attempt shown
        self._reset(None)

    def _reset(self, start: SweepStart | None) -> None:
        self.start = start
        self.progress: SweepProgress | None = None
        self.stop: SweepStop | None = None
        self.trace: dict[str, list] = {c: [] for c in TRACE_COLUMNS}
        self._stride = 1  # keep every _stride-th incoming row once the trace was halved
        self._skip = 0
        self.eta_v: dict[str, dict[str, list]] = {r: {"p_im_pa": [], "eta_v": []} for r in RAMPS}

    def add(self, doc: Document) -> None:
        with self._lock:
            if isinstance(doc, SweepStart):
                self._reset(doc)
                self._key = (doc.sweep_id, doc.attempt)
                return
            if (doc.sweep_id, doc.attempt) != self._key:
                self._reset(None)
                self._key = (doc.sweep_id, doc.attempt)
            if isinstance(doc, SweepProgress):
                self.progress = doc
                self._add_trace(doc.trace)
            elif isinstance(doc, LiveEtaV) and doc.ramp in self.eta_v:
                self.eta_v[doc.ramp]["p_im_pa"].extend(doc.p_im_pa)
                self.eta_v[doc.ramp]["eta_v"].extend(doc.eta_v)
            elif isinstance(doc, SweepStop):
                self.stop = doc

    __call__ = add

    def _add_trace(self, trace: dict) -> None:
        cols = [trace.get(c) or [] for c in TRACE_COLUMNS]
        n = min((len(c) for c in cols), default=0)
        for i in range(n):
            self._skip += 1
            if self._skip < self._stride:
                continue
            self._skip = 0
            for name, col in zip(TRACE_COLUMNS, cols):
                self.trace[name].append(col[i])
            if len(self.trace["t_s"]) > self.max_rows:
                for name in TRACE_COLUMNS:
                    self.trace[name] = self.trace[name][::2]
                self._stride *= 2

    def to_dict(self) -> dict[str, Any]:
        with self._lock:
            return {"start": None if self.start is None else self.start.to_dict(),
                    "progress": None if self.progress is None else self.progress.to_dict(),
                    "trace": {k: list(v) for k, v in self.trace.items()},
                    "eta_v": {r: {k: list(v) for k, v in d.items()} for r, d in self.eta_v.items()},
                    "stop": None if self.stop is None else self.stop.to_dict()}
