"""The per-sweep figures of the report, drawn once and cached in ``report/figures/``.

A sweep's PNGs are redrawn only when its result file or its recording is newer than
them, so the report of a finished campaign is quick to rebuild, and
:func:`update_sweep_figures` lets the daemon draw each sweep's figures as soon as it
is analysed.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

from cellctl.report.state import CampaignState, _resolve, load_state

log = logging.getLogger("cellctl.report")


def file_stem(sweep_id: str) -> str:
    """A sweep id as a safe file-name stem (ids are operator-chosen in real campaigns)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", str(sweep_id)).lstrip(".") or "sweep"


def _recompute_traces(entry, df) -> None:
    """Time-domain traces for the residual plot, by re-running the stored analysis.

    Result files hold the curves but not the traces (they would be ~1 MB of JSON per
    sweep); with the recording at hand the same ``AnalysisConfig`` reproduces them in a
    few tens of milliseconds. Only ``traces`` is taken from the re-run: every number in
    the report still comes from the stored result. On any failure the residual figure
    falls back to residuals over p_im.
    """
    from sweeps.analysis import AnalysisConfig, analyze_sweep

    try:
        config = AnalysisConfig.from_dict(entry.result.config) if entry.result.config else AnalysisConfig()
        entry.result.traces = analyze_sweep(df, config).traces
    except Exception as exc:  # noqa: BLE001 - a plot nicety, never worth failing the report
        log.info("traces of %s not recomputed: %s", entry.sweep_id, exc)


def _style_file(fig_dir: Path, stem: str) -> Path:
    return fig_dir / f".{stem}.style"


def _style_current(fig_dir: Path, stem: str) -> bool:
    """Were this sweep's cached PNGs drawn by this version of the figure code
    (``figures.STYLE``)? Per sweep, so the daemon's figures drawn one by one count."""
    from cellctl.report.figures import STYLE

    stamp = _style_file(fig_dir, stem)
    return stamp.is_file() and stamp.read_text().strip() == STYLE


def _stamp_style(fig_dir: Path, stem: str) -> None:
    from cellctl.report.figures import STYLE

    try:
        _style_file(fig_dir, stem).write_text(STYLE + "\n")
    except OSError:  # pragma: no cover - a read-only report directory: redraw next time
        pass


def _entry_figures(state: CampaignState, e, fig_dir: Path) -> dict[str, Path]:
    """Draw (or reuse from the cache) one analysed sweep's figures; kind -> path."""
    from cellctl.report.figures import sweep_figures

    kinds = ["hysteresis", "residuals"]
    rec = e.recording if e.recording is not None and e.recording.is_file() else None
    if rec is not None:
        kinds = ["tracking", "actuators"] + kinds
    stem = file_stem(e.sweep_id)
    paths = {k: fig_dir / f"{stem}_{k}.png" for k in kinds}
    src = _resolve(state.state_dir, e.row.result_path, "results") or \
        state.state_dir / "results" / f"{e.sweep_id}.json"
    newest = max([p.stat().st_mtime for p in (src, rec) if p is not None and p.is_file()] or [0])
    if _style_current(fig_dir, stem) and all(p.is_file() and p.stat().st_mtime >= newest
                                              for p in paths.values()):
        return paths
    df = None
    if rec is not None:
        from sweeps.recording_io import read_recording

        try:
            df, meta = read_recording(rec, validate=False)
            df.attrs.setdefault("metadata", meta)
        except (ValueError, OSError) as exc:  # RecordingError: draw what the result allows
            e.reason = f"{e.reason}; recording unreadable ({exc})".lstrip("; ")
            df = None
    if df is not None and e.result.traces is None:
        _recompute_traces(e, df)
    try:
        drawn = sweep_figures(df, e.result, fig_dir, stem=stem)
        _stamp_style(fig_dir, stem)
        return drawn
    except Exception as exc:  # noqa: BLE001 - one odd sweep must not cost the whole report
        log.warning("figures of %s failed: %s", e.sweep_id, exc)
        e.reason = f"{e.reason}; figures failed ({type(exc).__name__}: {exc})".lstrip("; ")
        return {k: p for k, p in paths.items() if p.is_file()}


def _sweep_figures(state: CampaignState, fig_dir: Path, progress=None) -> dict[str, dict[str, Path]]:
    """Draw (or reuse) every analysed sweep's figures; sweep_id -> kind -> path."""
    todo = [e for e in state.entries if e.result is not None]
    out: dict[str, dict[str, Path]] = {}
    for i, e in enumerate(todo):
        if progress is not None:
            progress(i, len(todo), e.sweep_id)
        out[e.sweep_id] = _entry_figures(state, e, fig_dir)
    if progress is not None:
        progress(len(todo), len(todo), None)
    return out


def update_sweep_figures(state_dir, sweep_id: str, out: str | Path | None = None) -> dict[str, Path]:
    """Draw one analysed sweep's figures into the report's figure cache now.

    For the daemon to call after each stored result, so that the report at the end of
    a long campaign only assembles the page instead of drawing every figure (about
    1-2 s per sweep). ``out`` as in :func:`build_report`. Returns kind -> path ({} if
    the sweep has no result).
    """
    state = load_state(state_dir)
    html_path = Path(out).expanduser().resolve() if out is not None else state.state_dir / "report" / "index.html"
    fig_dir = html_path.parent / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    for e in state.entries:
        if e.sweep_id == sweep_id and e.result is not None:
            return _entry_figures(state, e, fig_dir)
    return {}


def _lower_priority() -> None:
    """Figure process initializer: below the control loop and the analysis in priority."""
    import os

    try:
        os.nice(10)
    except OSError:  # pragma: no cover - not permitted
        pass


class BackgroundFigures:
    """Draws each sweep's figures as its result is stored, in one low-priority process.

    The daemon calls :meth:`submit` after every stored result and :meth:`finish` before
    the end-of-campaign report, which then only assembles the page from the cache (a
    160-sweep night drew 644 figures at the end, 3.5 min, before this). A separate
    process keeps matplotlib off the control loop's interpreter; a failure is logged and
    costs nothing but the cache (the report draws what is missing).
    """

    def __init__(self, state_dir):
        self.state_dir = str(state_dir)
        self._pool = None
        self._futures: list = []

    def submit(self, sweep_id: str) -> None:
        try:
            if self._pool is None:
                import multiprocessing
                from concurrent.futures import ProcessPoolExecutor

                self._pool = ProcessPoolExecutor(max_workers=1, initializer=_lower_priority,
                                                 mp_context=multiprocessing.get_context("spawn"))
            self._futures.append(self._pool.submit(update_sweep_figures, self.state_dir, sweep_id))
        except Exception as exc:  # noqa: BLE001 - never worth the campaign
            log.warning("figures of %s not queued: %s", sweep_id, exc)

    def pending(self) -> int:
        return sum(1 for f in self._futures if not f.done())

    def finish(self, timeout_s: float = 600.0) -> int:
        """Wait for the queued figures (at most ``timeout_s``); returns how many were drawn."""
        from concurrent.futures import wait

        if self._pool is None:
            return 0
        done, not_done = wait(self._futures, timeout=timeout_s)
        for f in done:
            if f.exception() is not None:
                log.warning("background figures failed: %s", f.exception())
        self._pool.shutdown(wait=not not_done, cancel_futures=True)
        self._pool = None
        n = sum(1 for f in done if f.exception() is None)
        self._futures = []
        return n
