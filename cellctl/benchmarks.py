"""The aggregate benchmark behind the bare ``cellctl bench``: how fast the software is.

Each figure measured here and now, never assumed:

* simulator speed: simulated seconds per wall second of a full dual-ramp sweep with a
  100 Hz Python control loop (the function behind ``cellctl bench sim``);
* analysis throughput: ``analyze_sweep`` on a 1 kHz recording, as a multiple of real
  time, and the filterpy reference ratio (the function behind ``cellctl bench analysis``);
* campaign wall time: a ``cellctl demo``-sized campaign, end to end;
* control-loop timing: period jitter p50/p99 of a 100 Hz loop against the SimAdapter
  paced at real time, over 60 s;
* live-observer work: one run of the online observer late in a long (600 s) sweep;
* zenoh status latency: p50/p99 of a status query between two processes on loopback;
* console latency: p50/p99 from a zenoh put to its arrival in the ``cellctl console``
  page, measured in a headless Chromium (skipped, with the reason, without one).

Each benchmark is a function returning a flat dict of figures; :func:`run_all` runs
them in turn and records a failure as ``{"error": "..."}`` instead of stopping.
"""

from __future__ import annotations

import json
import os
import platform
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

BENCH_CELL = "bench"


def _percentiles(x_s: np.ndarray, scale: float = 1e3) -> dict[str, float]:
    """p50 / p99 / max of a sample of durations, in ms by default."""
    x = np.asarray(x_s, dtype=float) * scale
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)),
            "max": float(np.max(x)), "n": int(x.size)}


def machine() -> dict:
    """What the figures were measured on."""
    info = {"cpus": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform()}
    try:  # other work on the machine shows in every figure, the jitter most: say how busy it was
        info["loadavg_1m"] = os.getloadavg()[0]
    except OSError:  # pragma: no cover
        pass
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    info["cpu"] = line.split(":", 1)[1].strip()
                    break
    except OSError:  # pragma: no cover - not Linux
        info["cpu"] = platform.processor()
    return info


# --------------------------------------------------------------------------- zenoh status latency
def free_port() -> int:
    """A TCP port on loopback that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def serve_status(endpoint: str, cell_id: str = BENCH_CELL, period_s: float = 3600.0) -> None:
    """Serve the daemon's status queryable (:class:`cellctl.status.StatusServer`) on
    ``endpoint`` until stdin closes (the subprocess side). Prints ``ready`` when served.

    The snapshot has the shape and size of a running daemon's status record; it is also
    put (signed) every ``period_s``, as the daemon does.
    """
    from adapters.zenoh_session import open_session
    from cellctl.status import StatusServer

    counter = {"n": 0}

    def snapshot() -> dict:
        counter["n"] += 1
        return {"state": "running", "sweep_id": "s0007", "phase": "sweep", "progress_pct": 42.0,
                "eta_utc": "2026-01-01T03:00:00Z", "counts": {"done": 6, "failed": 0, "pending": 9},
                "last_result": {"sweep_id": "s0006", "rmse_pct": 0.31, "mae_pct": 0.8},
                "change_counter": counter["n"]}

    session = open_session(listen=[endpoint])
    server = None
    try:
        server = StatusServer(session, cell_id, snapshot, lambda cmd, reason: (False, "benchmark cell"),
                              credential="benchmark-only", period_s=period_s).start()
        print("ready", flush=True)
        sys.stdin.read()  # the parent closes stdin (or dies): then we exit
    finally:
        if server is not None:
            server.stop()
        session.close()


def bench_zenoh_status(n_queries: int = 500, timeout_s: float = 20.0) -> dict:
    """Status query latency between two processes on loopback (p50/p99 in ms): the
    daemon's StatusServer in a subprocess, :class:`cellctl.status.CellClient` here."""
    from adapters.zenoh_session import open_session
    from cellctl.status import CellClient

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from cellctl.benchmarks import serve_status; "
         "serve_status(sys.argv[1])", endpoint],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    session = None
    try:
        deadline = time.monotonic() + timeout_s
        line = _readline(proc, deadline)
        if line.strip() != "ready":
            proc.kill()
            raise RuntimeError(f"status server did not start: {line!r} {proc.stderr.read()[-300:]!r}")
        session = open_session(connect=[endpoint])
        client = CellClient(session, BENCH_CELL, timeout_s=1.0, pin=False)
        while client.status() is None:  # the link comes up asynchronously
            if time.monotonic() > deadline:
                raise RuntimeError(f"no reply from the status queryable on {endpoint}")
            time.sleep(0.05)
        for _ in range(20):  # warm-up
            client.status()
        lat = np.empty(n_queries)
        for i in range(n_queries):
            t0 = time.perf_counter()
            if client.status() is None:
                raise RuntimeError(f"status query {i} got no reply")
            lat[i] = time.perf_counter() - t0
        return {"endpoint": endpoint, **{f"latency_ms_{k}": v for k, v in _percentiles(lat).items()}}
    finally:
        if session is not None:
            session.close()
        _stop_server(proc)


