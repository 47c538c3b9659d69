"""The online air-path observer: the offline analysis's AEKF chain, causal.

The thesis ran its observer after each sweep and asks, as further work, for it to run
online, so a bad sweep is seen while it runs. :func:`online_eta_v` is that observer on
the samples of a sweep so far: the same inputs as :func:`sweeps.analysis.analyze_sweep`
(the sensor channels of ``CHANNELS_USED``, the compressor-outlet temperature for a
two-zone boost volume, the geometry of the recording metadata), the same steps, each
made causal:

* the low pass (6.23)-(6.25) is one forward pass (no backward pass: it would need the
  future);
* the thermocouple reconstruction (5.21) by backward differences (causal already);
* the AEKF chain (5.14)-(5.19) forward only, without the RTS smoother (which runs
  backwards over the whole record).

Every step is causal, so the estimate at sample k depends on samples 0..k only: running
it again on a longer prefix gives the same values for the old samples. A live sweep
therefore never re-runs it over the record so far: :class:`CausalObserver` carries the
filters' states from one chunk of new samples to the next, so each sample is worked on
once, and gives the values of :func:`online_eta_v` over the whole record. Its eta_v lags
the smoothed offline one a little (the random-walk parameter trails a changing flow);
the offline analysis stays the result of record.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sweeps.analysis import (CHANNELS_USED, _boost_hot_fraction, _gas_temperatures, _measurement_variances,
                             _preprocess)
from sweeps.errors import RecordingError
from sweeps.sweep_result import AnalysisConfig

#: channels the online observer reads; t_c_out_k only for a two-zone boost volume
ONLINE_CHANNELS = (*CHANNELS_USED, "t_c_out_k")


@dataclass(frozen=True)
class ObserverGeometry:
    """What the observer needs to know of the cell (from the recording metadata)."""

    displacement_m3: float
    volumes_m3: tuple[float, float, float]
    gas_constant_j_kg_k: float
    sample_time_s: float
    boost_hot_fraction: float  # share of V2 at compressor-outlet temperature (0: one zone)


def observer_geometry(meta: dict, sample_time_s: float, has_t_c_out: bool,
                      config: AnalysisConfig | None = None) -> ObserverGeometry:
    """The geometry of :func:`sweeps.analysis.analyze_sweep`'s rules: the config, else the
    metadata; RecordingError if the displacement or the volumes are missing or invalid.

    Parameters
    ----------
    meta : recording metadata (``displacement_m3``, ``volumes_m3``, ``gas_constant_j_kg_k``,
        ``boost_hot_volume_m3``), as the sweep runner writes it.
    sample_time_s : the control period [s].
    has_t_c_out : the cell measures the compressor-outlet temperature.
    config : analysis options (defaults: AnalysisConfig()).
    """
    cfg = config or AnalysisConfig()

    def pick(name):
        v = getattr(cfg, name)
        return meta.get(name) if v is None else v

    vd, vols, gas_r = pick("displacement_m3"), pick("volumes_m3"), pick("gas_constant_j_kg_k")
    if vd is None or vols is None:
        raise RecordingError("no displacement_m3 / volumes_m3 in the metadata: the observer cannot run")
    try:
        vols = tuple(float(v) for v in vols)
        vd = float(vd)
    except (TypeError, ValueError):
        raise RecordingError(f"geometry not numbers: displacement_m3={vd!r}, volumes_m3={vols!r}") from None
    if len(vols) != 3 or not all(v > 0 for v in vols) or not vd > 0:
        raise RecordingError(f"recording geometry invalid: displacement_m3={vd!r}, volumes_m3={vols!r}")
    hot = _boost_hot_fraction(cfg, meta, vols[1], has_t_c_out)
    return ObserverGeometry(vd, vols, 287.05 if gas_r is None else float(gas_r), float(sample_time_s), hot)


def measurement_variances(raw: dict[str, np.ndarray], config: AnalysisConfig | None = None,
                          sample_time_s: float = 0.01) -> tuple[float, float, float]:
    """R of the three AEKFs [Pa^2] from a stretch of raw samples, as the offline analysis
    estimates them (configured, else the pressure noise left after the low pass). The
    online observer estimates them once, from the first second, and keeps them."""
    return tuple(_measurement_variances(raw, config or AnalysisConfig(), sample_time_s))


def online_eta_v(raw: dict[str, np.ndarray], geometry: ObserverGeometry, r_pa2: tuple[float, float, float],
                 config: AnalysisConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The causal observer's eta_v at every sample of ``raw`` (module docstring).

    Parameters
    ----------
    raw : the channels of ONLINE_CHANNELS (``t_c_out_k`` only when
        ``geometry.boost_hot_fraction > 0``), equal-length arrays from the sweep's start.
    geometry : ObserverGeometry.
    r_pa2 : measurement variances of the three filters (:func:`measurement_variances`).
    config : analysis options (cut-off, thermocouple and AEKF tuning).

    Returns
    -------
    p_im_pa, eta_v : ndarray
        The causally filtered manifold pressure [Pa] and the manifold AEKF's eta_v [-]
        (theta3 of (5.18)), per sample.
    """
    from sweeps.observers.aekf import P0_THETA, AekfTuning, aekf_chain
    from sweeps.observers.mass_uie import boost_volume_temperature

    cfg = config or AnalysisConfig()
    g = geometry
    sig = _preprocess({k: np.asarray(v, dtype=float) for k, v in raw.items()}, cfg, g.sample_time_s,
                      causal=True)
    t2_mass = boost_volume_temperature(sig["t2_k"], sig.get("t_c_out_k"), g.boost_hot_fraction)
    tuning = tuple(AekfTuning(q_m, q_th, r, p0_theta=p0)
                   for q_m, q_th, r, p0 in zip(cfg.aekf_q_mass, cfg.aekf_q_theta, r_pa2, P0_THETA))
    chain = aekf_chain(sig["mdot_maf_kg_s"], sig["p1_pa"], sig["t1_k"], sig["p2_pa"], sig["t2_k"],
                       sig["p_im_pa"], sig["t_im_k"], sig["speed_rpm"], g.volumes_m3, g.displacement_m3,
                       g.gas_constant_j_kg_k, g.sample_time_s, tuning, smooth=False,
                       t2_mass_k=t2_mass)  # (5.14)-(5.19), forward only
    return sig["p_im_pa"], chain.eta_v


