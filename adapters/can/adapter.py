"""CanAdapter: a cell (ECU / automation system / simulated-ECU gateway) on a CAN bus.

Any python-can interface from configuration: ``interface``, ``channel``, ``bitrate``
and further ``bus_kwargs`` go to ``can.Bus``; with ``interface=None`` python-can reads
its own configuration (``~/can.conf``, ``CAN_INTERFACE``...). The frame layout is
``adapters/cellctl.dbc`` (see :mod:`adapters.can.layout`).

Two timings, chosen by ``pace``:

* ``"realtime"`` / ``"x<N>"`` (periodic): a sender thread transmits the latest command
  frames every ``dt / N`` of wall time whatever the controller does (an ECU expects
  its demands at a steady rate); ``wait_next()`` sleeps to the next deadline. Use
  this on a real bus. A thread of our own rather than ``bus.send_periodic``: a list
  given to send_periodic goes out one message per period, and we need the CAM/ACT
  pair every period with fresh counters and CRCs, which a modifier callback would
  force onto python-can's thread-based fallback anyway.
* ``"max"`` (lock-step): ``wait_next()`` sends the command frames once and waits
  until the cell answers with a CELL_STATUS frame echoing the command's counter. The
  simulated-ECU gateway advances its simulator one period per command frame, so a
  simulated CAN cell runs as fast as the bus and the two processes allow. A missing
  answer is waited for at most ``reply_timeout_s``, counted and reported in health.

Measurements arrive through a ``can.Notifier``. A channel not updated for
``stale_timeout_s`` (cell time: control periods in lock-step, wall time x pace when
periodic) reads NaN, flagged stale. Unknown, malformed, out-of-range, bad-CRC and
repeated-counter frames are counted and dropped, never fatal.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any, Mapping

import can

from adapters.base import (ActuatorCommand, AdapterConfigError, CellAdapter, Health, LinkError, SafeState,
                           first_round_trip)
from adapters.can import layout
from adapters.can.codec import FRAME_ERRORS, CounterCheck, DecodedFrame, FrameCodec
from adapters.pacing import Pacer
from sweeps import schema
from adapters.service_thread import ServiceThread

_MODE_CODE = {v: k for k, v in layout.MODES.items()}
_MEASURED = {s.name for f in layout.MEASUREMENT_FRAMES + layout.TRUTH_FRAMES for s in f.signals}
_TRUTH_NAMES = {s.name for f in layout.TRUTH_FRAMES for s in f.signals}
_ORDER = {name: i for i, name in enumerate(schema.SENSORS + schema.ACTUATORS + schema.TRUTH)}
_MEASURED_ORDERED = tuple(sorted(_MEASURED - _TRUTH_NAMES, key=_ORDER.get))
_TRUTH_ORDERED = tuple(sorted(_TRUTH_NAMES, key=_ORDER.get))


def open_bus(interface: str | None, channel: Any, bitrate: int | None, bus_kwargs: Mapping[str, Any] | None):
    """``can.Bus`` from configuration; a failure is a one-line LinkError."""
    kwargs = dict(bus_kwargs or {})
    if interface is not None:
        kwargs["interface"] = interface
    if channel is not None:
        kwargs["channel"] = channel
    if bitrate is not None:
        kwargs["bitrate"] = int(bitrate)
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        where = f"{interface or '(python-can config)'}:{channel if channel is not None else ''}"
        raise LinkError(f"cannot open CAN bus {where}: {exc}") from None


class _Listener(can.Listener):
    """Notifier callback: decode, check, store. Runs on the Notifier's thread."""

    def __init__(self, owner: "CanAdapter") -> None:
        self.owner = owner

    def on_message_received(self, msg: can.Message) -> None:
        self.owner._receive(msg)

    def on_error(self, exc: Exception) -> None:
        with self.owner._cond:
            self.owner._counters["listener_errors"] += 1


