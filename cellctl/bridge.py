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

The recording travels as a path; a worker that cannot read that path (another machine,
no shared filesystem) fetches the file's bytes from the daemon with the ``recording``
query, so a worker needs nothing but the zenoh network.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

from cellctl.journal import Journal, SweepRow, utc_now

log = logging.getLogger("cellctl.bridge")


def key(cell_id: str, *parts: str) -> str:
    return "/".join(["cell", cell_id, *parts])


def _sweep_id_of(key_expr: str) -> str | None:
    parts = str(key_expr).split("/")
    return parts[3] if len(parts) >= 5 and parts[2] == "sweeps" else None


def _json(payload) -> dict | list | None:
    if payload is None:
        return None
    try:
        return json.loads(payload.to_bytes().decode())
    except (ValueError, UnicodeDecodeError):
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
                 max_analysis_tries: int = 3,
                 publish: Callable[[str, str, dict], None] | None = None):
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
        self._publish = publish or (lambda kind, msg, data: None)
        self._claims: dict[str, tuple[str, float]] = {}
        self._last_offer: dict[str, float] = {}
        self._lock = threading.Lock()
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
        self._kick.set()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._kick.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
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
                    self.session.put(key(self.cell_id, "sweeps", e.sweep_id, "recorded"),
                                     json.dumps(self._message(row, e)))
                    self.journal.mark_offered(e.sweep_id)
                except Exception as exc:
                    log.warning("offering %s failed: %s", e.sweep_id, exc)

    def _on_outbox_query(self, query) -> None:
        msgs = []
        for e in self.journal.outbox(pending_only=True):
            msgs.append(self._message(self.journal.sweep(e.sweep_id), e))
        query.reply(key(self.cell_id, "outbox"), json.dumps(msgs))

    def _on_recording_query(self, query) -> None:
        sid = _sweep_id_of(query.key_expr)
        try:
            row = self.journal.sweep(sid) if sid else None
        except KeyError:
            row = None
        if row is None or not row.recording_path or not Path(row.recording_path).is_file():
            query.reply_err(json.dumps({"error": f"no recording for sweep {sid}"}))
            return
        query.reply(str(query.key_expr), Path(row.recording_path).read_bytes())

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
        req = _json(query.payload)
        if sid is None or not isinstance(req, dict) or not isinstance(req.get("worker"), str):
            query.reply_err(json.dumps({"error": "malformed claim"}))
            return
        worker = req["worker"]
        now = time.monotonic()
        with self._lock:
            pending = {e.sweep_id for e in self.journal.outbox(pending_only=True)}
            held = self._claims.get(sid)
            granted = sid in pending and (held is None or held[1] <= now or held[0] == worker)
            if granted:
                self._claims[sid] = (worker, now + self.claim_lease_s)
        query.reply(str(query.key_expr), json.dumps({"granted": granted}))

    # -- results -------------------------------------------------------------------
    def _on_analysed(self, sample) -> None:
        sid = _sweep_id_of(sample.key_expr)
        msg = _json(sample.payload)
        if sid is None or not isinstance(msg, dict) or msg.get("sweep_id") != sid:
            log.warning("ignoring malformed analysis result on %s", sample.key_expr)
            return
        try:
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
        if not path.exists():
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
        self.session.put(key(self.cell_id, "sweeps", sid, "acked"), json.dumps({"sweep_id": sid}))


def summarise(result: dict) -> dict:
    """The few figures of a SweepResult dict that status, events and the quality gate use."""
    q = result.get("quality") or {}
    errs = result.get("errors") or {}
    out = {"speed_rpm": result.get("speed_rpm"), "ivo_deg": result.get("ivo_deg"),
           "evc_deg": result.get("evc_deg"),
           "hysteresis_rms_pct": q.get("hysteresis_rms_pct"),
           "hysteresis_max_pct": q.get("hysteresis_max_pct"),
           "dra_coverage_fraction": q.get("dra_coverage_fraction"),
           "p_im_min_pa": q.get("p_im_min_pa"), "p_im_max_pa": q.get("p_im_max_pa")}
    for method in ("observer", "maf", "actual"):
        e = (errs.get(method) or {}).get("dra")
        if e:
            out[f"{method}_dra_rmse_pct"] = e.get("rmse_pct")
            out[f"{method}_dra_mae_pct"] = e.get("mae_pct")
    curve = ((result.get("curves") or {}).get("observer") or {}).get("dra")
    if curve:
        vals = [v for v in curve if v is not None]
        out["eta_v_dra_mean"] = sum(vals) / len(vals) if vals else None
    return out