class CausalObserver:
    """:func:`online_eta_v` fed chunk by chunk: each call works on the new samples only.

    The low pass (6.23) goes on from its last output, the thermocouple reconstruction
    (5.21) from the last two filtered samples (its backward difference), the AEKF chain
    (5.14)-(5.19) from the filters' states (:func:`sweeps.observers.aekf.aekf_chain`,
    ``states``). The work per sample does not grow with the record, and the values are
    those of one call of :func:`online_eta_v` over all the chunks so far.

    Parameters
    ----------
    geometry : ObserverGeometry.
    r_pa2 : measurement variances of the three filters (:func:`measurement_variances`).
    config : analysis options (cut-off, thermocouple and AEKF tuning).
    """

    def __init__(self, geometry: ObserverGeometry, r_pa2: tuple[float, float, float],
                 config: AnalysisConfig | None = None):
        from sweeps.filters import lowpass_coefficient
        from sweeps.observers.aekf import P0_THETA, AekfTuning

        self.cfg = config or AnalysisConfig()
        self.geometry = geometry
        self.tuning = tuple(AekfTuning(q_m, q_th, r, p0_theta=p0) for q_m, q_th, r, p0
                            in zip(self.cfg.aekf_q_mass, self.cfg.aekf_q_theta, r_pa2, P0_THETA))
        cutoff = self.cfg.filter_cutoff_hz
        self._a = lowpass_coefficient(geometry.sample_time_s, cutoff) if cutoff else None
        self._tail: dict[str, np.ndarray] | None = None  # last two filtered samples per channel
        self._states = tuple(np.full(5, np.nan) for _ in range(3))  # the three AEKFs
        self.n_samples = 0

    def feed(self, raw_chunk: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """The observer over the next samples of the record.

        Parameters
        ----------
        raw_chunk : the channels of ONLINE_CHANNELS (as :func:`online_eta_v`), equal-length
            arrays of the samples after those of the earlier calls; the first call needs
            at least two (the backward difference of (5.21) at the first sample uses the
            second).

        Returns
        -------
        p_im_pa, eta_v : ndarray
            As :func:`online_eta_v`, for the new samples only.
        """
        from sweeps import filters  # looked up per call: tests count the samples it filters
        from sweeps.observers.aekf import aekf_chain
        from sweeps.observers.mass_uie import boost_volume_temperature

        g = self.geometry
        chunk = {k: np.ascontiguousarray(v, dtype=float) for k, v in raw_chunk.items()}
        n_new = len(chunk["p_im_pa"])
        if n_new == 0:
            return np.empty(0), np.empty(0)
        if self._tail is None and n_new < 2:
            raise ValueError("CausalObserver.feed: the first chunk needs at least two samples")
        if self._a is not None:
            first = self._tail is None
            chunk = {k: filters.first_order_lowpass(v, self._a, None if first else self._tail[k][-1])
                     for k, v in chunk.items()}
        ext = chunk if self._tail is None else {k: np.concatenate((self._tail[k], v)) for k, v in chunk.items()}
        skip = 0 if self._tail is None else 1  # ext[0] only serves the backward difference
        self._tail = {k: v[-2:].copy() for k, v in ext.items()}
        sig = {k: v[skip:] for k, v in _gas_temperatures(dict(ext), self.cfg, g.sample_time_s).items()}
        t2_mass = boost_volume_temperature(sig["t2_k"], sig.get("t_c_out_k"), g.boost_hot_fraction)
        chain = aekf_chain(sig["mdot_maf_kg_s"], sig["p1_pa"], sig["t1_k"], sig["p2_pa"], sig["t2_k"],
                           sig["p_im_pa"], sig["t_im_k"], sig["speed_rpm"], g.volumes_m3, g.displacement_m3,
                           g.gas_constant_j_kg_k, g.sample_time_s, self.tuning, t2_mass_k=t2_mass,
                           states=self._states)  # (5.14)-(5.19), from the last chunk's states
        resumed = self.n_samples > 0  # the chain's first sample is then the last chunk's last one
        self.n_samples += n_new
        return sig["p_im_pa"][int(resumed):], chain.eta_v[int(resumed):]


def agreement_with_offline(live: dict, p_grid_pa, observer_curves: dict) -> dict[str, tuple[float, float]]:
    """How far the live curve of a sweep is from the offline observer's single ramps.

    Parameters
    ----------
    live : the recording's ``live_eta_v`` metadata, ``{"up": {"p_im_pa", "eta_v"}, "down": ...}``.
    p_grid_pa : the offline result's p_im grid [Pa].
    observer_curves : the offline result's ``curves["observer"]`` (``"up"``, ``"down"`` on the grid).

    Returns
    -------
    dict
        ramp -> (RMS, max absolute) of 100 (live - offline) / offline [%], over the grid
        points inside the live curve's range; ramps without two points are left out.
    """
    grid = np.asarray(p_grid_pa, dtype=float)
    out = {}
    for ramp in ("up", "down"):
        pts = (live or {}).get(ramp) or {}
        p, e = np.asarray(pts.get("p_im_pa", []), dtype=float), np.asarray(pts.get("eta_v", []), dtype=float)
        off = np.asarray(observer_curves.get(ramp, np.full(grid.size, np.nan)), dtype=float)
        if p.size < 2:
            continue
        order = np.argsort(p)
        ok = np.isfinite(off) & (grid >= p.min()) & (grid <= p.max())
        if not ok.any():
            continue
        err = 100.0 * (np.interp(grid[ok], p[order], e[order]) - off[ok]) / off[ok]
        out[ramp] = (float(np.sqrt(np.mean(err ** 2))), float(np.max(np.abs(err))))
    return out