class CanAdapter(CellAdapter):
    """The cell behind a CAN bus, with the DBC frame layout.

    Parameters
    ----------
    interface, channel, bitrate : python-can bus configuration (``"virtual"``,
        ``"socketcan"``, ``"pcan"``, ``"vector"``, ``"kvaser"``...).
    bus_kwargs : further ``can.Bus`` keywords (``app_name``, ``fd``, ``serial``...).
    bus : an already open ``can.BusABC`` to use instead (not shut down on close).
    dbc : path of the DBC (default: the shipped ``adapters/cellctl.dbc``).
    pace : ``"max"`` (lock-step) | ``"realtime"`` | ``"x<N>"`` (periodic).
    control_period_s : the control period ``dt`` [s] (command cycle 100 Hz by default).
    stale_timeout_s : age beyond which a channel is stale [s of cell time].
    reply_timeout_s : lock-step: longest wait for the cell's answer [s wall].
    open_timeout_s : longest wait for the first complete measurement on open [s wall].
    metadata : recording metadata of the engine in the cell (geometry...), which CAN
        does not carry; merged into ``metadata()``.
    """

    kind = "can"

    def __init__(self, interface: str | None = None, channel: Any = None, bitrate: int | None = None,
                 bus_kwargs: Mapping[str, Any] | None = None, bus: can.BusABC | None = None,
                 dbc: str | Path | None = None, pace: str | float = "realtime", control_period_s: float = 0.01,
                 stale_timeout_s: float = 0.1, reply_timeout_s: float = 1.0, open_timeout_s: float = 2.0,
                 metadata: Mapping[str, Any] | None = None, freeze_timeout_s: float | None = 0.5,
                 safe: SafeState | None = None) -> None:
        super().__init__(control_period_s=control_period_s, freeze_timeout_s=freeze_timeout_s, safe=safe)
        for name, value in (("stale_timeout_s", stale_timeout_s), ("reply_timeout_s", reply_timeout_s),
                            ("open_timeout_s", open_timeout_s)):
            if not (value > 0.0):
                raise AdapterConfigError(f"{name} must be > 0, not {value!r}")
        self._bus_config = (interface, channel, bitrate, bus_kwargs)
        self._given_bus = bus
        self._dbc = dbc
        self._pacer = Pacer(pace, self.control_period_s)
        self.lockstep = self._pacer.is_max
        self.stale_timeout_s = float(stale_timeout_s)
        self._stale_periods = max(1, math.ceil(self.stale_timeout_s / self.control_period_s - 1e-9))
        self.reply_timeout_s = float(reply_timeout_s)
        self.open_timeout_s = float(open_timeout_s)
        self._user_meta = dict(metadata or {})
        self._cond = threading.Condition()
        self._counters: dict[str, int] = {}
        self._bus: can.BusABC | None = None

    @classmethod
    def serve_simulator(cls, simulator: Any, options: Mapping[str, Any],
                        metadata: Mapping[str, Any]) -> tuple[dict[str, Any], Any] | None:
        """On python-can's ``virtual`` interface (the default), put ``simulator`` behind the
        bus as the simulated ECU (:class:`adapters.can.CanGateway`) in this process; a real
        interface names a real cell: None (capability ``LoopbackSimulation``)."""
        opts = dict(options)
        if opts.setdefault("interface", "virtual") != "virtual":
            return None
        from adapters.can.gateway import CanGateway

        opts.setdefault("channel", f"cellctl-sim-{id(object()):x}")
        gateway = CanGateway(simulator, interface="virtual", channel=opts["channel"], dbc=opts.get("dbc"),
                             control_period_s=float(opts.get("control_period_s", 0.01))).start()
        opts.setdefault("metadata", dict(metadata))
        return opts, gateway.stop

    # ---- lifecycle -------------------------------------------------------------------------
    def _open(self) -> None:
        self.codec = FrameCodec(self._dbc)
        self._id_act = self.codec.frame_id("CELLCTL_CMD_ACT")
        self._id_cam = self.codec.frame_id("CELLCTL_CMD_CAM")
        self._id_status = self.codec.frame_id("CELL_STATUS")
        self._counters = {k: 0 for k in ("tx_frames", "rx_frames", "tx_errors", "reply_timeouts", "lost_frames",
                                         "listener_errors", *FRAME_ERRORS)}
        self._values: dict[str, float] = {}
        self._upd_period: dict[str, int] = {}
        self._upd_wall: dict[str, float] = {}
        self._period = 0
        self._status: dict[str, float] | None = None
        self._status_wall = 0.0
        self._status_period = -1
        self._echo_seen = -1
        self._cmd_counter = 0
        self._cam_counter = 0
        self._mode = "HOLD"
        self._cmd: ActuatorCommand | None = None
        self._undelivered = False
        self._counter_check = CounterCheck()
        self._truth_seen = False
        self._tx_failing: str | None = None
        self._safe_frames_sent = 0
        self._bus = self._given_bus or open_bus(*self._bus_config)
        self._notifier = can.Notifier(self._bus, [_Listener(self)], timeout=0.05)
        self._sender = ServiceThread("cellctl-can-tx", join_timeout_s=1.0)
        self._stop = self._sender.stopping
        try:
            if self.lockstep:
                if not self._first_exchange(self.open_timeout_s):
                    raise LinkError(self._no_reply_text(self.open_timeout_s))
            else:
                self._sender.start_thread(self._send_loop)
                self._wait_for_complete_set(self.open_timeout_s)
        except BaseException:
            self._shutdown()
            raise
        self._pacer.start()

    def _no_reply_text(self, timeout_s: float) -> str:
        interface, channel, _, _ = self._bus_config
        return (f"no CELL_STATUS from the cell on CAN {interface or '(configured)'}:{channel} within "
                f"{timeout_s:g} s: is the ECU or `simulated-ECU gateway` running on that bus?")

    def _wait_for_complete_set(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            ok = self._cond.wait_for(lambda: self._status is not None
                                     and all(n in self._values for n in _MEASURED_ORDERED),
                                     timeout=max(0.0, deadline - time.monotonic()))
        if not ok:
            raise LinkError(self._no_reply_text(timeout_s))

    def _close(self) -> None:
        try:
            if self.lockstep:
                if self._undelivered:  # deliver the safe state before letting go
                    self._exchange(min(self.reply_timeout_s, 0.5))
            else:  # let the sender put the safe command on the bus a few times
                with self._cond:
                    target = self._safe_frames_sent + 3
                    self._cond.wait_for(lambda: self._safe_frames_sent >= target, timeout=0.5)
        finally:
            self._shutdown()

    def _shutdown(self) -> None:
        self._sender.stop_thread()
        self._notifier.stop(timeout=0.5)
        if self._given_bus is None and self._bus is not None:
            self._bus.shutdown()
        self._bus = None

    # ---- transmit ---------------------------------------------------------------------------
    def _apply(self, cmd: ActuatorCommand, safe: bool) -> None:
        with self._cond:
            self._cmd = cmd
            self._mode = "SAFE" if safe else "RUN"
            self._undelivered = True

    def _command_frames(self) -> tuple[can.Message, can.Message]:
        """(CMD_CAM, CMD_ACT) for the current command, counters advanced."""
        with self._cond:
            cmd, mode = self._cmd, self._mode
            self._cmd_counter = (self._cmd_counter + 1) & 0xF
            self._cam_counter = (self._cam_counter + 1) & 0xF
            act_counter, cam_counter = self._cmd_counter, self._cam_counter
            self._undelivered = False
        nan = math.nan
        act = {"throttle_deg": cmd.throttle_deg if cmd else nan, "wastegate": cmd.wastegate if cmd else nan,
               "speed_demand_rpm": cmd.speed_demand_rpm if cmd else nan, "mode": _MODE_CODE[mode]}
        cam = {"ivo_deg": cmd.ivo_deg if cmd else nan, "evc_deg": cmd.evc_deg if cmd else nan}
        return (can.Message(arbitration_id=self._id_cam, data=self.codec.encode("CELLCTL_CMD_CAM", cam, cam_counter),
                            is_extended_id=False),
                can.Message(arbitration_id=self._id_act, data=self.codec.encode("CELLCTL_CMD_ACT", act, act_counter),
                            is_extended_id=False))

    def _send(self, frames: tuple[can.Message, ...]) -> bool:
        for msg in frames:
            try:
                self._bus.send(msg, timeout=0.05)
            except (can.CanError, OSError) as exc:  # bus off, buffer full...: reported, never fatal
                with self._cond:
                    self._counters["tx_errors"] += 1
                    self._tx_failing = f"{type(exc).__name__}: {exc}"
                return False
            with self._cond:
                self._counters["tx_frames"] += 1
                self._tx_failing = None
        return True

    def _first_exchange(self, timeout_s: float) -> bool:
        """The first round trip (:func:`adapters.base.first_round_trip`); tries before the
        first answer are not counted as reply timeouts."""
        if not first_round_trip(self._exchange, timeout_s):
            return False
        with self._cond:
            self._counters["reply_timeouts"] = 0
        return True

    def _exchange(self, timeout_s: float) -> bool:
        """Lock-step: send the command once, wait for the status echoing its counter."""
        frames = self._command_frames()
        echo = self._cmd_counter
        with self._cond:
            self._echo_seen = -1
        if not self._send(frames):
            return False
        with self._cond:
            ok = self._cond.wait_for(lambda: self._echo_seen == echo, timeout=timeout_s)
            if not ok:
                self._counters["reply_timeouts"] += 1
        return ok

    def _send_loop(self) -> None:
        pacer = Pacer(self._pacer.factor, self.control_period_s)
        while not self._stop.is_set():
            with self._cond:
                mode = self._mode
            if self._send(self._command_frames()) and mode == "SAFE":
                with self._cond:
                    self._safe_frames_sent += 1
                    self._cond.notify_all()
            pacer.tick()

    # ---- receive (Notifier thread) -------------------------------------------------------------
    def _receive(self, msg: can.Message) -> None:
        decoded = self.codec.decode(msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                                    msg.is_remote_frame, msg.is_error_frame)
        now = time.monotonic()
        with self._cond:
            self._counters["rx_frames"] += 1
            if not isinstance(decoded, DecodedFrame):
                self._counters[decoded.kind] += 1
                self._last_frame_error = decoded.detail
                return
            if decoded.frame_id in (self._id_act, self._id_cam):
                return  # another host's commands on the bus: not ours to read
            lost_before = self._counter_check.lost
            if not self._counter_check.accept(decoded.frame_id, decoded.counter):
                self._counters["counter_repeat"] += 1
                return
            self._counters["lost_frames"] += self._counter_check.lost - lost_before
            if decoded.frame_id == self._id_status:
                self._status = decoded.values
                self._status_wall = now
                self._status_period = self._period
                self._echo_seen = int(decoded.values["cmd_counter_echo"])
                self._cond.notify_all()
                return
            if decoded.name.startswith("SIM_TRUTH"):
                self._truth_seen = True
            for name, value in decoded.values.items():
                if math.isfinite(value):  # "not available" leaves the channel to go stale
                    self._values[name] = value
                    self._upd_period[name] = self._period
                    self._upd_wall[name] = now
                else:
                    self._values[name] = math.nan

    # ---- the control loop ---------------------------------------------------------------------
    def _wait_next(self) -> None:
        if self.lockstep:
            self._exchange(self.reply_timeout_s)
        else:
            self._pacer.tick()
        with self._cond:
            self._period += 1

    def _is_fresh(self, period: int | None, wall: float | None, now: float) -> bool:
        if period is None:
            return False
        if self.lockstep:
            return self._period - period <= self._stale_periods
        return (now - wall) * self._pacer.factor <= self.stale_timeout_s

    def _read(self) -> tuple[float, dict[str, float]]:
        now = time.monotonic()
        with self._cond:
            values = {}
            names = _MEASURED_ORDERED + (_TRUTH_ORDERED if self._truth_seen else ())
            for name in names:
                fresh = self._is_fresh(self._upd_period.get(name), self._upd_wall.get(name), now)
                values[name] = self._values.get(name, math.nan) if fresh else math.nan
            if self._status is None:
                return math.nan, values
            t = self._status["cell_time_ms"] * 1e-3
            if not self._is_fresh(self._status_period, self._status_wall, now):
                # the cell's clock stopped reaching us: keep time moving on ours
                lag = ((self._period - self._status_period) * self.control_period_s if self.lockstep
                       else (now - self._status_wall) * self._pacer.factor)
                t += lag
        return t, values

    def _health(self) -> Health:
        now = time.monotonic()
        m = self.read()
        with self._cond:
            link = self._status is not None and self._is_fresh(self._status_period, self._status_wall, now)
            state = layout.STATES.get(int(self._status["state"]), "?") if self._status else "unknown"
            counters = dict(self._counters)
            tx_failing = self._tx_failing
        faults = []
        if tx_failing:
            faults.append(f"tx: cannot send command frames ({tx_failing})")
        if not link:
            faults.append("link: no CELL_STATUS frame within the stale timeout")
        if m.stale:
            faults.append(f"stale data: {', '.join(m.stale)}")
        if state == "FAULT":
            faults.append("cell reports FAULT")
        return Health(link_ok=link, stale=m.stale, faults=tuple(faults), counters=counters, time_s=m.time_s,
                      cell_state=state.lower())

    def _metadata(self) -> Mapping[str, Any]:
        meta = {"producer": "can", "adapter": "can", "control_period_s": self.control_period_s,
                "dbc": str(self._dbc or layout.DBC_PATH)}
        meta.update(self._user_meta)
        return meta

    @property
    def counters(self) -> dict[str, int]:
        with self._cond:
            return dict(self._counters)

