"""The live eta_v of a running sweep: :class:`sweeps.online.CausalObserver` beside the control loop.

The control loop must never wait for the observer. :class:`LiveObserver` splits the
work so that it does not:

* in the loop (``add``, every control period of the sweep phase): one tuple of floats
  appended to a list; every ``CHUNK_SAMPLES`` samples the list goes to a bounded queue,
  without blocking. A full queue (the observer fell far behind) drops the chunk and
  counts it (``dropped_chunks``); the observer then starts afresh on the samples after
  the gap, as a filter cannot step over missing samples;
* on the observer's own thread: the causal chain over the samples that came since the
  last run, going on from the filters' states at its end (the chain is causal, so the
  values are those of a run over all samples; the work per run does not grow with the
  sweep, and its numba kernels release the GIL, so the loop's thread runs meanwhile),
  the new samples binned in p_im per ramp, and a :class:`~cellctl.documents.LiveEtaV`
  document per ramp with the bins completed since the last one. The next run waits
  ``MIN_RUN_INTERVAL_S`` or ``RUN_DUTY`` times the last run's duration, whichever is
  longer, so an observer that falls behind (a loaded machine) takes longer chunks and at
  most about a tenth of a core.

The ramps are the schedule's: samples up to the middle of the high hold are the up
ramp, the rest the down ramp (the offline analysis splits at the measured peak, which
is there). The first and last ``trim_edges_s`` of the sweep are left out, as offline
(filter and AEKF start-up). A bin is complete when the ramp has moved two bins past it
or has ended; it is sent once, as the mean p_im and mean eta_v of its samples, if it
holds at least ``min_bin_samples``. About ``MAX_BINS`` bins span the sweep's range, so a
curve has at most a few hundred points. The curve is preliminary: the offline
analysis is the result of record.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable

import numpy as np

from cellctl.documents import LiveEtaV

log = logging.getLogger("cellctl.live_observer")

CHUNK_SAMPLES = 10  # samples per hand-over to the observer thread
MAX_QUEUED_CHUNKS = 2000  # beyond this the observer is hopelessly behind: drop and count
MIN_RUN_INTERVAL_S = 0.1  # wall time between two runs of the chain
RUN_DUTY = 10.0  # ... and at least this many times the last run's duration
MAX_BINS = 200
MIN_SAMPLES_PER_BIN = 5  # bins no narrower than this many samples of the ramp
_R_WINDOW_S = 1.0  # the measurement noise is estimated once from this much of the sweep's start
_WARM = threading.Event()


def warm_up() -> None:
    """Load the observer's compiled kernels once per process, before any control loop runs
    (loading them holds the GIL for a while; in a loop that would make periods late)."""
    if _WARM.is_set():
        return
    from sweeps.online import CausalObserver, ObserverGeometry

    n = 64
    raw = {"speed_rpm": np.full(n, 2000.0), "mdot_maf_kg_s": np.full(n, 0.02), "p1_pa": np.full(n, 99e3),
           "t1_k": np.full(n, 300.0), "p2_pa": np.full(n, 98e3), "t2_k": np.full(n, 300.0),
           "p_im_pa": np.linspace(50e3, 60e3, n), "t_im_k": np.full(n, 300.0)}
    chain = CausalObserver(ObserverGeometry(2e-3, (1e-3, 2e-3, 3e-3), 287.05, 0.01, 0.0), (1.0, 1.0, 1.0))
    for part in (slice(0, n // 2), slice(n // 2, n)):  # the first chunk and a later one: both signatures
        chain.feed({k: v[part] for k, v in raw.items()})
    _WARM.set()


class _RampBins:
    """Per-bin sums of one ramp; hands out each bin once, when it is complete."""

    def __init__(self, edges_pa: np.ndarray, direction: int, min_samples: int):
        self.edges = edges_pa
        self.direction = direction  # +1 up, -1 down
        self.min_samples = min_samples
        n = edges_pa.size - 1
        self.sum_p, self.sum_eta, self.count = np.zeros(n), np.zeros(n), np.zeros(n, int)
        self.sent = np.zeros(n, bool)

    def add(self, p_pa: np.ndarray, eta: np.ndarray) -> None:
        ok = np.isfinite(p_pa) & np.isfinite(eta)
        idx = np.searchsorted(self.edges, p_pa[ok], side="right") - 1
        inside = (idx >= 0) & (idx < self.count.size)
        idx, p, e = idx[inside], p_pa[ok][inside], eta[ok][inside]
        np.add.at(self.sum_p, idx, p)
        np.add.at(self.sum_eta, idx, e)
        np.add.at(self.count, idx, 1)

    def take(self, p_now_pa: float | None) -> tuple[list[float], list[float]]:
        """Bins complete now (all of them with ``p_now_pa`` None: the ramp has ended)."""
        n = self.count.size
        done = ~self.sent & (self.count >= self.min_samples)
        if p_now_pa is not None:
            cur = int(np.searchsorted(self.edges, p_now_pa, side="right")) - 1
            k = np.arange(n)
            done &= (k <= cur - 2) if self.direction > 0 else (k >= cur + 2)
        self.sent |= done
        order = np.flatnonzero(done)[::self.direction]  # in the ramp's own order
        return ([float(x) for x in self.sum_p[order] / self.count[order]],
                [float(x) for x in self.sum_eta[order] / self.count[order]])


class LiveObserver:
    """The online observer of one sweep attempt (module docstring).

    Parameters
    ----------
    sweep : DualRampSweep being run.
    metadata : what the recording's metadata will hold (the geometry: displacement_m3,
        volumes_m3, gas_constant_j_kg_k, boost_hot_volume_m3).
    control_period_s : the loop's period (one sample per period).
    emit : where the LiveEtaV documents go (the attempt's bus).
    sweep_id, attempt : name the documents.
    config : analysis options (defaults: those of the offline analysis).
    """

    def __init__(self, sweep, metadata: dict, control_period_s: float, emit: Callable, sweep_id: str,
                 attempt: int, config=None):
        from sweeps.analysis import AnalysisConfig
        from sweeps.schedule import breakpoints

        self.cfg = config or AnalysisConfig()
        self.meta = dict(metadata)
        self.dt = float(control_period_s)
        self.emit = emit
        self.sweep_id, self.attempt = sweep_id, attempt
        bp = breakpoints(sweep)
        self.t_split_s = 0.5 * (bp.t3 + bp.t4)
        self.t_end_s = float(bp.t_sweep)
        rng = sweep.p_max_pa - sweep.p_min_pa
        ramp_s = min(sweep.t_ramp_s, sweep.t_down_s)
        n_bins = int(np.clip(ramp_s / (self.dt * MIN_SAMPLES_PER_BIN), 10, MAX_BINS))
        margin = 0.02 * rng
        self.edges = np.linspace(sweep.p_min_pa - margin, sweep.p_max_pa + margin, n_bins + 1)
        self.min_bin_samples = max(int(self.cfg.min_bin_samples), 1)
        self.dropped_chunks = 0
        self.runs = 0
        self.error: str | None = None
        self.n_total = 0
        self._chunk: list[tuple] = []
        self._queue: queue.Queue = queue.Queue(MAX_QUEUED_CHUNKS)
        self._gap = False
        self._thread: threading.Thread | None = None
        warm_up()

    # -- the control loop's side --------------------------------------------------------------
    def start(self) -> "LiveObserver":
        self._thread = threading.Thread(target=self._run, name=f"live-observer-{self.sweep_id}",
                                        daemon=True)
        self._thread.start()
        return self

    def add(self, t_s: float, values: dict) -> None:
        """One sample of the sweep phase (``t_s`` from the sweep's start); never blocks."""
        get = values.get
        self._chunk.append((t_s, get("speed_rpm", math.nan), get("mdot_maf_kg_s", math.nan),
                            get("p1_pa", math.nan), get("t1_k", math.nan), get("p2_pa", math.nan),
                            get("t2_k", math.nan), get("p_im_pa", math.nan), get("t_im_k", math.nan),
                            get("t_c_out_k", math.nan)))
        if len(self._chunk) >= CHUNK_SAMPLES:
            self._hand_over()

    def _hand_over(self) -> None:
        chunk, self._chunk = self._chunk, []
        try:
            self._queue.put_nowait((self._gap, chunk))
            self._gap = False
        except queue.Full:
            self.dropped_chunks += 1
            self._gap = True  # the next chunk starts a new stretch

    def finish(self, timeout_s: float = 5.0) -> None:
        """The sweep phase has ended: the rest is observed and sent (waits up to ``timeout_s``)."""
        if self._chunk:
            self._hand_over()
        try:
            self._queue.put(None, timeout=timeout_s)
        except queue.Full:
            self.dropped_chunks += 1
        if self._thread is not None:
            self._thread.join(timeout_s)

    # -- the observer's thread ------------------------------------------------------------------
    def _run(self) -> None:
        from sweeps.online import ONLINE_CHANNELS

        self._cols = len(ONLINE_CHANNELS) + 1
        self._reset()
        next_run = 0.0
        done = False
        while not done:
            item = self._queue.get()
            items = [item]
            while True:  # everything queued meanwhile, in one go
                try:
                    items.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            for it in items:
                if it is None:
                    done = True
                    continue
                gap, chunk = it
                if gap:
                    self._flush(final=True)
                    self._reset()
                self._append(chunk)
            wait = next_run - time.monotonic()
            if not done and wait > 0:
                time.sleep(min(wait, MIN_RUN_INTERVAL_S))  # then take what came meanwhile
                continue
            started = time.monotonic()
            try:
                self._observe()
            except Exception as exc:  # noqa: BLE001 - the live curve must never cost the sweep
                if self.error is None:
                    self.error = f"{type(exc).__name__}: {exc}"
                    log.warning("%s: live observer stopped: %s", self.sweep_id, self.error)
                done = True
            ran_s = time.monotonic() - started
            next_run = started + max(MIN_RUN_INTERVAL_S, RUN_DUTY * ran_s)
        try:
            self._flush(final=True)
        except Exception:  # noqa: BLE001
            log.exception("live observer: last bins not sent")

    def _append(self, chunk: list[tuple]) -> None:
        """Chunk rows into the buffer of samples not yet observed (grown by doubling while the
        observer waits for the first second or falls behind; emptied by each run)."""
        rows = np.asarray(chunk, dtype=float)
        if self._n + len(rows) > self._buf.shape[0]:
            bigger = np.empty((max(2 * self._buf.shape[0], self._n + len(rows)), self._buf.shape[1]))
            bigger[: self._n] = self._buf[: self._n]
            self._buf = bigger
        self._buf[self._n: self._n + len(rows)] = rows
        self._n += len(rows)

    def _reset(self) -> None:
        self._buf = np.empty((4096, self._cols))
        self._n = 0  # samples in the buffer, not yet observed
        self._geometry = self._chain = None
        self._bins = {"up": _RampBins(self.edges, +1, self.min_bin_samples),
                      "down": _RampBins(self.edges, -1, self.min_bin_samples)}
        self._p_last: float | None = None
        self._t_last = -math.inf

    def _observe(self) -> None:
        from sweeps.online import ONLINE_CHANNELS, CausalObserver, measurement_variances, observer_geometry

        n = self._n
        if n < (1 if self._chain is not None else 2):
            return
        a = self._buf[:n]
        t = a[:, 0]
        raw = {c: a[:, i + 1] for i, c in enumerate(ONLINE_CHANNELS)}
        if self._geometry is None:
            has_t_c_out = bool(np.all(np.isfinite(raw["t_c_out_k"])) and np.all(raw["t_c_out_k"] > 0))
            self._geometry = observer_geometry(self.meta, self.dt, has_t_c_out, self.cfg)
        if self._geometry.boost_hot_fraction <= 0:
            raw.pop("t_c_out_k")
        if self._chain is None:
            if t[-1] - t[0] < _R_WINDOW_S and t[-1] < self.t_end_s - self.dt:
                return  # not yet enough of the sweep to know the noise
            k = max(int(_R_WINDOW_S / self.dt), 16)
            r_pa2 = measurement_variances({c: v[:k] for c, v in raw.items()}, self.cfg, self.dt)
            self._chain = CausalObserver(self._geometry, r_pa2, self.cfg)
        p_new, eta_new = self._chain.feed(raw)  # the new samples only, from the chain's states
        t_new = t.copy()
        self._n = 0
        self.runs += 1
        keep = (t_new >= self.cfg.trim_edges_s) & (t_new <= self.t_end_s - self.cfg.trim_edges_s)
        up = keep & (t_new <= self.t_split_s)
        self._bins["up"].add(p_new[up], eta_new[up])
        self._bins["down"].add(p_new[keep & ~up], eta_new[keep & ~up])
        self._p_last, self._t_last = float(p_new[-1]), float(t_new[-1])
        self._flush(final=False)

    def _flush(self, final: bool) -> None:
        if not hasattr(self, "_bins"):
            return
        for ramp, bins in self._bins.items():
            ended = final or (ramp == "up" and self._t_last > self.t_split_s)
            if ramp == "down" and self._t_last <= self.t_split_s and not final:
                continue
            p, eta = bins.take(None if ended else self._p_last)
            if p:
                self.n_total += len(p)
                self.emit(LiveEtaV(sweep_id=self.sweep_id, attempt=self.attempt, ramp=ramp, p_im_pa=p,
                                   eta_v=eta, n_total=self.n_total))
