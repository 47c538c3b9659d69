"""A cell on CAN with its own DBC and a mapping file (:mod:`adapters.can.mapping`).

``DbcCanAdapter`` (kind ``can-dbc``) is the host side; ``DbcCanGateway`` puts the
simulated engine behind the same DBC and mapping, as an ECU laid out like the cell's.

Timing, as the CAN adapter's:

* ``"realtime"`` / ``"x<N>"`` (a real cell): a sender thread sends the command messages
  every period (counters and CRCs filled in); measurements are whatever the cell sends,
  each channel stale after ``stale_timeout_s``;
* ``"max"`` (lock-step, the simulated gateway): ``wait_next()`` sends the command
  messages once; the gateway steps its engine when the last one arrives and answers
  with one frame of every measurement message, which the adapter waits for. On open
  it asks for the first measurement with a remote frame (no step).

A frame with an unknown id, too short, a bad CRC or a repeated counter is counted and
dropped. No measurement frame for ``stale_timeout_s`` marks the link lost; the next
``wait_next()`` raises LinkError (the sweep fails in that period) and tries the bus
again on the period after.
"""

from __future__ import annotations

import math
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Mapping

import can

from adapters.base import ActuatorCommand, AdapterConfigError, CellAdapter, Health, LinkError, SafeState
from adapters.can.adapter import open_bus
from adapters.can.mapping import CanMapping, load_mapping
from adapters.pacing import Pacer
from sweeps import schema
from adapters.service_thread import ServiceThread, warm_up

ERRORS = ("unknown", "malformed", "checksum", "counter_repeat")


class _Listener(can.Listener):
    def __init__(self, receive) -> None:
        self.receive = receive

    def on_message_received(self, msg: can.Message) -> None:
        self.receive(msg)


def command_frames(mapping: CanMapping, values: Mapping[str, float], counters: dict) -> list[can.Message]:
    """The command messages for schema demands ``values`` (physical DBC values by the maps)."""
    out = []
    for message, mux in mapping.frames(mapping.commands):
        signals = {m.signal: m.to_dbc(values[m.channel]) for m in mapping.commands
                   if m.message == message and m.mux == mux and values.get(m.channel) is not None}
        key = (message, mux)
        counters[key] = counters.get(key, -1) + 1
        msg = mapping.db.get_message_by_name(message)
        out.append(can.Message(arbitration_id=msg.frame_id, is_extended_id=msg.is_extended_frame,
                               data=mapping.encode(message, mux, signals, counters[key])))
    return out


