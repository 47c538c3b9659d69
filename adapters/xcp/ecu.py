"""The simulated engine behind an XCP slave: demands from calibration writes, DAQ per step.

Clock, as the CAN gateway's:

* ``pace="max"`` (lock-step): writing ``Cal_cmd_counter`` (the last word of the demand
  block) applies the block, advances the engine one control period and samples the DAQ
  lists of the ``10ms`` event. The engine runs as fast as the master sends demands.
* ``pace="realtime"`` / ``"x<N>"``: the ECU's own timer steps the engine every period;
  demand writes only change the demands.

Bypass timeout: when the master has written no demand block for ``bypass_timeout_s``
of wall time (default 0.2 s, 20 periods at 100 Hz) while bypass was active, the ECU
falls back to its own safe demands (throttle at idle, wastegate open, speed demand to
idle, cams held) and, like a real ECU, goes on running the engine on its own clock in
real time. ``Meas_bypass_active`` says which is in charge; the next demand block
takes over again.
"""

from __future__ import annotations

import math
from functools import partial
import time
from typing import Any, Callable

from adapters.base import ActuatorCommand, SafeState, parse_pace
from adapters.xcp import definitions as d
from adapters.xcp.seedkey import key_for
from adapters.xcp.slave import XcpSlave
from adapters.service_thread import ServiceThread, warm_up

BYPASS_TIMEOUT_S = 0.2


