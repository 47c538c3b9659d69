"""The export grid: an eta_v map resampled onto the breakpoints an ECU map wants.

Every export format (CSV, DCM, CDFX) writes the same :class:`ExportGrid`, so the
three files hold the same numbers cell for cell. The grid is built once by
:func:`resample_map` from a :class:`sweeps.maps.EtaVMap` (or anything with its
documented attributes: ``speeds_rpm``, ``p_im_pa``, ``cam_points``, ``eta_v``,
``coverage``, ``provenance``, ``method``).

Resampling
----------
Per cam point the map is a table eta_v(n, p_im) on the measured speeds and the
analysis p_im grid. A requested breakpoint (n*, p*) is interpolated bilinearly
from the four surrounding measured cells,

    eta_v(n*, p*) = sum_ij w_i(n*) w_j(p*) eta_v(n_i, p_j),

and it is *empty* when it lies outside the measured axes or when any cell with a
non-zero weight is empty: an empty cell never leaks a value into its neighbours
and nothing is extrapolated. Values are rounded to ``decimals`` places once,
here, so every format writes identical numbers.

Cell flags
----------
``measured``      the breakpoint is a cell of the map (no interpolation);
``interpolated``  interpolated from measured cells only;
``filled``        no data; value held from the nearest measured p_im of the same
                  speed curve (on the map's own grid, before resampling; beyond the
                  map's p_im axis its edge value), only when ``fill="nearest-p"``;
                  a breakpoint interpolated from a filled cell is ``filled`` too;
``empty``         no data; value NaN.

Why the fill is along p_im only and never across speeds: a missing speed curve
means a failed or skipped sweep, and inventing it from the neighbouring speeds
would hide exactly what the calibration engineer must see. Holding the last
measured value towards the unreachable pressure corners of one curve (low speed,
high boost) is what calibrators do by hand anyway, so that is all ``--fill``
does, and every filled cell is named in the exported file.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MEASURED, INTERPOLATED, FILLED, EMPTY = "measured", "interpolated", "filled", "empty"
FILL_POLICIES: tuple[str, ...] = ("nearest-p",)
#: pressure units the DCM/CDFX axes can be written in, as Pa per unit
PRESSURE_UNITS: dict[str, float] = {"Pa": 1.0, "hPa": 100.0, "kPa": 1000.0, "bar": 1e5}


@dataclass
class ExportGrid:
    """An eta_v map on export breakpoints, with a flag per cell.

    Attributes
    ----------
    speeds_rpm : ndarray (n_speed,)
        Speed breakpoints [rpm], ascending.
    p_im_pa : ndarray (n_p,)
        Manifold-pressure breakpoints [Pa], ascending.
    cam_points : list of (ivo_deg, evc_deg)
        Cam points [degCA], one table each.
    eta_v : ndarray (n_cam, n_speed, n_p)
        Volumetric efficiency [-], rounded to ``decimals``; NaN where ``flag == "empty"``.
    flag : ndarray (n_cam, n_speed, n_p) of str
        ``measured`` / ``interpolated`` / ``filled`` / ``empty`` (module docstring).
    coverage : ndarray (n_cam, n_speed, n_p)
        Smallest coverage (samples) of the map cells behind each value; 0 if filled/empty.
    sweep_id : ndarray (n_cam, n_speed, n_p) of str
        Sweep ids behind each value, ``+``-joined; "" where empty.
    method : str
        eta_v estimate the map was built from ("observer", "maf", ...).
    decimals : int
        Decimal places of ``eta_v``.
    fallbacks : dict
        sweep_id -> the estimate that sweep's cells hold instead of ``method`` and why
        (``observer (thermal-lag correction refused: ...)``); see :meth:`method_of`.
    """

    speeds_rpm: np.ndarray
    p_im_pa: np.ndarray
    cam_points: list[tuple[float, float]]
    eta_v: np.ndarray
    flag: np.ndarray
    coverage: np.ndarray
    sweep_id: np.ndarray
    method: str
    decimals: int = 6
    fallbacks: dict = field(default_factory=dict)

    def method_of(self, cam: int, speed: int, p: int) -> str:
        """The estimate behind one cell: ``method``, or its sweeps' fallback."""
        ids = [i for i in str(self.sweep_id[cam, speed, p]).split("+") if i]
        own = sorted({self.fallbacks[i] for i in ids if i in self.fallbacks})
        if not own:
            return self.method
        return "; ".join(own + ([self.method] if len(own) < len(ids) else []))

    def cells(self, flag: str) -> list[tuple[int, int, int]]:
        """Indices (cam, speed, p) of every cell carrying ``flag``."""
        return [tuple(int(i) for i in ix) for ix in np.argwhere(self.flag == flag)]

    def describe(self, flag: str, cam: int | None = None, limit: int = 6) -> str:
        """Compact one-line list of the cells with ``flag``, grouped by speed curve.

        E.g. ``IVO 20/EVC 10 @ 3000 rpm: 30-230 kPa (11 cells)``.
        """
        groups: dict[tuple[int, int], list[int]] = {}
        for c, s, p in self.cells(flag):
            if cam is None or c == cam:
                groups.setdefault((c, s), []).append(p)
        parts = []
        for (c, s), ps in groups.items():
            ivo, evc = self.cam_points[c]
            lo, hi = self.p_im_pa[min(ps)] / 1e3, self.p_im_pa[max(ps)] / 1e3
            where = f"{lo:g} kPa" if len(ps) == 1 else f"{lo:g}-{hi:g} kPa ({len(ps)} cells)"
            cam_txt = "" if cam is not None else f"IVO {ivo:g}/EVC {evc:g} @ "
            parts.append(f"{cam_txt}{self.speeds_rpm[s]:g} rpm: {where}")
        if len(parts) > limit:
            parts = parts[:limit] + [f"... and {len(parts) - limit} more curves"]
        return "; ".join(parts)

    def cam_label(self, cam: int) -> str:
        ivo, evc = self.cam_points[cam]
        return f"IVO {ivo:g} degCA / EVC {evc:g} degCA"


