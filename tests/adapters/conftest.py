"""Fixtures that open the same simulated cell through every adapter back end.

``simulated_cell`` yields a :class:`Cell`: ``open(**overrides)`` gives an opened adapter
at a known operating point; ``inject(fault)`` passes a fault to the simulator behind it
(in process, over the CAN gateway, or over zenoh to the gateway process);
``last_command()`` is what the simulator last received, read on the simulator's side.
"""

from __future__ import annotations

import contextlib
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable

import pytest

from adapters.base import CellAdapter, make_adapter
from tests.adapters.fake_sim import FakeFault, FakeSimulator

BACKENDS = ["sim", "can"]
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


def _sim_cell() -> Cell:
    state: dict[str, Any] = {}

    @contextlib.contextmanager
    def open_(**overrides):
        sim = RecordingSimulator(FakeSimulator(seed=1))
        state["sim"] = sim
        cfg = dict(INITIAL, simulator=sim, actuators_factory=lambda c: c, pace="max")
        cfg.update(overrides)
        cell = make_adapter("sim", **cfg)
        state["cell"] = cell
        with cell:
            yield cell

    return Cell("sim", open_, inject=lambda f: state["sim"].inject(f),
                last_command=lambda: state["sim"].last_command)


def _can_cell() -> Cell:
    from adapters.can import CanGateway

    state: dict[str, Any] = {}

    @contextlib.contextmanager
    def open_(**overrides):
        channel = f"cellctl-test-{uuid.uuid4().hex}"
        sim = RecordingSimulator(FakeSimulator(seed=1))
        sim.reset(**INITIAL)
        state["sim"] = sim
        with CanGateway(sim, interface="virtual", channel=channel, actuators_factory=lambda c: c) as gw:
            state["gw"] = gw
            cfg = dict(interface="virtual", channel=channel, pace="max", metadata=gw.metadata(), reply_timeout_s=2.0)
            cfg.update(overrides)
            with make_adapter("can", **cfg) as cell:
                yield cell

    return Cell("can", open_, inject=lambda f: state["gw"].inject(f), last_command=lambda: state["sim"].last_command)


_FACTORIES = {"sim": _sim_cell, "can": _can_cell}


@pytest.fixture(params=BACKENDS)
def simulated_cell(request) -> Cell:
    return _FACTORIES[request.param]()
