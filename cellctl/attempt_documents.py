"""The sweep runner's voice: the documents of one attempt (:mod:`cellctl.documents`).

:class:`AttemptDocuments` is what :func:`cellctl.sweep_runner.run_sweep` calls from its
control loop: ``start`` once, ``sample`` every period (it keeps one sample per
``TRACE_PERIOD_S`` of cell time for the next progress document's trace and, in the
sweep phase, hands every sample to the live observer), ``progress`` when the runner
reports, ``begin_sweep`` when the dual ramp starts, ``stop`` once at the end.
Everything it does in the loop is a few list appends; the documents go to a
:class:`~cellctl.documents.DocumentBus`, whose subscribers must be quick. The live
observer (:mod:`cellctl.live_observer`) works on its own thread and emits the
:class:`~cellctl.documents.LiveEtaV` documents from there.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from cellctl.documents import TRACE_COLUMNS, Document, DocumentBus, SweepProgress, SweepStart, SweepStop
from cellctl.safe_json import finite_or_none

log = logging.getLogger("cellctl.attempt_documents")

TRACE_PERIOD_S = 0.05  # the progress documents' trace: one sample per this much cell time


class AttemptDocuments:
    """Emits the documents of one attempt of one sweep.

    Parameters
    ----------
    emit : a DocumentBus, a bare callable (put behind a bus of its own, so a raising
        callable cannot stop the sweep) or None (documents go nowhere).
    sweep_id, attempt : name the attempt in every document.
    control_period_s : the control loop's period (the trace is decimated from it).
    """

    def __init__(self, emit: Callable[[Document], None] | None, sweep_id: str, attempt: int,
                 control_period_s: float):
        if isinstance(emit, DocumentBus):
            self.bus = emit
        else:
            self.bus = DocumentBus()
            if emit is not None:
                self.bus.subscribe(emit)
        self.sweep_id, self.attempt = sweep_id, attempt
        self._every = max(1, int(round(TRACE_PERIOD_S / control_period_s)))
        self._period = 0
        self._t0: float | None = None
        self._trace = self._empty_trace()
        self.observer = None  # LiveObserver of this attempt, if it can run
        self._t_sweep0: float | None = None
        self._live: dict[str, dict[str, list]] = {r: {"p_im_pa": [], "eta_v": []} for r in ("up", "down")}
        self._stopped = False  # after the stop document nothing more of this attempt goes out
        self._live_lock = threading.Lock()

    @staticmethod
    def _empty_trace() -> dict[str, list]:
        return {c: [] for c in TRACE_COLUMNS}

    def start(self, sweep, time_utc: str, est_duration_s: float, reference: dict | None) -> None:
        self.bus.emit(SweepStart(sweep_id=self.sweep_id, attempt=self.attempt, speed_rpm=sweep.speed_rpm,
                                 ivo_deg=sweep.ivo_deg, evc_deg=sweep.evc_deg, t_ramp_s=sweep.t_ramp_s,
                                 p_min_pa=sweep.p_min_pa, p_max_pa=sweep.p_max_pa,
                                 est_duration_s=float(est_duration_s), time_utc=time_utc,
                                 reference=reference))

    def prepare_observer(self, sweep, metadata: dict, control_period_s: float) -> None:
        """Set up the live observer before the control loop starts (it loads compiled code,
        which must not happen inside the loop); without the geometry it does not run."""
        from cellctl.live_observer import LiveObserver
        from sweeps.errors import RecordingError
        from sweeps.online import observer_geometry

        try:
            observer_geometry(metadata, control_period_s, False)
            self.observer = LiveObserver(sweep, metadata, control_period_s, self._emit_live,
                                         self.sweep_id, self.attempt)
        except RecordingError as exc:
            log.info("%s: no live eta_v (%s)", self.sweep_id, exc)
        except Exception:  # noqa: BLE001 - the live curve must never cost the sweep
            log.exception("%s: live observer not started", self.sweep_id)

    def _emit_live(self, doc) -> None:
        """The observer's documents (its thread): kept for the recording, then emitted; one
        that comes after the stop (an observer that did not finish in time) is dropped."""
        with self._live_lock:
            if self._stopped:
                return
            self._live[doc.ramp]["p_im_pa"].extend(doc.p_im_pa)
            self._live[doc.ramp]["eta_v"].extend(doc.eta_v)
            self.bus.emit(doc)

    def live_curve(self) -> dict | None:
        """The live eta_v of both ramps so far (``{"up": {p_im_pa, eta_v}, "down": ...}``,
        preliminary), or None if the observer sent nothing."""
        if not any(c["p_im_pa"] for c in self._live.values()):
            return None
        return {"preliminary": True, **{r: {k: list(v) for k, v in c.items()} for r, c in self._live.items()}}

    def end_sweep(self) -> None:
        """The dual ramp is over (or cut short): the observer finishes and sends its last points."""
        obs, self.observer = self.observer, None
        if obs is not None and self._t_sweep0 is not None:
            try:
                obs.finish()
            except Exception:  # noqa: BLE001 - the recording and the stop document must go out
                log.exception("%s: live observer did not finish", self.sweep_id)

    def begin_sweep(self, time_s: float) -> None:
        """The dual ramp starts now (cell time ``time_s``): the observer's samples start here."""
        self._t_sweep0 = time_s
        if self.observer is not None:
            self.observer.start()

    def sample(self, m, p_target_pa: float) -> None:
        """One control period's measurement (every period; one in ``_every`` is kept)."""
        if self._t_sweep0 is not None and self.observer is not None:
            self.observer.add(m.time_s - self._t_sweep0, m.values)
        if self._t0 is None:
            self._t0 = m.time_s
        self._period += 1
        if (self._period - 1) % self._every:
            return
        v, tr = m.values, self._trace
        tr["t_s"].append(round(m.time_s - self._t0, 4))
        tr["p_im_target_pa"].append(finite_or_none(p_target_pa))
        for c in ("p_im_pa", "throttle_deg", "wastegate"):
            tr[c].append(finite_or_none(v.get(c)))

    def progress(self, fraction: float, phase: str, time_s: float) -> None:
        """A progress document with the trace gathered since the previous one."""
        if self._t0 is None:
            self._t0 = time_s
        trace, self._trace = self._trace, self._empty_trace()
        self.bus.emit(SweepProgress(sweep_id=self.sweep_id, attempt=self.attempt, phase=phase,
                                    fraction=float(fraction), cell_time_s=round(time_s - self._t0, 4),
                                    trace=trace))

    def stop(self, outcome) -> SweepStop:
        """The stop document of a SweepOutcome, emitted (after the observer's last points);
        returned for the outcome to keep."""
        self.end_sweep()
        path = outcome.recording_path
        doc = SweepStop(status=outcome.status, reason=outcome.reason or None, sweep_id=self.sweep_id,
                        attempt=self.attempt, recording_path=None if path is None else str(path),
                        stop_campaign=bool(outcome.stop_campaign), tracking=dict(outcome.tracking))
        with self._live_lock:
            self._stopped = True
            self.bus.emit(doc)
        return doc
