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
it again on a longer prefix gives the same values for the old samples, and a caller can
feed it a growing record and read only the new samples. Its eta_v lags the smoothed
offline one a little (the random-walk parameter trails a changing flow); the offline
analysis stays the result of record.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sweeps.analysis import CHANNELS_USED, _boost_hot_fraction, _measurement_variances, _preprocess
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
