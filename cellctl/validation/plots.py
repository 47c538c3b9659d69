"""Figures of the validation study: error over ramp time (log axis), as in the thesis's
Fig. 8.23-8.32. PNG files, matplotlib's Agg back end (no display needed).

* ``errors_<speed>rpm.png``: per speed, RMSE and MAE over ramp time of every method
  on up-ramp, down-ramp and DRA, with the measure of success drawn in;
* ``dra_observer_by_speed.png``: the observer's DRA RMSE and MAE for every speed
  (Fig. 8.31/8.32);
* ``smoothing.png``: MAE over ramp time per smoothing factor (Fig. 8.19/8.20).

With several noise seeds (``--seeds N``) the lines are the medians over the seeds; the
observer-by-speed figure draws whiskers from the best to the worst seed, the per-speed
figures a band over the seeds for the DRA lines.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Mapping
from pathlib import Path

from cellctl.validation.study import METHODS, RAMPS

_COLOURS = {"actual": "tab:green", "observer": "tab:blue", "observer_tlc": "tab:cyan", "observer_uie": "tab:purple",
            "maf": "tab:red"}
_STYLES = {"up": (":", "^"), "down": ("--", "v"), "dra": ("-", "o")}
_LIMITS = {"rmse_pct": 1.0, "mae_pct": 2.0}
_LABELS = {"rmse_pct": "RMSE [%]", "mae_pct": "MAE [%]"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _grid_rows(rows: Iterable[Mapping], smoothing: float) -> list[Mapping]:
    return [r for r in rows if r.get("ramp_down_s") is None
            and r.get("kind", "grid") in ("grid", "extension")
            and abs(float(r["smoothing"]) - smoothing) < 1e-9]


def _save(plt, fig, path: Path) -> Path:
    """Lay out, write (PNG, 110 dpi) and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _series(rows: Iterable[Mapping], measure: str) -> dict[tuple, tuple[list, list]]:
    """Per (method, ramp): ramp times and the median over the seeds of ``measure``."""
    return {k: (x, med) for k, (x, med, _, _) in _spread(rows, measure).items()}


