"""The spread of the study's errors over noise seeds, and the confidence criterion.

``cellctl validate --seeds N`` runs every grid case N times, each on its own noise seed
(and, with ``--perturb``, its own perturbed engine, :mod:`cellctl.validation.perturb`).
A ramp time *meets the measure of success with confidence c* when at least
``ceil(c * N)`` of the N seeds meet RMSE < 1 % and MAE < 2 % on their own; a seed whose
sweep failed counts as a miss. With N = 1 this is the single-seed rule of before.

The summary rows carry, per (speed, ramp time, smoothing, down-ramp, method, ramp),
the median, 95th percentile, worst and best RMSE and MAE over the seeds, and the pass
count ``passes`` of ``seeds``.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence

#: default share of the seeds that must meet the measure of success (``--confidence``)
DEFAULT_CONFIDENCE = 0.95

_GROUP = ("speed_rpm", "ramp_s", "smoothing", "ramp_down_s", "method", "ramp")


def required_passes(n_seeds: int, confidence: float) -> int:
    """Seeds of ``n_seeds`` that must pass for ``confidence`` (at least one)."""
    return max(1, math.ceil(confidence * n_seeds - 1e-9))


def meets_with_confidence(passed: int, n_seeds: int, confidence: float) -> bool:
    """``passed`` of ``n_seeds`` seeds is enough for ``confidence``."""
    return n_seeds > 0 and passed >= required_passes(n_seeds, confidence)


def seed_passes(rmse_pct, mae_pct, reference_coverage=None) -> bool:
    """One seed's figures meet the measure of success (missing or NaN figures do not, nor
    does a reference covering less than the swept grid)."""
    if rmse_pct is None or mae_pct is None:
        return False
    from sweeps.metrics import covers_sweep, meets_success

    return bool(meets_success(float(rmse_pct), float(mae_pct))) and covers_sweep(reference_coverage)


def confidence_score(scores: Sequence[float], n_seeds: int, confidence: float) -> float:
    """The score ``max(RMSE / 1 %, MAE / 2 %)`` that the seeds meet with ``confidence``.

    The ``required_passes``-th smallest score over the seeds (missing seeds count as
    infinite): it is below 1 exactly when the ramp meets the measure of success with
    ``confidence``, so the extension rounds use the same criterion as the recommendation.
    """
    n = max(int(n_seeds), len(scores))
    ranked = sorted(s if s == s else math.inf for s in scores) + [math.inf] * (n - len(scores))
    return ranked[required_passes(n, confidence) - 1] if ranked else math.inf


def _stats(values: list[float]) -> dict[str, float | None]:
    import numpy as np

    v = np.asarray([x for x in values if x is not None and x == x], dtype=float)
    if v.size == 0:
        return {"median": None, "p95": None, "worst": None, "best": None}
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
            "worst": float(v.max()), "best": float(v.min())}


def summary_rows(rows: Iterable[Mapping], seeds: int | None = None) -> list[dict]:
    """One row per (speed, ramp time, smoothing, down-ramp, method, ramp) over the seeds.

    ``rmse_pct`` / ``mae_pct`` are the medians; ``*_p95``, ``*_worst`` (max) and
    ``*_best`` (min) the spread; ``passes`` the seeds meeting the measure of success,
    of ``seeds`` (the study's seed count for grid and extension rows, or the rows found
    if larger, not given, or of the first-seed-only smoothing and asymmetric cases).
    """
    groups: dict[tuple, list[Mapping]] = defaultdict(list)
    for r in rows:
        groups[tuple(r.get(k) for k in _GROUP)].append(r)
    out = []
    for key, grp in groups.items():
        row = dict(zip(_GROUP, key))
        row["kind"] = grp[0].get("kind", "grid")
        for measure in ("rmse_pct", "mae_pct"):
            st = _stats([g.get(measure) for g in grp])
            row[measure] = st["median"]
            for name in ("p95", "worst", "best"):
                row[f"{measure}_{name}"] = st[name]
        # the smoothing study and the asymmetric case run on the first seed only
        on_every_seed = row["kind"] in ("grid", "extension") and row["ramp_down_s"] is None
        row["seeds"] = max(int(seeds or 0) if on_every_seed else 0, len(grp))
        row["passes"] = sum(seed_passes(g.get("rmse_pct"), g.get("mae_pct"), g.get("reference_coverage"))
                            for g in grp)
        cov = [g.get("reference_coverage") for g in grp if g.get("reference_coverage") is not None]
        if cov:
            row["reference_coverage"] = min(cov)
        out.append(row)
    return out
