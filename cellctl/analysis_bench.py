"""Benchmark of the analysis step (``cellctl bench analysis``), as a plain function.

:func:`bench_analysis` returns a flat dict of measured figures, so the aggregate
``cellctl bench`` can call it too. The recording is a 1 kHz dual-ramp sweep with two
120 s ramps and 10 s holds (~270k samples): from the simulated engine when its
drive helper is available (simulated once, then cached as MDF4 under
``~/.cache/cellctl``), otherwise from the observers' lumped model
(:mod:`sweeps.observers.lumped_model`, with sensor noise and thermocouple lag); the
``recording_source`` figure says which. Analysis cost does not depend on where the
numbers came from, only on their count.

The reference is the manifold AEKF (5.18)-(5.19) written the plain way, with
filterpy's ``ExtendedKalmanFilter`` and numpy matrices per sample, on the same data.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

# what a cell records for analysis, plus the truth needed for "actual" (~15 channels)
SENSOR_CHANNELS = ("speed_rpm", "mdot_maf_kg_s", "p_amb_pa", "t_amb_k", "p1_pa", "t1_k", "p2_pa", "t2_k",
                   "t_c_out_k", "p_im_pa", "t_im_k", "ivo_deg", "evc_deg", "throttle_deg", "wastegate", "p_im_target_pa",
                   "true_eta_v")


def _lumped_recording(ramp_s: float, hold_s: float, sample_rate_hz: float):
    from sweeps.observers.lumped_model import lumped_sweep_recording

    noise = {"p_im_pa": 350.0, "p2_pa": 350.0, "p1_pa": 12.5, "mdot_maf_kg_s": 1e-4, "t_im_k": 0.1,
             "t1_k": 0.1, "t2_k": 0.1, "speed_rpm": 1.0}
    return lumped_sweep_recording(t_ramp_s=ramp_s, t_low_s=hold_s, t_high_s=hold_s, sample_rate_hz=sample_rate_hz,
                                  t_corner_s=0.2 * ramp_s / 2, thermocouple_tau_s=(0.1, 0.1, 0.1), noise=noise)


def _simulated_recording(ramp_s: float, hold_s: float, sample_rate_hz: float, say: Callable[[str], None]):
    """A simulator sweep (3000 rpm, 30-200 kPa, smoothing 0.2), cached on disk as MDF4.

    Simulating 270 s at 1 kHz takes ~30 s; the file is reused while the engine file,
    the simulator's source, its recording metadata and the sweep are the same.
    """
    import hashlib
    import json
    import os

    from simulator import EngineSimulator, load_engine, run_schedule
    from simulator.drive import dual_ramp_driver
    from sweeps.recording_io import read_recording

    eng = load_engine()
    import simulator

    # the simulator's version string does not change with its code during development
    source = hashlib.sha256(b"".join(f.read_bytes() for f in sorted(Path(simulator.__file__).parent.glob("*.py"))))
    key = json.dumps([eng.sha256, ramp_s, hold_s, sample_rate_hz, SENSOR_CHANNELS, EngineSimulator(eng).metadata(),
                      source.hexdigest()], sort_keys=True, default=str)
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "cellctl"
    path = cache / f"bench_analysis_{hashlib.sha256(key.encode()).hexdigest()[:16]}.mf4"
    if path.is_file():
        try:
            return read_recording(path)[0], f"simulator (cached {path})"
        except Exception:  # a stale or damaged cache file: simulate again
            pass
    drv, duration = dual_ramp_driver(eng, 3000.0, 30e3, 200e3, ramp_s, t_low_s=hold_s, t_high_s=hold_s,
                                     smoothing=0.2)
    sim = EngineSimulator(eng, seed=0)
    sim.reset(speed_rpm=3000.0, p_im_pa=30e3)
    df = run_schedule(sim, duration, drv, sample_rate_hz=sample_rate_hz,
                      progress=lambda f: say(f"bench analysis: simulating the sweep once ({100 * f:.0f} %) ..."))
    keep = ["time_s", *[c for c in df.columns if c in SENSOR_CHANNELS]]
    out = df[keep].copy()
    out.attrs = df.attrs
    try:
        from cellctl.recorder import write_recording

        write_recording(out, path)
        for old in cache.glob("bench_analysis_*.mf4"):  # 37 MB each: keep only the current one
            if old != path:
                old.unlink(missing_ok=True)
    except OSError:
        pass  # no cache directory: fine, next run simulates again
    return out, "simulator"


def bench_recording(ramp_s: float = 120.0, hold_s: float = 10.0, sample_rate_hz: float = 1000.0,
                    source: str = "simulator", say: Callable[[str], None] | None = None):
    """The benchmark sweep as a recording DataFrame, and a label saying where it came from.

    ``source="simulator"`` (falls back to the lumped model if the simulator cannot run)
    or ``"lumped"``.
    """
    say = say or (lambda s: None)
    if source == "simulator":
        try:
            return _simulated_recording(ramp_s, hold_s, sample_rate_hz, say)
        except ImportError:
            pass
    df = _lumped_recording(ramp_s, hold_s, sample_rate_hz)
    keep = ["time_s", *[c for c in SENSOR_CHANNELS if c in df.columns]]
    out = df[keep].copy()
    out.attrs = df.attrs
    return out, "lumped model (noise, thermocouple lag)"


def filterpy_manifold(mdot_th, p3, t3, speed_rpm, v3, v_d, gas_r, ts, q_m, q_theta, r, p0_theta):
    """Manifold AEKF (5.18)-(5.19) written plainly with filterpy: the reference implementation."""
    from filterpy.kalman import ExtendedKalmanFilter

    n = p3.shape[0]
    ekf = ExtendedKalmanFilter(dim_x=2, dim_z=1)
    m0 = p3[0] * v3 / (gas_r * t3[0])
    c0 = v_d * speed_rpm[0] / (120.0 * v3)
    ekf.x = np.array([[m0], [mdot_th[0] / (m0 * c0)]])
    ekf.P = np.diag([0.0, p0_theta])
    ekf.Q = np.diag([q_m, q_theta])
    ekf.R = np.array([[r]])
    eta = np.empty(n)
    eta[0] = ekf.x[1, 0]
    for k in range(1, n):
        m, th = ekf.x[0, 0], ekf.x[1, 0]
        c = v_d * speed_rpm[k - 1] / (120.0 * v3)
        ekf.F = np.array([[1.0 - ts * th * c, -ts * m * c], [0.0, 1.0]])
        ekf.predict()  # P = F P F' + Q (and x = F x, replaced below by the nonlinear f)
        ekf.x = np.array([[m + ts * (mdot_th[k - 1] - th * m * c)], [th]])
        h0 = gas_r * t3[k] / v3
        ekf.update(np.array([[p3[k]]]), lambda x, h0=h0: np.array([[h0, 0.0]]),
                   lambda x, h0=h0: np.array([[h0 * x[0, 0]]]))
        eta[k] = ekf.x[1, 0]
    return eta


def bench_analysis(repeats: int = 5, ramp_s: float = 120.0, hold_s: float = 10.0,
                   filterpy_samples: int = 20000, on_progress: Callable[[str], None] | None = None,
                   source: str = "simulator") -> dict:
    """Measure analyze_sweep on the benchmark sweep; returns a flat dict of figures."""
    from sweeps.analysis import AnalysisConfig, analyze_sweep
    from sweeps.filters import zero_phase_lowpass
    from sweeps.observers.aekf import AekfTuning, aekf_chain, aekf_manifold
    from sweeps.observers.mass_uie import mass_uie_chain
    from sweeps.recording_io import read_recording

    say = on_progress or (lambda s: None)
    say("bench analysis: building the recording ...")
    df, source = bench_recording(ramp_s, hold_s, source=source, say=say)
    meta = df.attrs["metadata"]
    duration = float(df["time_s"].iloc[-1] - df["time_s"].iloc[0] + 1.0 / meta["sample_rate_hz"])
    cfg = AnalysisConfig()
    say("bench analysis: warm-up (numba compile / cache load) ...")
    result = analyze_sweep(df, cfg)
    times, cpu = [], []
    load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    for i in range(repeats):
        say(f"bench analysis: timed run {i + 1}/{repeats} ...")
        t0, c0 = time.perf_counter(), time.process_time()
        result = analyze_sweep(df, cfg)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    med = statistics.median(times)
    cpu_med = statistics.median(cpu)

    say("bench analysis: MDF4 read ...")
    from cellctl.recorder import write_recording

    with tempfile.TemporaryDirectory() as tmp:
        path = write_recording(df, Path(tmp) / "bench.mf4")
        read_recording(path)
        t0 = time.perf_counter()
        read_recording(path)
        mdf_read = time.perf_counter() - t0

    # stage timings, calling the same functions analyze_sweep calls
    say("bench analysis: stages ...")
    ts = 1.0 / meta["sample_rate_hz"]
    vols, vd, gas_r = meta["volumes_m3"], meta["displacement_m3"], meta["gas_constant_j_kg_k"]
    names = ("speed_rpm", "mdot_maf_kg_s", "p1_pa", "t1_k", "p2_pa", "t2_k", "p_im_pa", "t_im_k")
    if result.config.get("boost_hot_volume_m3"):
        names += ("t_c_out_k",)  # the two-zone boost volume filters it too
    stages: dict[str, float] = {}
    t0 = time.perf_counter()
    sig = {k: zero_phase_lowpass(df[k].to_numpy(dtype=float), ts, cfg.filter_cutoff_hz) for k in names}
    stages[f"zero-phase filter, {len(names)} channels"] = time.perf_counter() - t0
    args = (sig["mdot_maf_kg_s"], sig["p1_pa"], sig["t1_k"], sig["p2_pa"], sig["t2_k"], sig["p_im_pa"], sig["t_im_k"])
    t0 = time.perf_counter()
    mass_uie_chain(*args, vols, gas_r, ts)
    stages["mass UIE chain"] = time.perf_counter() - t0
    r_used = result.config["aekf_r_pa2"]
    tuning = tuple(AekfTuning(qm, qt, r) for qm, qt, r in zip(cfg.aekf_q_mass, cfg.aekf_q_theta, r_used))
    t0 = time.perf_counter()
    chain = aekf_chain(*args, sig["speed_rpm"], vols, vd, gas_r, ts, tuning, smooth=cfg.aekf_smoother)
    stages["AEKF chain, 3 filters + RTS"] = time.perf_counter() - t0

    say(f"bench analysis: filterpy reference on {filterpy_samples} samples ...")
    n_fp = min(filterpy_samples, len(df))
    sl = slice(0, n_fp)
    man_args = (np.ascontiguousarray(chain.mdot_th_kg_s[sl]), np.ascontiguousarray(sig["p_im_pa"][sl]),
                np.ascontiguousarray(sig["t_im_k"][sl]), np.ascontiguousarray(sig["speed_rpm"][sl]),
                float(vols[2]), float(vd), float(gas_r), ts, tuning[2].q_m, tuning[2].q_theta, tuning[2].r,
                tuning[2].p0_theta)
    aekf_manifold(*man_args)
    full = (chain.mdot_th_kg_s, sig["p_im_pa"], sig["t_im_k"], sig["speed_rpm"]) + man_args[4:]
    t0 = time.perf_counter()
    aekf_manifold(*full)
    numba_us = (time.perf_counter() - t0) / len(df) * 1e6
    eta_nb = aekf_manifold(*man_args)[1]
    t0 = time.perf_counter()
    try:
        eta_fp = filterpy_manifold(*man_args)
        fp_us = (time.perf_counter() - t0) / n_fp * 1e6
        fp_diff = float(np.max(np.abs(eta_nb - eta_fp)))
    except ImportError:  # filterpy is a dev dependency: without it, no reference ratio
        fp_us = fp_diff = float("nan")
    return {
        "recording_source": source,
        "n_samples": int(len(df)),
        "n_channels": int(len(df.columns) - 1),
        "sample_rate_hz": float(meta["sample_rate_hz"]),
        "duration_s": duration,
        "repeats": int(repeats),
        "analyze_s_median": med,
        "analyze_s_min": min(times),
        "analyze_s_max": max(times),
        "realtime_factor": duration / med,
        "meets_target": bool(duration / med >= 1000.0),
        "analyze_cpu_s_median": cpu_med,
        "realtime_factor_cpu": duration / cpu_med,
        "load_average_1min": load_before,
        "cpu_count": os.cpu_count(),
        "mdf_read_s": mdf_read,
        "stages_s": stages,
        "manifold_numba_us_per_sample": numba_us,
        "manifold_filterpy_us_per_sample": fp_us,
        "filterpy_samples": int(n_fp),
        "filterpy_ratio": fp_us / numba_us,
        "filterpy_max_abs_diff": fp_diff,
    }