class DbcCanAdapter(CellAdapter):
    """The cell behind a CAN bus, laid out by the cell's own DBC and a mapping file.

    Parameters
    ----------
    mapping : the mapping file (TOML).
    dbc : the DBC (default: the mapping file's ``dbc``).
    interface, channel, bitrate, bus_kwargs : python-can bus configuration.
    pace : ``"realtime"`` (default) | ``"x<N>"`` | ``"max"`` (lock-step, simulated gateway).
    control_period_s, stale_timeout_s, reply_timeout_s, open_timeout_s : timing [s].
    metadata : recording metadata of the engine (CAN does not carry it).
    """

    kind = "can-dbc"

    def __init__(self, mapping: str | Path | None = None, dbc: str | Path | None = None,
                 interface: str | None = None, channel: Any = None, bitrate: int | None = None,
                 bus_kwargs: Mapping[str, Any] | None = None, pace: str | float = "realtime",
                 control_period_s: float = 0.01, stale_timeout_s: float = 0.1, reply_timeout_s: float = 1.0,
                 open_timeout_s: float = 2.0, metadata: Mapping[str, Any] | None = None,
                 freeze_timeout_s: float | None = 0.5, safe: SafeState | None = None) -> None:
        super().__init__(control_period_s=control_period_s, freeze_timeout_s=freeze_timeout_s, safe=safe)
        if mapping is None:
            raise AdapterConfigError("can-dbc adapter needs a mapping file: --adapter-opt mapping=cell_map.toml")
        self.mapping = load_mapping(mapping, dbc)
        self._bus_config = (interface, channel, bitrate, bus_kwargs)
        self._pacer = Pacer(pace, self.control_period_s)
        self.lockstep = self._pacer.is_max
        self.stale_timeout_s = float(stale_timeout_s)
        self.reply_timeout_s = float(reply_timeout_s)
        self.open_timeout_s = float(open_timeout_s)
        self._user_meta = dict(metadata or {})
        self._cond = threading.Condition()
        self._bus = None
        self._expected = set(self.mapping.frames(self.mapping.measurements))

    # ---- lifecycle -------------------------------------------------------------------------
    def _open(self) -> None:
        self._counters = {k: 0 for k in ("tx_frames", "rx_frames", "reply_timeouts", *ERRORS)}
        self._values: dict[str, float] = {}
        self._seen: set = set()
        self._last_rx = -math.inf
        self._rx_counter: dict[str, int] = {}
        self._tx_counters: dict = {}
        self._period = 0
        self._cmd: ActuatorCommand | None = None
        self._link_error: str | None = None
        self._sender = ServiceThread("cellctl-can-dbc-tx", join_timeout_s=1.0)
        self._stop = self._sender.stopping
        self._start_bus()
        try:
            if self.lockstep:
                self._request_first()
            else:
                self._sender.start_thread(self._send_loop)
                self._wait_complete(self.open_timeout_s)
        except BaseException:
            self._shutdown()
            raise
        self._pacer.start()

    def _start_bus(self) -> None:
        self._bus = open_bus(*self._bus_config)
        self._notifier = can.Notifier(self._bus, [_Listener(self._receive)], timeout=0.05)

    def _request_first(self) -> None:
        """Lock-step: remote frames ask the gateway for one set of measurements (no step)."""
        first, _ = next(iter(self.mapping.frames(self.mapping.measurements)))
        msg = self.mapping.db.get_message_by_name(first)
        with self._cond:
            self._seen = set()
        self._bus.send(can.Message(arbitration_id=msg.frame_id, is_extended_id=msg.is_extended_frame,
                                   is_remote_frame=True, dlc=msg.length))
        self._wait_complete(self.open_timeout_s)

    def _wait_complete(self, timeout_s: float) -> None:
        with self._cond:
            ok = self._cond.wait_for(lambda: self._expected <= self._seen, timeout=timeout_s)
        if not ok:
            interface, channel, _, _ = self._bus_config
            raise LinkError(f"no complete set of measurement frames ({', '.join(sorted(m for m, _ in self._expected))})"
                            f" on CAN {interface}:{channel} within {timeout_s:g} s: is the cell on that bus?")

    def _close(self) -> None:
        try:
            if self.lockstep and self._link_error is None:
                self._exchange()  # deliver the safe command
            elif not self.lockstep:
                time.sleep(3 * self.control_period_s / max(self._pacer.factor, 1.0))
        except Exception:  # noqa: BLE001 - closing never fails on the link
            pass
        self._shutdown()

    def _shutdown(self) -> None:
        self._sender.stop_thread()
        if self._bus is not None:
            self._notifier.stop(timeout=0.5)
            self._bus.shutdown()
            self._bus = None

    # ---- transmit / receive ------------------------------------------------------------------
    def _apply(self, cmd: ActuatorCommand, safe: bool) -> None:
        with self._cond:
            self._cmd = cmd

    def _send_commands(self) -> bool:
        with self._cond:
            cmd = self._cmd
        if cmd is None:
            values = {m.channel: self._values.get(m.channel, math.nan) for m in self.mapping.commands}
            if not all(math.isfinite(v) for v in values.values()):
                return True  # nothing known to hold yet
        else:
            values = {k: v for k, v in cmd.as_dict().items() if v is not None}
        for msg in command_frames(self.mapping, values, self._tx_counters):
            try:
                self._bus.send(msg, timeout=0.05)
            except (can.CanError, OSError) as exc:
                self._lost(f"CAN send failed: {exc}")
                return False
            with self._cond:
                self._counters["tx_frames"] += 1
        return True

    def _receive(self, msg: can.Message) -> None:
        if msg.is_remote_frame or msg.is_error_frame:
            return
        name, mux, values, error = self.mapping.decode(msg.arbitration_id, msg.is_extended_id, bytes(msg.data))
        with self._cond:
            self._counters["rx_frames"] += 1
            if error is not None:
                self._counters[error] += 1
                return
            if (name, mux) not in self._expected:
                return  # our own commands, or traffic we do not map
            extras = self.mapping.extras.get(name)
            if extras is not None and extras.counter:
                c = int(values[extras.counter])
                key = f"{name}/{mux}"
                if self._rx_counter.get(key) == c:
                    self._counters["counter_repeat"] += 1
                    return
                self._rx_counter[key] = c
            for m in self.mapping.measurements:
                if m.message == name and m.mux == mux:
                    self._values[m.channel] = m.to_schema(float(values[m.signal]))
            self._seen.add((name, mux))
            self._last_rx = time.monotonic()
            self._cond.notify_all()

    def _lost(self, reason: str) -> None:
        with self._cond:
            self._link_error = self._link_error or reason

    def _exchange(self) -> None:
        with self._cond:
            self._seen = set()
        if not self._send_commands():
            return
        with self._cond:
            if not self._cond.wait_for(lambda: self._expected <= self._seen, timeout=self.reply_timeout_s):
                self._counters["reply_timeouts"] += 1
                self._link_error = self._link_error or (
                    f"CAN cell silent: no measurement frames within {self.reply_timeout_s:g} s of the commands")

    def _send_loop(self) -> None:
        pacer = Pacer(self._pacer.factor, self.control_period_s)
        while not self._stop.is_set():
            self._send_commands()
            pacer.tick()

    # ---- the control loop ------------------------------------------------------------------
    def _wait_next(self) -> None:
        if self._link_error is not None:
            self._retry()
        if self.lockstep:
            self._exchange()
        else:
            self._pacer.tick()
            silent = (time.monotonic() - self._last_rx) * self._pacer.factor
            if silent > self.stale_timeout_s:
                self._lost(f"CAN cell silent: no measurement frame for {silent:.2f} s")
        with self._cond:
            self._period += 1
            error = self._link_error
        if error is not None:
            raise LinkError(error)

    def _retry(self) -> None:
        reason = self._link_error
        with self._cond:
            self._link_error = None
        if self.lockstep:
            try:
                self._request_first_short()
            except LinkError:
                self._lost(reason)
                raise LinkError(f"{reason}; still silent") from None

    def _request_first_short(self) -> None:
        saved, self.open_timeout_s = self.open_timeout_s, min(self.open_timeout_s, 0.3)
        try:
            self._request_first()
        finally:
            self.open_timeout_s = saved

    def _read(self) -> tuple[float, dict[str, float]]:
        with self._cond:
            fresh = self._link_error is None and (
                self.lockstep or (time.monotonic() - self._last_rx) * self._pacer.factor <= self.stale_timeout_s)
            values = {m.channel: (self._values.get(m.channel, math.nan) if fresh else math.nan)
                      for m in self.mapping.measurements}
            period = self._period
        for ch in schema.SENSORS + schema.ACTUATORS:
            values.setdefault(ch, math.nan)
        return period * self.control_period_s, values

    def _health(self) -> Health:
        m = self.read()
        with self._cond:
            error = self._link_error
            counters = dict(self._counters)
        faults = ([error] if error else []) + ([f"stale data: {', '.join(m.stale)}"] if m.stale else [])
        return Health(link_ok=error is None, stale=m.stale, faults=tuple(faults), counters=counters,
                      time_s=m.time_s, cell_state="run" if error is None else "unknown")

    def _metadata(self) -> Mapping[str, Any]:
        meta = {"producer": "can-dbc", "adapter": "can-dbc", "control_period_s": self.control_period_s,
                "can_mapping": self.mapping.source}
        meta.update(self._user_meta)
        return meta

    # ---- capability LoopbackSimulation ----------------------------------------------------
    @classmethod
    def serve_simulator(cls, simulator: Any, options: Mapping[str, Any],
                        metadata: Mapping[str, Any]) -> tuple[dict[str, Any], Any] | None:
        """On python-can's ``virtual`` interface (the default), serve ``simulator`` as an ECU
        speaking the mapping's DBC (:class:`DbcCanGateway`); a real interface: None."""
        opts = dict(options)
        if opts.setdefault("interface", "virtual") != "virtual":
            return None
        if opts.get("mapping") is None:
            raise AdapterConfigError("can-dbc adapter needs a mapping file: --adapter-opt mapping=cell_map.toml")
        opts.setdefault("channel", f"cellctl-dbc-{uuid.uuid4().hex}")
        gateway = DbcCanGateway(simulator, load_mapping(opts["mapping"], opts.get("dbc")), channel=opts["channel"],
                                control_period_s=float(opts.get("control_period_s", 0.01))).start()
        opts.setdefault("metadata", dict(metadata))
        return opts, gateway.stop


