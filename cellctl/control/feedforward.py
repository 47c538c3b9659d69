"""Feed-forward for the air path: the open-loop law and the 2-D feed-forward maps.

Two pieces of method.md 4.4 (thesis Sec. 6.5):

* :func:`open_loop_actuators`, the open-loop law (6.17)-(6.20): actuators linear in the
  manifold-pressure target, throttle below ambient, wastegate above.
* :class:`FeedForwardMaps`: throttle angle vs (speed, p_im) and wastegate opening vs
  (speed, p_boost), as 2-D lookup tables with bilinear interpolation, built from
  steady-state points of the simulator (:func:`maps_from_steady_state`) or from a
  recorded sweep of a real cell (:func:`maps_from_recording`). The closed-loop controller
  adds them to its PID outputs so the PIDs only correct the map's error.

Lookups are scalar and cheap (two bisections, four multiplies): they run every period of
the 100 Hz loop.
"""

from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# --------------------------------------------------------------------------- open loop


@dataclass(frozen=True)
class OpenLoopLaw:
    """Parameters of the open-loop law (6.17)-(6.20).

    Attributes
    ----------
    p_min_pa, p_max_pa, p_ambient_pa : float
        Sweep range and ambient pressure [Pa].
    throttle_min_deg : float
        Throttle angle that gives ``p_min`` (the law's ``theta_th,min``).
    throttle_max_deg : float
        Throttle angle at and above ambient (wide open).
    wastegate_max : float
        Wastegate opening at and below ambient (1: fully open, the law's ``A_wg,max``).
    wastegate_min : float
        Wastegate opening that gives ``p_max`` (``A_wg,min``).
    """

    p_min_pa: float
    p_max_pa: float
    p_ambient_pa: float
    throttle_min_deg: float
    throttle_max_deg: float = 90.0
    wastegate_max: float = 1.0
    wastegate_min: float = 0.0

    def __post_init__(self):
        if not self.p_min_pa < self.p_ambient_pa < self.p_max_pa:
            raise ValueError(
                "open-loop law needs p_min < p_ambient < p_max, got "
                f"{self.p_min_pa:.0f} / {self.p_ambient_pa:.0f} / {self.p_max_pa:.0f} Pa")


def open_loop_actuators(p_im_target_pa: float, law: OpenLoopLaw) -> tuple[float, float]:
    """Throttle angle [deg] and wastegate opening [-] of the open-loop law (6.17)-(6.20).

    Below ambient the throttle is linear in the target and the wastegate fully open::

        th  = k_th * (p_tgt - p_min) + th_min,   k_th = (th_max - th_min)/(p_amb - p_min)   (6.17), (6.18)
        wg  = wg_max

    above ambient the throttle is wide open and the wastegate opening linear::

        th  = th_max
        wg  = k_wg * (p_tgt - p_amb) + wg_max,   k_wg = (wg_min - wg_max)/(p_max - p_amb)   (6.19), (6.20)

    (the thesis drives the wastegate *area*; here the opening fraction, taken as
    proportional to it). Targets outside [p_min, p_max] are clamped to the range.
    """
    p = min(max(p_im_target_pa, law.p_min_pa), law.p_max_pa)
    if p < law.p_ambient_pa:
        k_th = (law.throttle_max_deg - law.throttle_min_deg) / (law.p_ambient_pa - law.p_min_pa)
        return k_th * (p - law.p_min_pa) + law.throttle_min_deg, law.wastegate_max
    k_wg = (law.wastegate_min - law.wastegate_max) / (law.p_max_pa - law.p_ambient_pa)
    return law.throttle_max_deg, k_wg * (p - law.p_ambient_pa) + law.wastegate_max


# --------------------------------------------------------------------------- 2-D maps


