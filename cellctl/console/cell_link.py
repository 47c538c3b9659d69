"""The console's side of the cell's zenoh network: a client that trusts only the cell's key.

:class:`CellLink` opens a client session to the cell, proves the peer is the cell
(:meth:`cellctl.status.CellClient.identify`, the pinned key, as ``cellctl status``
does), subscribes to its status, events and sweep documents (``cell/<id>/sweep/*``),
queries the map, results and the current sweep when something changes, and keeps the
latest of everything for a page that connects later. Every message it passes on was
signed with the cell's key; the others are counted (``dropped``) and ignored.

It copes with a cell that is not up yet or goes away: it keeps asking for the cell's
identity and follows the cell's liveliness token.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from pathlib import Path

from cellctl.auth import _attachment_dict, fingerprint, pinned_key
from cellctl.console.hub import Hub
from cellctl.safe_json import loads_finite
from cellctl.status import CellClient, NotTheCell, publication_stream

log = logging.getLogger("cellctl.console")

MAX_EVENTS = 200
MAX_TRACE_ROWS = 4000
MAX_ETA_POINTS = 4000
TRACE_COLUMNS = ("t_s", "p_im_target_pa", "p_im_pa", "throttle_deg", "wastegate")
SWEEP_KINDS = ("start", "progress", "eta_v", "stop")
# events after which the map and the results are asked for again
REFRESH_EVENTS = {"sweep_analysed", "analysis_failed", "sweep_failed", "sweep_skipped", "quality_rerun",
                  "sweep_recorded", "finished"}


def _put_ts(attachment) -> float | None:
    """The cell's signing time of a message (UNIX seconds), for the latency figure."""
    att = _attachment_dict(attachment)
    try:
        return float(att["ts"]) if att else None
    except (KeyError, TypeError, ValueError):
        return None


def empty_sweep() -> dict:
    return {"start": None, "progress": None, "trace": {c: [] for c in TRACE_COLUMNS},
            "eta_v": {"up": {"p_im_pa": [], "eta_v": []}, "down": {"p_im_pa": [], "eta_v": []}},
            "stop": None}


def _extend_columns(into: dict, cols: dict, names, cap: int) -> None:
    """Append equal-length columns; beyond ``cap`` rows keep every other (old) row."""
    if not isinstance(cols, dict):
        return
    lengths = {len(cols.get(n) or []) for n in names}
    if len(lengths) != 1:
        return  # a malformed document: columns of unequal length are not drawn
    for n in names:
        into.setdefault(n, []).extend(cols.get(n) or [])
    if len(into[names[0]]) > cap:
        for n in names:
            into[n] = into[n][::2]


