"""XcpAdapter: the cell's ECU through an XCP master on pyxcp (Ethernet UDP/TCP, or CAN).

Configured by a cell file (:mod:`adapters.xcp.cellfile`): the transport, the A2L, and
which A2L object carries each schema channel. On open the adapter connects (CONNECT,
seed and key through pyxcp when the ECU protects a resource), reads every mapped
measurement once (SHORT_UPLOAD), and sets up one dynamic DAQ list on the cell file's
event that samples them all each period: objects are packed byte-wise into ODTs of
the transport's MAX_DTO (an object may straddle two ODTs; the list is consistent per
event). Demands are written as calibration values with the A2L's conversions (physical
-> raw), contiguous objects in one SHORT_DOWNLOAD (Ethernet) or SET_MTA + DOWNLOADs
(CAN), the handshake counter last.

Timing, chosen by ``pace`` as for the CAN adapter:

* ``"max"`` (lock-step): ``wait_next()`` writes the demand block once and waits for
  the DAQ sample that echoes its counter (a simulated ECU steps its engine on it);
* ``"realtime"`` / ``"x<N>"``: a sender thread writes the demands every period (a real
  ECU's bypass expects them at a steady rate); ``wait_next()`` sleeps to the deadline.

Safety: a demand write left unanswered for the cell file's ``timeout_s`` is followed by
SYNCH and the same write once more (the standard's error handling); a second timeout
(the slave killed, the bus silent), or no DAQ sample for ``stale_timeout_s``, marks the
link lost;
the next ``wait_next()`` raises :class:`~adapters.base.LinkError` with the reason, so a
sweep fails in that control period and goes to its safe state. The ECU itself falls
back to its own safe demands when the master falls silent (the simulated ECU after
0.2 s, ``cellctl sim-xcp-ecu --bypass-timeout``).
"""

from __future__ import annotations

import hashlib
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from adapters.base import (ActuatorCommand, AdapterConfigError, CellAdapter, CommandError, Health, LinkError,
                           SafeState)
from adapters.pacing import Pacer
from adapters.xcp import a2l as a2l_io
from adapters.xcp.cellfile import CellFile, load_cell_file
from adapters.xcp.definitions import EcuObject, pack, unpack
from sweeps import schema
from adapters.service_thread import ServiceThread

_A2L_CACHE: dict[tuple[str, frozenset], tuple[dict[str, EcuObject], str]] = {}


def read_a2l_cached(path: Path, names: set[str]) -> tuple[dict[str, EcuObject], str]:
    """The A2L objects ``names`` (parsing takes seconds: cached on the file's content)."""
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as exc:
        raise AdapterConfigError(f"A2L file {path}: {exc.strerror or exc}") from None
    key = (digest, frozenset(names))
    if key not in _A2L_CACHE:
        _A2L_CACHE[key] = a2l_io.read(path, names)
    return _A2L_CACHE[key]


@dataclass
class _Sample:
    seq: int
    wall: float
    period: int
    values: dict[str, float]


def _daq_receiver(on_dto):
    """A pyxcp frame policy that hands every DAQ packet to ``on_dto`` (the listener's thread)."""
    from pyxcp.transport.transport_ext import FrameAcquisitionPolicy, FrameCategory

    class DaqReceiver(FrameAcquisitionPolicy):
        def __init__(self) -> None:
            super().__init__(filtered_out=None)

        def feed(self, category, counter, timestamp, payload) -> None:
            if category == FrameCategory.DAQ:
                on_dto(bytes(payload))

        def finalize(self) -> None:
            pass

    return DaqReceiver()


