"""Figures of a sweep and of a map, as PNG files (matplotlib, Agg back end).

Per sweep (from its recording DataFrame and its :class:`sweeps.analysis.SweepResult`):

* ``tracking``: manifold pressure target vs actual and boost target vs actual over time;
* ``actuators``: throttle, wastegate, speed (demand and measured) over time;
* ``hysteresis``: eta_v over p_im for the up-ramp, down-ramp and dual-ramp average,
  observer and MAF-based side by side, with the steady-state reference when there is
  one (the picture of the thesis's Fig. 6.13/6.14: the MAF loop is wide, the observer
  loop narrow, and DRA sits on the reference);
* ``residuals``: single-ramp eta_v minus the reference over time (minus the dual-ramp
  average when there is no reference), and the AEKF innovation statistics.

Per map (:class:`sweeps.maps.EtaVMap`): ``map_<cam>``, a heatmap of eta_v over speed and
p_im with contour lines; cells without data are hatched and labelled, never coloured.

Every function takes an output path and returns it; nothing is shown on screen.
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402

RAMP_STYLE = {
    "up": dict(color="tab:red", ls="--", lw=1.3, label="up-ramp"),
    "down": dict(color="tab:blue", ls="--", lw=1.3, label="down-ramp"),
    "dra": dict(color="black", ls="-", lw=2.0, label="dual-ramp average"),
}
METHOD_TITLE = {"observer": "observer (AEKF chain)", "observer_uie": "observer (mass-based UIE)",
                "maf": "MAF-based", "actual": "actual (simulator truth)"}
STYLE = "2"  # bump when the figures change: cached PNGs of another style are redrawn
DPI = 150  # sharp when the browser zooms in (the report shows them at about half size)
RAMP_SHADE = {"up": dict(color="tab:red", alpha=0.08, label="up-ramp"),
              "down": dict(color="tab:blue", alpha=0.08, label="down-ramp")}


def _save(fig, path: Path) -> Path:
    """Save as PNG via a temporary name: a report built at the same time never links half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.part.png")
    try:
        fig.savefig(tmp, dpi=DPI)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path


def _col(df, name):
    return df[name].to_numpy(dtype=float) if name in df.columns else None


def _shade_ramps(ax, metadata: dict, label: bool = True) -> None:
    """Tinted bands over the up-ramp (t1..t3, red) and down-ramp (t4..t6, blue) when the
    breakpoints are known, labelled so the legend says what the shading is."""
    bp = ((metadata or {}).get("sweep") or {}).get("breakpoints_s")
    if isinstance(bp, dict):
        bp = [bp.get(f"t{i}") for i in range(8)]
    # t2 / t5 (ambient crossings) are None for a sweep that stays throttled: not needed here
    if not bp or len(bp) < 7 or any(bp[i] is None for i in (1, 3, 4, 6)):
        return
    for (a, b), ramp in (((bp[1], bp[3]), "up"), ((bp[4], bp[6]), "down")):
        style = dict(RAMP_SHADE[ramp])
        if not label:
            style.pop("label")
        ax.axvspan(a, b, zorder=0, lw=0, **style)


def _sweep_title(result=None, metadata: dict | None = None) -> str:
    if result is not None:
        sid = result.sweep_id or "sweep"
        return (f"{sid}: {result.speed_rpm:.0f} rpm, IVO {result.ivo_deg:g} / EVC "
                f"{result.evc_deg:g} degCA")
    sw = (metadata or {}).get("sweep") or {}
    sid = (metadata or {}).get("sweep_id") or "sweep"
    if "speed_rpm" in sw:
        return f"{sid}: {sw['speed_rpm']:.0f} rpm, IVO {sw.get('ivo_deg', '?')} / EVC {sw.get('evc_deg', '?')} degCA"
    return str(sid)


