"""The sweep runner's voice: the documents of one attempt (:mod:`cellctl.documents`).

:class:`AttemptDocuments` is what :func:`cellctl.sweep_runner.run_sweep` calls from its
control loop: ``start`` once, ``sample`` every period (it keeps one sample per
``TRACE_PERIOD_S`` of cell time for the next progress document's trace), ``progress``
when the runner reports, ``stop`` once at the end. Everything it does in the loop is a
few list appends; the documents go to a :class:`~cellctl.documents.DocumentBus`, whose
subscribers must be quick.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from cellctl.documents import TRACE_COLUMNS, Document, DocumentBus, SweepProgress, SweepStart, SweepStop

TRACE_PERIOD_S = 0.05  # the progress documents' trace: one sample per this much cell time


def _finite(x) -> float | None:
    """A JSON-able sample: None for a missing or non-finite value."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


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

    @staticmethod
    def _empty_trace() -> dict[str, list]:
        return {c: [] for c in TRACE_COLUMNS}

    def start(self, sweep, time_utc: str, est_duration_s: float, reference: dict | None) -> None:
        self.bus.emit(SweepStart(sweep_id=self.sweep_id, attempt=self.attempt, speed_rpm=sweep.speed_rpm,
                                 ivo_deg=sweep.ivo_deg, evc_deg=sweep.evc_deg, t_ramp_s=sweep.t_ramp_s,
                                 p_min_pa=sweep.p_min_pa, p_max_pa=sweep.p_max_pa,
                                 est_duration_s=float(est_duration_s), time_utc=time_utc,
                                 reference=reference))

    def sample(self, m, p_target_pa: float) -> None:
        """One control period's measurement (every period; one in ``_every`` is kept)."""
        if self._t0 is None:
            self._t0 = m.time_s
        self._period += 1
        if (self._period - 1) % self._every:
            return
        v, tr = m.values, self._trace
        tr["t_s"].append(round(m.time_s - self._t0, 4))
        tr["p_im_target_pa"].append(_finite(p_target_pa))
        for c in ("p_im_pa", "throttle_deg", "wastegate"):
            tr[c].append(_finite(v.get(c)))

    def progress(self, fraction: float, phase: str, time_s: float) -> None:
        """A progress document with the trace gathered since the previous one."""
        if self._t0 is None:
            self._t0 = time_s
        trace, self._trace = self._trace, self._empty_trace()
        self.bus.emit(SweepProgress(sweep_id=self.sweep_id, attempt=self.attempt, phase=phase,
                                    fraction=float(fraction), cell_time_s=round(time_s - self._t0, 4),
                                    trace=trace))

    def stop(self, outcome) -> SweepStop:
        """The stop document of a SweepOutcome, emitted; returned for the outcome to keep."""
        path = outcome.recording_path
        doc = SweepStop(status=outcome.status, reason=outcome.reason or None, sweep_id=self.sweep_id,
                        attempt=self.attempt, recording_path=None if path is None else str(path),
                        stop_campaign=bool(outcome.stop_campaign), tracking=dict(outcome.tracking))
        self.bus.emit(doc)
        return doc
