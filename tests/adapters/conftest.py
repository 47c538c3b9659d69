"""Fixtures that open the same simulated cell through every adapter back end.

``simulated_cell`` yields a :class:`Cell`: ``open(**overrides)`` gives an opened adapter
at a known operating point; ``inject(fault)`` passes a fault to the simulator behind it
(in process, over the CAN gateway, or over zenoh to the gateway process);
``last_command()`` is what the simulator last received, read on the simulator's side.
"""

from __future__ import annotations

import contextlib
import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from types import SimpleNamespace
from dataclasses import dataclass, field
from typing import Any, Callable

import pytest

from adapters.base import CellAdapter, available_adapters, make_adapter
from simulator import FaultSpec
from tests.adapters.fake_sim import FakeFault

BACKENDS = list(available_adapters())  # every registered back end: the contract is for all
REPO_ROOT = Path(__file__).resolve().parents[2]
INITIAL = dict(speed_rpm=2000.0, p_im_pa=50e3)


class RecordingSimulator:
    """Wraps a simulator and remembers the last command it was given."""

    def __init__(self, sim: Any) -> None:
        self._sim = sim
        self.last_command = None
        self.n_commands = 0

    def command(self, act: Any) -> None:
        self.last_command = act
        self.n_commands += 1
        self._sim.command(act)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._sim, name)


@dataclass
class Cell:
    kind: str
    open: Callable[..., contextlib.AbstractContextManager[CellAdapter]]
    inject: Callable[[Any], None]
    last_command: Callable[[], Any]
    fault: Callable[..., Any] = field(default=FakeFault)


def _sim_cell(engine_sim) -> Cell:
    state: dict[str, Any] = {}

    @contextlib.contextmanager
    def open_(**overrides):
        sim = RecordingSimulator(engine_sim)
        state["sim"] = sim
        cfg = dict(INITIAL, simulator=sim, pace="max")
        cfg.update(overrides)
        cell = make_adapter("sim", **cfg)
        state["cell"] = cell
        with cell:
            yield cell

    return Cell("sim", open_, inject=lambda f: state["sim"].inject(f),
                last_command=lambda: state["sim"].last_command, fault=FaultSpec)


def _can_cell(engine_sim) -> Cell:
    from adapters.can import CanGateway

    state: dict[str, Any] = {}

    @contextlib.contextmanager
    def open_(**overrides):
        channel = f"cellctl-test-{uuid.uuid4().hex}"
        sim = RecordingSimulator(engine_sim)
        sim.reset(**INITIAL)
        state["sim"] = sim
        with CanGateway(sim, interface="virtual", channel=channel) as gw:
            state["gw"] = gw
            cfg = dict(interface="virtual", channel=channel, pace="max", metadata=gw.metadata(), reply_timeout_s=2.0)
            cfg.update(overrides)
            with make_adapter("can", **cfg) as cell:
                yield cell

    return Cell("can", open_, inject=lambda f: state["gw"].inject(f), last_command=lambda: state["sim"].last_command,
                fault=FaultSpec)


def _xcp_cell(engine_sim, transport: str = "udp") -> Cell:
    """The simulated ECU as an XCP slave in this process (loopback UDP or the virtual CAN
    bus), its A2L generated, and the XcpAdapter on pyxcp talking to it."""
    from adapters.sim import simulator_metadata
    from adapters.xcp.adapter import XcpAdapter

    state: dict[str, Any] = {}

    @contextlib.contextmanager
    def open_(**overrides):
        sim = RecordingSimulator(engine_sim)
        sim.reset(**INITIAL)
        state["sim"] = sim
        opts, stop = XcpAdapter.serve_simulator(sim, {"pace": "max", "transport": transport},
                                                simulator_metadata(engine_sim))
        try:
            opts.update(overrides)
            with make_adapter("xcp", **opts) as cell:
                yield cell
        finally:
            stop()

    return Cell("xcp", open_, inject=lambda f: state["sim"].inject(f), last_command=lambda: state["sim"].last_command,
                fault=FaultSpec)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class GatewayProcess:
    endpoint: str
    cell_id: str
    proc: subprocess.Popen


def start_gateway_process(argv: list[str], endpoint: str, cell_id: str, timeout_s: float = 60.0) -> GatewayProcess:
    """Start a gateway subprocess and wait for its 'ready' line (killed by the caller in a finally)."""
    errors = tempfile.TemporaryFile(mode="w+")  # a file, not a pipe: nobody reads it while the gateway runs
    proc = subprocess.Popen([sys.executable, *argv], stdout=subprocess.PIPE, stderr=errors, text=True,
                            cwd=REPO_ROOT)  # so `-m tests.adapters...` resolves wherever pytest was started
    lines: list[str] = []

    def pump():
        for line in proc.stdout:
            lines.append(line)

    threading.Thread(target=pump, daemon=True).start()
    deadline = time.monotonic() + timeout_s
    while not any("ready" in line for line in lines):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            errors.seek(0)
            raise RuntimeError(f"gateway did not start: rc={proc.poll()} {errors.read()[-2000:]}")
        time.sleep(0.05)
    return GatewayProcess(endpoint, cell_id, proc)