def default_analyze(request: dict) -> dict:
    """Analyse one offered sweep with ``sweeps.analyze_sweep``; returns SweepResult.to_dict().

    ``request["reference"]``, if given, asks for the simulator's steady-state curve at
    the sweep's operating point (errors (8.5)-(8.7) against it).
    """
    from sweeps.analysis import AnalysisConfig, ReferenceCurve, analyze_sweep

    cfg = dict(request.get("analysis") or {})
    ref = request.get("reference")
    config = AnalysisConfig.from_dict(cfg) if cfg else AnalysisConfig()
    if ref:
        p, eta = simulator_reference(ref)
        config = AnalysisConfig.from_dict({**config.to_dict(),
                                           "reference": ReferenceCurve(p, eta, "steady state").to_dict()})
    result = analyze_sweep(request["recording_path"], config)
    if result.sweep_id is None:
        result.sweep_id = request["sweep_id"]
    return result.to_dict()


_REFERENCE_CACHE: dict[tuple, tuple] = {}


def simulator_reference(ref: dict):
    """Steady-state eta_v of the simulated engine along a sweep's p_im range (cached)."""
    import numpy as np

    k = (ref.get("engine_file"), ref["speed_rpm"], ref["ivo_deg"], ref["evc_deg"], ref["dp_th_pa"],
         ref["p_min_pa"], ref["p_max_pa"])
    if k not in _REFERENCE_CACHE:
        from simulator import load_engine, steady_curve

        eng = load_engine(ref.get("engine_file"))
        p = np.linspace(ref["p_min_pa"], ref["p_max_pa"], int(ref.get("n_points", 25)))
        df = steady_curve(eng, ref["speed_rpm"], p, ivo_deg=ref["ivo_deg"], evc_deg=ref["evc_deg"],
                          dp_th_pa=ref["dp_th_pa"])
        _REFERENCE_CACHE[k] = (np.asarray(df["p_im_pa"], float), np.asarray(df["eta_v"], float))
    return _REFERENCE_CACHE[k]