class SimulatedEcu:
    """An XCP slave whose RAM is the simulated engine's measurements and bypass demands.

    Parameters
    ----------
    simulator : an EngineSimulator (or the same methods), already reset.
    max_cto, max_dto : the transport's packet sizes.
    send : sends one packet (a DTO) to the master; set by the server.
    control_period_s : engine time per step [s].
    pace : ``"max"`` | ``"realtime"`` | ``"x<N>"``.
    bypass_timeout_s : master silence [s wall] after which the ECU takes over.
    safe : the ECU's own safe demands (default: the engine's idle values).
    key_secret : protect calibration and DAQ by seed and key (:mod:`adapters.xcp.seedkey`).
    """

    def __init__(self, simulator: Any, max_cto: int, max_dto: int, send: Callable[[bytes], None] | None = None,
                 control_period_s: float = 0.01, pace: str | float = "max",
                 bypass_timeout_s: float = BYPASS_TIMEOUT_S, safe: SafeState | None = None,
                 actuators_factory: Callable[[ActuatorCommand], Any] | None = None,
                 key_secret: bytes | None = None) -> None:
        if actuators_factory is None:
            from adapters.sim import to_actuators as actuators_factory
        from adapters.sim import engine_idle_values

        self.sim = simulator
        self.control_period_s = float(control_period_s)
        self.pace = parse_pace(pace)
        self.bypass_timeout_s = float(bypass_timeout_s)
        self.safe = safe or SafeState(**engine_idle_values(getattr(simulator, "eng", None)))
        self._to_actuators = actuators_factory
        self.send = send or (lambda packet: None)
        self.ram = bytearray(d.RAM_SIZE)
        cal = d.CHARACTERISTICS
        block_start = cal[0].address
        block_size = cal[-1].address + cal[-1].size - block_start
        self._counter_obj = d.BY_NAME["Cal_cmd_counter"]
        self.slave = XcpSlave(d.RAM_BASE, self.ram, [(block_start, block_size)], max_cto, max_dto,
                              ids={0: "cellctl simulated engine ECU (XCP slave)", 1: "cellctl_sim_ecu"},
                              event_name=d.EVENT_NAME, event_cycle_ms=round(1e3 * self.control_period_s),
                              on_write=self._on_write, on_disconnect=self._take_over,
                              key_of=None if key_secret is None else partial(key_for, key_secret))
        self.bypass_active = False
        self.taken_over = False  # the ECU runs the engine on its own clock (master silent or gone)
        self._applied_counter: int | None = None
        self.last_command: ActuatorCommand | None = None
        self.steps = 0
        self._last_demand_wall = time.monotonic()
        self._service = ServiceThread("cellctl-xcp-ecu")
        self._stop = self._service.stopping
        self._hold_demands_from_engine()
        self._publish()

    # ---- lifecycle ------------------------------------------------------------------------------
    def start(self) -> "SimulatedEcu":
        warm_up(self.sim)
        self._service.start_thread(self._clock)
        return self

    def stop(self) -> None:
        self._service.stop_thread()

    def handle(self, cto: bytes) -> bytes | None:
        """One command from the master (the server calls this)."""
        return self.slave.handle(cto)

    def inject(self, fault: Any) -> None:
        with self.slave.lock:
            self.sim.inject(fault)

    # ---- the engine -------------------------------------------------------------------------------
    def _value(self, name: str) -> float:
        obj = d.BY_NAME[name]
        off = obj.address - d.RAM_BASE
        return d.unpack(obj, self.ram[off:off + obj.size])

    def _set(self, name: str, value: float) -> None:
        obj = d.BY_NAME[name]
        off = obj.address - d.RAM_BASE
        self.ram[off:off + obj.size] = d.pack(obj, value)

    def _hold_demands_from_engine(self) -> None:
        """Before any master: the demand RAM holds what the engine's actuators do now."""
        sensors = self.sim.sensors()
        for name in d.DEMAND_NAMES:
            self._set(f"Cal_{name}", sensors.get(name, 0.0))

    def _on_write(self, address: int, size: int) -> None:
        """A DOWNLOAD landed (slave lock held): a write covering the counter applies the block."""
        c = self._counter_obj
        if not (address <= c.address and c.address + c.size <= address + size):
            return
        self._last_demand_wall = time.monotonic()
        counter = int(self._value("Cal_cmd_counter"))
        if counter == self._applied_counter and self.bypass_active:
            return  # a repeated block (the master's retry after a lost answer): applied once
        self._applied_counter = counter
        self.bypass_active, self.taken_over = True, False
        self._apply_demands()
        if math.isinf(self.pace):
            self._step()

    def _apply_demands(self) -> None:
        cmd = ActuatorCommand(*(self._value(f"Cal_{n}") for n in d.DEMAND_NAMES))
        self.sim.command(self._to_actuators(cmd))
        self.last_command = cmd

    def _take_over(self) -> None:
        """Master gone (silent, or DISCONNECT): the ECU's own safe demands."""
        self._set("Cal_speed_demand_rpm", self.safe.idle_speed_rpm)
        self._set("Cal_throttle_deg", self.safe.idle_throttle_deg)
        self._set("Cal_wastegate", 1.0)  # the cams keep their last demand: no cam move while unattended
        self.bypass_active, self.taken_over = False, True
        self._applied_counter = None
        self._apply_demands()

    def _step(self) -> None:
        self.sim.advance(self.control_period_s)
        self.steps += 1
        self._publish()
        for dto in self.slave.sample(0):
            self.send(dto)

    def _publish(self) -> None:
        """The engine's channels into the RAM the DAQ lists sample."""
        values = dict(self.sim.sensors())
        values.update(self.sim.truth())
        for obj in d.MEASUREMENTS:
            off = obj.address - d.RAM_BASE
            if obj.name == "Meas_cmd_counter_echo":
                value = self._value("Cal_cmd_counter")
            elif obj.name == "Meas_ecu_time_s":
                value = float(self.sim.time_s)
            elif obj.name == "Meas_bypass_active":
                value = 1.0 if self.bypass_active else 0.0
            else:
                value = float(values.get(obj.name.removeprefix("Meas_"), math.nan))
            self.ram[off:off + obj.size] = d.pack(obj, value)

    def _clock(self) -> None:
        """Real-time stepping (paced ECUs, and any ECU whose master went silent) and the watchdog."""
        period_wall = self.control_period_s / (self.pace if math.isfinite(self.pace) else 1.0)
        next_tick = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            with self.slave.lock:
                if self.bypass_active and now - self._last_demand_wall > self.bypass_timeout_s:
                    self._take_over()
                free_running = math.isfinite(self.pace) or self.taken_over
                if free_running and now >= next_tick:
                    self._step()
            if now >= next_tick:
                next_tick = max(next_tick + period_wall, now - period_wall)
            time.sleep(max(0.0, min(next_tick - time.monotonic(), 0.01)))


def demand_block() -> tuple[int, int]:
    """(address, size) of the demand block, counter last (for masters of this ECU)."""
    cal = d.CHARACTERISTICS
    return cal[0].address, cal[-1].address + cal[-1].size - cal[0].address