def _stop_server(proc: subprocess.Popen) -> None:
    """End a ``serve_status`` subprocess: closing its stdin asks it to stop; else kill."""
    try:
        proc.stdin.close()
        proc.wait(timeout=5)
    except Exception:
        proc.kill()
        proc.wait(timeout=5)


# --------------------------------------------------------------------------- console: event to page
def bench_console_latency(duration_s: float = 6.0, period_s: float = 0.02, warmup_s: float = 1.0) -> dict:
    """zenoh-event-to-page latency of ``cellctl console`` (p50/p99 in ms), measured in the browser.

    A StatusServer in a subprocess puts its signed status every ``period_s``; the console
    (here) verifies each, pushes it over server-sent events to a headless Chromium, and
    the page records ``Date.now()`` at arrival minus the message's signing time (its
    attachment's ``ts``, taken just before the put; same machine, same clock, 1 ms
    resolution). Skipped, with the reason, where no browser can be driven.
    """
    from cellctl.console import ConsoleServer
    from cellctl.console.browser import chromium_page, unavailable

    why = unavailable()
    if why is not None:
        return {"skipped": why}
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from cellctl.benchmarks import serve_status; "
         "serve_status(sys.argv[1], period_s=float(sys.argv[2]))", endpoint, str(period_s)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    web = None
    try:
        if _readline(proc, time.monotonic() + 30).strip() != "ready":
            raise RuntimeError(f"status server did not start: {proc.stderr.read()[-300:]!r}")
        web = ConsoleServer(BENCH_CELL, endpoint, "127.0.0.1:0", pin=False).start()
        if not web.link.wait_connected(20):
            raise RuntimeError(f"console did not reach the cell: {web.link.state['link']}")
        with chromium_page() as page:
            page.goto(web.url)
            page.wait_for_function("window.cellctlLatency.length > 0", timeout=20_000)
            page.wait_for_timeout(warmup_s * 1e3)
            n0 = page.evaluate("window.cellctlLatency.length")
            page.wait_for_timeout(duration_s * 1e3)
            lat_ms = np.asarray(page.evaluate(f"window.cellctlLatency.slice({n0})"), float)
    finally:
        if web is not None:
            web.stop()
        _stop_server(proc)
    if lat_ms.size < 10:
        raise RuntimeError(f"only {lat_ms.size} messages reached the page in {duration_s:g} s")
    return {"rate_hz": 1.0 / period_s, **{f"latency_ms_{k}": v for k, v in _percentiles(lat_ms, 1.0).items()}}


def _readline(proc: subprocess.Popen, deadline: float) -> str:
    import selectors

    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    while time.monotonic() < deadline:
        if sel.select(timeout=0.1):
            return proc.stdout.readline()
        if proc.poll() is not None:
            return ""
    return ""


# --------------------------------------------------------------------------- simulator, analysis
def bench_simulator() -> dict:
    """``cellctl bench sim``'s measurement (:func:`simulator.bench.run_bench`), default engine."""
    from simulator.bench import run_bench

    r = run_bench()
    return {"realtime_factor": r["realtime_factor"], "kernel_realtime_factor": r["kernel_realtime_factor"],
            "us_per_period": r["us_per_period"], "sweep_sim_s": r["sweep_sim_s"],
            "loop_wall_s": r["loop_wall_s"], "warmup_s": r["warmup_s"]}


def bench_analysis() -> dict:
    """``cellctl bench analysis``'s measurement (:func:`cellctl.analysis_bench.bench_analysis`)."""
    from cellctl.analysis_bench import bench_analysis as run

    r = run()
    keep = ("realtime_factor", "analyze_s_median", "duration_s", "n_samples", "n_channels",
            "meets_target", "mdf_read_s", "manifold_numba_us_per_sample")
    out = {k: r[k] for k in keep if k in r}
    out.update({k: v for k, v in r.items() if "filterpy" in k and isinstance(v, (int, float))})
    return out