def stop_process(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


@pytest.fixture(scope="session")
def zenoh_gateway():
    """One gateway process for the session (tests reset it on open); loopback, a free port."""
    endpoint, cell_id = f"tcp/127.0.0.1:{free_port()}", f"test-{uuid.uuid4().hex[:8]}"
    gw = start_gateway_process(["-m", "cellctl.cli", "sim-gateway", "--listen", endpoint, "--cell-id", cell_id,
                                "--pace", "max", "--seed", "1", "--profile", "ideal"], endpoint, cell_id)
    try:
        yield gw
    finally:
        stop_process(gw.proc)


@pytest.fixture(scope="session")
def zenoh_probe(zenoh_gateway):
    """A session of the test's own that reads the gateway's io/info."""
    from adapters.zenoh_adapter import open_connecting_session

    session = open_connecting_session([zenoh_gateway.endpoint])
    try:
        yield session
    finally:
        session.close()


def _zenoh_cell(gw: GatewayProcess, probe) -> Cell:
    state: dict[str, Any] = {}

    @contextlib.contextmanager
    def open_(**overrides):
        cfg = dict(cell_id=gw.cell_id, connect=[gw.endpoint], pace="max", reset=INITIAL, reply_timeout_s=2.0)
        cfg.update(overrides)
        with make_adapter("zenoh", **cfg) as cell:
            state["cell"] = cell
            yield cell

    def last_command():
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:  # the probe session may still be connecting
            for reply in probe.get(f"cell/{gw.cell_id}/io/info", timeout=1.0):
                cmd = json.loads(reply.ok.payload.to_bytes())["last_command"]
                return None if cmd is None else SimpleNamespace(**cmd)
            time.sleep(0.02)
        raise AssertionError("gateway did not answer io/info")

    return Cell("zenoh", open_, inject=lambda f: state["cell"].inject(f), last_command=last_command,
                fault=FaultSpec)


@pytest.fixture(scope="session")
def engine_sim():
    """One EngineSimulator of the shipped engine for the session (each adapter open resets it)."""
    from simulator import EngineSimulator, load_engine

    return EngineSimulator(load_engine(), seed=1)


@pytest.fixture
def sim_contract_cell(engine_sim) -> Cell:
    return _sim_cell(engine_sim)


@pytest.fixture
def can_contract_cell(engine_sim) -> Cell:
    return _can_cell(engine_sim)


@pytest.fixture
def zenoh_contract_cell(zenoh_gateway, zenoh_probe) -> Cell:
    return _zenoh_cell(zenoh_gateway, zenoh_probe)


FOREIGN_MAPPING = Path(__file__).parent / "data" / "foreign_cell_map.toml"


def _dbc_cell(engine_sim) -> Cell:
    """The simulated engine behind a foreign DBC (tests/adapters/data) on the virtual bus."""
    from adapters.can.mapped import DbcCanAdapter
    from adapters.sim import simulator_metadata

    state: dict[str, Any] = {}

    @contextlib.contextmanager
    def open_(**overrides):
        sim = RecordingSimulator(engine_sim)
        sim.reset(**INITIAL)
        state["sim"] = sim
        opts, stop = DbcCanAdapter.serve_simulator(sim, {"pace": "max", "mapping": str(FOREIGN_MAPPING)},
                                                   simulator_metadata(engine_sim))
        try:
            opts.update(overrides)
            with make_adapter("can-dbc", **opts) as cell:
                yield cell
        finally:
            stop()

    return Cell("can-dbc", open_, inject=lambda f: state["sim"].inject(f),
                last_command=lambda: state["sim"].last_command, fault=FaultSpec)


@pytest.fixture
def can_dbc_contract_cell(engine_sim) -> Cell:
    return _dbc_cell(engine_sim)


@pytest.fixture
def xcp_contract_cell(engine_sim) -> Cell:
    return _xcp_cell(engine_sim, "udp")


@pytest.fixture(params=BACKENDS)
def simulated_cell(request) -> Cell:
    """The contract suite's cell for every registered back end: the fixture named
    ``<kind>_contract_cell`` (``-`` read as ``_``; a third-party back end ships its own, e.g. in a pytest
    plugin); a registered back end without one is skipped and says so."""
    try:
        name = f"{request.param.replace('-', '_')}_contract_cell"
        return request.getfixturevalue(name)
    except pytest.FixtureLookupError:
        pytest.skip(f"back end {request.param!r} provides no {name} fixture")