class DbcCanGateway:
    """The simulated engine behind a CAN bus laid out by a foreign DBC and its mapping.

    Steps the engine one period when the last command message of a set arrives, then
    sends one frame of every measurement message; answers a remote frame for a
    measurement message with that set without stepping.
    """

    def __init__(self, simulator: Any, mapping: CanMapping, interface: str = "virtual", channel: Any = None,
                 control_period_s: float = 0.01, bus: Any = None) -> None:
        from adapters.sim import to_actuators

        self.sim, self.mapping = simulator, mapping
        self.control_period_s = float(control_period_s)
        self._to_actuators = to_actuators
        self._bus = bus or open_bus(interface, channel, None, None)
        self._own_bus = bus is None
        self._cmd_frames = mapping.frames(mapping.commands)
        self._meas_frames = mapping.frames(mapping.measurements)
        self._ids = {mapping.db.get_message_by_name(m).frame_id for m, _ in self._meas_frames}
        self._demands: dict[str, float] = {}
        self._tx: dict = {}
        self._service = ServiceThread("cellctl-can-dbc-gateway")
        self._stop = self._service.stopping
        self.last_command: ActuatorCommand | None = None
        self.counters = {"steps": 0, "rx_frames": 0, "errors": 0}

    def start(self) -> "DbcCanGateway":
        warm_up(self.sim)
        self._service.start_thread(self._serve)
        return self

    def stop(self) -> None:
        self._service.stop_thread()
        if self._own_bus:
            self._bus.shutdown()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._bus.recv(timeout=0.05)
            except (can.CanError, OSError):
                continue
            if msg is None:
                continue
            if msg.is_remote_frame:
                if msg.arbitration_id in self._ids:
                    self._send_measurements()
                continue
            name, mux, values, error = self.mapping.decode(msg.arbitration_id, msg.is_extended_id, bytes(msg.data))
            self.counters["rx_frames"] += 1
            if error is not None or (name, mux) not in self._cmd_frames:
                self.counters["errors"] += error is not None
                continue
            for m in self.mapping.commands:
                if m.message == name and m.mux == mux:
                    self._demands[m.channel] = m.to_schema(float(values[m.signal]))
            if (name, mux) == self._cmd_frames[-1]:
                self._step()

    def _step(self) -> None:
        sensors = self.sim.sensors()
        d = {k: self._demands.get(k, sensors.get(k)) for k in ("speed_demand_rpm", "throttle_deg", "wastegate",
                                                                "ivo_deg", "evc_deg")}
        cmd = ActuatorCommand(**d)
        self.sim.command(self._to_actuators(cmd))
        self.last_command = cmd
        self.sim.advance(self.control_period_s)
        self.counters["steps"] += 1
        self._send_measurements()

    def _send_measurements(self) -> None:
        values = dict(self.sim.sensors())
        values.update(self.sim.truth())
        for message, mux in self._meas_frames:
            signals = {}
            for m in self.mapping.measurements:  # a signal shared by channels: the first one's value
                if m.message == message and m.mux == mux and m.signal not in signals:
                    signals[m.signal] = m.to_dbc(values.get(m.channel, math.nan))  # NaN: "not available"
            key = (message, mux)
            self._tx[key] = self._tx.get(key, -1) + 1
            msg = self.mapping.db.get_message_by_name(message)
            data = self.mapping.encode(message, mux, signals, self._tx[key])
            try:
                self._bus.send(can.Message(arbitration_id=msg.frame_id, is_extended_id=msg.is_extended_frame,
                                           data=data), timeout=0.05)
            except (can.CanError, OSError):
                self.counters["errors"] += 1
