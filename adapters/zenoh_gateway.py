"""Serve the simulated engine over zenoh (``cellctl sim-gateway``): keys and payloads in
:mod:`adapters.zenoh_protocol`.

Clock: with ``pace="max"`` (the default) the gateway is lock-stepped to its host: each
command advances the simulator by one control period and is answered by one
measurement echoing the command's ``seq``; the simulation then runs as fast as the
host's control loop and the loopback round trip allow, independent of machine load.
With ``pace="realtime"`` / ``"x<N>"`` it runs on its own clock like a real cell,
publishing one measurement per period and acting on the latest command; if no
command arrives for ``command_timeout_s`` of wall time it goes to the safe state by
itself (the host is gone or hung).
"""

from __future__ import annotations

import json
import queue
import threading
import time
from typing import Any, Callable, Mapping, Sequence

from adapters.base import ActuatorCommand, SafeState
from adapters.pacing import Pacer
from adapters.zenoh_protocol import (ENCODING, Keys, ProtocolError, channels_crc, decode_command, encode_meas)
from adapters.zenoh_session import DEFAULT_GATEWAY_ENDPOINT, open_session
from sweeps import schema


class ZenohGateway:
    """The simulator as a zenoh cell. ``serve()`` blocks until ``stop()`` (or a signal handler sets it).

    Parameters
    ----------
    simulator : EngineSimulator (or same methods), reset by the gateway at start.
    cell_id : the ``<id>`` of ``cell/<id>/io/...``.
    listen : endpoints to listen on (loopback by default); the gateway connects nowhere.
    pace : ``"max"`` (lock-step) | ``"realtime"`` | ``"x<N>"`` (own clock).
    initial : reset point ``{"speed_rpm", "p_im_pa", "ivo_deg", "evc_deg"}``.
    fault_factory : JSON dict -> the simulator's fault object (default ``simulator.FaultSpec(**d)``).
    metadata : extra recording metadata (engine idle values...).
    """

    def __init__(self, simulator: Any, cell_id: str = "sim", listen: Sequence[str] = (DEFAULT_GATEWAY_ENDPOINT,),
                 pace: str | float = "max", control_period_s: float = 0.01, truth: bool = True,
                 initial: Mapping[str, Any] | None = None,
                 actuators_factory: Callable[[ActuatorCommand], Any] | None = None,
                 fault_factory: Callable[[dict], Any] | None = None, metadata: Mapping[str, Any] | None = None,
                 command_timeout_s: float = 0.5, safe: SafeState | None = None) -> None:
        if actuators_factory is None:
            from adapters.sim import to_actuators as actuators_factory
        self.sim = simulator
        self.keys = Keys(cell_id)
        self.listen = list(listen)
        self.pacer = Pacer(pace, control_period_s)
        self.control_period_s = float(control_period_s)
        self.channels = tuple(schema.SENSORS + schema.ACTUATORS + (schema.TRUTH if truth else ()))
        self.crc = channels_crc(self.channels)
        self.initial = dict(initial or {"speed_rpm": 2000.0, "p_im_pa": 50e3})
        self._to_actuators = actuators_factory
        self._fault_factory = fault_factory
        self._extra_meta = dict(metadata or {})
        self.command_timeout_s = float(command_timeout_s)
        self._safe = safe
        self._lock = threading.Lock()
        self._commands: queue.Queue[bytes] = queue.Queue()
        self.stop_event = threading.Event()
        self.state = "HOLD"
        self.last_command: ActuatorCommand | None = None
        self.seq_echo = 0
        self.step = 0
        self.counters = {"commands": 0, "bad_commands": 0, "steps": 0, "watchdog_trips": 0}
        self.last_error = ""

    # ---- simulator side (always under the lock) -------------------------------------------------
    def _reset(self, point: Mapping[str, Any]) -> None:
        args = {k: point.get(k, self.initial.get(k)) for k in ("speed_rpm", "p_im_pa", "ivo_deg", "evc_deg")}
        args = {k: v for k, v in args.items() if v is not None}
        self.sim.reset(**args)
        if hasattr(self.sim, "clear_faults"):
            self.sim.clear_faults()
        self.state, self.last_command, self.step = "HOLD", None, 0

    def _act(self, body: Mapping[str, Any]) -> None:
        self.seq_echo = int(body["seq"])
        if body["mode"] == "HOLD":
            return
        cmd = ActuatorCommand(**{k: float(body[k]) for k in ("speed_demand_rpm", "throttle_deg", "wastegate",
                                                            "ivo_deg", "evc_deg")})
        self.sim.command(self._to_actuators(cmd))
        self.last_command, self.state = cmd, body["mode"]

    def _advance_and_publish(self) -> None:
        self.sim.advance(self.control_period_s)
        self.step += 1
        self.counters["steps"] += 1
        values = dict(self.sim.sensors())
        values.update(self.sim.truth())
        payload = encode_meas(self.channels, self.crc, values, self.state, self.seq_echo, self.step,
                              float(self.sim.time_s))
        self._pub.put(payload)

    def _safe_command(self) -> dict[str, Any]:
        safe = self._safe or SafeState(**{k: float(v) for k, v in self._extra_meta.items()
                                          if k in ("idle_speed_rpm", "idle_throttle_deg")})
        c = safe.command()
        cams = self.last_command or None
        sensors = self.sim.sensors()
        return {"seq": self.seq_echo, "mode": "SAFE", "speed_demand_rpm": c.speed_demand_rpm,
                "throttle_deg": c.throttle_deg, "wastegate": c.wastegate,
                "ivo_deg": cams.ivo_deg if cams else sensors["ivo_deg"],
                "evc_deg": cams.evc_deg if cams else sensors["evc_deg"]}

    # ---- zenoh callbacks (zenoh's threads) ----------------------------------------------------------
    def _on_cmd(self, sample: Any) -> None:
        self._commands.put(sample.payload.to_bytes())

    def _on_info(self, query: Any) -> None:
        with self._lock:
            info = {
                "encoding": ENCODING, "channels": list(self.channels), "control_period_s": self.control_period_s,
                "pace": "max" if self.pacer.is_max else f"x{self.pacer.factor:g}", "state": self.state,
                "step": self.step, "time_s": float(self.sim.time_s), "counters": dict(self.counters),
                "last_command": self.last_command.as_dict() if self.last_command else None,
                "metadata": {"producer": "simulator", **self._extra_meta, **self.sim.metadata(),
                             "served_by": "zenoh-sim-gateway"},
            }
        query.reply(query.key_expr, json.dumps(info).encode())

    def _on_inject(self, query: Any) -> None:
        try:
            spec = json.loads(query.payload.to_bytes()) if query.payload is not None else None
            if not isinstance(spec, dict):
                raise ValueError("payload must be a JSON object (the fault spec)")
            fault = self._make_fault(spec)
            with self._lock:
                self.sim.inject(fault)
        except Exception as exc:  # the reply carries the reason; the gateway keeps serving
            query.reply_err(f"inject refused: {exc}".encode())
            return
        query.reply(query.key_expr, b'{"ok": true}')

    def _on_reset(self, query: Any) -> None:
        try:
            point = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
            if not isinstance(point, dict):
                raise ValueError("payload must be a JSON object")
            with self._lock:
                self._reset(point)
                self._drain()
        except Exception as exc:
            query.reply_err(f"reset refused: {exc}".encode())
            return
        query.reply(query.key_expr, b'{"ok": true}')

    def _make_fault(self, spec: dict) -> Any:
        if self._fault_factory is not None:
            return self._fault_factory(spec)
        from simulator import FaultSpec

        return FaultSpec(**spec)

    def _drain(self) -> None:
        while True:
            try:
                self._commands.get_nowait()
            except queue.Empty:
                return

    # ---- serving -------------------------------------------------------------------------------
    def _handle(self, raw: bytes) -> bool:
        try:
            body = decode_command(raw)
        except ProtocolError as exc:
            self.counters["bad_commands"] += 1
            self.last_error = str(exc)
            return False
        self.counters["commands"] += 1
        self._act(body)
        return True

    def serve(self, ready: Callable[[], None] | None = None) -> None:
        with self._lock:
            self._reset(self.initial)
        session = open_session(listen=self.listen)
        try:
            self._pub = session.declare_publisher(self.keys.meas)
            subs = [session.declare_subscriber(self.keys.cmd, self._on_cmd),
                    session.declare_queryable(self.keys.info, self._on_info),
                    session.declare_queryable(self.keys.inject, self._on_inject),
                    session.declare_queryable(self.keys.reset, self._on_reset)]
            token = session.liveliness().declare_token(self.keys.alive)
            if ready is not None:
                ready()
            if self.pacer.is_max:
                self._serve_lockstep()
            else:
                self._serve_clocked()
            del subs, token
        finally:
            session.close()

    def _serve_lockstep(self) -> None:
        while not self.stop_event.is_set():
            try:
                raw = self._commands.get(timeout=0.1)
            except queue.Empty:
                continue
            with self._lock:
                if self._handle(raw):
                    self._advance_and_publish()

    def _serve_clocked(self) -> None:
        self.pacer.start()
        last_cmd_wall = time.monotonic()
        tripped = False
        while not self.stop_event.is_set():
            with self._lock:
                while True:
                    try:
                        raw = self._commands.get_nowait()
                    except queue.Empty:
                        break
                    if self._handle(raw):
                        last_cmd_wall, tripped = time.monotonic(), False
                if (not tripped and self.last_command is not None
                        and time.monotonic() - last_cmd_wall > self.command_timeout_s):
                    self._act(self._safe_command())  # the host went silent: protect the engine
                    self.counters["watchdog_trips"] += 1
                    tripped = True
                self._advance_and_publish()
            self.pacer.tick()

    def stop(self) -> None:
        self.stop_event.set()


def run_gateway(engine: str | None = None, cell_id: str = "sim", listen: str = DEFAULT_GATEWAY_ENDPOINT,
                pace: str = "max", control_period_s: float = 0.01, seed: int = 0,
                initial: Mapping[str, Any] | None = None, announce: Callable[[str], None] = print,
                profile: str | None = None) -> None:
    """Build the simulator and serve it until SIGINT/SIGTERM (what ``cellctl sim-gateway`` runs);
    ``profile``: the simulated engine's realism (None: ``"cell"``)."""
    import signal

    from adapters.sim import build_simulator, engine_idle_values

    eng, sim = build_simulator(engine, seed, profile)
    gw = ZenohGateway(sim, cell_id=cell_id, listen=[listen], pace=pace, control_period_s=control_period_s,
                      initial=initial, metadata=engine_idle_values(eng))

    def _stop(signum: int, frame: Any) -> None:
        gw.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    gw.serve(ready=lambda: announce(f"cellctl sim-gateway: serving {gw.keys.prefix}/** on {listen} "
                                    f"(engine {getattr(eng, 'name', '?')}, pace {pace}, dt {control_period_s:g} s); "
                                    "ready"))
