"""The aggregate benchmark behind the bare ``cellctl bench``: how fast the software is.

Five figures, each measured here and now, never assumed:

* simulator speed: simulated seconds per wall second of a full dual-ramp sweep with a
  100 Hz Python control loop (the function behind ``cellctl bench sim``);
* analysis throughput: ``analyze_sweep`` on a 1 kHz recording, as a multiple of real
  time, and the filterpy reference ratio (the function behind ``cellctl bench analysis``);
* campaign wall time: a ``cellctl demo``-sized campaign, end to end;
* control-loop timing: period jitter p50/p99 of a 100 Hz loop against the SimAdapter
  paced at real time, over 60 s;
* zenoh status latency: p50/p99 of a status query between two processes on loopback.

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

import numpy as np

STATUS_KEY = "cell/bench/status"


def _percentiles(x_s: np.ndarray, scale: float = 1e3) -> dict[str, float]:
    """p50 / p99 / max of a sample of durations, in ms by default."""
    x = np.asarray(x_s, dtype=float) * scale
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)),
            "max": float(np.max(x)), "n": int(x.size)}


def machine() -> dict:
    """What the figures were measured on."""
    info = {"cpus": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform()}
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


def serve_status(endpoint: str, key: str = STATUS_KEY) -> None:
    """Serve a status queryable on ``endpoint`` until stdin closes (subprocess side).

    Prints ``ready`` once the queryable is declared. The payload has the shape and
    size of a daemon status record (state, sweep, progress, counts, last result).
    """
    from adapters.zenoh_session import open_session

    counter = {"n": 0}

    def on_query(query) -> None:
        counter["n"] += 1
        status = {"state": "running", "sweep_id": "s0007", "phase": "ramp_up", "progress_pct": 42.0,
                  "eta_utc": "2026-01-01T03:00:00Z", "counts": {"done": 6, "failed": 0, "pending": 9},
                  "last_result": {"sweep_id": "s0006", "rmse_pct": 0.31, "mae_pct": 0.8},
                  "change_counter": counter["n"]}
        query.reply(query.key_expr, json.dumps(status))

    session = open_session(listen=[endpoint])
    try:
        queryable = session.declare_queryable(key, on_query)
        print("ready", flush=True)
        sys.stdin.read()  # parent closes stdin (or dies) -> we exit
        queryable.undeclare()
    finally:
        session.close()


def bench_zenoh_status(n_queries: int = 500, timeout_s: float = 20.0) -> dict:
    """Status query latency between two processes on loopback (p50/p99 in ms)."""
    from adapters.zenoh_session import open_session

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
            raise RuntimeError(f"status server did not start: {line!r} {proc.stderr.read()[-300:]!r}")
        session = open_session(connect=[endpoint])
        while _query_once(session) is None:  # the link comes up asynchronously
            if time.monotonic() > deadline:
                raise RuntimeError(f"no reply from the status queryable on {endpoint}")
            time.sleep(0.05)
        for _ in range(20):  # warm-up
            _query_once(session)
        lat = np.empty(n_queries)
        for i in range(n_queries):
            t0 = time.perf_counter()
            if _query_once(session) is None:
                raise RuntimeError(f"query {i} got no reply")
            lat[i] = time.perf_counter() - t0
        return {"endpoint": endpoint, **{f"latency_ms_{k}": v for k, v in _percentiles(lat).items()}}
    finally:
        if session is not None:
            session.close()
        try:
            proc.stdin.close()
            proc.wait(timeout=5)
        except Exception:
            proc.kill()
            proc.wait(timeout=5)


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


def _query_once(session, timeout_s: float = 1.0) -> bytes | None:
    for reply in session.get(STATUS_KEY, timeout=timeout_s):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
    return None


# --------------------------------------------------------------------------- runner
BENCHMARKS: dict[str, Callable[[], dict]] = {
    "zenoh_status": bench_zenoh_status,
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
    return out