@dataclass
class Map2D:
    """A 2-D lookup table z(x, y) on a regular (not necessarily uniform) grid.

    Bilinear interpolation inside, the edge value outside (a feed-forward map must never
    extrapolate an actuator beyond what was measured).
    """

    x: list[float]
    y: list[float]
    z: list[list[float]]  # z[i][j] at (x[i], y[j])

    def __post_init__(self):
        self.x = [float(v) for v in self.x]
        self.y = [float(v) for v in self.y]
        self.z = [[float(v) for v in row] for row in self.z]
        if len(self.z) != len(self.x) or any(len(r) != len(self.y) for r in self.z):
            raise ValueError("Map2D: z must have shape (len(x), len(y))")
        if any(b <= a for a, b in zip(self.x, self.x[1:])) or any(
                b <= a for a, b in zip(self.y, self.y[1:])):
            raise ValueError("Map2D: axes must be strictly increasing")
        if any(not math.isfinite(v) for r in self.z for v in r):
            raise ValueError("Map2D: z must be finite everywhere (fill gaps before)")

    @staticmethod
    def _locate(axis: list[float], v: float) -> tuple[int, float]:
        if len(axis) == 1 or v <= axis[0]:
            return 0, 0.0
        if v >= axis[-1]:
            return len(axis) - 2, 1.0
        i = bisect.bisect_right(axis, v) - 1
        return i, (v - axis[i]) / (axis[i + 1] - axis[i])

    def __call__(self, x: float, y: float) -> float:
        z = self.z
        i, fx = self._locate(self.x, x)
        j, fy = self._locate(self.y, y)
        if len(self.x) == 1:
            row = z[0]
            return row[j] if len(self.y) == 1 else row[j] + fy * (row[j + 1] - row[j])
        if len(self.y) == 1:
            return z[i][0] + fx * (z[i + 1][0] - z[i][0])
        z00, z01, z10, z11 = z[i][j], z[i][j + 1], z[i + 1][j], z[i + 1][j + 1]
        return (z00 * (1 - fx) * (1 - fy) + z10 * fx * (1 - fy)
                + z01 * (1 - fx) * fy + z11 * fx * fy)

    def to_dict(self) -> dict:
        return {"x": self.x, "y": self.y, "z": self.z}


@dataclass
class FeedForwardMaps:
    """Feed-forward maps of the closed-loop air-path controller (thesis Figs. 6.9, 6.11).

    Attributes
    ----------
    throttle_deg : Map2D
        Throttle angle [deg] vs (speed [rpm], p_im [Pa]).
    wastegate : Map2D
        Wastegate opening [-] vs (speed [rpm], p_boost = p2 [Pa]).
    source : str
        Where the maps came from (engine name and dp_th, or a recording path).
    """

    throttle_deg: Map2D
    wastegate: Map2D
    source: str = ""
    info: dict = field(default_factory=dict)

    def throttle(self, speed_rpm: float, p_im_pa: float) -> float:
        return self.throttle_deg(speed_rpm, p_im_pa)

    def wastegate_opening(self, speed_rpm: float, p_boost_pa: float) -> float:
        return self.wastegate(speed_rpm, p_boost_pa)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps({"source": self.source, "info": self.info,
                                    "throttle_deg": self.throttle_deg.to_dict(),
                                    "wastegate": self.wastegate.to_dict()}, indent=1))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "FeedForwardMaps":
        try:
            d = json.loads(Path(path).read_text())
            return cls(Map2D(**d["throttle_deg"]), Map2D(**d["wastegate"]),
                       d.get("source", str(path)), d.get("info", {}))
        except (OSError, KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"feed-forward map file {path}: {exc}") from None


def _fill_rows(z: np.ndarray) -> np.ndarray:
    """Fill NaNs along each row by linear interpolation, the edge value beyond the data.

    A speed row with no data at all takes its nearest speed neighbour's row.
    """
    z = np.array(z, dtype=float)
    idx = np.arange(z.shape[1])
    good_rows = []
    for i, row in enumerate(z):
        ok = np.isfinite(row)
        if ok.any():
            z[i] = np.interp(idx, idx[ok], row[ok])
            good_rows.append(i)
    if not good_rows:
        raise ValueError("feed-forward map: no data at all")
    for i in range(z.shape[0]):
        if i not in good_rows:
            nearest = min(good_rows, key=lambda g: abs(g - i))
            z[i] = z[nearest]
    return z


def _wastegate_rows(speeds, p_boost_grid, p2_rows, wg_rows, p_ambient_pa: float) -> np.ndarray:
    """Resample each speed's (p2, wastegate) steady pairs onto the common p_boost grid.

    Below the lowest boosted point the wastegate is fully open (thesis Fig. 6.11).
    """
    z = np.full((len(speeds), len(p_boost_grid)), np.nan)
    for i, (p2, wg) in enumerate(zip(p2_rows, wg_rows)):
        p2 = np.asarray(p2, float)
        wg = np.asarray(wg, float)
        ok = np.isfinite(p2) & np.isfinite(wg)
        p2, wg = p2[ok], wg[ok]
        if p2.size == 0:
            continue
        order = np.argsort(p2)
        p2, wg = p2[order], wg[order]
        # only the boosted part defines the map: where the wastegate has started to close
        boosted = wg < 0.999
        row = np.full(len(p_boost_grid), np.nan)
        row[p_boost_grid <= p_ambient_pa] = 1.0
        if boosted.any():
            pb, wb = p2[boosted], wg[boosted]
            pb, keep = np.unique(pb, return_index=True)
            wb = wb[keep]
            inside = (p_boost_grid > p_ambient_pa) & (p_boost_grid <= pb[-1])
            row[inside] = np.interp(p_boost_grid[inside], np.r_[p_ambient_pa, pb], np.r_[1.0, wb])
        z[i] = row
    return _fill_rows(z)