# --------------------------------------------------------------------------- demo campaign
def bench_demo_campaign() -> dict:
    """Wall time of the ``cellctl demo`` campaign, end to end (daemon, bridge, worker,
    zenoh status, report), in a temporary state directory, with its console silenced."""
    import io
    import tempfile

    from rich.console import Console

    from cellctl.demo import run_demo

    with tempfile.TemporaryDirectory(prefix="cellctl-bench-demo-") as tmp:
        t0 = time.perf_counter()
        outcome = run_demo(state_dir=Path(tmp) / "state", pace="max",
                           console=Console(file=io.StringIO(), width=120))
        wall = time.perf_counter() - t0
        n_sweeps, sim_s = _demo_sweeps(Path(tmp) / "state")
    return {"outcome": outcome, "wall_s": wall, "sweeps": n_sweeps, "simulated_s": sim_s,
            "realtime_factor": sim_s / wall if sim_s else None}


def _demo_sweeps(state_dir: Path) -> tuple[int, float]:
    """Recorded sweeps of the demo and their simulated duration (from the recordings)."""
    from sweeps.recording_io import read_recording

    files = sorted(p for p in state_dir.rglob("*.mf4") if ".failed" not in p.name
                   and ".aborted" not in p.name)
    total = 0.0
    for f in files:
        df, _ = read_recording(f)
        total += float(df["time_s"].iloc[-1] - df["time_s"].iloc[0])
    return len(files), total


# --------------------------------------------------------------------------- control loop
def bench_control_loop(duration_s: float = 60.0, rate_hz: float = 100.0, speed_rpm: float = 3000.0,
                       observer: bool = False) -> dict:
    """Period jitter of the closed-loop controller against the SimAdapter paced at real time.

    The loop is the sweep runner's: ``read -> controller.step -> apply -> wait_next``,
    following a smoothed dual-ramp target (20 s ramps) for ``duration_s``. ``period``
    is the wall time between successive returns of ``wait_next``; jitter is
    ``|period - 1/rate_hz|``; ``compute`` is the wall time of read + step + apply.
    ``observer``: the online observer runs beside the loop as in a sweep
    (:mod:`cellctl.live_observer`: every sample handed over, the chain on its thread);
    its runs and dropped chunks are reported too.
    """
    from adapters.base import ActuatorCommand, make_adapter
    from cellctl.control.airpath import ClosedLoopController, load_gains
    from cellctl.control.limits import LimitConfig
    from cellctl.sweep_range import default_p_max_pa
    from cellctl.sweep_runner import feedforward_for_sweep
    from simulator import load_engine
    from sweeps.schedule import DualRampSweep, boost_target, target_at

    dt = 1.0 / rate_hz
    eng = load_engine(None)
    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=default_p_max_pa(eng, speed_rpm, LimitConfig.for_engine(eng)),
                          t_ramp_s=20.0, speed_rpm=speed_rpm, t_low_s=5.0, t_high_s=5.0,
                          sample_time_s=dt, dp_th_pa=float(eng.control.dp_th_default_pa),
                          p_ambient_pa=float(eng.ambient.p_amb_pa))
    ctrl = ClosedLoopController(load_gains(None), feedforward_for_sweep(eng, sweep))
    n = int(round(duration_s * rate_hz))
    stamps = np.empty(n + 1)
    compute = np.empty(n)
    live = None
    with make_adapter("sim", engine=eng, pace="realtime", control_period_s=dt, speed_rpm=speed_rpm,
                      p_im_pa=sweep.p_min_pa) as cell:
        if observer:
            from cellctl.live_observer import LiveObserver

            live = LiveObserver(sweep, cell.metadata(), dt, lambda doc: None, "bench", 1).start()
        m = cell.read()
        t0 = m.time_s
        cell.wait_next()  # starts the pacer's schedule
        stamps[0] = time.perf_counter()
        for k in range(n):
            c0 = time.perf_counter()
            m = cell.read()
            t_rel = (m.time_s - t0) % _sweep_len(sweep)
            p_tgt = float(target_at(sweep, t_rel))
            p_boost = float(boost_target(p_tgt, sweep.dp_th_pa, sweep.p_ambient_pa))
            th, wg = ctrl.step(p_tgt, p_boost, speed_rpm, m.values, dt)
            cell.apply(ActuatorCommand(speed_demand_rpm=speed_rpm, throttle_deg=th, wastegate=wg))
            if live is not None:
                live.add(m.time_s - t0, m.values)
            compute[k] = time.perf_counter() - c0
            cell.wait_next()
            stamps[k + 1] = time.perf_counter()
        overruns = int(getattr(getattr(cell, "_pacer", None), "overruns", -1))
    extra = {}
    if live is not None:
        live.finish()
        extra = {"observer_runs": live.runs, "observer_dropped_chunks": live.dropped_chunks,
                 "observer_points": live.n_total, "observer_error": live.error}
    period = np.diff(stamps)
    jitter = np.abs(period - dt)
    return {"rate_hz": rate_hz, "duration_s": float(stamps[-1] - stamps[0]), "periods": n,
            **{f"period_ms_{k}": v for k, v in _percentiles(period).items() if k != "n"},
            **{f"jitter_ms_{k}": v for k, v in _percentiles(jitter).items() if k != "n"},
            **{f"compute_ms_{k}": v for k, v in _percentiles(compute).items() if k != "n"},
            "late_periods": int(np.sum(period > 2 * dt)), "pacer_overruns": overruns, **extra}