def _bracket(native: np.ndarray, target: np.ndarray, rel_tol: float = 1e-9):
    """Lower/upper native index, weight of the upper one, exactness, inside-ness."""
    native = np.asarray(native, dtype=float)
    target = np.asarray(target, dtype=float)
    n = native.size
    tol = rel_tol * max(1.0, float(np.max(np.abs(native)))) if n else 0.0
    hi = np.clip(np.searchsorted(native, target - tol), 0, n - 1)
    lo = np.clip(hi - 1, 0, n - 1)
    exact_hi = np.abs(native[hi] - target) <= tol
    exact_lo = np.abs(native[lo] - target) <= tol
    lo = np.where(exact_hi, hi, lo)
    hi = np.where(exact_lo & ~exact_hi, lo, hi)
    exact = exact_hi | exact_lo
    span = native[hi] - native[lo]
    w = np.where(exact | (span == 0), 0.0, (target - native[lo]) / np.where(span == 0, 1.0, span))
    inside = (target >= native[0] - tol) & (target <= native[-1] + tol) if n else np.zeros(target.shape, bool)
    return lo, hi, w, exact, inside


def _provenance_ids(provenance, shape) -> np.ndarray:
    """Sweep id per map cell as a str array ("" where empty).

    The map's provenance may hold plain sweep ids, ``(sweep_id, method)`` tuples or
    dicts with a ``sweep_id`` key; all reduce to the id.
    """
    out = np.full(shape, "", dtype=object)
    if provenance is None:
        return out
    prov = np.asarray(provenance, dtype=object)
    if prov.shape != tuple(shape):
        return out
    for ix, v in np.ndenumerate(prov):
        if v is None:
            continue
        if isinstance(v, dict):
            v = v.get("sweep_id", "")
        elif isinstance(v, (tuple, list)):
            v = v[0] if v else ""
        out[ix] = "" if v is None else str(v)
    return out


