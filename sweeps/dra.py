"""Dual-ramp averaging (DRA) (method.md 4.6, thesis Sec. 6.7).

1. Split the sweep at the maximum of p_im into up- and down-ramp (:func:`split_at_peak`).
2. Resample each ramp's quantity (eta_v) onto one p_im grid (:func:`bin_on_grid`).
3. Average up and down at each grid point (:func:`dual_ramp_average`).

Real ramps are not monotone in p_im (controller fluctuations, noise), so step 2 bins
instead of interpolating: each grid point owns the samples whose p_im lies in its bin
(edges half-way to the neighbours), and its value is their mean, or optionally the
intercept of a straight line fitted to them at the grid point, which removes the bias
of unevenly spread samples on a slope. Folds simply put more samples in a bin; no
value is ever drawn across a fold or a gap. Every grid point reports how many samples
it holds; too few on either ramp and the DRA there is NaN, never extrapolated.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

DEFAULT_MIN_COVERAGE = 3


@dataclass(frozen=True)
class DraCurve:
    """Up-, down-ramp and dual-ramp-averaged curve on one p_im grid.

    Attributes
    ----------
    p_im_pa : ndarray (n,)
        Grid of manifold pressures [Pa], increasing.
    up, down : ndarray (n,)
        Binned value on each ramp; NaN where that ramp has too few samples.
    dra : ndarray (n,)
        ``(up + down) / 2``; NaN unless both ramps are covered.
    coverage_up, coverage_down : ndarray of int (n,)
        Finite samples of each ramp in each bin.
    valid : ndarray of bool (n,)
        Where ``dra`` is defined.
    """

    p_im_pa: np.ndarray
    up: np.ndarray
    down: np.ndarray
    dra: np.ndarray
    coverage_up: np.ndarray
    coverage_down: np.ndarray
    valid: np.ndarray

    @property
    def hysteresis(self) -> np.ndarray:
        """``up - down`` per grid point (what DRA cancels), NaN where either is missing."""
        return self.up - self.down

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (NaN -> None)."""
        def clean(a: np.ndarray) -> list:
            return [None if isinstance(v, float) and not np.isfinite(v) else v for v in a.tolist()]
        return {k: clean(getattr(self, k)) for k in
                ("p_im_pa", "up", "down", "dra", "coverage_up", "coverage_down", "valid")}


def p_im_grid(p_lo_pa: float, p_hi_pa: float, step_pa: float = 5e3) -> np.ndarray:
    """Regular p_im grid on multiples of ``step_pa`` inside [p_lo, p_hi] [Pa].

    Grid points are whole multiples of the step, so grids of different sweeps
    coincide point for point and the map can stack them without resampling.
    """
    if not step_pa > 0:
        raise ValueError(f"p_im_grid: step_pa={step_pa!r} must be > 0")
    if not p_hi_pa > p_lo_pa:
        raise ValueError(f"p_im_grid: p_hi_pa={p_hi_pa!r} must exceed p_lo_pa={p_lo_pa!r}")
    k0 = int(np.ceil(p_lo_pa / step_pa - 1e-9))
    k1 = int(np.floor(p_hi_pa / step_pa + 1e-9))
    return np.arange(k0, k1 + 1, dtype=float) * step_pa


def p_im_grid_for(sweep: Any, step_pa: float = 5e3) -> np.ndarray:
    """:func:`p_im_grid` over a sweep's range ``[p_min_pa, p_max_pa]`` [Pa]."""
    return p_im_grid(sweep.p_min_pa, sweep.p_max_pa, step_pa)


def _moving_average(x: np.ndarray, width: int) -> np.ndarray:
    if width <= 1:
        return x
    half = width // 2
    pad = np.pad(x, half, mode="edge")
    c = np.cumsum(np.concatenate(([0.0], pad)))
    return (c[2 * half + 1:] - c[:-2 * half - 1]) / (2 * half + 1)