def fig_tracking(recording, path: Path, result=None) -> Path:
    """p_im target vs actual, the tracking error on its own axis, boost target vs actual [kPa]."""
    meta = recording.attrs.get("metadata", {}) if hasattr(recording, "attrs") else {}
    t = _col(recording, "time_s")
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True, constrained_layout=True,
                             gridspec_kw={"height_ratios": [3, 1.6, 3]})
    p_amb = (np.nanmean(_col(recording, "p_amb_pa")) / 1e3 if "p_amb_pa" in recording.columns else None)
    for ax, (actual, target, what) in zip((axes[0], axes[2]),
                                          (("p_im_pa", "p_im_target_pa", "manifold pressure p_im"),
                                           ("p2_pa", "p_boost_target_pa", "boost pressure p2"))):
        _shade_ramps(ax, meta)
        y, y_t = _col(recording, actual), _col(recording, target)
        if y is not None:
            ax.plot(t, y / 1e3, color="0.2", lw=0.8, label="measured")
        if y_t is not None:  # drawn on top, dashed: the measured trace would hide it otherwise
            ax.plot(t, y_t / 1e3, color="tab:orange", lw=1.4, ls="--", label="target", zorder=3)
        if p_amb is not None:
            ax.axhline(p_amb, color="0.5", lw=0.7, ls=":", label="ambient")
        ax.set_ylabel(f"{what} [kPa]")
        ax.legend(loc="upper left", fontsize=7, ncol=5, framealpha=0.9)
        ax.grid(alpha=0.3)
    ax = axes[1]  # the tracking error itself: invisible at the scale of the pressure panel
    _shade_ramps(ax, meta, label=False)
    dt = float(np.nanmedian(np.diff(t))) if t is not None and t.size > 1 else 0.01
    k = max(1, int(round(0.5 / dt)))
    for actual, target, colour, name in (("p_im_pa", "p_im_target_pa", "black", "p_im"),
                                         ("p2_pa", "p_boost_target_pa", "tab:purple", "p2")):
        y, y_t = _col(recording, actual), _col(recording, target)
        if y is not None and y_t is not None:
            err = (y - y_t) / 1e3
            if name == "p_im":  # raw, faint: the sensor noise; the mean: the controller's error
                ax.plot(t, err, color="0.8", lw=0.4, label="p_im - target, raw")
            ax.plot(t, _moving_mean(err, k), color=colour, lw=1.0,
                    label=f"{name} - target, 0.5 s mean (max |raw| {np.nanmax(np.abs(err)):.1f} kPa)")
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_ylabel("tracking error [kPa]")
    if len(ax.lines) > 1:
        ax.legend(loc="upper left", fontsize=7, ncol=3, framealpha=0.9)
    ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"Pressure tracking, {_sweep_title(result, meta)}", fontsize=10)
    return _save(fig, path)