class CellLink:
    """The console's zenoh client of one cell.

    Parameters
    ----------
    session : zenoh.Session
        A client session connected towards the cell (the link never listens).
    cell_id : str
    state_dir : Path, optional
        The daemon's state directory on this machine: its ``cell_key.pub`` is the pin.
    timeout_s : float
        Query timeout.
    pin : bool
        Record a key learnt on first use in the known-cells file (as ``cellctl status``).
    """

    def __init__(self, session, cell_id: str, state_dir: Path | None = None, timeout_s: float = 5.0,
                 pin: bool = True):
        self.session = session
        self.pin = pin
        self.cell_id = cell_id
        self.state_dir = state_dir
        self.timeout_s = timeout_s
        self.client: CellClient | None = None
        self.state = {"link": {"connected": False, "message": f"looking for cell {cell_id}"},
                      "status": None, "events": [], "sweep": empty_sweep(), "map": None, "results": None,
                      "cell_id": cell_id}
        self._events = deque(maxlen=MAX_EVENTS)
        self.hub = Hub(self.snapshot)
        self.dropped = 0
        self._decls: list = []
        self._stop = threading.Event()
        self._refresh = threading.Event()
        self._alive = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_counts = None
        self._reidentify = False

    # -- state --------------------------------------------------------------------------
    def snapshot(self) -> dict:
        """Everything a page needs to draw itself (called under the hub's lock)."""
        return {**self.state, "events": list(self._events)}

    def _set(self, kind: str, data, put_ts: float | None = None, mutate=None) -> None:
        self.hub.publish(kind, data, put_ts, mutate)

    def _set_link(self, connected: bool, message: str) -> None:
        link = {"connected": connected, "message": message}
        if link != self.state["link"]:
            self._set("link", link, mutate=lambda: self.state.__setitem__("link", link))

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> "CellLink":
        self._thread = threading.Thread(target=self._run, name="console-link", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._refresh.set()
        if self._thread is not None:  # a query in flight ends when the session closes
            self._thread.join(timeout=1.0)
        for d in self._decls:
            try:
                d.undeclare()
            except Exception:
                pass
        self._decls = []
        self.hub.close()

    def cell_key(self) -> str | None:
        return self.client.verifier.public_b64 if self.client is not None and self.client.verifier else None

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.client is None or self.client.verifier is None:
                if not self._identify():
                    self._stop.wait(1.0)
                    continue
            if not self._alive.is_set():
                self._stop.wait(0.5)
                continue
            if self._reidentify:
                self._reidentify = False
                if not self._prove_again():
                    self._stop.wait(1.0)
                    continue
            try:
                self._refresh_all()
            except Exception as exc:  # a query failing must not end the link
                log.warning("console refresh failed: %s", exc)
            self._refresh.wait(5.0)  # the status's counts or an event set it sooner
            self._refresh.clear()

    def _identify(self) -> bool:
        """Find the cell and prove it is the cell; then subscribe. False: try again later."""
        # a short timeout: a session still connecting waits it out, and this is retried anyway
        client = CellClient(self.session, self.cell_id, timeout_s=min(self.timeout_s, 1.0),
                            cell_key=pinned_key(self.cell_id, self.state_dir), pin=self.pin)
        try:
            pub = client.identify()
        except NotTheCell as exc:
            self._set_link(False, str(exc) if exc.answered else f"waiting for cell {self.cell_id}: {exc}")
            return False
        client.timeout_s = self.timeout_s
        self.client = client
        for note in client.notes:
            log.warning("console: %s", note)
        self._subscribe()
        self._load_recent_events()
        self._alive.set()
        self._set_link(True, self._trust_label(pub))
        return True

    def _trust_label(self, pub: str) -> str:
        """What the link can say of the key: pinned or proven, or only trusted on first use
        (nothing pinned, no credential here: a squatter could have answered first)."""
        if self.client is not None and any("trusted on first use" in n for n in self.client.notes):
            return (f"cell {self.cell_id}, key {fingerprint(pub)} UNVERIFIED (first use: nothing pinned; "
                    f"start the console with --state-dir, or pin the key with a command)")
        return f"cell {self.cell_id}, key {fingerprint(pub)} (verified)"

    def _prove_again(self) -> bool:
        """The cell (re)appeared: it must prove the pinned key again before the link says so."""
        try:
            pub = self.client.identify()
        except NotTheCell as exc:
            self._reidentify = True
            self._set_link(False, str(exc) if exc.answered else f"waiting for cell {self.cell_id}: {exc}")
            return False
        self._set_link(True, self._trust_label(pub))
        return True

    def _load_recent_events(self) -> None:
        """The events from before this link subscribed (the journal's, via the cell)."""
        doc = self.query_json("events", "recent")
        if not doc or not isinstance(doc.get("events"), list):
            return

        def merge():
            seen = {(e.get("kind"), e.get("message")) for e in self._events}
            older = [e for e in doc["events"] if isinstance(e, dict) and (e.get("kind"), e.get("message")) not in seen]
            live = list(self._events)
            self._events.clear()
            self._events.extend([*older, *live])
        self._set("events", lambda: list(self._events), mutate=merge)

    def _subscribe(self) -> None:
        s, key = self.session, self.client.key
        self._decls.append(s.declare_subscriber(key("status"), lambda smp: self._on_sample("status", smp)))
        self._decls.append(s.declare_subscriber(key("events"), lambda smp: self._on_sample("event", smp)))
        self._decls.append(s.declare_subscriber(key("sweep", "*"), lambda smp: self._on_sample("sweep", smp)))
        self._decls.append(s.liveliness().declare_subscriber(key("alive"), self._on_alive, history=True))

    def _verified(self, sample) -> dict | None:
        # signed by the cell, and not a replay of something it said before (finding F3)
        if (self.client.verifier.check(sample.key_expr, sample.payload, sample.attachment) is not None
                or self.client.guard.admit(sample.attachment, publication_stream(sample.key_expr)) is not None):
            self.dropped += 1
            return None
        try:  # NaN / Infinity read as None: a page's JSON has no such numbers
            doc = loads_finite(sample.payload.to_bytes())
        except (ValueError, RecursionError):
            return None
        return doc if isinstance(doc, dict) else None

    # -- incoming -----------------------------------------------------------------------------
    def _on_alive(self, sample) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.PUT:
            # a liveliness token is not signed: whoever declared it must prove it is the cell
            self._reidentify = True
            self._alive.set()
            self._refresh.set()
        else:
            self._alive.clear()
            self._set_link(False, f"cell {self.cell_id}: daemon gone (liveliness token withdrawn)")

    def _on_sample(self, what: str, sample) -> None:
        doc = self._verified(sample)
        if doc is None:
            return
        ts = _put_ts(sample.attachment)
        if what == "status":
            counts = (doc.get("counts"), doc.get("campaign_state"))
            if counts != self._last_counts:
                self._last_counts = counts
                self._refresh.set()
            self._set("status", doc, ts, lambda: self.state.__setitem__("status", doc))
        elif what == "event":
            self._set("event", doc, ts, lambda: self._events.append(doc))
            if doc.get("kind") in REFRESH_EVENTS:
                self._refresh.set()
        elif str(sample.key_expr).rsplit("/", 1)[-1] in SWEEP_KINDS:
            self._set("sweep", doc, ts, lambda: self._apply_sweep(doc))

    def _apply_sweep(self, doc: dict) -> None:
        """Fold one sweep document into the current sweep (cell/<id>/sweep/current's shape)."""
        cur = self.state["sweep"]
        kind = doc.get("kind")
        start = cur.get("start") or {}
        same = start.get("sweep_id") == doc.get("sweep_id") and start.get("attempt") == doc.get("attempt")
        if kind == "start" or not same:
            cur = self.state["sweep"] = empty_sweep()
            if kind == "start":
                cur["start"] = doc
                return
            cur["start"] = {"sweep_id": doc.get("sweep_id"), "attempt": doc.get("attempt")}
        if kind == "progress":
            cur["progress"] = {k: v for k, v in doc.items() if k != "trace"}
            _extend_columns(cur["trace"], doc.get("trace"), TRACE_COLUMNS, MAX_TRACE_ROWS)
        elif kind == "eta_v" and doc.get("ramp") in ("up", "down"):
            pts = doc.get("points") if isinstance(doc.get("points"), dict) else doc
            _extend_columns(cur["eta_v"][doc["ramp"]], pts, ("p_im_pa", "eta_v"), MAX_ETA_POINTS)
        elif kind == "stop":
            cur["stop"] = doc

    # -- queries ---------------------------------------------------------------------------------
    def query_json(self, *parts: str) -> dict | None:
        """The cell's verified JSON reply (non-finite numbers read as None), or None."""
        ok, body = self.client.get_bytes(self.client.key(*parts))
        if not ok or not isinstance(body, bytes):
            return None
        try:
            doc = loads_finite(body)
        except (ValueError, RecursionError):
            return None
        return doc if isinstance(doc, dict) else None

    def _refresh_all(self) -> None:
        st = self.query_json("status")
        if st is not None:
            self._set("status", st, None, lambda: self.state.__setitem__("status", st))
        for what in ("map", "results"):
            doc = self.query_json(what)
            if doc is not None and doc != self.state[what]:
                self._set(what, doc, None, lambda w=what, d=doc: self.state.__setitem__(w, d))
        cur = self.query_json("sweep", "current")
        if cur is not None and self._sweep_behind(cur):
            self._set("sweep_current", cur, None, lambda: self._adopt_current(cur))

    def _sweep_behind(self, cur: dict) -> bool:
        """Is the cell's current sweep one this link has not followed from its start?"""
        have = self.state["sweep"].get("start") or {}
        want = cur.get("start") or {}
        return bool(want) and (have.get("sweep_id"), have.get("attempt")) != \
            (want.get("sweep_id"), want.get("attempt"))

    def _adopt_current(self, cur: dict) -> None:
        sweep = empty_sweep()
        sweep["start"], sweep["progress"], sweep["stop"] = cur.get("start"), cur.get("progress"), cur.get("stop")
        _extend_columns(sweep["trace"], cur.get("trace") or {}, TRACE_COLUMNS, MAX_TRACE_ROWS)
        for ramp in ("up", "down"):
            _extend_columns(sweep["eta_v"][ramp], (cur.get("eta_v") or {}).get(ramp) or {},
                            ("p_im_pa", "eta_v"), MAX_ETA_POINTS)
        self.state["sweep"] = sweep

    def figure(self, sweep_id: str, kind: str) -> tuple[bool, bytes | dict]:
        """The PNG of a sweep's figure, verified as the cell's (or the cell's error reply)."""
        if self.client is None:
            return False, {"error": f"cell {self.cell_id} not found yet"}
        return self.client.get_bytes(self.client.key("results", sweep_id, "figure") + f"?kind={kind}")

    def command(self, name: str, credential: str, reason: str | None) -> tuple[bool, dict]:
        """Send an operator command through the CLI's signed path (:meth:`CellClient.command`),
        with a client of its own: the credential lives only for this call."""
        if self.client is None:
            return False, {"ok": False, "error": f"cell {self.cell_id} not found yet; nothing was sent"}
        client = CellClient(self.session, self.cell_id, timeout_s=self.timeout_s,
                            cell_key=self.cell_key(), credential=credential, pin=False)
        try:
            return client.command(name, credential, reason)
        finally:
            client.credential = client._signer = None
            self._refresh.set()

    def wait_connected(self, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.state["link"]["connected"]:
                return True
            time.sleep(0.05)
        return False