def _spread(rows: Iterable[Mapping], measure: str) -> dict[tuple, tuple[list, list, list, list]]:
    """Per (method, ramp): ramp times, median, best and worst of ``measure`` over the seeds."""
    import numpy as np

    pts: dict[tuple, dict[float, list]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        if r[measure] is not None:
            pts[(r["method"], r["ramp"])][float(r["ramp_s"])].append(float(r[measure]))
    out = {}
    for k, v in pts.items():
        x = sorted(v)
        out[k] = (x, [float(np.median(v[i])) for i in x], [min(v[i]) for i in x], [max(v[i]) for i in x])
    return out


def _decorate(ax, measure: str, ramps=None) -> None:
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    ax.set_xscale("log")
    ax.set_yscale("log")
    if ramps:
        ax.set_xticks(sorted(ramps))
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
    ax.axhline(_LIMITS[measure], color="k", lw=0.8, ls="-.", label="measure of success")
    ax.set_xlabel("ramp time [s]")
    ax.set_ylabel(_LABELS[measure])
    ax.grid(True, which="both", alpha=0.3)


def plot_speed(rows: Iterable[Mapping], speed_rpm: float, out_dir: Path, *,
               smoothing: float = 0.2, engine: str = "") -> Path:
    """RMSE and MAE over ramp time at one speed, every method and ramp."""
    plt = _pyplot()
    sel = [r for r in _grid_rows(rows, smoothing) if float(r["speed_rpm"]) == float(speed_rpm)]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, measure in zip(axes, ("rmse_pct", "mae_pct")):
        series = _spread(sel, measure)
        for method in METHODS:
            for ramp in RAMPS:
                if (method, ramp) not in series:
                    continue
                x, y, lo, hi = series[(method, ramp)]
                ls, mk = _STYLES[ramp]
                ax.plot(x, [max(v, 1e-3) for v in y], ls=ls, marker=mk, color=_COLOURS[method],
                        label=f"{method} {ramp}", ms=4)
                if ramp == "dra" and lo != hi:  # the seeds' spread
                    ax.fill_between(x, [max(v, 1e-3) for v in lo], [max(v, 1e-3) for v in hi],
                                    color=_COLOURS[method], alpha=0.15, lw=0)
        _decorate(ax, measure, {float(r["ramp_s"]) for r in sel})
    axes[1].legend(fontsize=7, ncol=2)
    fig.suptitle(f"{engine} {speed_rpm:g} rpm, smoothing {smoothing:g}: error vs steady state")
    return _save(plt, fig, Path(out_dir) / f"errors_{speed_rpm:g}rpm.png")


def plot_by_speed(rows: Iterable[Mapping], out_dir: Path, *, method: str = "observer",
                  smoothing: float = 0.2, engine: str = "") -> Path:
    """One method's DRA RMSE and MAE over ramp time, one line per speed (Fig. 8.31/8.32)."""
    plt = _pyplot()
    sel = [r for r in _grid_rows(rows, smoothing) if r["method"] == method and r["ramp"] == "dra"]
    speeds = sorted({float(r["speed_rpm"]) for r in sel})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, measure in zip(axes, ("rmse_pct", "mae_pct")):
        for n in speeds:
            s = _spread([r for r in sel if float(r["speed_rpm"]) == n], measure)
            if (method, "dra") in s:
                x, y, lo, hi = s[(method, "dra")]
                y = [max(v, 1e-3) for v in y]
                if lo != hi:  # whiskers from the best to the worst seed
                    err = [[yy - max(v, 1e-3) for yy, v in zip(y, lo)],
                           [max(v, 1e-3) - yy for yy, v in zip(y, hi)]]
                    ax.errorbar(x, y, yerr=err, marker="o", ms=4, capsize=3, label=f"{n:g} rpm")
                else:
                    ax.plot(x, y, marker="o", ms=4, label=f"{n:g} rpm")
        _decorate(ax, measure, {float(r["ramp_s"]) for r in sel})
    axes[1].legend(fontsize=8)
    n_seeds = len({r.get("seed", 0) for r in sel})
    over = f", median and best..worst of {n_seeds} seeds" if n_seeds > 1 else ""
    fig.suptitle(f"{engine} {method} DRA over ramp time per speed (smoothing {smoothing:g}{over})")
    return _save(plt, fig, Path(out_dir) / f"dra_{method}_by_speed.png")


def plot_smoothing(rows: Iterable[Mapping], out_dir: Path, *, engine: str = "") -> Path | None:
    """Observer and MAF DRA MAE over ramp time per smoothing factor (Fig. 8.19/8.20)."""
    sel = [r for r in rows if r.get("ramp_down_s") is None and r["ramp"] == "dra"
           and r["method"] in ("observer", "maf")]
    study = [r for r in sel if r.get("kind") == "smoothing"]
    if not study:
        return None
    speed = float(study[0]["speed_rpm"])
    first = study[0].get("seed", 0)  # the smoothing study runs on the first seed only
    sel = [r for r in sel if r.get("seed", 0) == first]
    ramps = {float(r["ramp_s"]) for r in study}
    sel = [r for r in sel if float(r["speed_rpm"]) == speed and float(r["ramp_s"]) in ramps]
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for f in sorted({float(r["smoothing"]) for r in sel}):
        s = _series([r for r in sel if float(r["smoothing"]) == f], "mae_pct")
        for method, ls in (("observer", "-"), ("maf", "--")):
            if (method, "dra") in s:
                x, y = s[(method, "dra")]
                ax.plot(x, [max(v, 1e-3) for v in y], ls=ls, marker="o", ms=4,
                        label=f"{method}, f={f:g}")
    _decorate(ax, "mae_pct", ramps)
    ax.legend(fontsize=8)
    ax.set_title(f"{engine} {speed:g} rpm: DRA MAE per smoothing factor")
    return _save(plt, fig, Path(out_dir) / "smoothing.png")


def plot_study(rows: list[Mapping], out_dir: str | Path, *, smoothing: float = 0.2,
               engine: str = "") -> list[Path]:
    """Every figure of the study into ``out_dir`` (created); returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [plot_speed(rows, n, out, smoothing=smoothing, engine=engine)
             for n in sorted({float(r["speed_rpm"]) for r in _grid_rows(rows, smoothing)})]
    if paths:
        paths.append(plot_by_speed(rows, out, smoothing=smoothing, engine=engine))
    p = plot_smoothing(rows, out, engine=engine)
    if p is not None:
        paths.append(p)
    return paths