class Worker:
    """Analyses offered sweeps: in the daemon (default) or as ``cellctl worker`` processes.

    Parameters
    ----------
    session : zenoh.Session
        Connected to the daemon's endpoint.
    analyze : callable(request: dict) -> dict
        SweepResult.to_dict() of the offered recording (default :func:`default_analyze`;
        tests inject a fake to exercise the protocol alone).
    """

    def __init__(self, session, cell_id: str, name: str, analyze: Callable[[dict], dict] | None = None,
                 cache_size: int = 64, claim_timeout_s: float = 5.0, fetch: str = "auto"):
        self.session = session
        self.cell_id = cell_id
        self.name = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)
        self.analyze = analyze or default_analyze
        self._token = None
        self.claim_timeout_s = claim_timeout_s
        if fetch not in ("auto", "always"):
            raise ValueError(f"fetch must be 'auto' or 'always', not {fetch!r}")
        self.fetch = fetch  # auto: fetch the recording over zenoh only if its path is not readable
        self.fetched_count = 0
        self._queue: queue.Queue = queue.Queue()
        self._queued: set[str] = set()
        self._done: OrderedDict[str, dict] = OrderedDict()  # sweep_id -> analysed message
        self._cache_size = cache_size
        self._stop = threading.Event()
        self._decls: list = []
        self._thread: threading.Thread | None = None
        self.analysed_count = 0

    def start(self) -> "Worker":
        s, c = self.session, self.cell_id
        self._decls = [s.declare_subscriber(key(c, "sweeps", "*", "recorded"), self._on_recorded),
                       s.declare_subscriber(key(c, "sweeps", "*", "acked"), self._on_acked)]
        self._token = s.liveliness().declare_token(key(c, "workers", self.name))
        self._thread = threading.Thread(target=self._loop, name=f"worker-{self.name}", daemon=True)
        self._thread.start()
        self.fetch_backlog()
        return self

    def fetch_backlog(self) -> int:
        """Ask the daemon for everything still waiting (a worker that was down catches up)."""
        n = 0
        try:
            for reply in self.session.get(key(self.cell_id, "outbox"), timeout=self.claim_timeout_s):
                if reply.ok is not None:
                    for msg in _json(reply.ok.payload) or []:
                        n += self._enqueue(msg)
        except Exception as exc:
            log.info("outbox query failed (daemon not reachable yet?): %s", exc)
        return n

    def stop(self) -> None:
        self._stop.set()
        self._queue.put(None)
        if self._thread is not None:
            self._thread.join(timeout=30)
        for d in [*self._decls, self._token]:
            if d is None:
                continue
            try:
                d.undeclare()
            except Exception:
                pass
        self._decls = []

    def _enqueue(self, msg) -> int:
        if not isinstance(msg, dict) or not isinstance(msg.get("sweep_id"), str):
            return 0
        sid = msg["sweep_id"]
        if sid in self._queued:
            return 0
        self._queued.add(sid)
        self._queue.put(msg)
        return 1

    def _on_recorded(self, sample) -> None:
        self._enqueue(_json(sample.payload))

    def _on_acked(self, sample) -> None:
        msg = _json(sample.payload)
        if isinstance(msg, dict):
            self._done.pop(msg.get("sweep_id"), None)

    def _claim(self, sid: str) -> bool:
        try:
            for reply in self.session.get(key(self.cell_id, "sweeps", sid, "claim"),
                                          payload=json.dumps({"worker": self.name}),
                                          timeout=self.claim_timeout_s):
                if reply.ok is not None:
                    return bool((_json(reply.ok.payload) or {}).get("granted"))
        except Exception as exc:
            log.info("claim of %s failed: %s", sid, exc)
        return False

    def _fetch_recording(self, sid: str) -> bytes:
        for reply in self.session.get(key(self.cell_id, "sweeps", sid, "recording"), timeout=60.0):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            raise RuntimeError(reply.err.payload.to_bytes().decode(errors="replace"))
        raise RuntimeError(f"recording of {sid}: no reply from the daemon")

    def _loop(self) -> None:
        while not self._stop.is_set():
            msg = self._queue.get()
            if msg is None:
                return
            sid = msg["sweep_id"]
            try:
                self._handle(sid, msg)
            except Exception as exc:
                log.exception("worker %s: %s failed: %s", self.name, sid, exc)
            finally:
                self._queued.discard(sid)

    def _handle(self, sid: str, msg: dict) -> None:
        out_key = key(self.cell_id, "sweeps", sid, "analysed")
        if sid in self._done:  # offered again: our answer was lost; re-send, do not re-analyse
            self.session.put(out_key, json.dumps(self._done[sid]))
            return
        if not self._claim(sid):
            return
        reply = {"sweep_id": sid, "attempt": msg.get("attempt"), "worker": self.name}
        tmp_dir = None
        try:
            if self.fetch == "always" or not Path(str(msg.get("recording_path"))).is_file():
                import tempfile

                tmp_dir = tempfile.TemporaryDirectory(prefix="cellctl-worker-")
                local = Path(tmp_dir.name) / Path(str(msg["recording_path"])).name
                local.write_bytes(self._fetch_recording(sid))
                msg = {**msg, "recording_path": str(local)}
                self.fetched_count += 1
            result = self.analyze(msg)
            reply.update(ok=True, result=result, summary=summarise(result))
        except Exception as exc:  # a bad recording is the sweep's failure, not the worker's
            reply.update(ok=False, error=f"{type(exc).__name__}: {exc}")
        finally:
            if tmp_dir is not None:
                tmp_dir.cleanup()
        self.analysed_count += 1
        if reply["ok"]:  # a failed try is not cached: the next offer tries again
            self._done[sid] = reply
        while len(self._done) > self._cache_size:
            self._done.popitem(last=False)
        self.session.put(out_key, json.dumps(reply))
