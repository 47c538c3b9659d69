"""Error measures against the steady-state reference (method.md 5, thesis (8.5)-(8.7), Sec. 9.3).

All functions are NaN-aware: a point where the estimate or the reference is missing
(NaN) or the reference is zero is left out. A curve with no usable point gives NaN,
and NaN never meets the measure of success.

Note: "MAE" here follows the thesis and means the MAXIMUM absolute error,
``max |e|``, not the mean absolute error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RMSE_LIMIT_PCT = 1.0
MAE_LIMIT_PCT = 2.0


def percent_error(x: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """Per-point percentage error (8.5).

    .. math:: e[k] = \\frac{x[k] - x_{ref}[k]}{x_{ref}[k]} \\cdot 100

    NaN where either value is NaN or ``x_ref`` is zero.
    """
    x = np.asarray(x, dtype=float)
    r = np.asarray(x_ref, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        e = (x - r) / r * 100.0
    return np.where(np.isfinite(e), e, np.nan)


def _finite(e: np.ndarray) -> np.ndarray:
    e = np.asarray(e, dtype=float).ravel()
    return e[np.isfinite(e)]


def rmse_pct(x: np.ndarray, x_ref: np.ndarray) -> float:
    """Root-mean-square percentage error over a curve (8.6) [%].

    .. math:: RMSE = \\sqrt{\\frac{1}{n}\\sum_k e[k]^2}

    over the n finite points of :func:`percent_error`; NaN if there are none.
    """
    e = _finite(percent_error(x, x_ref))
    return float(np.sqrt(np.mean(e * e))) if e.size else float("nan")


def mae_pct(x: np.ndarray, x_ref: np.ndarray) -> float:
    """Maximum absolute percentage error over a curve (8.7) [%].

    .. math:: MAE = \\max_k |e[k]|

    The thesis's "MAE" is the MAXIMUM absolute error (not the mean); kept here.
    NaN if there is no finite point.
    """
    e = _finite(percent_error(x, x_ref))
    return float(np.max(np.abs(e))) if e.size else float("nan")


def meets_success(rmse: float, mae: float, rmse_limit: float = RMSE_LIMIT_PCT,
                  mae_limit: float = MAE_LIMIT_PCT, reference_coverage: float = 1.0) -> bool:
    """Measure of success of Sec. 9.3: ``RMSE < 1 %`` and ``MAE < 2 %`` (strict).

    NaN (no data) never succeeds; nor does a curve scored against a reference that
    covers less than the whole swept range (``reference_coverage`` < 1, see
    :func:`covers_sweep`): its errors say nothing about the rest.
    """
    return bool(np.isfinite(rmse) and np.isfinite(mae) and rmse < rmse_limit and mae < mae_limit
                and covers_sweep(reference_coverage))


def covers_sweep(reference_coverage: float | None) -> bool:
    """Does the reference cover the whole swept grid (share >= 1 - 1e-9)? None: no figure, yes."""
    return reference_coverage is None or bool(reference_coverage >= 1.0 - 1e-9)


@dataclass(frozen=True)
class ErrorSummary:
    """RMSE and MAE (maximum absolute error) of one curve [%], and the points used."""

    rmse_pct: float
    mae_pct: float
    n_points: int

    @property
    def success(self) -> bool:
        return meets_success(self.rmse_pct, self.mae_pct)

    def to_dict(self) -> dict[str, float | int | None]:
        def clean(v: float) -> float | None:
            return v if np.isfinite(v) else None
        return {"rmse_pct": clean(self.rmse_pct), "mae_pct": clean(self.mae_pct),
                "n_points": self.n_points}


def error_summary(x: np.ndarray, x_ref: np.ndarray) -> ErrorSummary:
    """:func:`rmse_pct`, :func:`mae_pct` and the number of finite points in one record."""
    e = _finite(percent_error(x, x_ref))
    if not e.size:
        return ErrorSummary(float("nan"), float("nan"), 0)
    return ErrorSummary(float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e))), int(e.size))
