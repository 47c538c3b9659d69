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
    if all(p.is_file() and p.stat().st_mtime >= newest for p in paths.values()):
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
        return sweep_figures(df, e.result, fig_dir, stem=stem)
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