class XcpAdapter(CellAdapter):
    """The cell's ECU over XCP.

    Parameters
    ----------
    cell : path of the cell file (TOML).
    cell_config : the cell file's table instead of a path (relative paths: cwd).
    pace : ``"max"`` (lock-step) | ``"realtime"`` | ``"x<N>"`` (periodic).
    control_period_s : the control period ``dt`` [s].
    stale_timeout_s : a DAQ sample older than this is stale [s of cell time].
    open_timeout_s : longest wait for the ECU's first answer [s wall].
    metadata : recording metadata of the engine (geometry...), which XCP does not carry.
    """

    kind = "xcp"

    def __init__(self, cell: str | Path | None = None, cell_config: Mapping[str, Any] | None = None,
                 pace: str | float = "realtime", control_period_s: float = 0.01, stale_timeout_s: float = 0.1,
                 open_timeout_s: float = 5.0, metadata: Mapping[str, Any] | None = None,
                 freeze_timeout_s: float | None = 0.5, safe: SafeState | None = None) -> None:
        super().__init__(control_period_s=control_period_s, freeze_timeout_s=freeze_timeout_s, safe=safe)
        if (cell is None) == (cell_config is None):
            raise AdapterConfigError("xcp adapter needs a cell file: cell=PATH (--adapter-opt cell=cell.toml)")
        for name, value in (("stale_timeout_s", stale_timeout_s), ("open_timeout_s", open_timeout_s)):
            if not (value > 0.0):
                raise AdapterConfigError(f"{name} must be > 0, not {value!r}")
        self.cell_file: CellFile = load_cell_file(cell if cell is not None else dict(cell_config))
        self._pacer = Pacer(pace, self.control_period_s)
        self.lockstep = self._pacer.is_max
        self.stale_timeout_s = float(stale_timeout_s)
        self._stale_periods = max(1, math.ceil(self.stale_timeout_s / self.control_period_s - 1e-9))
        self.open_timeout_s = float(open_timeout_s)
        self._user_meta = dict(metadata or {})
        self._cond = threading.Condition()
        self._master: Any = None

    # ---- lifecycle -------------------------------------------------------------------------
    def _open(self) -> None:
        cf = self.cell_file
        objects, self._byte_order = read_a2l_cached(cf.a2l_path, cf.object_names())
        missing = sorted(cf.object_names() - set(objects))
        if missing:
            raise AdapterConfigError(f"A2L {cf.a2l_path} has no MEASUREMENT/CHARACTERISTIC "
                                     f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}")
        self._objects = objects
        hs = cf.handshake
        self._measured = {ch: objects[n] for ch, n in cf.measurements.items()}
        self._extra = {key: objects[n] for key, n in (("counter_echo", hs.counter_echo), ("time_s", hs.time_s),
                                                      ("bypass_active", hs.bypass_active)) if n}
        self._demands = {ch: objects[n] for ch, n in cf.demands.items()}
        self._counter_obj = objects[hs.counter] if hs.counter else None
        self._counters = {k: 0 for k in ("writes", "dtos", "samples", "lost_odts", "reply_timeouts", "daq_gaps")}
        self._sample: _Sample | None = None
        self._seq = 0
        self._period = 0
        self._link_error: str | None = None
        self._cmd: ActuatorCommand | None = None
        self._counter = 0
        self._odt_buf: list[bytes] = []
        self._sender = ServiceThread("cellctl-xcp-tx", join_timeout_s=1.0)
        self._establish(self.open_timeout_s)
        self._pacer.start()

    def _establish(self, timeout_s: float) -> None:
        """Connect, read the first measurement and the held demands, start DAQ (and the sender)."""
        self._stop = self._sender.stopping  # cleared again when the sender (re)starts
        self._stop.clear()
        self._written: dict[str, bytes] = {}  # raw bytes last written per demand
        self._lost_odts_seen = self._counters["lost_odts"]
        self._last_write_wall = -math.inf
        # an ECU falls back to its own demands after a silence (the simulated one after 0.2 s):
        # after a gap of a few periods every demand is written again, changed or not
        self._rewrite_after_s = max(0.05, 3 * self.control_period_s / min(self._pacer.factor, 1e9))
        self._connect(timeout_s)
        try:
            self._first = self._poll_once()
            self._held = self._read_demands()
            self._setup_daq()
            if not self.lockstep:
                self._sender.start_thread(self._send_loop)
        except BaseException:
            self._shutdown()
            raise

    def _reconnect(self) -> None:
        """After a lost link: one short try to reach the ECU again (a slave restarted, a bus back)."""
        reason = self._link_error
        self._shutdown()
        try:
            self._establish(min(self.open_timeout_s, 0.5))
        except (LinkError, AdapterConfigError) as exc:
            raise LinkError(f"{reason}; still unreachable ({str(exc).split(':')[0]})") from None
        with self._cond:
            self._link_error = None
            self._sample = None
            self._counters["reconnects"] = self._counters.get("reconnects", 0) + 1

    def _where(self) -> str:
        t = self.cell_file.transport
        return (f"udp/{t.host}:{t.port}" if t.layer == "eth" and t.protocol == "UDP" else
                f"tcp/{t.host}:{t.port}" if t.layer == "eth" else f"can/{t.interface}:{t.channel}")

    def _connect(self, timeout_s: float) -> None:
        from pyxcp.config import create_application_from_config
        from pyxcp.master import Master

        t, cf = self.cell_file.transport, self.cell_file
        if t.layer == "eth":
            layer = {"Eth": {"host": t.host, "port": t.port, "protocol": t.protocol}}
        else:
            layer = {"CAN": {k: v for k, v in (("interface", t.interface), ("channel", t.channel),
                                               ("bitrate", t.bitrate), ("can_id_master", t.can_id_master),
                                               ("can_id_slave", t.can_id_slave), ("fd", t.fd or None))
                            if v is not None}}
            if t.interface == "virtual":  # pyxcp warns that a virtual bus has no bit rate: it has none to have
                logging.getLogger("pyxcp.transport").setLevel(logging.ERROR)
        general = {"disable_error_handling": True, "connect_retries": 0}
        if cf.xcp.seed_n_key_dll:
            general["seed_n_key_dll"] = str(cf.xcp.seed_n_key_dll)
        key_fn = cf.seed_n_key_function()
        if key_fn is not None:
            general["seed_n_key_function"] = key_fn
        try:
            app = create_application_from_config({"Transport": layer, "General": general}, log_level=logging.WARNING)
            app.transport.layer = "ETH" if t.layer == "eth" else "CAN"
            app.transport.timeout = t.timeout_s
            app.transport.create_daq_timestamps = False
            self._master = Master(t.layer, config=app, policy=_daq_receiver(self._on_dto))
            self._master.transport.connect()
        except Exception as exc:  # noqa: BLE001 - pyxcp raises anything from a bad transport
            self._master = None
            raise LinkError(f"cannot open XCP transport {self._where()}: {exc}") from None
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self._master.connect()
                break
            except Exception as exc:  # noqa: BLE001 - timeouts and XCP errors alike
                if time.monotonic() >= deadline:
                    self._close_transport()
                    raise LinkError(f"no answer to XCP CONNECT from {self._where()} within "
                                    f"{timeout_s:g} s: is the ECU (or cellctl sim-xcp-ecu) running? "
                                    f"({type(exc).__name__})") from None
        props = self._master.slaveProperties
        self._max_cto, self._max_dto = int(props.maxCto), int(props.maxDto)
        try:
            status = self._master.getStatus()
            if any(self._master.getCurrentProtectionStatus().values()):
                self._master.cond_unlock()
            del status
        except Exception as exc:  # noqa: BLE001
            self._close_transport()
            raise LinkError(f"XCP {self._where()}: cannot unlock the ECU's resources: {exc}") from None

    def _close(self) -> None:
        try:
            if self._link_error is None:
                if self.lockstep:
                    self._exchange()  # deliver the safe demands before letting go
                else:
                    time.sleep(3 * self.control_period_s / max(self._pacer.factor, 1.0))
        except Exception:  # noqa: BLE001 - closing must not fail on a dead link
            pass
        self._shutdown()

    def _shutdown(self) -> None:
        self._sender.stop_thread()
        if self._master is not None and self._link_error is None:
            for call in (lambda: self._master.startStopSynch(0), self._master.disconnect):
                try:
                    call()
                except Exception:  # noqa: BLE001
                    break
        self._close_transport()

    def _close_transport(self) -> None:
        if self._master is not None:
            try:
                self._master.close()
            except Exception:  # noqa: BLE001
                pass
            self._master = None

    # ---- memory access -------------------------------------------------------------------------
    def _upload(self, obj: EcuObject) -> bytes:
        step = self._max_cto - 1
        if obj.size <= step:
            return bytes(self._master.shortUpload(obj.size, obj.address, 0))
        self._master.setMta(obj.address, 0)
        return b"".join(bytes(self._master.upload(min(step, obj.size - i))) for i in range(0, obj.size, step))

    def _poll_once(self) -> dict[str, float]:
        """Every mapped measurement read once by SHORT_UPLOAD (the first measurement)."""
        out = {ch: unpack(obj, self._upload(obj), self._byte_order) for ch, obj in self._measured.items()}
        for key, obj in self._extra.items():
            out[f"_{key}"] = unpack(obj, self._upload(obj), self._byte_order)
        return out

    def _read_demands(self) -> dict[str, float]:
        return {ch: unpack(obj, self._upload(obj), self._byte_order) for ch, obj in self._demands.items()}

    def _download(self, address: int, data: bytes) -> None:
        if 8 + len(data) <= self._max_cto:
            self._master.shortDownload(address, 0, data)
            return
        self._master.setMta(address, 0)
        step = self._max_cto - 2
        for i in range(0, len(data), step):
            self._master.download(data[i:i + step])

    def _write_block(self, values: Mapping[str, float]) -> int:
        """Write the demands (physical values) that changed since the last write, then the
        counter; returns the counter written. Contiguous objects go in one write."""
        now = time.monotonic()
        if now - self._last_write_wall > self._rewrite_after_s:
            self._written.clear()  # after a pause the ECU may have taken over: write every demand
        self._last_write_wall = now
        chunks = []
        for ch, obj in self._demands.items():
            v = values.get(ch)
            if v is None or not math.isfinite(v):
                continue
            if not obj.lo - 1e-9 <= v <= obj.hi + 1e-9:
                raise CommandError(f"{ch} = {v} outside the ECU's limits [{obj.lo:g}, {obj.hi:g}] of {obj.name}")
            raw = pack(obj, v, self._byte_order)
            if self._written.get(ch) != raw or self._counter_obj is None:
                chunks.append((obj.address, raw))
                self._written[ch] = raw
        self._counter = (self._counter + 1) & 0xFFFF
        counter_chunk = None
        if self._counter_obj is not None:
            counter_chunk = (self._counter_obj.address, pack(self._counter_obj, self._counter, self._byte_order))
        runs: list[list] = []
        for address, data in sorted(chunks + ([counter_chunk] if counter_chunk else [])):
            if runs and runs[-1][0] + len(runs[-1][1]) == address:
                runs[-1][1] += data
            else:
                runs.append([address, bytearray(data)])
        if counter_chunk is not None:  # the counter goes last: it is what applies the block
            runs.sort(key=lambda r: r[0] <= counter_chunk[0] < r[0] + len(r[1]))
        try:
            for address, data in runs:
                self._download(address, bytes(data))
        except BaseException:
            self._written.clear()  # what landed is unknown: write everything next time
            raise
        with self._cond:
            self._counters["writes"] += 1
        return self._counter

    def _write_reliably(self, values: Mapping[str, float]) -> int:
        """``_write_block`` with the standard's answer to a timeout: SYNCH, then the same
        block once more (same counter: an ECU applies a counter value once). A second
        timeout, or none to SYNCH, raises: the link is lost."""
        try:
            return self._write_block(values)
        except CommandError:
            raise
        except Exception:  # noqa: BLE001 - pyxcp's timeout or transport error
            with self._cond:
                self._counters["reply_timeouts"] += 1
            self._master.synch()
            self._counter = (self._counter - 1) & 0xFFFF
            return self._write_block(values)

    # ---- DAQ -------------------------------------------------------------------------------------
    def _setup_daq(self) -> None:
        m, cf = self._master, self.cell_file
        try:
            max_entry = int(m.getDaqResolutionInfo()["maxOdtEntrySizeDaq"]) or 0xFF
        except Exception:  # noqa: BLE001 - optional command: take the byte field's limit
            max_entry = 0xFF
        capacity = self._max_dto - 1  # the PID byte (absolute ODT numbers)
        streamed = list(self._extra.items()) + list(self._measured.items())
        odts: list[list[tuple[int, int]]] = [[]]
        used = 0
        self._layout: list[tuple[str, EcuObject, int]] = []  # (key, object, offset in the stream)
        offset = 0
        for key, obj in streamed:
            self._layout.append((key, obj, offset))
            done = 0
            while done < obj.size:
                if used == capacity:
                    odts.append([])
                    used = 0
                take = min(obj.size - done, capacity - used, max_entry)
                odts[-1].append((obj.address + done, take))
                used += take
                done += take
            offset += obj.size
        self._stream_size = offset
        self._n_odts = len(odts)
        try:
            m.freeDaq()
            m.allocDaq(1)
            m.allocOdt(0, len(odts))
            for i, entries in enumerate(odts):
                m.allocOdtEntry(0, i, len(entries))
            for i, entries in enumerate(odts):
                m.setDaqPtr(0, i, 0)
                for address, size in entries:
                    m.writeDaq(0xFF, size, 0, address)
            m.setDaqListMode(0x00, 0, cf.xcp.event, cf.xcp.prescaler, 0)
            self._first_pid = int(m.startStopDaqList(0x02, 0).firstPid)
            m.startStopSynch(0x01)
        except Exception as exc:  # noqa: BLE001
            raise LinkError(f"XCP {self._where()}: DAQ set-up refused ({len(odts)} ODTs): {exc}") from None

    def _on_dto(self, packet: bytes) -> None:
        """One DAQ packet (pyxcp's listener thread): collect the ODTs of a sample, then decode."""
        if not packet:
            return
        odt = packet[0] - getattr(self, "_first_pid", 0)
        with self._cond:
            self._counters["dtos"] += 1
            if odt == 0:
                if self._odt_buf:
                    self._counters["lost_odts"] += self._n_odts - len(self._odt_buf)
                self._odt_buf = [packet[1:]]
            elif odt == len(self._odt_buf):
                self._odt_buf.append(packet[1:])
            else:  # an ODT went missing: drop the sample
                self._counters["lost_odts"] += 1
                self._odt_buf = []
                return
            if len(self._odt_buf) < self._n_odts:
                return
            stream = b"".join(self._odt_buf)
            self._odt_buf = []
            values = {key: unpack(obj, stream[off:off + obj.size], self._byte_order) for key, obj, off in self._layout}
            self._seq += 1
            self._counters["samples"] += 1
            self._sample = _Sample(self._seq, time.monotonic(), self._period, values)
            self._cond.notify_all()

    # ---- the control loop --------------------------------------------------------------------------
    def _apply(self, cmd: ActuatorCommand, safe: bool) -> None:
        with self._cond:
            self._cmd = cmd

    def _current_demands(self) -> dict[str, float]:
        with self._cond:
            cmd = self._cmd
        return dict(self._held) if cmd is None else {k: v for k, v in cmd.as_dict().items() if v is not None}

    def _lost(self, reason: str) -> None:
        with self._cond:
            if self._link_error is None:
                self._link_error = reason
            self._cond.notify_all()

    def _exchange(self) -> None:
        """Lock-step: write the demands, wait for the DAQ sample echoing their counter."""
        seq0 = self._sample.seq if self._sample is not None else 0
        try:
            counter = self._write_reliably(self._current_demands())
        except CommandError:
            raise
        except Exception as exc:  # noqa: BLE001 - a pyxcp timeout or transport error
            with self._cond:
                self._counters["reply_timeouts"] += 1
            self._lost(f"XCP link to {self._where()} lost: {type(exc).__name__}: {str(exc).splitlines()[0]}")
            return
        echo = "counter_echo" in self._extra

        def arrived() -> bool:
            s = self._sample
            if s is None or s.seq == seq0:
                return False
            return not echo or int(s.values["counter_echo"]) == counter
        with self._cond:
            if not self._cond.wait_for(arrived, timeout=self.cell_file.transport.timeout_s):
                self._counters["daq_gaps"] += 1
                self._link_error = self._link_error or (
                    f"XCP {self._where()}: no DAQ sample for demand block {counter} within "
                    f"{self.cell_file.transport.timeout_s:g} s (DAQ stopped or overrun)")

    def _send_loop(self) -> None:
        pacer = Pacer(self._pacer.factor, self.control_period_s)
        while not self._stop.is_set() and self._link_error is None:
            try:
                self._write_reliably(self._current_demands())
            except CommandError:
                pass
            except Exception as exc:  # noqa: BLE001
                with self._cond:
                    self._counters["reply_timeouts"] += 1
                self._lost(f"XCP link to {self._where()} lost: {type(exc).__name__}: {str(exc).splitlines()[0]}")
                return
            pacer.tick()

    def _wait_next(self) -> None:
        if self._link_error is not None:
            self._reconnect()  # raises LinkError while the ECU stays unreachable
        if self.lockstep:
            self._exchange()
        else:
            self._pacer.tick()
            s = self._sample
            age = (time.monotonic() - (s.wall if s else self._opened_wall())) * self._pacer.factor
            if age > self.stale_timeout_s:
                self._lost(f"XCP {self._where()}: no DAQ sample for {age:.2f} s of cell time")
        with self._cond:
            lost = self._counters["lost_odts"]
            if lost > self._lost_odts_seen:  # an ODT went missing: a DAQ overrun, the sample is gone
                self._link_error = self._link_error or (
                    f"XCP {self._where()}: DAQ overrun, {lost - self._lost_odts_seen} ODT(s) lost")
            self._lost_odts_seen = lost
        with self._cond:
            self._period += 1
            error = self._link_error
        if error is not None:
            raise LinkError(error)

    def _opened_wall(self) -> float:
        return getattr(self._pacer, "_t0", time.monotonic())

    def _read(self) -> tuple[float, dict[str, float]]:
        with self._cond:
            s = self._sample
            period = self._period
            lost = self._link_error is not None
        if s is None:
            values = dict(self._first)
            fresh = not lost
            sample_period = 0
        else:
            values = s.values
            sample_period = s.period
            if self.lockstep:
                fresh = not lost and period - s.period <= self._stale_periods
            else:
                fresh = not lost and (time.monotonic() - s.wall) * self._pacer.factor <= self.stale_timeout_s
        out = {ch: (float(values[ch]) if fresh else math.nan) for ch in self._measured}
        for ch in schema.SENSORS + schema.ACTUATORS:
            out.setdefault(ch, math.nan)
        t = values.get("time_s")
        if t is None:
            t = period * self.control_period_s
        elif not fresh:
            t = float(t) + (period - sample_period) * self.control_period_s
        return float(t), out

    def _health(self) -> Health:
        m = self.read()
        with self._cond:
            error = self._link_error
            counters = dict(self._counters)
            s = self._sample
        values = s.values if s is not None else self._first
        bypass = values.get("bypass_active")
        state = "unknown" if bypass is None else ("run" if bypass >= 0.5 else "safe")
        faults = [error] if error else []
        if m.stale:
            faults.append(f"stale data: {', '.join(m.stale)}")
        return Health(link_ok=error is None, stale=m.stale, faults=tuple(faults), counters=counters,
                      time_s=m.time_s, cell_state=state)

    def _metadata(self) -> Mapping[str, Any]:
        meta = {"producer": "xcp", "adapter": "xcp", "control_period_s": self.control_period_s,
                "a2l": str(self.cell_file.a2l_path), "xcp_transport": self._where()}
        meta.update(self._user_meta)
        return meta

    # ---- a simulated ECU behind the link (capability LoopbackSimulation) ---------------------------
    @classmethod
    def serve_simulator(cls, simulator: Any, options: Mapping[str, Any],
                        metadata: Mapping[str, Any]) -> tuple[dict[str, Any], Any] | None:
        """Without a cell file, serve ``simulator`` as the simulated XCP ECU in this process:
        on loopback UDP (``transport="udp"``, the default) or python-can's virtual bus
        (``transport="can"``); with ``cell`` given, the cell is real: None."""
        import shutil
        import tempfile
        import uuid

        from adapters.xcp import a2l
        from adapters.xcp.cellfile import simulated_ecu_cell
        from adapters.xcp.serve import serve_simulated_ecu

        opts = dict(options)
        if opts.get("cell") is not None or opts.get("cell_config") is not None:
            return None
        transport = str(opts.pop("transport", "udp")).lower()
        if transport not in ("udp", "can"):
            raise AdapterConfigError(f"xcp transport must be udp or can, not {transport!r}")
        listen = "udp/127.0.0.1:0" if transport == "udp" else f"can/virtual:cellctl-xcp-{uuid.uuid4().hex}"
        served = serve_simulated_ecu(simulator, listen, control_period_s=float(opts.get("control_period_s", 0.01)),
                                     pace=opts.get("pace", "max"))
        tmp = tempfile.mkdtemp(prefix="cellctl-xcp-")
        path = a2l.write(Path(tmp) / "sim_ecu.a2l")
        opts["cell_config"] = simulated_ecu_cell(path, served.endpoint)
        opts.setdefault("metadata", dict(metadata))

        def stop() -> None:
            served.stop()
            shutil.rmtree(tmp, ignore_errors=True)
        return opts, stop

