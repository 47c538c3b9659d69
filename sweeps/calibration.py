"""Cell calibration from the cell's own data: thermocouple lag and observer volumes.

What the analysis needs beyond the recording's own channels is what a real cell knows or
identifies once (thesis Sec. 5.4, 6.3.2): the displacement and volumes the user measured
(engine file / CAD), and the thermocouple time constants, which no datasheet gives for
the flow in the engine's pipes. This module identifies them from one fast **calibration
sweep** (a dual ramp of, say, 10 s per ramp) recorded on the cell:

* **Thermocouple time constants.** With the right gas temperatures and volumes the
  mass-based observer's eta_v is a function of p_im alone, the same on the up- and the
  down-ramp; a lagging thermocouple reads low on the up-ramp and high on the way down
  and puts a hysteresis of about ``tau * dT/dt / T`` into eta_v (5.13). The time
  constants at a reference flow (law ``tau(mdot) = tau_ref (mdot_ref/mdot)^n``, n fixed
  at Forney & Fralick's 0.5) are the ones whose reconstruction (5.21) leaves the least
  up/down hysteresis of the observed eta_v, searched on a log grid: one for the
  manifold thermocouple ``t_im_k`` (it enters (5.13) directly) and one shared by the
  air-path thermocouples (``t1_k``, ``t2_k``, ``t_c_out_k``).
  The readings' own hysteresis cannot separate the sensor's lag: the gas itself heats
  as a volume fills and cools as it empties, about 2-4 K in the manifold on a 10 s
  ramp on the simulated engine against 0.2-0.4 K of sensor lag, and both grow with the
  ramp rate. The eta_v criterion is not fooled by that (the mass balance uses the gas
  temperature whatever its cause), but it is fooled by any other source of eta_v
  hysteresis (turbo lag, wall heating): the result is the *effective* time constant
  that best removes hysteresis, like the thesis's tuned volumes.
* **Volume tuning** (Sec. 6.3.2). For fixed temperatures the UIE's cylinder flow
  ``mdot_MAF - sum_j V_j d(p_j/(R T_j))/dt`` (5.7)-(5.12) is linear in the volumes, so the
  volumes that minimise the up/down hysteresis of eta_v are a linear least-squares
  problem. A ridge term pulls each towards the measured value (hysteresis alone cannot
  tell V1, whose pressure hardly moves, from nothing) and each stays within
  [1/2, 2] x measured. The boost volume is tuned in its two zones when ``t_c_out_k``
  is recorded (hot part at compressor outlet temperature).

The result, :class:`CellCalibration`, is a small JSON file (``cellctl calibrate``) the
analysis applies with :func:`apply_calibration`; it reads nothing of the simulator.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from sweeps.errors import RecordingError

#: Forney & Fralick's flow exponent of a thermocouple's time constant (held fixed: one
#: sweep's flow range does not pin it down against the time constant itself)
FLOW_EXPONENT = 0.5
#: reference flow of the identified time constants [kg/s]
MDOT_REF_KG_S = 0.05
#: time constants tried [s] (0 = no reconstruction)
TAU_GRID_S = (0.0, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0)
#: weight of the pull towards the measured volumes (per grid point, on the relative change)
RIDGE = 1e-6
#: range a tuned volume may take, as a factor of the measured one
VOLUME_FACTOR_RANGE = (0.5, 2.0)
#: zones of the observer's volumes, in the order of :attr:`CellCalibration.volume_factors`
ZONES = ("V1", "V2_hot", "V2_cold", "V3")


@dataclass
class CellCalibration:
    """A cell's identified sensor and volume calibration (``cellctl calibrate``).

    Attributes
    ----------
    thermocouple_tau_s : (t1, t2, t_im) time constants at ``thermocouple_mdot_ref_kg_s`` [s].
    thermocouple_tau_c_out_s : the same for ``t_c_out_k`` [s].
    thermocouple_mdot_ref_kg_s, thermocouple_flow_exponent : the law's reference flow and n.
    volumes_m3 : (V1, V2, V3) the analysis uses [m^3]: measured, or tuned.
    boost_hot_volume_m3 : part of V2 at compressor outlet temperature [m^3].
    measured_volumes_m3, measured_boost_hot_volume_m3 : what the tuning started from.
    volumes_tuned : whether ``volumes_m3`` are tuned (False: the measured ones).
    hysteresis_before_pct, hysteresis_after_pct : RMS up/down hysteresis of the UIE's
        eta_v on the calibration sweep, with the defaults / with this calibration [%].
    source : the calibration recording.
    """

    thermocouple_tau_s: tuple[float, float, float]
    thermocouple_tau_c_out_s: float
    volumes_m3: tuple[float, float, float]
    boost_hot_volume_m3: float
    measured_volumes_m3: tuple[float, float, float]
    measured_boost_hot_volume_m3: float
    volumes_tuned: bool = False
    thermocouple_mdot_ref_kg_s: float = MDOT_REF_KG_S
    thermocouple_flow_exponent: float = FLOW_EXPONENT
    hysteresis_before_pct: float = float("nan")
    hysteresis_after_pct: float = float("nan")
    source: str = ""
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> "CellCalibration":
        try:
            kw = {k: d[k] for k in ("thermocouple_tau_s", "thermocouple_tau_c_out_s", "volumes_m3",
                                    "boost_hot_volume_m3", "measured_volumes_m3",
                                    "measured_boost_hot_volume_m3")}
            for k in ("volumes_tuned", "thermocouple_mdot_ref_kg_s", "thermocouple_flow_exponent",
                      "source", "info", "hysteresis_before_pct", "hysteresis_after_pct"):
                if d.get(k) is not None:
                    kw[k] = d[k]
            for k in ("thermocouple_tau_s", "volumes_m3", "measured_volumes_m3"):
                kw[k] = tuple(float(v) for v in kw[k])
                if len(kw[k]) != 3 or not all(math.isfinite(v) and v >= 0 for v in kw[k]):
                    raise ValueError(f"{k} must be three finite numbers >= 0")
            for k in ("thermocouple_tau_c_out_s", "boost_hot_volume_m3", "measured_boost_hot_volume_m3",
                      "thermocouple_mdot_ref_kg_s", "thermocouple_flow_exponent"):
                if k in kw:
                    kw[k] = float(kw[k])
                    if not (math.isfinite(kw[k]) and kw[k] >= 0):
                        raise ValueError(f"{k} must be a finite number >= 0")
            if not all(v > 0 for v in kw["volumes_m3"]) or not kw["boost_hot_volume_m3"] < kw["volumes_m3"][1]:
                raise ValueError("volumes must be > 0 and the hot part smaller than V2")
            return cls(**kw)
        except KeyError as exc:
            raise RecordingError(f"calibration: missing field {exc} (a file `cellctl calibrate` "
                                 "writes has it)") from None
        except (TypeError, ValueError) as exc:
            raise RecordingError(f"calibration: {exc}") from None

    def save(self, path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return path

    @classmethod
    def load(cls, path) -> "CellCalibration":
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise RecordingError(f"calibration file {path}: {exc}") from None
        if not isinstance(d, dict):
            raise RecordingError(f"calibration file {path}: not a JSON object")
        return cls.from_dict(d)


def apply_calibration(config, calibration: CellCalibration | None):
    """``config`` (an :class:`sweeps.analysis.AnalysisConfig`) with the calibration's
    thermocouple law, volumes and boost-volume split; ``None`` returns it unchanged."""
    if calibration is None:
        return config
    c = calibration
    return replace(config, thermocouple_tau_s=tuple(c.thermocouple_tau_s),
                   thermocouple_tau_c_out_s=c.thermocouple_tau_c_out_s,
                   thermocouple_mdot_ref_kg_s=c.thermocouple_mdot_ref_kg_s,
                   thermocouple_flow_exponent=c.thermocouple_flow_exponent,
                   volumes_m3=tuple(c.volumes_m3), boost_hot_volume_m3=c.boost_hot_volume_m3)


# --------------------------------------------------------------------------- identification
@dataclass
class _Sweep:
    """The filtered channels of a calibration sweep, split and gridded once."""

    sig: dict
    ts: float
    vd: float
    gas_r: float
    lo: int
    hi: int
    k: int
    grid: np.ndarray
    has_t_c_out: bool


def _load(recording, config, volumes_m3) -> _Sweep:
    from sweeps import dra
    from sweeps.analysis import CHANNELS_USED, _geometry, _optional_channel, _preprocess
    from sweeps.recording_io import read_recording, validate_recording

    df, meta = read_recording(recording, validate=False)
    arrays = validate_recording(df)
    vd, _, gas_r, ts = _geometry(replace(config, volumes_m3=volumes_m3), meta, arrays["time_s"])
    raw = {k: arrays[k] for k in CHANNELS_USED}
    t_c_out = _optional_channel(df, "t_c_out_k")
    if t_c_out is not None:
        raw["t_c_out_k"] = t_c_out
    sig = _preprocess(raw, replace(config, reconstruct_temperatures=False), ts)  # filtered, lag kept
    n = sig["p_im_pa"].size
    trim = int(round(config.trim_edges_s / ts))
    lo, hi = (trim, n - trim) if n > 4 * trim + 10 else (0, n)
    p = sig["p_im_pa"][lo:hi]
    k = dra.split_at_peak(p)
    if k < 2 or k > p.size - 3:
        raise RecordingError("calibration recording is not a dual-ramp sweep")
    grid = dra.p_im_grid(float(p.min()), float(p.max()), config.p_grid_step_pa)
    if grid.size < 4:
        raise RecordingError("calibration sweep covers fewer than four p_im grid points")
    return _Sweep(sig, ts, vd, gas_r, lo, hi, k, grid, t_c_out is not None)


def _up_down(s: _Sweep, y: np.ndarray, min_coverage: int) -> tuple[np.ndarray, np.ndarray]:
    from sweeps import dra

    p, y = s.sig["p_im_pa"][s.lo:s.hi], y[s.lo:s.hi]
    c = dra.dual_ramp_average(p[:s.k + 1], y[:s.k + 1], p[s.k:], y[s.k:], s.grid,
                              min_coverage=min_coverage, local_fit=True)
    return c.up, c.down


def _terms(s: _Sweep, tau_air_s: float, tau_im_s: float, min_coverage: int):
    """eta_v of the MAF flow and the eta_v each zone's storage takes per m^3, as up-down
    hysteresis and DRA on the grid: eta_UIE = eta_MAF - sum_j V_j eta_j (5.7)-(5.13)."""
    from sweeps.observers.mass_uie import eta_v_from_cylinder_flow
    from sweeps.observers.thermocouple import reconstruct_gas_temperature_offline, thermocouple_time_constant
    from sweeps.observers.unknown_input import backward_difference

    sig, ts = s.sig, s.ts
    factor = thermocouple_time_constant(sig["mdot_maf_kg_s"], 1.0, MDOT_REF_KG_S, FLOW_EXPONENT, tau_min_s=0.0)

    def gas(name, tau):
        return sig[name] if tau <= 0 else reconstruct_gas_temperature_offline(sig[name], tau * factor, ts)

    t1, t2, t_im = gas("t1_k", tau_air_s), gas("t2_k", tau_air_s), gas("t_im_k", tau_im_s)
    t_c = gas("t_c_out_k", tau_air_s) if s.has_t_c_out else t2
    p1, p2, p_im = sig["p1_pa"], sig["p2_pa"], sig["p_im_pa"]

    def eta(flow):
        return eta_v_from_cylinder_flow(flow, p_im, t_im, sig["speed_rpm"], s.vd, s.gas_r)

    rates = [backward_difference(p / (s.gas_r * t), ts) for p, t in ((p1, t1), (p2, t_c), (p2, t2), (p_im, t_im))]
    out = []
    for y in [eta(sig["mdot_maf_kg_s"])] + [eta(r) for r in rates]:
        up, down = _up_down(s, y, min_coverage)
        out.append((up - down, 0.5 * (up + down)))
    return out


def _solve(terms, v0: np.ndarray, free: np.ndarray, ridge: float) -> tuple[np.ndarray, float]:
    """Zone volumes minimising the relative up/down hysteresis (ridge towards ``v0``);
    returns (volumes, RMS hysteresis [%])."""
    (h_maf, d_maf), zones = terms[0], terms[1:]
    d = d_maf - sum(v * dz for v, (_, dz) in zip(v0, zones))  # DRA eta_v at the start volumes
    h = np.column_stack([hz for hz, _ in zones])
    ok = np.isfinite(h_maf) & np.all(np.isfinite(h), axis=1) & np.isfinite(d) & (d > 0)
    if ok.sum() < 4:
        raise RecordingError("calibration sweep: too few grid points covered by both ramps")
    b = h_maf[ok] / d[ok]
    a = h[ok] / d[ok, None] * v0  # columns per relative change x_j = V_j / V0_j
    x = np.ones(len(v0))
    if free.any():
        af = a[:, free]
        n = ok.sum()
        lhs = af.T @ af + ridge * n * np.eye(int(free.sum()))
        rhs = af.T @ (b - a[:, ~free] @ x[~free]) + ridge * n * np.ones(int(free.sum()))
        x[free] = np.clip(np.linalg.solve(lhs, rhs), *VOLUME_FACTOR_RANGE)
    r = b - a @ x
    return x * v0, float(100.0 * np.sqrt(np.mean(r * r)))


def identify_calibration(recording, volumes_m3, boost_hot_volume_m3: float = 0.0, *,
                         tune_volumes: bool = True, config=None) -> CellCalibration:
    """Identify a cell's calibration from one fast dual-ramp calibration sweep.

    Parameters
    ----------
    recording : pandas.DataFrame or path
        The calibration sweep (MDF4 or DataFrame with ``attrs["metadata"]``).
    volumes_m3 : (V1, V2, V3)
        The volumes as measured (engine file, CAD) [m^3].
    boost_hot_volume_m3 : float
        Measured part of V2 from the compressor outlet to the intercooler [m^3]
        (0: one zone).
    tune_volumes : bool
        Also tune the volumes (Sec. 6.3.2); False keeps the measured ones.
    config : AnalysisConfig, optional
        Filter, grid and trim settings (defaults otherwise).

    Returns
    -------
    CellCalibration
    """
    from sweeps.analysis import AnalysisConfig

    cfg = config or AnalysisConfig()
    vols = tuple(float(v) for v in volumes_m3)
    if len(vols) != 3 or not all(math.isfinite(v) and v > 0 for v in vols):
        raise RecordingError(f"calibration: volumes_m3={volumes_m3!r} must be three volumes > 0")
    hot = float(boost_hot_volume_m3)
    if not (math.isfinite(hot) and 0.0 <= hot < vols[1]):
        raise RecordingError(f"calibration: boost_hot_volume_m3={hot!r} must be >= 0 and < V2")
    s = _load(recording, cfg, vols)
    if not s.has_t_c_out:
        hot = 0.0
    v0 = np.array([vols[0], hot, vols[1] - hot, vols[2]])
    zero_hot = v0[1] <= 0
    if zero_hot:  # one zone: the "hot" column is unused
        v0[1] = 1e-12
    free = np.array([tune_volumes] * 4) & ~np.array([False, zero_hot, False, False])
    _, before = _solve(_terms(s, 0.1, 0.1, cfg.min_bin_samples), v0, np.zeros(4, bool), RIDGE)
    best = None
    for tau_air in TAU_GRID_S:
        for tau_im in TAU_GRID_S:
            v, h = _solve(_terms(s, tau_air, tau_im, cfg.min_bin_samples), v0, free, RIDGE)
            if best is None or h < best[0]:
                best = (h, tau_air, tau_im, v)
    h, tau_air, tau_im, v = best
    v_hot = 0.0 if zero_hot else float(v[1])
    tuned = (float(v[0]), v_hot + float(v[2]), float(v[3]))
    src = str(recording) if isinstance(recording, (str, Path)) else "DataFrame"
    return CellCalibration(
        thermocouple_tau_s=(tau_air, tau_air, tau_im), thermocouple_tau_c_out_s=tau_air,
        volumes_m3=tuned, boost_hot_volume_m3=v_hot, measured_volumes_m3=vols,
        measured_boost_hot_volume_m3=0.0 if zero_hot else hot, volumes_tuned=bool(tune_volumes),
        hysteresis_before_pct=before, hysteresis_after_pct=h, source=src,
        info={"criterion": "RMS up/down hysteresis of the UIE eta_v, relative [%]",
              # at an end of the grid the optimum may lie beyond it: not a physical lag
              "tau_at_grid_edge": [t in (TAU_GRID_S[0], TAU_GRID_S[-1]) for t in (tau_air, tau_im)],
              "tau_grid_s": list(TAU_GRID_S), "ridge": RIDGE,
              "hysteresis_before_is_at_tau_s": 0.1})