def resample_map(
    eta_map,
    speeds_rpm=None,
    p_im_pa=None,
    fill: str | None = None,
    decimals: int = 6,
) -> ExportGrid:
    """Resample an eta_v map onto export breakpoints (module docstring).

    Parameters
    ----------
    eta_map : sweeps.maps.EtaVMap
        The assembled map (NaN where there is no data).
    speeds_rpm, p_im_pa : array_like or None
        Breakpoints [rpm], [Pa]; ``None`` keeps the map's own axis. Sorted and
        de-duplicated here.
    fill : {None, "nearest-p"}
        ``None``: empty cells stay NaN and are flagged ``empty``. ``"nearest-p"``:
        each empty cell of a measured speed curve takes the value of the curve's
        nearest measured p_im (on the map's grid) and is flagged ``filled``; a curve
        with no data at all stays empty, and no value is carried across speeds.
    decimals : int
        Decimal places eta_v is rounded to (the precision every format writes).

    Returns
    -------
    ExportGrid
    """
    if fill is not None and fill not in FILL_POLICIES:
        raise ValueError(f"fill: unknown policy {fill!r}; choose one of {', '.join(FILL_POLICIES)}")
    ns = np.asarray(eta_map.speeds_rpm, dtype=float)
    npm = np.asarray(eta_map.p_im_pa, dtype=float)
    values = np.array(eta_map.eta_v, dtype=float)
    n_cam = values.shape[0]
    cov_native = getattr(eta_map, "coverage", None)
    cov_native = np.ones_like(values) if cov_native is None else np.array(cov_native, dtype=float)
    ids_native = _provenance_ids(getattr(eta_map, "provenance", None), values.shape)

    s_t = ns if speeds_rpm is None else np.unique(np.asarray(speeds_rpm, dtype=float))
    p_t = npm if p_im_pa is None else np.unique(np.asarray(p_im_pa, dtype=float))
    filled_native = np.zeros(values.shape, dtype=bool)
    p_query, p_held = p_t, np.zeros(p_t.size, dtype=bool)
    if fill == "nearest-p":
        filled_native = _fill_native(values, cov_native, ids_native, npm)
        # beyond the map's own p axis the curve's edge value is held too (and flagged)
        p_query = np.clip(p_t, npm[0], npm[-1]) if npm.size else p_t
        p_held = p_query != p_t
    s_lo, s_hi, ws, s_exact, s_in = _bracket(ns, s_t)
    p_lo, p_hi, wp, p_exact, p_in = _bracket(npm, p_query)

    shape = (n_cam, s_t.size, p_t.size)
    eta = np.zeros(shape)
    bad = np.zeros(shape, dtype=bool)
    touched_fill = np.zeros(shape, dtype=bool)
    cov = np.full(shape, np.inf)
    ids = np.empty(shape, dtype=object)
    for ix in np.ndindex(*shape):
        ids[ix] = set()
    corners = (
        (s_lo, p_lo, np.outer(1 - ws, 1 - wp)),
        (s_lo, p_hi, np.outer(1 - ws, wp)),
        (s_hi, p_lo, np.outer(ws, 1 - wp)),
        (s_hi, p_hi, np.outer(ws, wp)),
    )
    for si, pi, w in corners:
        used = w > 0
        for c in range(n_cam):
            v = values[c][np.ix_(si, pi)]
            k = cov_native[c][np.ix_(si, pi)]
            bad[c] |= used & ~np.isfinite(v)
            touched_fill[c] |= used & filled_native[c][np.ix_(si, pi)]
            eta[c] += np.where(used & np.isfinite(v), w * np.nan_to_num(v), 0.0)
            cov[c] = np.where(used, np.minimum(cov[c], np.nan_to_num(k)), cov[c])
            sub = ids_native[c][np.ix_(si, pi)]
            for (a, b) in zip(*np.nonzero(used)):
                if sub[a, b]:
                    ids[c, a, b].add(sub[a, b])
    inside = np.outer(s_in, p_in)[None, :, :] & np.ones(shape, dtype=bool)
    empty = bad | ~inside
    filled = ~empty & (touched_fill | p_held[None, None, :])
    exact = np.outer(s_exact, p_exact)[None, :, :] & np.ones(shape, dtype=bool)

    eta = np.where(empty, np.nan, np.round(eta, decimals))
    flag = np.where(empty, EMPTY, np.where(filled, FILLED, np.where(exact, MEASURED, INTERPOLATED)))
    cov = np.where(empty | filled | ~np.isfinite(cov), 0.0, cov)
    sweep_id = np.empty(shape, dtype=object)
    for ix in np.ndindex(*shape):
        sweep_id[ix] = "" if empty[ix] else "+".join(sorted(ids[ix]))
    return ExportGrid(s_t, p_t, [tuple(map(float, cp)) for cp in eta_map.cam_points],
                      eta, flag.astype(object), cov, sweep_id, str(getattr(eta_map, "method", "observer")),
                      decimals, _fallbacks(eta_map))


