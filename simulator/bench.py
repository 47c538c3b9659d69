"""Speed of the simulator in the way control loops use it (``cellctl bench sim``).

A full smoothed dual-ramp sweep (p_im 0.3 -> 2.0 bar -> 0.3 bar, 10 s holds) at one
speed, driven by :class:`simulator.drive.FeedForwardDriver` from a 100 Hz Python loop
that calls command / advance / sensors / truth each period, exactly as an adapter
would. Reported after the numba warm-up (compilation, or loading the cache), which is
reported separately, as is the bare kernel (one advance call for the whole sweep).
Each figure also in CPU time of this process (``*_cpu``): on a shared machine the
wall-clock figure includes waiting for the CPU, the CPU figure does not.
"""

from __future__ import annotations

import time


def run_bench(engine_path=None, speed_rpm: float = 3000.0, t_ramp_s: float = 30.0,
              p_min_pa: float = 0.3e5, p_max_pa: float = 2.0e5, profile: str = "cell") -> dict:
    """Measure and return the figures (dict, JSON-serialisable); ``profile``: realism."""
    t0 = time.perf_counter()
    from simulator import EngineSimulator, load_engine
    from simulator.drive import dual_ramp_driver

    eng = load_engine(engine_path, profile=profile)
    sim = EngineSimulator(eng, seed=0)
    sim.advance(0.01)
    sim.sensors()
    sim.truth()
    t1 = time.perf_counter()
    drv, duration = dual_ramp_driver(eng, speed_rpm, p_min_pa, p_max_pa, t_ramp_s)
    sim.reset(speed_rpm=speed_rpm, p_im_pa=p_min_pa)
    t2, c2 = time.perf_counter(), time.process_time()
    period = 0.01
    n = int(round(duration / period))
    for _ in range(n):
        s = sim.sensors()
        sim.command(drv(sim.time_s, s))
        sim.advance(period)
        sim.truth()
    t3, c3 = time.perf_counter(), time.process_time()
    sim.reset(speed_rpm=speed_rpm, p_im_pa=p_min_pa)
    t4, c4 = time.perf_counter(), time.process_time()
    sim.advance(duration)
    t5, c5 = time.perf_counter(), time.process_time()
    loop = t3 - t2
    return {
        "engine": eng.name,
        "profile": eng.profile,
        "speed_rpm": speed_rpm,
        "t_ramp_s": t_ramp_s,
        "warmup_s": t1 - t0,
        "setup_s": t2 - t1,
        "sweep_sim_s": duration,
        "loop_wall_s": loop,
        "realtime_factor": duration / loop,
        "realtime_factor_cpu": duration / max(c3 - c2, 1e-9),
        "kernel_realtime_factor": duration / (t5 - t4),
        "kernel_realtime_factor_cpu": duration / max(c5 - c4, 1e-9),
        "us_per_period": loop / n * 1e6,
        "internal_step_s": sim.dt_internal_s,
    }