def split_at_peak(p_im_pa: np.ndarray, smooth_samples: int | None = None) -> int:
    """Index of the maximum manifold pressure, where up- and down-ramp meet (Sec. 6.7).

    The maximum is taken on a copy smoothed by a centred moving average of
    ``smooth_samples`` samples (default: 1 % of the record, at least 1) so a single
    noise spike does not pick the split. Within the high hold the smoothed signal is
    flat; the first of equal maxima is taken (ties: the earliest). Convention: the
    up-ramp is ``[:k + 1]``, the down-ramp ``[k:]`` (see :func:`split_ramps`).
    """
    p = np.asarray(p_im_pa, dtype=float)
    if p.ndim != 1 or p.size == 0:
        raise ValueError(f"split_at_peak: p_im_pa must be a non-empty 1-D array, got shape {p.shape}")
    if smooth_samples is None:
        smooth_samples = max(1, p.size // 100)
    finite = np.isfinite(p)
    if not finite.all():
        if not finite.any():
            raise ValueError("split_at_peak: p_im_pa has no finite sample")
        p = np.where(finite, p, np.interp(np.arange(p.size), np.flatnonzero(finite), p[finite]))
    smooth = _moving_average(p, int(smooth_samples))
    return int(np.argmax(smooth))


def split_ramps(p_im_pa: np.ndarray, *arrays: np.ndarray,
                smooth_samples: int | None = None) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """Split ``p_im_pa`` and any aligned arrays at the peak into (up..., down...) tuples."""
    k = split_at_peak(p_im_pa, smooth_samples)
    all_arrays = (np.asarray(p_im_pa),) + tuple(np.asarray(a) for a in arrays)
    return tuple(a[:k + 1] for a in all_arrays), tuple(a[k:] for a in all_arrays)


def bin_edges(p_grid_pa: np.ndarray) -> np.ndarray:
    """Bin edges centred on each grid point: midpoints, outer edges half a step outside."""
    g = np.asarray(p_grid_pa, dtype=float)
    if g.ndim != 1 or g.size < 2 or not np.all(np.diff(g) > 0):
        raise ValueError("p_grid_pa must be a 1-D strictly increasing grid of at least 2 points")
    mid = 0.5 * (g[1:] + g[:-1])
    return np.concatenate(([g[0] - (mid[0] - g[0])], mid, [g[-1] + (g[-1] - mid[-1])]))


def bin_on_grid(p_pa: np.ndarray, y: np.ndarray, p_grid_pa: np.ndarray,
                local_fit: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Resample y(p) on a p grid by binning; returns ``(value, coverage)``.

    Mean of the finite samples in each bin (``local_fit=False``), or the intercept
    ``a`` of the least-squares line ``y = a + b (p - p_g)`` through them, i.e. the line's
    value at the grid point (``local_fit=True``; falls back to the mean when all
    samples of a bin share one p). Bins without samples are NaN, coverage 0.
    """
    p = np.asarray(p_pa, dtype=float).ravel()
    v = np.asarray(y, dtype=float).ravel()
    if p.shape != v.shape:
        raise ValueError(f"bin_on_grid: p ({p.size}) and y ({v.size}) differ in length")
    g = np.asarray(p_grid_pa, dtype=float)
    edges = bin_edges(g)
    ok = np.isfinite(p) & np.isfinite(v) & (p >= edges[0]) & (p < edges[-1])
    if not ok.all():
        p, v = p[ok], v[ok]
    widths = np.diff(edges)
    if np.allclose(widths, widths[0], rtol=1e-9, atol=0):
        # regular grid: the bin index is arithmetic (several times faster than a search)
        idx = np.minimum(((p - edges[0]) * (1.0 / widths[0])).astype(np.intp), g.size - 1)
    else:
        idx = np.clip(np.searchsorted(edges, p, side="right") - 1, 0, g.size - 1)
    n = np.bincount(idx, minlength=g.size).astype(float)
    sy = np.bincount(idx, weights=v, minlength=g.size)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sy / n
        if local_fit:
            # Centre on the grid point and scale to O(1) so the normal equations stay
            # well conditioned for pressures in pascal.
            scale = widths[idx]
            d = (p - g[idx]) / scale
            s1 = np.bincount(idx, weights=d, minlength=g.size)
            s2 = np.bincount(idx, weights=d * d, minlength=g.size)
            sxy = np.bincount(idx, weights=d * v, minlength=g.size)
            det = n * s2 - s1 * s1
            intercept = (s2 * sy - s1 * sxy) / det
            degenerate = ~(det > 1e-12 * np.maximum(n * n, 1.0))
            value = np.where(degenerate, mean, intercept)
        else:
            value = mean
    value = np.where(n > 0, value, np.nan)
    return value, n.astype(int)


def hysteresis_pct(curve: DraCurve) -> tuple[float, float]:
    """RMS and max of ``|up - down| / dra * 100`` over the grid points both ramps cover [%]:
    what the estimate left for the dual-ramp average to cancel (NaN, NaN if none)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        h = np.abs(curve.up - curve.down) / curve.dra * 100.0
    h = h[np.isfinite(h)]
    return (float(np.sqrt(np.mean(h * h))), float(h.max())) if h.size else (float("nan"),) * 2


def dual_ramp_average(p_up_pa: np.ndarray, y_up: np.ndarray, p_down_pa: np.ndarray,
                      y_down: np.ndarray, p_grid_pa: np.ndarray, *,
                      min_coverage: int = DEFAULT_MIN_COVERAGE,
                      local_fit: bool = False) -> DraCurve:
    """Dual-ramp average of y over p_im (Sec. 6.7): bin each ramp, then average.

    .. math:: y_{DRA}(p_g) = \\tfrac{1}{2}\\left(\\bar y_{up}(p_g) + \\bar y_{down}(p_g)\\right)

    Parameters
    ----------
    p_up_pa, y_up : array_like
        Manifold pressure [Pa] and quantity (e.g. eta_v) of the up-ramp.
    p_down_pa, y_down : array_like
        The same for the down-ramp.
    p_grid_pa : array_like
        Increasing p_im grid [Pa], e.g. from :func:`p_im_grid`.
    min_coverage : int
        Fewest finite samples a bin needs on a ramp for that ramp's value to count.
    local_fit : bool
        Fit a line per bin instead of taking the mean (see :func:`bin_on_grid`).
    """
    if min_coverage < 1:
        raise ValueError(f"dual_ramp_average: min_coverage={min_coverage!r} must be >= 1")
    g = np.asarray(p_grid_pa, dtype=float)
    up, n_up = bin_on_grid(p_up_pa, y_up, g, local_fit)
    down, n_dn = bin_on_grid(p_down_pa, y_down, g, local_fit)
    up = np.where(n_up >= min_coverage, up, np.nan)
    down = np.where(n_dn >= min_coverage, down, np.nan)
    valid = np.isfinite(up) & np.isfinite(down)
    dra = np.where(valid, 0.5 * (up + down), np.nan)
    return DraCurve(g.copy(), up, down, dra, n_up, n_dn, valid)
