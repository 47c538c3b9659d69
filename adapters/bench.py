"""How fast each adapter runs a control loop on the simulated engine (``cellctl bench adapters``).

Each back end runs the same loop, ``apply -> wait_next -> read``, for ``periods`` control
periods of 10 ms at pace ``max``: in process (sim), through the virtual CAN bus and the
simulated-ECU gateway in this process (can), over loopback zenoh to a
``cellctl sim-gateway`` subprocess (zenoh), and through pyxcp to the simulated XCP ECU
in this process on loopback UDP (xcp-udp) or the virtual CAN bus (xcp-can): the figure
includes the slave's work, which a real ECU does on its own processor. Reported: wall time per period (mean and
99th percentile) and the speed as a multiple of real time.
"""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from adapters.base import ActuatorCommand, AdapterConfigError, CellAdapter, LinkError, make_adapter


@dataclass(frozen=True)
class BenchRow:
    adapter: str
    periods: int
    mean_ms: float
    p99_ms: float
    x_realtime: float
    frame_errors: int


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def _zenoh_cell(engine: str | None, timeout_s: float = 60.0) -> Iterator[CellAdapter]:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    argv = [sys.executable, "-m", "cellctl.cli", "sim-gateway", "--listen", endpoint, "--cell-id", "bench"]
    if engine:
        argv += ["--engine", engine]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        ready = threading.Event()
        threading.Thread(target=lambda: [ready.set() for line in proc.stdout if "ready" in line], daemon=True).start()
        if not ready.wait(timeout_s):
            raise LinkError(f"cellctl sim-gateway did not become ready within {timeout_s:g} s")
        with make_adapter("zenoh", cell_id="bench", connect=[endpoint], reset={"speed_rpm": 3000.0}) as cell:
            yield cell
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()


@contextlib.contextmanager
def _sim_cell(engine: str | None) -> Iterator[CellAdapter]:
    with make_adapter("sim", engine=engine, speed_rpm=3000.0, pace="max") as cell:
        yield cell


@contextlib.contextmanager
def _loopback_cell(kind: str, engine: str | None, **options) -> Iterator[CellAdapter]:
    """A back end with the simulated engine behind its own link in this process
    (:class:`adapters.capabilities.LoopbackSimulation`)."""
    from adapters.base import adapter_class
    from adapters.sim import build_simulator, simulator_metadata

    eng, sim = build_simulator(engine)
    sim.reset(speed_rpm=3000.0)
    served = adapter_class(kind).serve_simulator(sim, {"pace": "max", **options}, simulator_metadata(sim, eng))
    if served is None:
        raise LinkError(f"{kind} with {options} names a real cell; the bench needs a simulated one")
    opts, stop = served
    try:
        with make_adapter(kind, **opts) as cell:
            yield cell
    finally:
        stop()


#: The bench's cells by name: each runs the simulated engine behind one back end's link.
BENCH_CELLS: dict[str, Callable[[str | None], contextlib.AbstractContextManager[CellAdapter]]] = {
    "sim": _sim_cell,
    "can": lambda engine: _loopback_cell("can", engine, interface="virtual", channel=f"cellctl-bench-{uuid.uuid4().hex}"),
    "zenoh": _zenoh_cell,
    "xcp-udp": lambda engine: _loopback_cell("xcp", engine, transport="udp"),
    "xcp-can": lambda engine: _loopback_cell("xcp", engine, transport="can"),
}


def bench_adapter(kind: str, periods: int = 2000, engine: str | None = None) -> BenchRow:
    """Run ``periods`` control periods through adapter ``kind`` and time them."""
    try:
        open_cell = BENCH_CELLS[kind]
    except KeyError:
        raise AdapterConfigError(f"no bench set-up for {kind!r}; choose one of {', '.join(BENCH_CELLS)}") from None
    with open_cell(engine) as cell:
        m = cell.read()
        th0 = m["throttle_deg"]
        laps = np.empty(periods)
        for k in range(periods):
            t0 = time.perf_counter()
            cell.apply(ActuatorCommand(3000.0, th0 + 5.0 * np.sin(k * 0.01), 1.0))
            cell.wait_next()
            cell.read()
            laps[k] = time.perf_counter() - t0
        counters = cell.health().counters
        errors = sum(int(counters.get(k, 0)) for k in ("unknown", "malformed", "checksum", "out_of_range",
                                                       "reply_timeouts", "lost_odts", "daq_gaps"))
        dt = cell.control_period_s
    return BenchRow(kind, periods, 1e3 * laps.mean(), 1e3 * float(np.percentile(laps, 99)),
                    dt / laps.mean(), errors)