def _fallbacks(eta_map) -> dict:
    """sweep_id -> cell method, for the sweeps whose cells differ from the map's method."""
    cm, prov = getattr(eta_map, "cell_method", None), getattr(eta_map, "provenance", None)
    if cm is None or prov is None:
        return {}
    method = str(getattr(eta_map, "method", "observer"))
    cm, prov = np.asarray(cm, dtype=object), np.asarray(prov, dtype=object)
    return {str(sid): str(m) for sid, m in zip(prov.ravel(), cm.ravel())
            if sid and m and m != method and isinstance(sid, str)}


def _fill_native(values: np.ndarray, coverage: np.ndarray, ids: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Hold the nearest measured value along p_im within each measured speed curve.

    Works in place on the map's own grid (before resampling), so a cell takes the
    value of the curve's nearest *measured* pressure, not of a coarser export
    breakpoint. Returns the mask of filled cells. A curve without data stays empty.
    """
    filled = np.zeros(values.shape, dtype=bool)
    for c in range(values.shape[0]):
        for s in range(values.shape[1]):
            row = values[c, s]
            valid = np.flatnonzero(np.isfinite(row))
            if valid.size == 0:
                continue  # a whole curve missing: never invented
            for j in np.flatnonzero(~np.isfinite(row)):
                src = valid[np.argmin(np.abs(p[valid] - p[j]))]
                values[c, s, j] = row[src]
                coverage[c, s, j] = 0.0
                ids[c, s, j] = ids[c, s, src]
                filled[c, s, j] = True
    return filled


def parse_axis(text: str | None, what: str, scale: float = 1.0) -> np.ndarray | None:
    """Parse an axis given on the command line: ``"1000,2000,3000"`` or ``"start:stop:step"``.

    ``start:stop:step`` includes ``stop`` when it falls on the step. Values are
    multiplied by ``scale`` (e.g. 1000 for kPa -> Pa). Raises ``ValueError`` with a
    one-line message naming ``what`` on bad input.
    """
    if text is None or str(text).strip() == "":
        return None
    text = str(text).strip()
    try:
        if ":" in text:
            parts = [float(x) for x in text.split(":")]
            if len(parts) != 3 or parts[2] <= 0 or parts[1] < parts[0]:
                raise ValueError
            start, stop, step = parts
            n = int(np.floor((stop - start) / step + 1e-9)) + 1
            vals = start + step * np.arange(n)
        else:
            vals = np.array([float(x) for x in text.replace(" ", ",").split(",") if x != ""])
    except ValueError:
        raise ValueError(f"{what}: cannot read {text!r}; give a list like 1000,2000,3000 "
                         f"or a range start:stop:step") from None
    if vals.size == 0 or not np.all(np.isfinite(vals)):
        raise ValueError(f"{what}: no usable values in {text!r}")
    return np.unique(vals) * scale