#: Offsets from the throttled-to-boosted knee p_im = p_amb - dp_th [Pa] added to a map's grid.
KNEE_OFFSETS_PA = (-2500.0, -1000.0, 0.0, 250.0, 1000.0, 2500.0)


def _with_knee_points(p_grid: np.ndarray, knee_pa: float) -> np.ndarray:
    """``p_grid`` plus points at and around the knee of the steady strategy (6.21)-(6.22).

    At p_im = p_amb - dp_th the throttle stops opening (the reserve is reached) and the
    wastegate starts to close, steeply at first. A coarse grid cell across the knee
    interpolates both straight through the kink: measured on the default engine at
    3000 rpm with a 24-point grid, the map read the throttle 1.4 deg low at the knee and
    the wastegate 0.13 too open 1 kPa above it, which the PIDs then had to correct on
    the ramp. Only points inside the grid's range are added (never extrapolated).
    """
    extra = knee_pa + np.asarray(KNEE_OFFSETS_PA)
    extra = extra[(extra > p_grid[0]) & (extra < p_grid[-1])]
    return np.unique(np.concatenate([p_grid, extra]))


def maps_from_steady_state(engine, speeds_rpm, p_im_pa, *, dp_th_pa: float = 0.0,
                           ivo_deg=None, evc_deg=None, p_ambient_pa: float | None = None,
                           steady_curve=None) -> FeedForwardMaps:
    """Build the feed-forward maps from the simulator's steady-state points.

    Parameters
    ----------
    engine : simulator.EngineDefinition
    speeds_rpm, p_im_pa : array_like
        Grid of the maps; unreachable points (steady solver gives NaN) are filled from
        their neighbours.
    dp_th_pa : float
        Throttle reserve the steady points are solved with. The thesis built its maps at
        0 kPa and ran at 10 kPa, so the PIDs had map error to correct (Sec. 7.3.2 b).
    steady_curve : callable, optional
        ``simulator.steady_curve`` (injected for tests).
    """
    if steady_curve is None:
        from simulator import steady_curve
    speeds = np.asarray(sorted(float(s) for s in speeds_rpm))
    p_amb = p_ambient_pa if p_ambient_pa is not None else _engine_ambient(engine)
    p_grid = _with_knee_points(np.asarray(sorted(float(p) for p in p_im_pa)), p_amb - dp_th_pa)
    th = np.full((len(speeds), len(p_grid)), np.nan)
    p2_rows, wg_rows = [], []
    for i, n in enumerate(speeds):
        df = steady_curve(engine, n, p_grid, ivo_deg=ivo_deg, evc_deg=evc_deg, dp_th_pa=dp_th_pa)
        # one row per requested point; a point the engine cannot reach comes back NaN
        # (or is missing), so match rows by their pressure, not by position
        key = "p_im_target_pa" if "p_im_target_pa" in df.columns else "p_im_pa"
        p_got = df[key].to_numpy(float)
        reached = df["reached"].to_numpy(bool) if "reached" in df.columns else np.ones(len(df), bool)
        # at dp_th = 0 the solver cannot hit p_im exactly at wide-open throttle (the
        # throttle still drops a little); a point within 2 % is steady data all the same
        close = np.abs(df["p_im_pa"].to_numpy(float) - p_got) <= 0.02 * p_got
        reached = reached | close
        p2 = np.where(reached, df["p2_pa"].to_numpy(float), np.nan)
        wg = np.where(reached, df["wastegate"].to_numpy(float), np.nan)
        for j, p in enumerate(p_grid):
            k = np.flatnonzero((np.abs(p_got - p) <= 1e-3 * p) & reached)
            if k.size:
                th[i, j] = float(df["throttle_deg"].iloc[k[0]])
        p2_rows.append(p2)
        wg_rows.append(wg)
    p_boost_grid = np.unique(np.r_[p_grid, p_grid + dp_th_pa])
    p_boost_grid = p_boost_grid[p_boost_grid >= 0.9 * p_amb]
    p_boost_grid = np.unique(np.r_[p_amb, p_boost_grid])
    wg = _wastegate_rows(speeds, p_boost_grid, p2_rows, wg_rows, p_amb)
    return FeedForwardMaps(
        Map2D(speeds, p_grid, _fill_rows(th)), Map2D(speeds, p_boost_grid, wg),
        source=f"steady state of engine {getattr(engine, 'name', '?')}, dp_th {dp_th_pa:.0f} Pa",
        info={"dp_th_pa": dp_th_pa, "ivo_deg": ivo_deg, "evc_deg": evc_deg, "p_ambient_pa": p_amb})