def bench_observer_runs(sweep_s: tuple[float, ...] = (30.0, 600.0), rate_hz: float = 100.0,
                        runs: int = 20) -> dict:
    """Wall time of one live-observer run after one hand-over of new samples, late in a long sweep.

    A real engine sweeps slowly (300-600 s at 100 Hz): the observer's work per run must
    not grow with the samples so far. Per length in ``sweep_s``, the observer first
    takes that much of a synthetic dual-ramp sweep (the chain's work does not depend on
    the values), then ``runs`` times ``CHUNK_SAMPLES`` new samples and one run each,
    timed on this thread (in a sweep it is the observer's own thread).
    """
    import math

    from cellctl.live_observer import CHUNK_SAMPLES, LiveObserver
    from sweeps.online import ONLINE_CHANNELS
    from sweeps.schedule import DualRampSweep, target_at

    dt = 1.0 / rate_hz
    out = {}
    for length_s in sweep_s:
        n_before = int(round(length_s * rate_hz))
        n = n_before + runs * CHUNK_SAMPLES
        sweep = DualRampSweep(p_min_pa=40e3, p_max_pa=100e3, t_ramp_s=n * dt / 2.2, speed_rpm=2000.0,
                              t_low_s=2.0, t_high_s=2.0)
        obs = LiveObserver(sweep, {"displacement_m3": 2e-3, "volumes_m3": [1e-3, 2e-3, 3e-3]}, dt,
                           lambda doc: None, "bench", 1)
        obs._cols = len(ONLINE_CHANNELS) + 1  # driven on this thread, not started
        obs._reset()
        rng = np.random.default_rng(0)
        rows = []
        for k in range(n):
            p = float(target_at(sweep, k * dt)) + float(rng.normal(0.0, 100.0))
            rows.append((k * dt, 2000.0, 0.03 * p / 1e5, 99e3, 300.0, 98e3, 300.0, p, 300.0, math.nan))
        for lo in range(0, n_before, 1000):  # the sweep so far, observed as it came
            obs._append(rows[lo:min(lo + 1000, n_before)])
            obs._observe()
        walls = []
        for lo in range(n_before, n, CHUNK_SAMPLES):
            obs._append(rows[lo:lo + CHUNK_SAMPLES])
            t0 = time.perf_counter()
            obs._observe()
            walls.append(time.perf_counter() - t0)
        pct = _percentiles(np.array(walls))
        out[f"run_ms_p50_at_{length_s:g}s"], out[f"run_ms_max_at_{length_s:g}s"] = pct["p50"], pct["max"]
        out["observer_error"] = obs.error
    return out


def _sweep_len(sweep) -> float:
    from sweeps.schedule import breakpoints

    return float(breakpoints(sweep).t_sweep)


# --------------------------------------------------------------------------- runner
BENCHMARKS: dict[str, Callable[[], dict]] = {
    "simulator": bench_simulator,
    "analysis": bench_analysis,
    "demo_campaign": bench_demo_campaign,
    "control_loop": bench_control_loop,
    "control_loop_observer": lambda: bench_control_loop(observer=True),
    "observer_runs": bench_observer_runs,
    "zenoh_status": bench_zenoh_status,
    "console_latency": bench_console_latency,
}


def run_all(names: list[str] | None = None,
            on_start: Callable[[str], None] | None = None) -> dict:
    """Run the benchmarks in turn; a failing one is recorded, not fatal."""
    out: dict = {"machine": machine()}
    for name, fn in BENCHMARKS.items():
        if names and name not in names:
            continue
        if on_start:
            on_start(name)
        t0 = time.perf_counter()
        try:
            res = fn()
        except Exception as exc:  # report and go on: one broken area must not hide the others
            res = {"error": f"{type(exc).__name__}: {exc}".replace("\n", " ")[:400]}
        res["bench_wall_s"] = time.perf_counter() - t0
        out[name] = res
    try:
        out["machine"]["loadavg_1m_end"] = os.getloadavg()[0]
    except OSError:  # pragma: no cover
        pass
    return out
