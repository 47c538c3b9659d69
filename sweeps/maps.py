"""The eta_v map: per-sweep curves assembled into eta_v(cam point, speed, p_im).

One sweep gives one eta_v curve over p_im at one (speed, IVO, EVC). :func:`assemble_map`
stacks such curves (:class:`MapCurve`) on a regular p_im grid into an :class:`EtaVMap`
with, per cell, the samples behind it (coverage) and its provenance (sweep id, method).

Replacement rule (per (speed, IVO, EVC), curves taken in the order given):

* A curve whose ``sweep_id`` already holds the cell replaces it: a re-delivered or
  re-analysed sweep counts once, the latest analysis wins (the daemon relies on this
  idempotence per sweep id).
* A curve with a different sweep id replaces the holder only if it names it in
  ``supersedes``; otherwise it is ignored and listed in ``EtaVMap.ignored`` with the
  reason. Nothing is averaged across sweeps silently.
* One sweep id at two different operating points is an error.

Operating points match within ``speed_tol_rpm`` / ``cam_tol_deg`` (defaults 5 rpm,
0.5 deg): curves built from measured means (2999.8 rpm) land on the same point as
nominal ones (3000 rpm); the first curve seen names the point.

Cells without data stay NaN with coverage 0 and provenance ``""``; ``EtaVMap.missing``
flags them (and ``to_frame()`` carries ``has_data``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

_KEY_DECIMALS = 3
SPEED_TOL_RPM = 5.0
CAM_TOL_DEG = 0.5


@dataclass(frozen=True)
class MapCurve:
    """eta_v of one sweep over p_im, as handed to :func:`assemble_map`.

    ``coverage`` is the samples behind each point (for a DRA curve the smaller of the
    up- and down-ramp counts); ``None`` counts 1 per finite point.
    """

    sweep_id: str
    speed_rpm: float
    ivo_deg: float
    evc_deg: float
    method: str
    p_im_pa: np.ndarray
    eta_v: np.ndarray
    coverage: np.ndarray | None = None
    supersedes: str | None = None

    def __post_init__(self) -> None:
        p = np.asarray(self.p_im_pa, dtype=float)
        eta = np.asarray(self.eta_v, dtype=float)
        if p.ndim != 1 or p.shape != eta.shape or p.size == 0:
            raise ValueError(f"map curve {self.sweep_id!r}: p_im_pa and eta_v must be equal-length 1-D")
        if p.size > 1 and not np.all(np.diff(p) > 0):
            raise ValueError(f"map curve {self.sweep_id!r}: p_im_pa must be strictly increasing")
        cov = np.isfinite(eta).astype(float) if self.coverage is None \
            else np.asarray(self.coverage, dtype=float)
        if cov.shape != p.shape:
            raise ValueError(f"map curve {self.sweep_id!r}: coverage has the wrong length")
        for name in ("speed_rpm", "ivo_deg", "evc_deg"):
            v = getattr(self, name)
            if v is None or not np.isfinite(float(v)):
                raise ValueError(f"map curve {self.sweep_id!r}: {name}={v!r} must be a number")
            object.__setattr__(self, name, float(v))
        object.__setattr__(self, "p_im_pa", p)
        object.__setattr__(self, "eta_v", eta)
        object.__setattr__(self, "coverage", cov)

    @property
    def key(self) -> tuple[float, float, float]:
        """(speed_rpm, ivo_deg, evc_deg), rounded: the operating point the curve belongs to."""
        return (round(self.speed_rpm, _KEY_DECIMALS), round(self.ivo_deg, _KEY_DECIMALS),
                round(self.evc_deg, _KEY_DECIMALS))


def curve_from_result(result: Any, method: str = "observer", ramp: str = "dra",
                      supersedes: str | None = None) -> MapCurve:
    """A :class:`MapCurve` from a ``sweeps.analysis.SweepResult`` (duck-typed).

    The operating point is the sweep's nominal one (``metadata["sweep"]``) where the
    recording carries it, else the measured means of the result.
    """
    cov = result.coverage.get(ramp) if getattr(result, "coverage", None) else None
    nominal = (getattr(result, "metadata", None) or {}).get("sweep") or {}

    def pick(name: str) -> float:
        v = nominal.get(name)
        return float(v) if v is not None else getattr(result, name)

    return MapCurve(sweep_id=str(result.sweep_id or ""), speed_rpm=pick("speed_rpm"),
                    ivo_deg=pick("ivo_deg"), evc_deg=pick("evc_deg"), method=method,
                    p_im_pa=result.p_im_pa, eta_v=result.curves[method][ramp],
                    coverage=cov, supersedes=supersedes)


@dataclass
class EtaVMap:
    """eta_v(cam point, speed, p_im) with coverage and per-cell provenance.

    Attributes
    ----------
    speeds_rpm : ndarray (n_speed,)
        Increasing engine speeds [rpm].
    p_im_pa : ndarray (n_p,)
        Regular increasing manifold-pressure grid [Pa].
    cam_points : list of (ivo_deg, evc_deg)
    eta_v : ndarray (n_cam, n_speed, n_p)
        NaN where there is no data.
    coverage : ndarray (n_cam, n_speed, n_p)
        Samples behind each cell (0 where empty).
    provenance : ndarray of object (n_cam, n_speed, n_p)
        Sweep id behind each cell, ``""`` where empty.
    method : str
        The estimate the map holds ("observer", "observer_uie", "maf", "actual").
    cell_method : ndarray of object or None
        Method per cell, parallel to ``provenance``; ``None`` means ``method`` for every
        filled cell.
    ignored : list of dict
        Curves left out by the replacement rule: ``{"sweep_id", "reason"}``.
    """

    speeds_rpm: np.ndarray
    p_im_pa: np.ndarray
    cam_points: list[tuple[float, float]]
    eta_v: np.ndarray
    coverage: np.ndarray
    provenance: np.ndarray
    method: str = "observer"
    cell_method: np.ndarray | None = None
    ignored: list[dict[str, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.speeds_rpm = np.asarray(self.speeds_rpm, dtype=float)
        self.p_im_pa = np.asarray(self.p_im_pa, dtype=float)
        self.cam_points = [(float(a), float(b)) for a, b in self.cam_points]
        self.eta_v = np.asarray(self.eta_v, dtype=float)
        shape = (len(self.cam_points), self.speeds_rpm.size, self.p_im_pa.size)
        if self.eta_v.shape != shape:
            raise ValueError(f"EtaVMap: eta_v has shape {self.eta_v.shape}, axes say {shape}")
        self.coverage = np.asarray(self.coverage, dtype=float)
        if self.coverage.shape != shape:
            raise ValueError(f"EtaVMap: coverage has shape {self.coverage.shape}, expected {shape}")
        prov = np.empty(shape, dtype=object)
        prov[...] = self.provenance
        self.provenance = prov
        if self.cell_method is None:
            cm = np.full(shape, "", dtype=object)
            cm[self.provenance != ""] = self.method
            self.cell_method = cm
        if self.p_im_pa.size > 2:
            d = np.diff(self.p_im_pa)
            if not np.allclose(d, d[0], rtol=1e-6, atol=0):
                raise ValueError("EtaVMap: p_im_pa must be a regular grid")

    @property
    def missing(self) -> np.ndarray:
        """Boolean mask of cells without data (NaN eta_v)."""
        return ~np.isfinite(self.eta_v)

    def cam_index(self, ivo_deg: float, evc_deg: float) -> int:
        for i, (a, b) in enumerate(self.cam_points):
            if np.isclose(a, ivo_deg, atol=1e-3) and np.isclose(b, evc_deg, atol=1e-3):
                return i
        raise KeyError(f"cam point ({ivo_deg}, {evc_deg}) is not in the map")

    def to_frame(self) -> pd.DataFrame:
        """Tidy DataFrame, one row per cell (empty cells included, ``has_data`` False)."""
        c, s, p = np.meshgrid(np.arange(len(self.cam_points)), np.arange(self.speeds_rpm.size),
                              np.arange(self.p_im_pa.size), indexing="ij")
        cams = np.array(self.cam_points, dtype=float).reshape(-1, 2)
        return pd.DataFrame({
            "ivo_deg": cams[c.ravel(), 0] if cams.size else np.array([]),
            "evc_deg": cams[c.ravel(), 1] if cams.size else np.array([]),
            "speed_rpm": self.speeds_rpm[s.ravel()],
            "p_im_pa": self.p_im_pa[p.ravel()],
            "eta_v": self.eta_v.ravel(),
            "coverage": self.coverage.ravel(),
            "sweep_id": self.provenance.ravel().astype(str),
            "method": self.cell_method.ravel().astype(str),
            "has_data": ~self.missing.ravel(),
        })

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict (NaN -> None); :meth:`from_dict` inverts it."""
        eta = np.where(self.missing, None, self.eta_v.astype(object))
        return {
            "method": self.method,
            "speeds_rpm": self.speeds_rpm.tolist(),
            "p_im_pa": self.p_im_pa.tolist(),
            "cam_points": [list(cp) for cp in self.cam_points],
            "eta_v": eta.tolist(),
            "coverage": self.coverage.tolist(),
            "provenance": self.provenance.tolist(),
            "cell_method": self.cell_method.tolist(),
            "ignored": list(self.ignored),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EtaVMap:
        eta = np.array(d["eta_v"], dtype=object)
        eta = np.where(eta == None, np.nan, eta).astype(float)  # noqa: E711 (elementwise)
        shape = eta.shape
        prov = np.empty(shape, dtype=object)
        prov[...] = d.get("provenance", "")
        cm = None
        if d.get("cell_method") is not None:
            cm = np.empty(shape, dtype=object)
            cm[...] = d["cell_method"]
        return cls(speeds_rpm=d["speeds_rpm"], p_im_pa=d["p_im_pa"],
                   cam_points=[tuple(cp) for cp in d["cam_points"]], eta_v=eta,
                   coverage=np.array(d["coverage"], dtype=float).reshape(shape), provenance=prov,
                   method=d.get("method", "observer"), cell_method=cm,
                   ignored=list(d.get("ignored", [])))


def _resolve(curves: Sequence[MapCurve], speed_tol_rpm: float,
             cam_tol_deg: float) -> tuple[dict, list[dict[str, str]]]:
    """Apply the replacement rule of the module docstring; returns (key -> curve, ignored)."""
    held: dict[tuple[float, float, float], MapCurve] = {}
    where: dict[str, tuple[float, float, float]] = {}
    ignored: list[dict[str, str]] = []
    speeds: list[float] = []
    cams: list[tuple[float, float]] = []

    def point_of(c: MapCurve) -> tuple[float, float, float]:
        # speeds and cam points are matched separately, so the map axes stay shared
        n = next((v for v in speeds if abs(v - c.key[0]) <= speed_tol_rpm), None)
        if n is None:
            n = c.key[0]
            speeds.append(n)
        cam = next((v for v in cams if abs(v[0] - c.key[1]) <= cam_tol_deg
                    and abs(v[1] - c.key[2]) <= cam_tol_deg), None)
        if cam is None:
            cam = (c.key[1], c.key[2])
            cams.append(cam)
        return (n, *cam)

    for c in curves:
        key = point_of(c)
        if c.sweep_id in where and where[c.sweep_id] != key:
            raise ValueError(f"sweep id {c.sweep_id!r} appears at two operating points "
                             f"{where[c.sweep_id]} and {key} (speed, ivo, evc)")
        holder = held.get(key)
        if holder is None or holder.sweep_id == c.sweep_id or \
                (c.supersedes is not None and c.supersedes == holder.sweep_id):
            if holder is not None and holder.sweep_id != c.sweep_id:
                ignored.append({"sweep_id": holder.sweep_id,
                                "reason": f"superseded by {c.sweep_id!r}"})
                where.pop(holder.sweep_id, None)
            held[key] = c
            where[c.sweep_id] = key
        else:
            ignored.append({"sweep_id": c.sweep_id, "reason":
                            f"(speed, ivo, evc) {key} already holds sweep {holder.sweep_id!r}; "
                            f"set supersedes={holder.sweep_id!r} to replace it"})
    return held, ignored


def _infer_grid(curves: Sequence[MapCurve]) -> np.ndarray:
    steps = [np.min(np.diff(c.p_im_pa)) for c in curves if c.p_im_pa.size > 1]
    if not steps:
        return np.unique(np.concatenate([c.p_im_pa for c in curves]))
    step = float(min(steps))
    lo = min(c.p_im_pa[0] for c in curves)
    hi = max(c.p_im_pa[-1] for c in curves)
    return lo + np.arange(int(round((hi - lo) / step)) + 1) * step


def _on_grid(c: MapCurve, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Curve values at the grid: exact where points coincide, else linear between two
    adjacent finite curve points; never across a NaN gap or beyond the curve's ends."""
    p, eta, cov = c.p_im_pa, c.eta_v, c.coverage
    out = np.full(g.size, np.nan)
    out_cov = np.zeros(g.size)
    tol = 1e-6 * (np.min(np.diff(p)) if p.size > 1 else max(abs(p[0]), 1.0))
    k = np.clip(np.searchsorted(p, g), 0, p.size - 1)
    for kk in (k, np.clip(k - 1, 0, p.size - 1)):
        exact = np.abs(p[kk] - g) <= tol
        out = np.where(exact & np.isnan(out), eta[kk], out)
        out_cov = np.where(exact & (out_cov == 0), np.where(np.isfinite(eta[kk]), cov[kk], 0), out_cov)
    inside = (k > 0) & (g > p[0]) & (g < p[-1]) & np.isnan(out)
    lo, hi = np.clip(k - 1, 0, None), k
    both = inside & np.isfinite(eta[lo]) & np.isfinite(eta[hi])
    w = np.where(both, (g - p[lo]) / np.where(p[hi] > p[lo], p[hi] - p[lo], 1.0), 0.0)
    out = np.where(both, eta[lo] + w * (eta[hi] - eta[lo]), out)
    out_cov = np.where(both, np.minimum(cov[lo], cov[hi]), out_cov)
    out_cov = np.where(np.isfinite(out), out_cov, 0.0)
    return out, out_cov


def assemble_map(curves: Iterable[MapCurve], p_grid_pa: np.ndarray | None = None,
                 method: str | None = None, *, speed_tol_rpm: float = SPEED_TOL_RPM,
                 cam_tol_deg: float = CAM_TOL_DEG) -> EtaVMap:
    """Assemble per-sweep eta_v curves into an :class:`EtaVMap`.

    Parameters
    ----------
    curves : iterable of MapCurve
        In delivery order (later ones may replace earlier ones, see module docstring).
    p_grid_pa : array_like or None
        Regular p_im grid [Pa]. ``None``: the finest step of the curves over their
        joint range (curves from :func:`sweeps.dra.p_im_grid` share the points).
    method : str or None
        Keep only curves of this method; ``None`` requires all curves to share one.
    speed_tol_rpm, cam_tol_deg : float
        Curves closer than this in speed / in both cam angles share an operating point.

    Returns
    -------
    EtaVMap
        Axes: sorted speeds and cam points of the kept curves.
    """
    curves = list(curves)
    methods = sorted({c.method for c in curves})
    if method is None:
        if len(methods) > 1:
            raise ValueError(f"curves carry several methods ({', '.join(methods)}): pass method=...")
        method = methods[0] if methods else "observer"
    curves = [c for c in curves if c.method == method]
    if p_grid_pa is None and not curves:
        raise ValueError(f"assemble_map: no {method!r} curves and no p_grid_pa to build an empty map on")
    g = _infer_grid(curves) if p_grid_pa is None else np.asarray(p_grid_pa, dtype=float)
    held, ignored = _resolve(curves, speed_tol_rpm, cam_tol_deg)
    speeds = np.array(sorted({k[0] for k in held}), dtype=float)
    cams = sorted({(k[1], k[2]) for k in held})
    shape = (len(cams), speeds.size, g.size)
    eta = np.full(shape, np.nan)
    cov = np.zeros(shape)
    prov = np.full(shape, "", dtype=object)
    for key, c in held.items():
        ci, si = cams.index((key[1], key[2])), int(np.searchsorted(speeds, key[0]))
        values, coverage = _on_grid(c, g)
        eta[ci, si] = values
        cov[ci, si] = coverage
        prov[ci, si] = np.where(np.isfinite(values), c.sweep_id, "")
    return EtaVMap(speeds_rpm=speeds, p_im_pa=g, cam_points=cams, eta_v=eta, coverage=cov,
                   provenance=prov, method=method, ignored=ignored)
