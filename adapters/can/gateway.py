"""Simulated-ECU gateway: the simulator behind a CAN bus, speaking ``adapters/cellctl.dbc``.

Clock design: the gateway is lock-stepped to the host's command frames. Each valid
CELLCTL_CMD_ACT applies the demands (with the CELLCTL_CMD_CAM received before it),
advances the simulator by one control period and answers with the measurement
frames, the ground-truth frames and, last, CELL_STATUS echoing the command's counter.
So the simulated cell runs exactly as fast as the host sends commands: at 100 Hz on a
real interface (hardware in the loop, the CanAdapter with ``pace="realtime"``), or as
fast as the bus and the threads allow on the ``virtual`` interface (the CanAdapter
with ``pace="max"`` sends the next command as soon as the status arrives). No
wall clock is involved, so results do not depend on machine load.

Bad command frames (unknown id, wrong length, bad CRC, repeated counter, value
outside the DBC range) are counted and ignored: the simulator keeps its previous
demands and does not advance.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any, Callable, Mapping

import can

from adapters.base import ActuatorCommand
from adapters.can import layout
from adapters.can.adapter import open_bus
from adapters.can.codec import FRAME_ERRORS, CounterCheck, DecodedFrame, FrameCodec
from adapters.service_thread import ServiceThread, warm_up

_STATE_CODE = {v: k for k, v in layout.STATES.items()}


class CanGateway:
    """Serves ``simulator`` on a CAN bus until :meth:`stop`.

    Parameters
    ----------
    simulator : an EngineSimulator (or an object with the same methods), already reset.
    interface, channel, bitrate, bus_kwargs, bus : the bus, as for CanAdapter.
    control_period_s : simulated time advanced per command frame [s].
    truth : also send the SIM_TRUTH_* frames.
    actuators_factory : ActuatorCommand -> the simulator's command object.
    """

    def __init__(self, simulator: Any, interface: str | None = "virtual", channel: Any = None,
                 bitrate: int | None = None, bus_kwargs: Mapping[str, Any] | None = None,
                 bus: can.BusABC | None = None, dbc: str | Path | None = None, control_period_s: float = 0.01,
                 truth: bool = True, actuators_factory: Callable[[ActuatorCommand], Any] | None = None) -> None:
        if actuators_factory is None:
            from adapters.sim import to_actuators as actuators_factory
        self.sim = simulator
        self.codec = FrameCodec(dbc)
        self.control_period_s = float(control_period_s)
        self._to_actuators = actuators_factory
        self._bus_config = (interface, channel, bitrate, bus_kwargs)
        self._given_bus = bus
        self._frames = layout.MEASUREMENT_FRAMES + (layout.TRUTH_FRAMES if truth else ())
        self._lock = threading.Lock()
        self._service = ServiceThread("cellctl-can-gateway")
        self._stop = self._service.stopping
        self._bus: can.BusABC | None = None
        self._tx_counter: dict[str, int] = {}
        self._check = CounterCheck()
        self._cams: tuple[float, float] | None = None
        self.state = "HOLD"
        self.last_command: ActuatorCommand | None = None
        self.counters = {k: 0 for k in ("rx_frames", "tx_frames", "tx_errors", "steps", *FRAME_ERRORS)}
        self.last_error = ""

    # ---- lifecycle -----------------------------------------------------------------------------
    def start(self) -> "CanGateway":
        self._bus = self._given_bus or open_bus(*self._bus_config)
        warm_up(self.sim)
        self._service.start_thread(self._serve)
        return self

    def stop(self) -> None:
        self._service.stop_thread()
        if self._given_bus is None and self._bus is not None:
            self._bus.shutdown()
        self._bus = None

    def __enter__(self) -> "CanGateway":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def inject(self, fault: Any) -> None:
        """Pass a fault to the simulator (between two steps)."""
        with self._lock:
            self.sim.inject(fault)

    def metadata(self) -> dict[str, Any]:
        """The simulator's recording metadata (the host passes it to CanAdapter: CAN does not carry it)."""
        from adapters.sim import simulator_metadata

        with self._lock:
            meta = simulator_metadata(self.sim)
        meta["served_by"] = "can-sim-gateway"
        return meta

    # ---- serving -------------------------------------------------------------------------------
    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._bus.recv(timeout=0.05)
            except (can.CanError, OSError) as exc:  # a flaky bus must not kill the ECU
                self.last_error = str(exc)
                continue
            if msg is not None:
                self.handle(msg)

    def handle(self, msg: can.Message) -> None:
        """Process one received frame (public so tests can feed frames directly)."""
        self.counters["rx_frames"] += 1
        decoded = self.codec.decode(msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                                    msg.is_remote_frame, msg.is_error_frame)
        if not isinstance(decoded, DecodedFrame):
            self.counters[decoded.kind] += 1
            self.last_error = decoded.detail
            return
        if decoded.name not in ("CELLCTL_CMD_ACT", "CELLCTL_CMD_CAM"):
            return  # our own kind of traffic from another gateway: ignore
        if not self._check.accept(decoded.frame_id, decoded.counter):
            self.counters["counter_repeat"] += 1
            return
        v = decoded.values
        if decoded.name == "CELLCTL_CMD_CAM":
            if math.isfinite(v["ivo_deg"]) and math.isfinite(v["evc_deg"]):
                self._cams = (v["ivo_deg"], v["evc_deg"])
            return
        self._step(v, decoded.counter)

    def _step(self, v: Mapping[str, float], counter: int) -> None:
        mode = layout.MODES[int(v["mode"])]
        with self._lock:
            if mode in ("RUN", "SAFE") and all(math.isfinite(v[k]) for k in
                                                ("throttle_deg", "wastegate", "speed_demand_rpm")):
                sensors = self.sim.sensors()
                ivo, evc = self._cams or (sensors["ivo_deg"], sensors["evc_deg"])
                cmd = ActuatorCommand(speed_demand_rpm=v["speed_demand_rpm"], throttle_deg=v["throttle_deg"],
                                      wastegate=v["wastegate"], ivo_deg=ivo, evc_deg=evc)
                self.sim.command(self._to_actuators(cmd))
                self.last_command = cmd
                self.state = mode
            elif mode == "HOLD":
                self.state = "HOLD" if self.last_command is None else self.state
            self.sim.advance(self.control_period_s)
            self.counters["steps"] += 1
            values = dict(self.sim.sensors())
            values.update(self.sim.truth())
            time_ms = round(self.sim.time_s * 1e3)
        for f in self._frames:
            self._send(f.name, values)
        self._send(layout.STATUS_FRAME.name, {"cell_time_ms": time_ms, "cmd_counter_echo": counter,
                                              "state": _STATE_CODE[self.state]})

    def _send(self, name: str, values: Mapping[str, float]) -> None:
        c = self._tx_counter[name] = (self._tx_counter.get(name, -1) + 1) & 0xF
        data = self.codec.encode(name, {k: values.get(k, math.nan) for k in self.codec.signal_names(name)}, c)
        try:
            self._bus.send(can.Message(arbitration_id=self.codec.frame_id(name), data=data, is_extended_id=False),
                           timeout=0.05)
            self.counters["tx_frames"] += 1
        except (can.CanError, OSError) as exc:
            self.counters["tx_errors"] += 1
            self.last_error = str(exc)
