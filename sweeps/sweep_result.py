"""What one analysed sweep produced, and how it is configured: the contract of the analysis.

:class:`AnalysisConfig` (settings of :func:`sweeps.analysis.analyze_sweep`),
:class:`SweepResult` with :class:`SweepQuality` and :class:`InnovationStats`, and
:class:`ReferenceCurve`. The daemon, the reports and the exports consume these;
``to_dict``/``from_dict`` give a lossless JSON round trip (NaN <-> null). Import them
from :mod:`sweeps.analysis`, which re-exports them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

#: estimates of eta_v compared throughout (method.md Sec. 5)
METHODS: tuple[str, ...] = ("observer", "observer_tlc", "observer_uie", "maf", "actual")
#: parts of the sweep: single up-ramp, single down-ramp, dual-ramp average
RAMPS: tuple[str, ...] = ("up", "down", "dra")
#: the three AEKF filters of the chain, in series order
FILTERS: tuple[str, ...] = ("intake_pipe", "boost_volume", "manifold")


# --------------------------------------------------------------------------- JSON helpers
def _jsonable(x: Any) -> Any:
    """numpy / NaN -> plain JSON (NaN and inf become ``None``)."""
    if isinstance(x, np.ndarray):
        return [_jsonable(v) for v in x.tolist()]
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


jsonable = _jsonable  # public name, for callers that emit their own JSON


def _array(x: Any) -> np.ndarray:
    """JSON list (``None`` = NaN) -> float array."""
    return np.array([np.nan if v is None else v for v in x], dtype=float)


def _float(x: Any) -> float:
    return float("nan") if x is None else float(x)


# --------------------------------------------------------------------------- config
@dataclass
class ReferenceCurve:
    """A reference eta_v curve over manifold pressure, usually steady state.

    Attributes
    ----------
    p_im_pa : ndarray
        Manifold pressure of each point [Pa], ascending.
    eta_v : ndarray
        Reference volumetric efficiency at each point [-].
    label : str
        What the reference is ("steady state (simulator)", "steady state (cell)").
    """

    p_im_pa: np.ndarray
    eta_v: np.ndarray
    label: str = "steady state"

    def __post_init__(self) -> None:
        self.p_im_pa = np.asarray(self.p_im_pa, dtype=float)
        self.eta_v = np.asarray(self.eta_v, dtype=float)
        order = np.argsort(self.p_im_pa)
        self.p_im_pa, self.eta_v = self.p_im_pa[order], self.eta_v[order]

    def at(self, p_im_pa: np.ndarray) -> np.ndarray:
        """Reference interpolated linearly onto ``p_im_pa``; NaN outside its range."""
        return np.interp(p_im_pa, self.p_im_pa, self.eta_v, left=np.nan, right=np.nan)

    def coverage_of(self, p_im_pa: np.ndarray) -> float:
        """Share of the points ``p_im_pa`` (a sweep's grid) the reference covers [0..1].

        A reference point without a value (NaN: e.g. a steady state the engine did not
        settle at) leaves out the grid points next to it, as :meth:`at` does; an empty
        grid is covered by nothing (0).
        """
        p = np.asarray(p_im_pa, dtype=float).ravel()
        return float(np.isfinite(self.at(p)).mean()) if p.size else 0.0

    def to_dict(self) -> dict:
        return _jsonable({"p_im_pa": self.p_im_pa, "eta_v": self.eta_v, "label": self.label})

    @classmethod
    def from_dict(cls, d: dict) -> "ReferenceCurve":
        return cls(_array(d["p_im_pa"]), _array(d["eta_v"]), d.get("label", "steady state"))


@dataclass
class AnalysisConfig:
    """Settings of :func:`analyze_sweep`. The defaults work out of the box.

    Geometry fields left ``None`` are taken from the recording's metadata
    (``displacement_m3``, ``volumes_m3``, ``gas_constant_j_kg_k``,
    ``sample_rate_hz``); set them to override.

    Attributes
    ----------
    filter_cutoff_hz : float
        Cut-off of the zero-phase first-order low pass (6.23)-(6.25) applied to every
        channel before observation. ``0`` or ``None`` disables filtering. The default,
        2 Hz, sits far above what a smoothed ramp contains (a 3 s ramp's 0.6 s corners)
        and, being zero-phase, adds no lag; measured with ``cellctl validate`` it gave
        equal or lower single-ramp and DRA errors than 5 Hz on nearly every speed x
        ramp case (README, "Are the defaults well chosen?").
    p_grid_step_pa : float
        Spacing of the common p_im grid for dual-ramp averaging [Pa].
    p_grid_pa : ndarray or None
        Explicit p_im grid [Pa]; overrides ``p_grid_step_pa``.
    min_bin_samples : int
        A ramp's grid point needs at least this many samples in its bin, else NaN.
    dra_local_fit : bool
        Resample each ramp on the grid by a least-squares line through each bin's
        samples, evaluated at the grid point (:func:`sweeps.dra.bin_on_grid`), instead
        of the bin mean. Where eta_v is steep and the samples sit unevenly in a bin (the
        slow smoothed corners at the ramp ends) the mean reads the curve at the
        samples' mean pressure, not at the grid point; the line does not.
    boost_hot_volume_m3 : float or None
        Part of V2 between the compressor outlet and the intercooler [m^3], whose
        charge is at compressor outlet temperature. With ``t_c_out_k`` recorded, the
        boost volume's mass is counted in two zones
        (:func:`sweeps.observers.mass_uie.boost_volume_temperature`); ``None`` takes it
        from the recording's metadata, ``0`` (or no ``t_c_out_k``) is the single-zone
        volume of (5.10).
    reconstruct_temperatures : bool
        Reconstruct gas temperatures from the thermocouples (5.21) before the
        observers. Off: the measured temperatures are used as they are.
    thermocouple_tau_s : tuple of 3 floats
        Thermocouple time constants of ``t1_k``, ``t2_k``, ``t_im_k`` at the
        reference flow [s]; ``tau(mdot) = tau_s * (mdot_ref / mdot) ** exponent``.
    thermocouple_tau_c_out_s : float or None
        The same for the compressor outlet thermocouple ``t_c_out_k`` (two-zone boost
        volume); ``None``: that of ``t2_k``.
    thermocouple_mdot_ref_kg_s, thermocouple_flow_exponent : float
        Reference flow [kg/s] and exponent of that law (Forney & Fralick: ~0.5).
    aekf_q_mass : tuple of 3 floats
        Process variance of the mass state of each filter [kg^2] (4.19); ~0 because
        the mass balance is near exact (Sec. 6.3.1).
    aekf_q_theta : tuple of 3 floats
        Random-walk variance of each outflow parameter per sample (4.19): intake
        pipe theta1 = compressor flow [(kg/s)^2], boost volume theta2 = Cd*A_th
        [m^4], manifold theta3 = eta_v [-]. Tune with :mod:`sweeps.observers.tuning`.
    aekf_r_pa2 : tuple of 3 floats or None
        Pressure measurement variance of p1, p2, p_im [Pa^2]; ``None`` estimates it
        from the recording (white-noise variance of the raw pressure, reduced by the
        pre-filter's variance gain).
    aekf_smoother : bool
        Follow each AEKF by a Rauch-Tung-Striebel smoother (offline analysis: the
        whole record is there). Removes the lag of the random-walk parameter on the
        single ramps; ``False`` gives the causal (online) filter of the thesis.
    reference : ReferenceCurve or None
        Curve to compute errors (8.5)-(8.7) against; ``None``: no errors.
    trim_edges_s : float
        Seconds dropped at each end of the recording before splitting (filter and
        AEKF start-up transients).
    thermal_lag_correction : bool
        Also give ``observer_tlc``: the observer's eta_v with the wall-lag model of
        :mod:`sweeps.thermal_lag`, identified from the sweep's own up/down difference
        (beyond the thesis). When the model is refused, ``observer_tlc`` equals
        ``observer`` and ``quality.thermal_lag["reason"]`` says why.
    """

    filter_cutoff_hz: float | None = 2.0
    p_grid_step_pa: float = 5000.0
    p_grid_pa: np.ndarray | None = None
    min_bin_samples: int = 3
    dra_local_fit: bool = True
    displacement_m3: float | None = None
    volumes_m3: tuple[float, float, float] | None = None
    gas_constant_j_kg_k: float | None = None
    sample_rate_hz: float | None = None
    boost_hot_volume_m3: float | None = None
    reconstruct_temperatures: bool = True
    thermocouple_tau_s: tuple[float, float, float] = (0.1, 0.1, 0.1)
    thermocouple_tau_c_out_s: float | None = None
    thermocouple_mdot_ref_kg_s: float = 0.05
    thermocouple_flow_exponent: float = 0.5
    aekf_q_mass: tuple[float, float, float] = (0.0, 0.0, 0.0)
    aekf_q_theta: tuple[float, float, float] = (1e-8, 1e-10, 1e-6)
    aekf_r_pa2: tuple[float, float, float] | None = None
    aekf_smoother: bool = True
    reference: ReferenceCurve | None = None
    trim_edges_s: float = 1.0
    thermal_lag_correction: bool = True

    def __post_init__(self) -> None:
        from sweeps.errors import SweepDefinitionError

        def bad(name, why):
            raise SweepDefinitionError(f"analysis option {name}={getattr(self, name)!r} {why}")

        def positive(name):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v > 0):
                bad(name, "must be a finite number > 0")

        for name in ("p_grid_step_pa", "displacement_m3", "gas_constant_j_kg_k", "sample_rate_hz",
                     "thermocouple_mdot_ref_kg_s"):
            positive(name)
        if self.filter_cutoff_hz not in (None, 0, 0.0):
            positive("filter_cutoff_hz")
        if not (isinstance(self.min_bin_samples, (int, np.integer)) and self.min_bin_samples >= 1):
            bad("min_bin_samples", "must be an integer >= 1")
        for name in ("boost_hot_volume_m3", "thermocouple_tau_c_out_s"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v >= 0):
                bad(name, "must be a finite number >= 0")
        if not (math.isfinite(self.trim_edges_s) and self.trim_edges_s >= 0):
            bad("trim_edges_s", "must be >= 0")
        for name, lo in (("volumes_m3", 0.0), ("thermocouple_tau_s", None), ("aekf_q_mass", None),
                         ("aekf_q_theta", None), ("aekf_r_pa2", 0.0)):
            v = getattr(self, name)
            if v is None:
                continue
            try:
                vals = [float(x) for x in v]
            except (TypeError, ValueError):
                bad(name, "must be three numbers")
            if len(vals) != 3 or not all(math.isfinite(x) for x in vals):
                bad(name, "must be three finite numbers (intake pipe, boost volume, manifold)")
            if any(x < 0 for x in vals) or (lo is not None and any(x <= lo for x in vals)):
                bad(name, "must be " + ("> 0" if lo is not None else ">= 0"))

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["reference"] = None if self.reference is None else self.reference.to_dict()
        return _jsonable(d)

    @classmethod
    def from_dict(cls, d: dict, strict: bool = False) -> "AnalysisConfig":
        """Inverse of :meth:`to_dict`. ``strict``: an unknown key raises (one line, names it)
        instead of being ignored - use it where a user wrote the options (campaign files)."""
        kw = dict(d)
        if strict:
            unknown = sorted(set(kw) - {f.name for f in fields(cls)})
            if unknown:
                from sweeps.errors import SweepDefinitionError

                raise SweepDefinitionError(f"unknown analysis option {unknown[0]!r} "
                                           f"(known: {', '.join(f.name for f in fields(cls))})")
        if kw.get("reference") is not None:
            kw["reference"] = ReferenceCurve.from_dict(kw["reference"])
        if kw.get("p_grid_pa") is not None:
            kw["p_grid_pa"] = _array(kw["p_grid_pa"])
        for name in ("volumes_m3", "thermocouple_tau_s", "aekf_q_mass", "aekf_q_theta", "aekf_r_pa2"):
            if kw.get(name) is not None:
                kw[name] = tuple(float(v) for v in kw[name])
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in kw.items() if k in known})


# --------------------------------------------------------------------------- result
@dataclass
class InnovationStats:
    """Whiteness check of one AEKF's innovations nu[k] = y[k] - h(x[k|k-1]).

    Computed on the normalised innovation z = nu / sqrt(H P H' + R): a consistent
    filter gives mean ~0, variance ~1 and lag-1 autocorrelation ~0.

    Attributes
    ----------
    mean, variance : float
        Mean and variance of z.
    lag1_autocorr : float
        Lag-1 autocorrelation of z ("whiteness": 0 for white innovations).
    rms_pa : float
        RMS of the raw innovation [Pa].
    """

    mean: float = float("nan")
    variance: float = float("nan")
    lag1_autocorr: float = float("nan")
    rms_pa: float = float("nan")


@dataclass
class SweepQuality:
    """Quality figures of one analysed sweep.

    Attributes
    ----------
    hysteresis_rms_pct, hysteresis_max_pct : float
        RMS and max of |up - down| / dra * 100 of the AEKF observer's eta_v over the
        grid points both ramps cover: what the observer left for DRA to cancel.
    hysteresis_uie_rms_pct, hysteresis_maf_rms_pct : float
        The same RMS for the UIE observer and for the MAF-based estimate.
    dra_coverage_fraction : float
        Fraction of grid points inside [min p_im, max p_im] of the sweep that have a
        dual-ramp average (both ramps covered).
    innovations : dict[str, InnovationStats]
        Per AEKF filter (``FILTERS``).
    n_samples : int
        Samples analysed (after trimming).
    duration_s : float
        Duration analysed [s].
    t_split_s : float
        Time of the maximum of p_im, where up- and down-ramp are split [s].
    p_im_min_pa, p_im_max_pa : float
        Range of filtered manifold pressure over the sweep [Pa].
    thermal_lag : dict
        The wall-lag model identified for the ``observer_tlc`` estimate
        (:class:`sweeps.thermal_lag.ThermalLagFit` as a dict; empty when not run).
    """

    hysteresis_rms_pct: float = float("nan")
    hysteresis_max_pct: float = float("nan")
    hysteresis_uie_rms_pct: float = float("nan")
    hysteresis_maf_rms_pct: float = float("nan")
    dra_coverage_fraction: float = float("nan")
    innovations: dict[str, InnovationStats] = field(default_factory=dict)
    n_samples: int = 0
    duration_s: float = float("nan")
    t_split_s: float = float("nan")
    p_im_min_pa: float = float("nan")
    p_im_max_pa: float = float("nan")
    thermal_lag: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = asdict(self)
        return _jsonable(d)

    @classmethod
    def from_dict(cls, d: dict) -> "SweepQuality":
        kw = {f.name: d.get(f.name) for f in fields(cls) if f.name in d}
        kw["innovations"] = {
            k: InnovationStats(**{n: _float(v) for n, v in s.items()})
            for k, s in (d.get("innovations") or {}).items()
        }
        kw["thermal_lag"] = dict(d.get("thermal_lag") or {})
        for k, v in list(kw.items()):
            if k not in ("innovations", "n_samples", "thermal_lag"):
                kw[k] = _float(v)
        kw["n_samples"] = int(kw.get("n_samples") or 0)
        return cls(**kw)


@dataclass
class SweepResult:
    """Everything one analysed sweep produced.

    Attributes
    ----------
    sweep_id : str or None
        From the recording metadata (daemon recordings), else ``None``.
    speed_rpm, ivo_deg, evc_deg : float
        Operating point of the sweep (mean of the measured channels).
    p_im_pa : ndarray (n_p,)
        The common manifold-pressure grid [Pa] of all curves.
    curves : dict[str, dict[str, ndarray]]
        ``curves[method][ramp]`` = eta_v on ``p_im_pa`` (NaN where not covered);
        method in ``METHODS`` (``actual`` only when the recording has simulator
        truth), ramp in ``RAMPS``.
    coverage : dict[str, ndarray]
        Samples behind each grid point: ``"up"``, ``"down"``; ``"dra"`` is the
        smaller of the two (0: no average there).
    quality : SweepQuality
        Hysteresis, DRA coverage, AEKF innovation statistics.
    errors : dict[str, dict[str, dict[str, float]]]
        ``errors[method][ramp] = {"rmse_pct": .., "mae_pct": ..}`` against
        ``reference`` (8.5)-(8.7); empty when no reference was given.
    reference : ReferenceCurve or None
        The reference, resampled on ``p_im_pa``.
    metadata : dict
        The recording's metadata, as read.
    config : dict
        ``AnalysisConfig.to_dict()`` of the run, geometry as actually used.
    traces : pandas.DataFrame or None
        Time-domain traces (``time_s``, ``p_im_pa``, ``ramp`` (+1 up, -1 down),
        ``eta_v_<method>``) for plots; not part of ``to_dict`` unless asked.
    check_points : list of dict
        Steady-state check points held before the sweep (:mod:`sweeps.check_points`):
        ``p_im_pa``, ``level_pa``, ``eta_v``, ``eta_v_se``, ``steady``, ``hold_s``; empty
        when none were held.
    """

    sweep_id: str | None
    speed_rpm: float
    ivo_deg: float
    evc_deg: float
    p_im_pa: np.ndarray
    curves: dict[str, dict[str, np.ndarray]]
    coverage: dict[str, np.ndarray]
    quality: SweepQuality = field(default_factory=SweepQuality)
    errors: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    reference: ReferenceCurve | None = None
    metadata: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)
    traces: Any = None
    check_points: list = field(default_factory=list)

    @property
    def reference_coverage(self) -> float:
        """Share of the grid ``p_im_pa`` the reference covers [0..1]; NaN without one.

        Errors (8.5)-(8.7) are taken where the reference has a value only, so below 1
        they describe part of the sweep: no scoring calls such a sweep a pass.
        """
        return float("nan") if self.reference is None else self.reference.coverage_of(self.p_im_pa)

    @property
    def methods(self) -> tuple[str, ...]:
        """Methods present in ``curves``, in ``METHODS`` order."""
        return tuple(m for m in METHODS if m in self.curves)

    def eta_v(self, method: str = "observer", ramp: str = "dra") -> np.ndarray:
        """eta_v of one method and ramp on ``p_im_pa``."""
        return self.curves[method][ramp]

    def to_frame(self):
        """Tidy DataFrame: one row per (method, ramp, grid point)."""
        import pandas as pd

        rows = []
        for m, by_ramp in self.curves.items():
            for r, eta in by_ramp.items():
                rows.append(pd.DataFrame({"method": m, "ramp": r, "p_im_pa": self.p_im_pa,
                                          "eta_v": eta, "coverage": self.coverage.get(r)}))
        return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()

    def to_dict(self, include_traces: bool = False) -> dict:
        """JSON-serialisable dict (NaN -> ``None``); ``from_dict`` inverts it."""
        d = {
            "sweep_id": self.sweep_id,
            "speed_rpm": self.speed_rpm,
            "ivo_deg": self.ivo_deg,
            "evc_deg": self.evc_deg,
            "p_im_pa": self.p_im_pa,
            "curves": self.curves,
            "coverage": self.coverage,
            "quality": self.quality.to_dict(),
            "errors": self.errors,
            "reference": None if self.reference is None else self.reference.to_dict(),
            "metadata": self.metadata,
            "config": self.config,
            "check_points": self.check_points,
        }
        if include_traces and self.traces is not None:
            d["traces"] = {c: self.traces[c].to_numpy() for c in self.traces.columns}
        return _jsonable(d)

    @classmethod
    def from_dict(cls, d: dict) -> "SweepResult":
        traces = None
        if d.get("traces"):
            import pandas as pd

            traces = pd.DataFrame({c: _array(v) for c, v in d["traces"].items()})
        return cls(
            sweep_id=d.get("sweep_id"),
            speed_rpm=_float(d.get("speed_rpm")),
            ivo_deg=_float(d.get("ivo_deg")),
            evc_deg=_float(d.get("evc_deg")),
            p_im_pa=_array(d["p_im_pa"]),
            curves={m: {r: _array(v) for r, v in by.items()} for m, by in d["curves"].items()},
            coverage={r: _array(v) for r, v in d["coverage"].items()},
            quality=SweepQuality.from_dict(d.get("quality") or {}),
            errors={m: {r: {k: _float(v) for k, v in e.items()} for r, e in by.items()}
                    for m, by in (d.get("errors") or {}).items()},
            reference=None if d.get("reference") is None else ReferenceCurve.from_dict(d["reference"]),
            metadata=d.get("metadata") or {},
            config=d.get("config") or {},
            traces=traces,
            check_points=list(d.get("check_points") or []),
        )