def _engine_ambient(engine) -> float:
    for path in ("ambient.p_pa", "ambient.p_amb_pa", "p_ambient_pa", "ambient_pressure_pa"):
        obj = engine
        try:
            for part in path.split("."):
                obj = getattr(obj, part)
            return float(obj)
        except AttributeError:
            continue
    return 101325.0


def maps_from_recording(df, *, speed_bin_rpm: float = 250.0, p_bin_pa: float = 5e3,
                        p_ambient_pa: float | None = None, source: str = "recording") -> FeedForwardMaps:
    """Build the feed-forward maps from recorded data (a real cell's earlier sweeps).

    The recording (schema channels ``speed_rpm``, ``p_im_pa``, ``p2_pa``,
    ``throttle_deg``, ``wastegate``, ``p_amb_pa``) is binned on (speed, pressure); each
    cell holds the median actuator position, gaps are filled along pressure. Transient
    data make the map a little wrong: that is what the PIDs are for.
    """
    for c in ("speed_rpm", "p_im_pa", "p2_pa", "throttle_deg", "wastegate"):
        if c not in df.columns:
            raise ValueError(f"feed-forward from recording: channel {c!r} missing")
    n = df["speed_rpm"].to_numpy(float)
    p_amb = float(p_ambient_pa if p_ambient_pa is not None else
                  (np.nanmedian(df["p_amb_pa"]) if "p_amb_pa" in df.columns else 101325.0))
    sb = np.round(n / speed_bin_rpm) * speed_bin_rpm
    speeds = np.unique(sb[np.isfinite(sb)])

    def binned(key: str, val: str, grid: np.ndarray):
        p = df[key].to_numpy(float)
        v = df[val].to_numpy(float)
        z = np.full((len(speeds), len(grid)), np.nan)
        j_of = np.round((p - grid[0]) / p_bin_pa)
        for i, s in enumerate(speeds):
            sel = (sb == s) & np.isfinite(v) & np.isfinite(j_of)
            for j in np.unique(j_of[sel]).astype(int):
                if 0 <= j < len(grid):
                    m = sel & (j_of == j)
                    if m.sum() >= 3:
                        z[i, j] = np.median(v[m])
        return z

    p_im = df["p_im_pa"].to_numpy(float)
    p_grid = np.arange(math.floor(np.nanmin(p_im) / p_bin_pa) * p_bin_pa,
                       np.nanmax(p_im) + p_bin_pa, p_bin_pa)
    th = binned("p_im_pa", "throttle_deg", p_grid)
    # the wastegate map starts at ambient, where it is fully open (thesis Fig. 6.11)
    b_grid = p_amb + np.arange(0.0, max(np.nanmax(df["p2_pa"]) - p_amb, 0.0) + p_bin_pa, p_bin_pa)
    wg = binned("p2_pa", "wastegate", b_grid)
    wg[:, 0] = 1.0
    return FeedForwardMaps(Map2D(speeds, p_grid, _fill_rows(th)),
                           Map2D(speeds, b_grid, _fill_rows(wg)), source=source,
                           info={"p_ambient_pa": p_amb})


def max_steady_p_im_pa(engine, speed_rpm: float, *, dp_th_pa: float = 0.0, ivo_deg=None, evc_deg=None,
                       p_hi_pa: float = 3.0e5, steady_curve=None) -> float:
    """Highest manifold pressure the engine holds at steady state at this speed [Pa].

    At low speed the turbocharger cannot reach the full-load curve even with the
    wastegate shut; a sweep whose ``p_max`` lies beyond this can only saturate the
    actuators. The steady solver reports the pressure it got to for an unreachable
    target, so the largest ``p_im_pa`` of a curve up to ``p_hi_pa`` is the answer.
    """
    if steady_curve is None:
        from simulator import steady_curve
    p = np.linspace(0.9e5, p_hi_pa, 12)
    df = steady_curve(engine, float(speed_rpm), p, ivo_deg=ivo_deg, evc_deg=evc_deg, dp_th_pa=dp_th_pa)
    return float(np.nanmax(df["p_im_pa"].to_numpy(float)))
