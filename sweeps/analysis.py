"""The analysis entry point: one recorded dual-ramp sweep in, eta_v curves out.

``analyze_sweep(recording, config) -> SweepResult`` is what the daemon calls after
every finished sweep (method.md Sec. 7, thesis Fig. 6.1):

1. read and validate the recording (:func:`sweeps.recording_io.read_recording`);
2. zero-phase low-pass filter every channel used (6.23)-(6.25);
3. reconstruct the gas temperatures from the thermocouples (5.21);
4. observe the cylinder flow: offline mass-based UIE (5.7)-(5.13) and the AEKF
   chain (5.14)-(5.19); the MAF flow used as if it were the cylinder flow (8.4); the
   simulator's truth where recorded (8.1);
5. split at the maximum of p_im, dual-ramp average on one p_im grid (Sec. 6.7);
6. quality figures (hysteresis left after the observer, AEKF innovations) and
   errors (8.5)-(8.7) against a reference curve when one is given.

The result and config dataclasses live in :mod:`sweeps.sweep_result` and are
re-exported here (the documented import path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from sweeps.check_points import check_points_from_metadata
from sweeps.errors import RecordingError
from sweeps.sweep_result import (FILTERS, METHODS, RAMPS, AnalysisConfig, InnovationStats, ReferenceCurve,
                                 SweepQuality, SweepResult, _float)

__all__ = ["FILTERS", "METHODS", "RAMPS", "AnalysisConfig", "InnovationStats", "ReferenceCurve",
           "SweepQuality", "SweepResult", "analyze_sweep", "errors_against", "with_reference"]

CHANNELS_USED = ("speed_rpm", "mdot_maf_kg_s", "p1_pa", "t1_k", "p2_pa", "t2_k", "p_im_pa", "t_im_k")


# --------------------------------------------------------------------------- scoring
def errors_against(curves: dict[str, dict[str, np.ndarray]], p_im_pa: np.ndarray,
                   reference: ReferenceCurve) -> dict[str, dict[str, dict[str, float]]]:
    """RMSE (8.6) and MAE (8.7, the maximum) of every curve against a reference [%].

    ``errors[method][ramp] = {"rmse_pct", "mae_pct"}``; the reference is interpolated
    onto ``p_im_pa`` and points outside it (or without data) are left out.
    """
    from sweeps import metrics

    ref = reference.at(np.asarray(p_im_pa, dtype=float))
    return {m: {r: {"rmse_pct": metrics.rmse_pct(v, ref), "mae_pct": metrics.mae_pct(v, ref)}
                for r, v in by_ramp.items()} for m, by_ramp in curves.items()}


def with_reference(result: SweepResult, reference: ReferenceCurve) -> SweepResult:
    """``result`` with ``errors`` and ``reference`` (re)computed against ``reference``.

    For a reference that needs the result's grid first (e.g. the simulator's
    steady-state curve computed at exactly ``result.p_im_pa``).
    """
    on_grid = ReferenceCurve(result.p_im_pa.copy(), reference.at(result.p_im_pa), reference.label)
    return replace(result, errors=errors_against(result.curves, result.p_im_pa, on_grid), reference=on_grid)


# --------------------------------------------------------------------------- steps
def _optional_channel(df, name: str) -> np.ndarray | None:
    """An optional channel as a float array, or None if absent or not finite and > 0
    throughout (a broken optional sensor falls back to what works without it)."""
    from sweeps.recording_io import column_arrays

    if name not in df.columns:
        return None
    v = column_arrays(df, [name])[name]
    return v if np.all(np.isfinite(v)) and np.all(v > 0) else None


def _boost_hot_fraction(config: AnalysisConfig, meta: dict, v2_m3: float, has_t_c_out: bool) -> float:
    """Share of V2 at compressor outlet temperature: config, else metadata, else 0."""
    v = config.boost_hot_volume_m3
    if v is None:
        v = meta.get("boost_hot_volume_m3") or 0.0
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise RecordingError(f"recording metadata boost_hot_volume_m3={v!r} is not a number") from None
    if not (math.isfinite(v) and 0.0 <= v < v2_m3):
        raise RecordingError(f"boost_hot_volume_m3={v!r} must be >= 0 and smaller than V2={v2_m3:g} m^3")
    return v / v2_m3 if has_t_c_out else 0.0


def _geometry(config: AnalysisConfig, meta: dict, t_s: np.ndarray) -> tuple[float, tuple, float, float]:
    """(V_d, (V1, V2, V3), R, Ts) from the config, else the recording metadata, each
    checked for type and plausibility (:func:`sweeps.recording_io.geometry_number`)."""
    from sweeps.recording_io import geometry_number, geometry_volumes

    def pick(name):
        v = getattr(config, name)
        return (meta.get(name), "recording metadata ") if v is None else (v, "")

    (vd, vd_src), (vols, vols_src), (gas_r, r_src), (fs, fs_src) = (
        pick(k) for k in ("displacement_m3", "volumes_m3", "gas_constant_j_kg_k", "sample_rate_hz"))
    for name, v in (("displacement_m3", vd), ("volumes_m3", vols)):
        if v is None:
            raise RecordingError(f"recording metadata has no {name!r}; set it in AnalysisConfig "
                                 f"(cellctl analyze: --{name.replace('_', '-')})")
    vd = geometry_number("displacement_m3", vd, vd_src)
    vols = geometry_volumes(vols, vols_src, displacement_m3=vd)
    gas_r = 287.05 if gas_r is None else geometry_number("gas_constant_j_kg_k", gas_r, r_src)
    # the mean step, not the median: a producer whose clock is quantised finer than the
    # sample period (a simulator's internal step) alternates short and long steps
    ts_data = float((t_s[-1] - t_s[0]) / (t_s.size - 1))
    fs = None if fs in (None, 0) else geometry_number("sample_rate_hz", fs, fs_src)
    ts = 1.0 / fs if fs else ts_data
    if abs(ts - ts_data) > 0.01 * ts:
        raise RecordingError(f"{fs_src}sample_rate_hz={fs!r} does not match the time base (mean step "
                             f"{ts_data:g} s; time_s must be in seconds)")
    return vd, vols, gas_r, ts


def _noise_variance(y: np.ndarray) -> float:
    """White-noise variance of a smooth signal from its first differences (robust MAD).

    var(y[k] - y[k-1]) = 2 sigma^2 for white noise on a signal that changes little
    per sample; the median absolute deviation ignores spikes. Every 8th difference is
    enough for the estimate and keeps it cheap on 1 kHz records.
    """
    d = np.diff(y)[::8]
    mad = float(np.median(np.abs(d - np.median(d))))
    return (1.4826 * mad) ** 2 / 2.0


def _preprocess(raw: dict[str, np.ndarray], cfg: AnalysisConfig, ts: float,
                causal: bool = False) -> dict[str, np.ndarray]:
    """Zero-phase low pass (6.23)-(6.25), then gas temperatures by (5.21) with tau(mdot).

    ``causal``: one forward pass of (6.23) instead (the online observer, which must not
    see the future); (5.21) by backward differences is causal either way.
    """
    from sweeps.filters import first_order_lowpass, lowpass_coefficient, zero_phase_lowpass

    if cfg.filter_cutoff_hz and causal:
        a = lowpass_coefficient(ts, cfg.filter_cutoff_hz)
        sig = {k: first_order_lowpass(np.ascontiguousarray(v, dtype=float), a) for k, v in raw.items()}
    elif cfg.filter_cutoff_hz:
        sig = {k: zero_phase_lowpass(v, ts, cfg.filter_cutoff_hz) for k, v in raw.items()}
    else:
        sig = dict(raw)
    return _gas_temperatures(sig, cfg, ts)


def _gas_temperatures(sig: dict[str, np.ndarray], cfg: AnalysisConfig, ts: float) -> dict[str, np.ndarray]:
    """The filtered signals checked, their temperatures those of the gas by (5.21) with
    tau(mdot) (sample by sample but for the backward difference: the online observer runs
    it chunk by chunk, each chunk behind the last two filtered samples of the one before)."""
    from sweeps.observers.thermocouple import reconstruct_gas_temperature_offline, thermocouple_time_constant

    if np.any(sig["speed_rpm"] <= 0):
        raise RecordingError("channel 'speed_rpm' is not positive throughout: the engine must run")
    for k in ("p1_pa", "p2_pa", "p_im_pa"):
        if np.any(sig[k] <= 0):
            raise RecordingError(f"channel {k!r} must be an absolute pressure > 0 [Pa]")
    # tau(mdot) = tau_ref * (mdot_ref/mdot)^n: the flow factor is the same for all three
    tau_per_s = thermocouple_time_constant(sig["mdot_maf_kg_s"], 1.0, cfg.thermocouple_mdot_ref_kg_s,
                                           cfg.thermocouple_flow_exponent, tau_min_s=0.0)
    taus = dict(zip(("t1_k", "t2_k", "t_im_k"), cfg.thermocouple_tau_s))
    taus["t_c_out_k"] = taus["t2_k"] if cfg.thermocouple_tau_c_out_s is None else cfg.thermocouple_tau_c_out_s
    for k, tau_ref in taus.items():
        if k in sig and cfg.reconstruct_temperatures and tau_ref > 0:
            sig[k] = reconstruct_gas_temperature_offline(sig[k], tau_ref * tau_per_s, ts)
    return sig


def _measurement_variances(raw: dict[str, np.ndarray], cfg: AnalysisConfig, ts: float) -> tuple[float, ...]:
    """R of the three AEKFs [Pa^2]: configured, or the pressure noise left after the filter.

    Raw white-noise variance times the variance gain a/(2-a) of one first-order pass;
    floor 1 Pa^2 for clean (synthetic) data.
    """
    if cfg.aekf_r_pa2 is not None:
        return tuple(float(v) for v in cfg.aekf_r_pa2)
    from sweeps.filters import lowpass_coefficient

    gain = 1.0
    if cfg.filter_cutoff_hz:
        a = lowpass_coefficient(ts, cfg.filter_cutoff_hz)
        gain = a / (2.0 - a)
    return tuple(max(_noise_variance(raw[k]) * gain, 1.0) for k in ("p1_pa", "p2_pa", "p_im_pa"))


@dataclass
class _Observed:
    eta: dict[str, np.ndarray]  # per METHOD, time domain
    chain: object  # AekfChainResult
    r_pa2: tuple[float, ...]


def _observe(sig, raw, arrays, cfg: AnalysisConfig, vd, vols, gas_r, ts, hot_fraction: float) -> _Observed:
    """The four eta_v estimates in the time domain: AEKF, UIE, MAF-based, actual."""
    from sweeps.observers.aekf import P0_THETA, AekfTuning, aekf_chain
    from sweeps.observers.mass_uie import boost_volume_temperature, eta_v_from_cylinder_flow, mass_uie_chain

    maf, n_rpm = sig["mdot_maf_kg_s"], sig["speed_rpm"]
    p1, t1, p2, t2, p_im, t_im = (sig[k] for k in ("p1_pa", "t1_k", "p2_pa", "t2_k", "p_im_pa", "t_im_k"))
    t2_mass = boost_volume_temperature(t2, sig.get("t_c_out_k"), hot_fraction)
    uie = mass_uie_chain(maf, p1, t1, p2, t2_mass, p_im, t_im, vols, gas_r, ts)  # (5.7)-(5.12)
    r_pa2 = _measurement_variances(raw, cfg, ts)
    tuning = tuple(AekfTuning(q_m, q_th, r, p0_theta=p0)
                   for q_m, q_th, r, p0 in zip(cfg.aekf_q_mass, cfg.aekf_q_theta, r_pa2, P0_THETA))
    chain = aekf_chain(maf, p1, t1, p2, t2, p_im, t_im, n_rpm, vols, vd, gas_r, ts, tuning,
                       smooth=cfg.aekf_smoother, t2_mass_k=t2_mass)  # (5.14)-(5.19)
    eta = {
        "observer": chain.eta_v,  # theta3 of (5.18)
        "observer_uie": eta_v_from_cylinder_flow(uie.mdot_cyl_kg_s, p_im, t_im, n_rpm, vd, gas_r),  # (5.13)
        "maf": eta_v_from_cylinder_flow(maf, p_im, t_im, n_rpm, vd, gas_r),  # (8.4)
    }
    if "true_eta_v" in arrays:
        eta["actual"] = arrays["true_eta_v"]
    elif "true_mdot_cyl_kg_s" in arrays:  # (8.1) from the true flow
        eta["actual"] = eta_v_from_cylinder_flow(arrays["true_mdot_cyl_kg_s"], p_im, t_im, n_rpm, vd, gas_r)
    return _Observed(eta, chain, r_pa2)


#: more DRA grid points than this is a mistake (a 1 Pa step, a corrupt p_im), not a map
MAX_GRID_POINTS = 5000


def _grid(p_an: np.ndarray, cfg: AnalysisConfig) -> np.ndarray:
    from sweeps import dra

    if cfg.p_grid_pa is not None:
        return np.asarray(cfg.p_grid_pa, dtype=float)
    n_points = (float(p_an.max()) - float(p_an.min())) / cfg.p_grid_step_pa
    if n_points > MAX_GRID_POINTS:  # a corrupt p_im or a tiny step: no usable grid, only a hang
        raise RecordingError(f"p_im range {p_an.min():.0f}-{p_an.max():.0f} Pa in steps of "
                             f"{cfg.p_grid_step_pa:g} Pa is {n_points:.3g} grid points, more than "
                             f"{MAX_GRID_POINTS}: a larger grid step, or a p_im channel in Pa")
    grid = dra.p_im_grid(float(p_an.min()), float(p_an.max()), cfg.p_grid_step_pa)
    if grid.size < 2:
        raise RecordingError(f"p_im range {p_an.min():.0f}-{p_an.max():.0f} Pa is narrower than "
                             f"two grid steps of {cfg.p_grid_step_pa:g} Pa")
    return grid


def _thermal_lag_curves(p_pa, eta, k_split, ts, grid, cfg: AnalysisConfig):
    """The observer's eta_v referred to settled walls (sweeps.thermal_lag), and the fit.

    ``k_split`` splits the analysed samples into up- (..k) and down-ramp (k..)."""
    from sweeps.thermal_lag import correction_factor, identify_thermal_lag

    is_up = np.zeros(p_pa.size, bool)
    is_up[: k_split + 1] = True
    is_down = ~is_up
    is_down[k_split] = True
    fit = identify_thermal_lag(p_pa, eta, is_up, is_down, ts, grid, min_coverage=cfg.min_bin_samples)
    if not fit.applied:
        return eta.copy(), fit
    return eta / correction_factor(p_pa / 1e5, ts, fit), fit


# --------------------------------------------------------------------------- entry point
#: the plausible range of a volumetric efficiency referred to manifold conditions [-]
ETA_V_PLAUSIBLE = (0.05, 2.0)
#: fewer dual-ramp points than this is no curve to report
MIN_DRA_POINTS = 3


def _check_result(c) -> None:
    """Refuse a result that cannot be right rather than store it: a DRA curve with no
    finite point, or an eta_v far outside what any engine breathes (a MAF in the wrong
    unit, a wrong displacement or volume)."""
    valid = np.isfinite(c.dra)
    if not valid.any():
        raise RecordingError("analysis gave no finite eta_v on the dual-ramp average: the up and "
                             "down ramps share no pressure range with enough samples")
    if int(valid.sum()) < MIN_DRA_POINTS:
        raise RecordingError(f"analysis gave eta_v on only {int(valid.sum())} of {valid.size} p_im grid "
                             f"point(s) (fewer than {MIN_DRA_POINTS}): the up and down ramps hardly "
                             "overlap (a recording that stops before the down ramp or starts after the up ramp?)")
    med = float(np.median(c.dra[valid]))
    lo, hi = ETA_V_PLAUSIBLE
    why = ("check the units of mdot_maf_kg_s and speed_rpm, the displacement and the volumes in the "
           "recording's metadata, and for a frozen sensor")
    if not lo <= med <= hi:
        raise RecordingError(f"analysis gave eta_v {med:.3g} (median of the dual-ramp average), outside "
                             f"the plausible {lo:g} .. {hi:g}: {why}")
    outside = valid & ((c.dra < lo) | (c.dra > hi))
    if outside.any():  # e.g. a MAF offset: the median looks fine, the low-load end is negative
        k = int(np.argmax(np.where(outside, np.abs(c.dra - med), -1.0)))
        raise RecordingError(f"analysis gave eta_v {c.dra[k]:.3g} at p_im = {c.p_im_pa[k] / 1e3:.0f} kPa "
                             f"({int(outside.sum())} of {int(valid.sum())} grid points outside the plausible "
                             f"{lo:g} .. {hi:g}): {why}")


def analyze_sweep(recording, config: AnalysisConfig | None = None) -> SweepResult:
    """Analyse one recorded dual-ramp MAP sweep: filter, observe, split, DRA, score.

    Parameters
    ----------
    recording : pandas.DataFrame or path
        DataFrame with ``attrs["metadata"]`` or an MDF4 file (``sweeps.recording_io``).
    config : AnalysisConfig, optional
        Defaults work out of the box.

    Returns
    -------
    SweepResult

    Raises
    ------
    sweeps.errors.RecordingError
        Unreadable file, missing / non-finite required channel, bad geometry, not a
        dual-ramp sweep.
    """
    import pandas as pd

    from sweeps import dra
    from sweeps.observers.aekf import innovation_statistics
    from sweeps.recording_io import column_arrays, read_recording, validate_recording

    cfg = config or AnalysisConfig()
    df, meta = read_recording(recording, validate=False)
    arrays = validate_recording(df)
    arrays.update(column_arrays(df, [c for c in ("true_eta_v", "true_mdot_cyl_kg_s") if c in df.columns]))
    t = arrays["time_s"]
    vd, vols, gas_r, ts = _geometry(cfg, meta, t)

    raw = {k: arrays[k] for k in CHANNELS_USED}
    t_c_out = _optional_channel(df, "t_c_out_k")
    hot_fraction = _boost_hot_fraction(cfg, meta, vols[1], t_c_out is not None)
    if hot_fraction > 0:
        raw["t_c_out_k"] = t_c_out
    sig = _preprocess(raw, cfg, ts)
    obs = _observe(sig, raw, arrays, cfg, vd, vols, gas_r, ts, hot_fraction)

    # split at max p_im, DRA on one grid (Sec. 6.7); the edges (start-up transients) are left out
    trim = int(round(cfg.trim_edges_s / ts))
    lo, hi = (trim, t.size - trim) if t.size > 4 * trim + 10 else (0, t.size)
    p_an = sig["p_im_pa"][lo:hi]
    k = dra.split_at_peak(p_an)
    if k < 2 or k > p_an.size - 3:
        raise RecordingError("recording is not a dual-ramp sweep: the maximum of p_im is at one end")
    grid = _grid(p_an, cfg)
    curves, dra_curves = {}, {}
    for m in METHODS:
        if m in obs.eta:
            e = obs.eta[m][lo:hi]
            c = dra.dual_ramp_average(p_an[: k + 1], e[: k + 1], p_an[k:], e[k:], grid,
                                      min_coverage=cfg.min_bin_samples, local_fit=cfg.dra_local_fit)
            dra_curves[m] = c
            curves[m] = {"up": c.up, "down": c.down, "dra": c.dra}
    if cfg.thermal_lag_correction:
        tlc, fit = _thermal_lag_curves(sig["p_im_pa"][lo:hi], obs.eta["observer"][lo:hi], k, ts, grid, cfg)
        obs.eta["observer_tlc"] = np.concatenate([obs.eta["observer"][:lo], tlc,
                                                  obs.eta["observer"][hi:]])
        dra_curves["observer_tlc"] = c_tlc = dra.dual_ramp_average(
            p_an[: k + 1], tlc[: k + 1], p_an[k:], tlc[k:], grid,
            min_coverage=cfg.min_bin_samples, local_fit=cfg.dra_local_fit)
        curves["observer_tlc"] = {"up": c_tlc.up, "down": c_tlc.down, "dra": c_tlc.dra}
        curves = {m: curves[m] for m in METHODS if m in curves}
    else:
        fit = None
    c0 = dra_curves["observer"]
    coverage = {"up": c0.coverage_up.astype(float), "down": c0.coverage_down.astype(float),
                "dra": np.minimum(c0.coverage_up, c0.coverage_down).astype(float)}

    _check_result(c0)
    h_rms, h_max = dra.hysteresis_pct(c0)
    innov = {name: InnovationStats(*innovation_statistics(obs.chain.innovation[name][lo:hi],
                                                          obs.chain.innovation_var[name][lo:hi]))
             for name in FILTERS}
    quality = SweepQuality(
        hysteresis_rms_pct=h_rms, hysteresis_max_pct=h_max,
        hysteresis_uie_rms_pct=dra.hysteresis_pct(dra_curves["observer_uie"])[0],
        hysteresis_maf_rms_pct=dra.hysteresis_pct(dra_curves["maf"])[0],
        dra_coverage_fraction=float(c0.valid.mean()), innovations=innov, n_samples=int(hi - lo),
        duration_s=float(t[hi - 1] - t[lo]), t_split_s=float(t[lo + k]),
        p_im_min_pa=float(p_an.min()), p_im_max_pa=float(p_an.max()),
        thermal_lag={} if fit is None else fit.to_dict())

    errors, ref_on_grid = {}, None
    if cfg.reference is not None:  # (8.5)-(8.7)
        ref_on_grid = ReferenceCurve(grid.copy(), cfg.reference.at(grid), cfg.reference.label)
        errors = errors_against(curves, grid, ref_on_grid)

    ramp_flag = np.zeros(t.size)
    ramp_flag[lo: lo + k + 1] = 1.0
    ramp_flag[lo + k + 1: hi] = -1.0
    traces = pd.DataFrame({"time_s": t, "p_im_pa": sig["p_im_pa"], "ramp": ramp_flag,
                           **{f"eta_v_{m}": v for m, v in obs.eta.items()}})
    used = cfg.to_dict()
    used.update(displacement_m3=vd, volumes_m3=list(vols), gas_constant_j_kg_k=gas_r,
                boost_hot_volume_m3=hot_fraction * vols[1],
                sample_rate_hz=1.0 / ts, aekf_r_pa2=list(obs.r_pa2))
    sweep = meta.get("sweep") or {}
    return SweepResult(
        sweep_id=meta.get("sweep_id"),
        speed_rpm=float(np.mean(sig["speed_rpm"])),
        ivo_deg=float(np.mean(arrays["ivo_deg"])) if "ivo_deg" in arrays else _float(sweep.get("ivo_deg")),
        evc_deg=float(np.mean(arrays["evc_deg"])) if "evc_deg" in arrays else _float(sweep.get("evc_deg")),
        p_im_pa=grid, curves=curves, coverage=coverage, quality=quality, errors=errors,
        reference=ref_on_grid, metadata=meta, config=used, traces=traces,
        check_points=check_points_from_metadata(meta.get("check_points") or [], vd, gas_r))
