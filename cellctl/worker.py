"""Analysis workers of the bridge: take offered sweeps, run ``sweeps.analyze_sweep``, answer.

The protocol is described in :mod:`cellctl.bridge` (the daemon's side). A worker runs
inside the daemon by default or as ``cellctl worker`` processes on any machine that
reaches the daemon over zenoh. Each worker declares a liveliness token
``cell/<id>/workers/<name>``, claims a sweep before analysing it, and keeps its recent
answers so a re-offered sweep is answered again without a second analysis.

A worker trusts only the cell: before its first request it checks the cell's identity
(:meth:`cellctl.status.CellClient.identify`: the pinned key, or one proven with the
credential), and it drops every offer, ack and reply not signed with that key. Its own
requests and results are signed with the credential (:mod:`cellctl.auth`), which never
leaves the process.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

from cellctl.auth import CellVerifier, PublicationGuard, RequestSigner, new_nonce
from cellctl.bridge import _json, key

log = logging.getLogger("cellctl.worker")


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
    config = AnalysisConfig()
    calibration = cell_calibration(request.get("calibration"), ref)
    if calibration is not None:
        from sweeps.calibration import apply_calibration

        config = apply_calibration(config, calibration)
    if cfg:  # what the campaign's [analysis] options set explicitly wins over the calibration
        config = AnalysisConfig.from_dict({**config.to_dict(), **cfg})
    if ref:
        p, eta = cached_steady_reference(ref)
        if len(p) >= 2:
            config = AnalysisConfig.from_dict({**config.to_dict(),
                                               "reference": ReferenceCurve(p, eta, "steady state").to_dict()})
    result = analyze_sweep(request["recording_path"], config)
    if result.sweep_id is None:
        result.sweep_id = request["sweep_id"]
    return result.to_dict()


_REFERENCE_CACHE: dict[tuple, tuple] = {}


def cell_calibration(path, ref: dict | None):
    """The cell calibration the analysis applies: the campaign's file (``[analysis]
    calibration``), else on a simulated cell the one identified on a calibration sweep
    of that engine (:func:`cellctl.calibration.calibrate_on_cell`), else none."""
    if path:
        from sweeps.calibration import CellCalibration

        return CellCalibration.load(path)
    if not ref:
        return None
    from cellctl.calibration import calibrate_on_cell
    from cellctl.control.limits import LimitConfig
    from simulator import load_engine

    profile = ref.get("profile") or "ideal"  # the simulated cell the sweeps ran on
    k = ("calibration", ref.get("engine_file"), profile)
    if k not in _REFERENCE_CACHE:
        eng = load_engine(ref.get("engine_file"), profile=profile)
        _REFERENCE_CACHE[k] = calibrate_on_cell(eng, LimitConfig.for_engine(eng))[0]
    return _REFERENCE_CACHE[k]


def _json_bytes(raw: bytes, max_bytes: int = 1 << 20):
    from cellctl.safe_json import PayloadError, loads_limited

    try:
        return loads_limited(raw, max_bytes)
    except PayloadError:
        return None


def cached_steady_reference(ref: dict):
    """Steady-state eta_v of the simulated engine along a sweep's p_im range, cached per
    operating point: :func:`cellctl.sim_reference.simulator_reference`, which also drops
    targets the engine cannot hold. Returns ``(p_im_pa, eta_v)`` arrays (empty if none)."""
    import numpy as np

    from cellctl.sim_reference import simulator_reference

    profile = ref.get("profile") or "ideal"  # a request without one predates the cell profile
    k = (ref.get("engine_file"), profile, ref["speed_rpm"], ref["ivo_deg"], ref["evc_deg"],
         ref["dp_th_pa"], ref["p_min_pa"], ref["p_max_pa"])
    if k not in _REFERENCE_CACHE:
        # a sweep's measured p_im overshoots its targets by a few kPa at both ends: the
        # reference reaches 10 kPa beyond them, so those grid points are scored too
        p = np.linspace(max(ref["p_min_pa"] - 10e3, 5e3), ref["p_max_pa"] + 10e3,
                        int(ref.get("n_points", 25)) + 4)
        curve, _ = simulator_reference({"sweep": {"dp_th_pa": ref["dp_th_pa"]}, "simulator_profile": profile},
                                       ref["speed_rpm"],
                                       ref["ivo_deg"], ref["evc_deg"], p, engine_path=ref.get("engine_file"))
        _REFERENCE_CACHE[k] = (np.asarray(curve.p_im_pa, float), np.asarray(curve.eta_v, float)) \
            if curve is not None else (np.array([]), np.array([]))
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
    credential : str
        The cell's credential: signs requests and results (it is never sent).
    cell_key : str, optional
        The cell's public key (base64); without it the worker identifies the cell
        (pinned key or proof with the credential) before its first request.
    """

    def __init__(self, session, cell_id: str, name: str, analyze: Callable[[dict], dict] | None = None,
                 cache_size: int = 64, claim_timeout_s: float = 5.0, fetch: str = "auto",
                 credential: str | None = None, cell_key: str | None = None):
        self.session = session
        self.cell_id = cell_id
        self.name = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)
        self.analyze = analyze or default_analyze
        self._token = None
        self.claim_timeout_s = claim_timeout_s
        if fetch not in ("auto", "always"):
            raise ValueError(f"fetch must be 'auto' or 'always', not {fetch!r}")
        self.fetch = fetch  # auto: fetch the recording over zenoh only if its path is not readable
        self.credential = credential
        self._signer = RequestSigner(credential, cell_id) if credential is not None else None
        self._verifier = CellVerifier(cell_key) if cell_key else None
        self.refused_count = 0
        self.dropped_count = 0  # offers, acks and replies not signed by the cell (or replayed)
        self._guard = PublicationGuard()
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

    def identify(self) -> bool:
        """Know the cell's key (pinned, or proven with the credential); False if the peer
        is not the cell or does not answer (the worker asks again on the next offer)."""
        if self._verifier is not None:
            return True
        from cellctl.auth import pinned_key
        from cellctl.status import CellClient, NotTheCell

        client = CellClient(self.session, self.cell_id, timeout_s=self.claim_timeout_s,
                            cell_key=pinned_key(self.cell_id), credential=self.credential)
        try:
            client.identify()
        except NotTheCell as exc:
            log.warning("worker %s: %s; sending it nothing", self.name, exc)
            return False
        for note in client.notes:
            log.warning("worker %s: %s", self.name, note)
        self._verifier = client.verifier
        return True

    def _signed_by_cell(self, key_expr, payload, attachment, nonce: str = "") -> bool:
        """The cell signed it (a reply: over this nonce); a publication also only once."""
        from cellctl.status import publication_stream

        if (self._verifier is None or self._verifier.check(key_expr, payload, attachment, nonce) is not None
                or (not nonce and self._guard.admit(attachment, publication_stream(key_expr)) is not None)):
            self.dropped_count += 1
            return False
        return True

    def _get(self, selector: str, timeout_s: float) -> tuple[bytes | None, str | None]:
        """(payload, None) of the cell's signed answer to a signed request, or (None, why not).
        The cell refuses with a signed ``{"ok": false}``; unsigned error replies (anyone can
        send one) and replies the cell did not sign are dropped and counted."""
        from cellctl.status import cell_refusal, every_reply

        body = self._auth().encode()
        nonce = new_nonce()
        att = (self._signer.attachment(selector, body, nonce) if self._signer is not None
               else json.dumps({"v": 1, "nonce": nonce}).encode())  # a signed refusal, even so
        unsigned = None
        for reply in self.session.get(selector, payload=body, attachment=att, timeout=timeout_s, **every_reply()):
            if reply.ok is None:
                self.dropped_count += 1
                unsigned = reply.err.payload.to_bytes()[:300].decode(errors="replace")
            elif self._signed_by_cell(reply.ok.key_expr, reply.ok.payload, reply.ok.attachment, nonce):
                raw = reply.ok.payload.to_bytes()
                refusal = cell_refusal(raw)
                if refusal is None:
                    return raw, None
                self.refused_count += 1
                why = f"refused by the cell: {refusal.get('error')}"
                log.warning("worker %s: %s: %s (does this worker have the cell's credential?)",
                            self.name, selector, why)
                return None, why
        if unsigned is not None:
            return None, (f"no signed answer from the cell; an unsigned error reply (another peer, or a "
                          f"daemon older than this worker) said: {unsigned}")
        return None, "no reply from the cell"

    def fetch_backlog(self) -> int:
        """Ask the daemon for everything still waiting (a worker that was down catches up)."""
        n = 0
        try:
            if not self.identify():
                return 0
            raw, why = self._get(key(self.cell_id, "outbox"), self.claim_timeout_s)
            if raw is None:
                log.info("worker %s: outbox query: %s", self.name, why)
            for msg in (_json_bytes(raw, 64 << 20) if raw is not None else None) or []:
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
        if self._verifier is None:  # not identified yet: do it in the worker thread, not here
            self._queue.put(("identify", sample.key_expr, sample.payload.to_bytes(),
                             sample.attachment.to_bytes() if sample.attachment is not None else None))
            return
        if self._signed_by_cell(sample.key_expr, sample.payload, sample.attachment):
            self._enqueue(_json(sample.payload))

    def _on_acked(self, sample) -> None:
        if not self._signed_by_cell(sample.key_expr, sample.payload, sample.attachment):
            return
        msg = _json(sample.payload)
        if isinstance(msg, dict):
            self._done.pop(msg.get("sweep_id"), None)

    def _auth(self) -> str:
        return json.dumps({"worker": self.name})

    def _put_result(self, out_key: str, reply: dict) -> None:
        body = json.dumps(reply).encode()
        att = self._signer.attachment(out_key, body) if self._signer is not None else None
        self.session.put(out_key, body, attachment=att)

    def _claim(self, sid: str) -> bool:
        try:
            raw, why = self._get(key(self.cell_id, "sweeps", sid, "claim"), self.claim_timeout_s)
            if raw is None:
                log.info("worker %s: claim of %s: %s", self.name, sid, why)
                return False
            return bool((_json_bytes(raw) or {}).get("granted"))
        except Exception as exc:
            log.info("claim of %s failed: %s", sid, exc)
        return False

    def _fetch_recording(self, sid: str) -> bytes:
        raw, why = self._get(key(self.cell_id, "sweeps", sid, "recording"), 60.0)
        if raw is None:
            raise RuntimeError(f"recording of {sid}: {why}")
        return raw

    def _loop(self) -> None:
        while not self._stop.is_set():
            msg = self._queue.get()
            if msg is None:
                return
            if isinstance(msg, tuple):  # an offer that came before the cell was identified
                _, key_expr, payload, attachment = msg
                if self.identify() and self._signed_by_cell(key_expr, payload, attachment):
                    self._enqueue(_json_bytes(payload))
                continue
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
            self._put_result(out_key, self._done[sid])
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
        self._put_result(out_key, reply)