def fig_actuators(recording, path: Path, result=None) -> Path:
    """Throttle, wastegate and speed traces over time; the speed panel is scaled to the
    demand and shows the measured speed smoothed over 0.5 s (the raw trace faint), so
    the dyno's control is readable rather than a band of encoder noise."""
    meta = recording.attrs.get("metadata", {}) if hasattr(recording, "attrs") else {}
    t = _col(recording, "time_s")
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    panels = ((("throttle_deg", "throttle", "tab:green"),), (("wastegate", "wastegate", "tab:purple"),))
    labels = ("throttle [deg]", "wastegate open [-]")
    for i, (ax, panel, ylabel) in enumerate(zip(axes, panels, labels)):
        _shade_ramps(ax, meta, label=i == 0)
        for name, label, colour in panel:
            y = _col(recording, name)
            if y is not None:
                ax.plot(t, y, color=colour, lw=1.0, label=label)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=7, ncol=3, framealpha=0.9)
    ax = axes[2]
    _shade_ramps(ax, meta, label=False)
    n, n_d = _col(recording, "speed_rpm"), _col(recording, "speed_demand_rpm")
    if n is not None:
        dt = float(np.nanmedian(np.diff(t))) if t is not None and t.size > 1 else 0.01
        k = max(1, int(round(0.5 / dt)))
        ax.plot(t, n, color="0.75", lw=0.5, label="measured (raw)")
        ax.plot(t, _moving_mean(n, k), color="black", lw=1.0, label="measured, 0.5 s mean")
    if n_d is not None:
        ax.plot(t, n_d, color="tab:orange", lw=1.2, ls="--", label="demand")
    ref = n_d if n_d is not None else n
    if ref is not None and np.isfinite(ref).any():
        # scaled to what the smoothed speed does around the demand, at least +-10 rpm
        centre = float(np.nanmedian(ref))
        dev = 0.0 if n is None else float(np.nanmax(np.abs(_moving_mean(n, k) - centre)))
        spread = max(10.0, 1.3 * dev, 0.55 * float(np.nanmax(ref) - np.nanmin(ref)))
        ax.set_ylim(centre - spread, centre + spread)
    ax.set_ylabel("speed [rpm]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=7, ncol=3, framealpha=0.9)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"Actuators, {_sweep_title(result, meta)}", fontsize=10)
    return _save(fig, path)


def _err_text(result, method: str) -> str:
    errs = (result.errors or {}).get(method, {})
    parts = []
    for ramp in ("up", "down", "dra"):
        e = errs.get(ramp)
        if e and np.isfinite(e.get("rmse_pct", np.nan)):
            parts.append(f"{ramp}: RMSE {e['rmse_pct']:.2f} %, MAE {e['mae_pct']:.2f} %")
    return "\n".join(parts)


def fig_hysteresis(result, path: Path, methods: tuple[str, ...] = ("observer", "maf")) -> Path:
    """eta_v over p_im: up, down and DRA per method, with the reference (Fig. 6.13/6.14)."""
    methods = tuple(m for m in methods if m in result.curves) or result.methods[:1]
    fig, axes = plt.subplots(1, len(methods), figsize=(5.2 * len(methods), 4.4), sharey=True,
                             constrained_layout=True, squeeze=False)
    p_kpa = np.asarray(result.p_im_pa) / 1e3
    ref = result.reference
    for ax, method in zip(axes[0], methods):
        for ramp in ("up", "down", "dra"):
            y = result.curves[method].get(ramp)
            if y is not None:
                ax.plot(p_kpa, y, **RAMP_STYLE[ramp])
        live = (result.metadata or {}).get("live_eta_v") if method == "observer" else None
        for ramp in ("up", "down") if isinstance(live, dict) else ():
            pts = live.get(ramp) or {}
            if pts.get("p_im_pa"):
                ax.plot(np.asarray(pts["p_im_pa"], dtype=float) / 1e3, np.asarray(pts["eta_v"], dtype=float),
                        color="0.4", lw=0.8, ls="--" if ramp == "up" else "-.",
                        label=f"live {ramp} (online, preliminary)")
        if "actual" in result.curves and method != "actual":
            ax.plot(p_kpa, result.curves["actual"].get("dra", np.full_like(p_kpa, np.nan)),
                    color="0.55", lw=1.0, ls=":", label="actual (DRA of truth)")
        if ref is not None and np.any(np.isfinite(ref.eta_v)):
            ax.plot(np.asarray(ref.p_im_pa) / 1e3, ref.eta_v, "o", color="tab:green", ms=3.5,
                    label=ref.label)
        txt = _err_text(result, method)
        if txt:
            ax.text(0.02, 0.02, txt, transform=ax.transAxes, fontsize=7, va="bottom",
                    bbox=dict(facecolor="white", alpha=0.8, lw=0))
        ax.set_title(METHOD_TITLE.get(method, method), fontsize=10)
        ax.set_xlabel("p_im [kPa]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("eta_v [-]")
    axes[0][-1].legend(loc="lower right", fontsize=8)
    q = result.quality
    fig.suptitle(f"eta_v hysteresis, {_sweep_title(result)}; observer |up-down| RMS "
                 f"{q.hysteresis_rms_pct:.2f} %, MAF {q.hysteresis_maf_rms_pct:.2f} %", fontsize=10)
    return _save(fig, path)


def fig_residuals(result, path: Path) -> Path:
    """Observation residuals over time and the AEKF innovation statistics."""
    fig, (ax, ax_i) = plt.subplots(2, 1, figsize=(8, 6), constrained_layout=True,
                                   gridspec_kw=dict(height_ratios=(3, 2)))
    tr = result.traces
    if tr is not None and len(tr) and "p_im_pa" in tr.columns:
        t, p = tr["time_s"].to_numpy(float), tr["p_im_pa"].to_numpy(float)
        if "eta_v_actual" in tr.columns:
            against, ref_series = "actual eta_v (simulator truth)", tr["eta_v_actual"].to_numpy(float)
        elif result.reference is not None:
            against, ref_series = result.reference.label, result.reference.at(p)
        else:
            ref_curve = result.curves.get("observer", {}).get("dra")
            against = "dual-ramp average of the observer"
            ref_series = (np.interp(p, result.p_im_pa, ref_curve, left=np.nan, right=np.nan)
                          if ref_curve is not None else np.full_like(p, np.nan))
        # Raw residuals are noise-dominated sample by sample: draw them faint and a 0.5 s
        # centred moving mean bold, so the systematic error (what DRA must cancel) shows.
        # The per-sample UIE is left out: its derivative noise would hide the other two.
        dt = float(np.nanmedian(np.diff(t))) if t.size > 1 else 1.0
        win = max(1, int(round(0.5 / dt)) | 1)
        for method, colour in (("maf", "tab:orange"), ("observer", "black")):
            col = f"eta_v_{method}"
            if col in tr.columns:
                e = (tr[col].to_numpy(float) - ref_series) / ref_series * 100.0
                ax.plot(t, e, color=colour, lw=0.5, alpha=0.25)
                ax.plot(t, _moving_mean(e, win), color=colour, lw=1.4,
                        label=f"{METHOD_TITLE.get(method, method)} (0.5 s mean)")
        ax.axhline(0, color="0.4", lw=0.7)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("residual [%]")
        ax.set_ylim(*_robust_limits(ax))
        ax.legend(loc="upper right", fontsize=8)
        ax.set_title(f"eta_v residual against {against}", fontsize=10)
    else:
        _residuals_over_p(ax, result)
    ax.grid(alpha=0.3)
    inn = result.quality.innovations or {}
    names = list(inn)
    if names:
        x = np.arange(len(names))
        stats = (("mean", "mean (0)"), ("variance", "variance (1)"), ("lag1_autocorr", "lag-1 autocorr. (0)"))
        for k, (attr, label) in enumerate(stats):
            ax_i.bar(x + (k - 1) * 0.25, [getattr(inn[n], attr) for n in names], width=0.25, label=label)
        ax_i.axhline(1.0, color="0.5", lw=0.7, ls=":")
        ax_i.axhline(0.0, color="0.4", lw=0.7)
        ax_i.set_xticks(x, [f"{n}\nRMS {inn[n].rms_pa:.0f} Pa" for n in names], fontsize=8)
        ax_i.legend(fontsize=8, ncol=3)
        ax_i.set_title("normalised AEKF innovations (consistent filter: mean 0, variance 1, white)",
                       fontsize=10)
    else:
        ax_i.text(0.5, 0.5, "no innovation statistics", ha="center", va="center", transform=ax_i.transAxes)
        ax_i.set_axis_off()
    fig.suptitle(f"Observer residuals, {_sweep_title(result)}", fontsize=10)
    return _save(fig, path)


def _moving_mean(y: np.ndarray, n: int) -> np.ndarray:
    """Centred moving mean over ``n`` samples, NaN-aware (NaN where the window is empty)."""
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(y)
    k = np.ones(n)
    num = np.convolve(np.where(ok, y, 0.0), k, mode="same")
    den = np.convolve(ok.astype(float), k, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def _residuals_over_p(ax, result) -> None:
    """Residual curves over p_im when the result carries no time-domain traces.

    Against the reference when there is one, else against the observer's DRA curve
    (then the single ramps show what DRA cancelled).
    """
    p = np.asarray(result.p_im_pa, dtype=float)
    if result.reference is not None and np.any(np.isfinite(result.reference.eta_v)):
        base, against = result.reference.at(p), result.reference.label
    else:
        base = result.curves.get("observer", {}).get("dra", np.full(p.size, np.nan))
        against = "dual-ramp average of the observer"
    for method, colour in (("maf", "tab:orange"), ("observer", "black")):
        for ramp in ("up", "down", "dra"):
            y = result.curves.get(method, {}).get(ramp)
            if y is None or (ramp == "dra" and method == "observer" and base is y):
                continue
            style = dict(RAMP_STYLE[ramp], color=colour)
            style["label"] = f"{METHOD_TITLE.get(method, method)}, {RAMP_STYLE[ramp]['label']}"
            ax.plot(p / 1e3, (np.asarray(y) - base) / base * 100.0, **style)
    ax.axhline(0, color="0.4", lw=0.7)
    ax.set_xlabel("p_im [kPa]")
    ax.set_ylabel("residual [%]")
    ax.set_ylim(*_robust_limits(ax))
    ax.legend(loc="upper right", fontsize=7, ncol=2)
    ax.set_title(f"eta_v residual against {against} (no time traces stored)", fontsize=10)


def _robust_limits(ax) -> tuple[float, float]:
    ys = np.concatenate([ln.get_ydata() for ln in ax.get_lines() if len(ln.get_ydata()) > 2] or [np.zeros(1)])
    ys = ys[np.isfinite(ys)]
    if ys.size == 0:
        return -1.0, 1.0
    lo, hi = np.percentile(ys, [0.5, 99.5])
    pad = 0.1 * max(hi - lo, 0.5)
    return float(lo - pad), float(hi + pad)


def sweep_figures(recording, result, out_dir: Path, stem: str | None = None) -> dict[str, Path]:
    """All per-sweep figures into ``out_dir``; returns kind -> path.

    ``recording`` may be None (only the result figures are drawn then).
    """
    out_dir = Path(out_dir)
    stem = stem or (result.sweep_id if result is not None and result.sweep_id else "sweep")
    out: dict[str, Path] = {}
    if recording is not None:
        out["tracking"] = fig_tracking(recording, out_dir / f"{stem}_tracking.png", result)
        out["actuators"] = fig_actuators(recording, out_dir / f"{stem}_actuators.png", result)
    if result is not None:
        out["hysteresis"] = fig_hysteresis(result, out_dir / f"{stem}_hysteresis.png")
        out["residuals"] = fig_residuals(result, out_dir / f"{stem}_residuals.png")
    return out


def _edges(centres: np.ndarray) -> np.ndarray:
    c = np.asarray(centres, dtype=float)
    if c.size == 1:
        return np.array([c[0] - 0.5 * max(abs(c[0]) * 0.1, 1.0), c[0] + 0.5 * max(abs(c[0]) * 0.1, 1.0)])
    mid = 0.5 * (c[1:] + c[:-1])
    return np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])


def fig_map(eta_map, cam: int, path: Path, notes: dict[float, str] | None = None,
            vmin: float | None = None, vmax: float | None = None) -> Path:
    """Heatmap + contours of eta_v over speed and p_im for cam point ``cam``.

    Cells without data are left uncoloured over a hatched background; ``notes``
    (speed_rpm -> text, e.g. ``"sweep failed"``) labels whole speed columns.
    """
    speeds = np.asarray(eta_map.speeds_rpm, dtype=float)
    p_kpa = np.asarray(eta_map.p_im_pa, dtype=float) / 1e3
    z = np.asarray(eta_map.eta_v, dtype=float)[cam].T  # (n_p, n_speed)
    xe, ye = _edges(speeds), _edges(p_kpa)
    fig, ax = plt.subplots(figsize=(7.5, 5), constrained_layout=True)
    ax.add_patch(Rectangle((xe[0], ye[0]), xe[-1] - xe[0], ye[-1] - ye[0], facecolor="0.93",
                           edgecolor="0.6", hatch="xx", lw=0, zorder=0))
    masked = np.ma.masked_invalid(z)
    finite = z[np.isfinite(z)]
    lo = vmin if vmin is not None else (float(finite.min()) if finite.size else 0.0)
    hi = vmax if vmax is not None else (float(finite.max()) if finite.size else 1.0)
    mesh = ax.pcolormesh(xe, ye, masked, cmap="viridis", vmin=lo, vmax=hi, shading="flat", zorder=1)
    fig.colorbar(mesh, ax=ax, label="eta_v [-]")
    if finite.size >= 4 and speeds.size >= 2 and p_kpa.size >= 2 and hi > lo:
        try:
            cs = ax.contour(speeds, p_kpa, masked, levels=8, colors="white", linewidths=0.7, zorder=2)
            ax.clabel(cs, fmt="%.2f", fontsize=7)
        except (ValueError, TypeError):  # too few finite cells for a contour: the colours remain
            pass
    n_empty = int(np.count_nonzero(~np.isfinite(z)))
    for s, n in enumerate(speeds):
        col_empty = not np.any(np.isfinite(z[:, s]))
        note = (notes or {}).get(float(n))
        if col_empty or note:
            ax.text(n, 0.5 * (ye[0] + ye[-1]), note or "no data", rotation=90, ha="center", va="center",
                    fontsize=9, color="tab:red", fontweight="bold", zorder=3,
                    bbox=dict(facecolor="white", alpha=0.85, lw=0))
    ax.set_xticks(speeds, [f"{n:g}" for n in speeds], fontsize=8,
                  rotation=60 if speeds.size > 10 else 0)  # 20 speeds would overlap flat
    ax.set_xlabel("engine speed [rpm]")
    ax.set_ylabel("p_im [kPa]")
    ivo, evc = eta_map.cam_points[cam]
    ax.set_title(f"eta_v ({getattr(eta_map, 'method', 'observer')}), IVO {ivo:g} / EVC {evc:g} degCA; "
                 f"{n_empty} of {z.size} cells without data", fontsize=10)
    ax.legend(handles=[Patch(facecolor="0.93", edgecolor="0.6", hatch="xx", label="no data")],
              loc="upper left", fontsize=8)
    return _save(fig, path)


def fig_map_curves(eta_map, cam: int, path: Path, notes: dict[float, str] | None = None) -> Path:
    """The map of one cam point as a family of eta_v(p_im) curves, one per speed.

    Speeds without data are listed in the legend as such, so a missing curve is seen.
    """
    speeds = np.asarray(eta_map.speeds_rpm, dtype=float)
    p_kpa = np.asarray(eta_map.p_im_pa, dtype=float) / 1e3
    z = np.asarray(eta_map.eta_v, dtype=float)[cam]
    fig, ax = plt.subplots(figsize=(7.5, 5), constrained_layout=True)
    cmap = plt.get_cmap("plasma")
    for s, n in enumerate(speeds):
        colour = cmap(s / max(speeds.size - 1, 1) * 0.9)
        if np.any(np.isfinite(z[s])):
            ax.plot(p_kpa, z[s], color=colour, lw=1.6, label=f"{n:g} rpm")
        else:
            why = (notes or {}).get(float(n), "no data")
            ax.plot([], [], color="tab:red", ls=":", label=f"{n:g} rpm: {why}")
    ivo, evc = eta_map.cam_points[cam]
    ax.set_title(f"eta_v curves ({getattr(eta_map, 'method', 'observer')}), IVO {ivo:g} / EVC {evc:g} degCA",
                 fontsize=10)
    ax.set_xlabel("p_im [kPa]")
    ax.set_ylabel("eta_v [-]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2 if speeds.size > 8 else 1, loc="lower right")
    return _save(fig, path)


def map_figures(eta_map, out_dir: Path, notes: dict[int, dict[float, str]] | None = None,
                stem: str = "map", curves: bool = False) -> list[Path]:
    """One heatmap per cam point, on a common colour scale; returns the paths.

    With ``curves=True`` each heatmap is followed by its curve family (:func:`fig_map_curves`).
    """
    z = np.asarray(eta_map.eta_v, dtype=float)
    finite = z[np.isfinite(z)]
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (None, None)
    out = []
    for c, (ivo, evc) in enumerate(eta_map.cam_points):
        name = f"{stem}_ivo{ivo:g}_evc{evc:g}".replace("-", "m")
        out.append(fig_map(eta_map, c, Path(out_dir) / f"{name}.png", (notes or {}).get(c), vmin, vmax))
        if curves:
            out.append(fig_map_curves(eta_map, c, Path(out_dir) / f"{name}_curves.png", (notes or {}).get(c)))
    return out
