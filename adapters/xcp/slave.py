"""An XCP slave's protocol layer: commands in, responses and DAQ packets out.

Transport-free (:mod:`adapters.xcp.servers` frames the packets for UDP and CAN) and
engine-free (:mod:`adapters.xcp.ecu` puts the simulator behind it). Implemented, to the
standard's byte layouts, in Intel byte order:

* standard: CONNECT, DISCONNECT, GET_STATUS, SYNCH, GET_COMM_MODE_INFO, GET_ID, SET_MTA,
  UPLOAD, SHORT_UPLOAD, GET_VERSION, and GET_SEED / UNLOCK when calibration and DAQ are
  protected (``key_of``);
* calibration: DOWNLOAD, SHORT_DOWNLOAD;
* dynamic DAQ: FREE_DAQ, ALLOC_DAQ, ALLOC_ODT, ALLOC_ODT_ENTRY, SET_DAQ_PTR, WRITE_DAQ,
  SET_DAQ_LIST_MODE, GET_DAQ_LIST_MODE, START_STOP_DAQ_LIST, START_STOP_SYNCH,
  CLEAR_DAQ_LIST, GET_DAQ_CLOCK, GET_DAQ_PROCESSOR_INFO, GET_DAQ_RESOLUTION_INFO,
  GET_DAQ_LIST_INFO, GET_DAQ_EVENT_INFO.

Anything else answers ERR_CMD_UNKNOWN; while disconnected every command but CONNECT is
ignored (no answer), as the standard asks. DTOs use absolute ODT numbers as PIDs
(IDF_ABS_ODT_NUMBER), no time stamps; one event channel, ``10ms``.
"""

from __future__ import annotations

import os
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

from adapters.xcp import protocol as P

_ROM_BASE = 0x8000_0000  # GET_ID texts and event names: read-only, outside the ECU's RAM


@dataclass
class DaqList:
    odts: list[list[tuple[int, int]]] = field(default_factory=list)  # per ODT: (address, size) entries
    mode: int = 0
    event: int = 0
    prescaler: int = 1
    priority: int = 0
    selected: bool = False
    running: bool = False
    first_pid: int = 0
    ticks: int = 0


class XcpSlave:
    """The protocol state machine of one slave.

    Parameters
    ----------
    ram_base, ram : the ECU's RAM image (read by UPLOAD and DAQ, written by DOWNLOAD).
    writable : (address, size) ranges DOWNLOAD may write; the rest is write protected.
    max_cto, max_dto : the transport's packet sizes (CAN: 8, 8; Ethernet: 255, 1400).
    ids : GET_ID type -> text.
    on_write : called with (address, size) after every DOWNLOAD (under the slave's lock).
    on_disconnect : called when the master disconnects.
    """

    MAX_DAQ_LISTS = 4
    MAX_ODT_ENTRY_SIZE = 0xFF

    def __init__(self, ram_base: int, ram: bytearray, writable: list[tuple[int, int]], max_cto: int,
                 max_dto: int, ids: dict[int, str], event_name: str = "10ms", event_cycle_ms: int = 10,
                 on_write: Callable[[int, int], None] | None = None,
                 on_disconnect: Callable[[], None] | None = None,
                 key_of: Callable[[int, bytes], bytes] | None = None) -> None:
        self.ram_base, self.ram = ram_base, ram
        self.writable = list(writable)
        self.max_cto, self.max_dto = int(max_cto), int(max_dto)
        self.on_write = on_write or (lambda a, n: None)
        self.on_disconnect = on_disconnect or (lambda: None)
        self.lock = threading.RLock()
        self.key_of = key_of  # seed and key: (resource bit, seed) -> key; None: nothing protected
        self.protected = 0
        self._seed: tuple[int, bytes] | None = None
        self.connected = False
        self.mta = 0
        self.daq: list[DaqList] = []
        self.daq_ptr: tuple[int, int, int] | None = None
        self._rom: dict[int, bytes] = {}
        for id_type, text in ids.items():
            self._rom[_ROM_BASE + 0x1000 * id_type] = text.encode("latin-1", "replace")
        self._event_name_addr = _ROM_BASE + 0x10_0000
        self._rom[self._event_name_addr] = event_name.encode("ascii")
        self.event_cycle_ms = int(event_cycle_ms)
        self._ids = {t: _ROM_BASE + 0x1000 * t for t in ids}
        self._t0 = time.monotonic()
        self.counters = {"commands": 0, "errors": 0, "dtos": 0}
        self._handlers = {
            P.DISCONNECT: self._disconnect, P.GET_STATUS: self._get_status, P.SYNCH: self._synch,
            P.GET_COMM_MODE_INFO: self._get_comm_mode_info, P.GET_ID: self._get_id, P.SET_MTA: self._set_mta,
            P.UPLOAD: self._upload, P.SHORT_UPLOAD: self._short_upload, P.LEVEL_1_COMMAND: self._level_1,
            P.DOWNLOAD: self._download, P.SHORT_DOWNLOAD: self._short_download,
            P.FREE_DAQ: self._free_daq, P.ALLOC_DAQ: self._alloc_daq, P.ALLOC_ODT: self._alloc_odt,
            P.ALLOC_ODT_ENTRY: self._alloc_odt_entry, P.SET_DAQ_PTR: self._set_daq_ptr,
            P.WRITE_DAQ: self._write_daq, P.SET_DAQ_LIST_MODE: self._set_daq_list_mode,
            P.GET_DAQ_LIST_MODE: self._get_daq_list_mode, P.START_STOP_DAQ_LIST: self._start_stop_daq_list,
            P.START_STOP_SYNCH: self._start_stop_synch, P.CLEAR_DAQ_LIST: self._clear_daq_list,
            P.GET_DAQ_CLOCK: self._get_daq_clock, P.GET_DAQ_PROCESSOR_INFO: self._get_daq_processor_info,
            P.GET_DAQ_RESOLUTION_INFO: self._get_daq_resolution_info, P.GET_DAQ_LIST_INFO: self._get_daq_list_info,
            P.GET_DAQ_EVENT_INFO: self._get_daq_event_info, P.GET_SEED: self._get_seed, P.UNLOCK: self._unlock,
        }
        self._needs = {P.DOWNLOAD: P.RES_CAL_PAG, P.SHORT_DOWNLOAD: P.RES_CAL_PAG,
                       **{c: P.RES_DAQ for c in (P.FREE_DAQ, P.ALLOC_DAQ, P.ALLOC_ODT, P.ALLOC_ODT_ENTRY,
                                                 P.SET_DAQ_PTR, P.WRITE_DAQ, P.SET_DAQ_LIST_MODE,
                                                 P.START_STOP_DAQ_LIST, P.START_STOP_SYNCH, P.CLEAR_DAQ_LIST)}}

    # ---- entry points ------------------------------------------------------------------------
    def handle(self, cto: bytes) -> bytes | None:
        """One command packet -> its response packet (None: no answer, e.g. while disconnected)."""
        if not cto:
            return None
        with self.lock:
            self.counters["commands"] += 1
            if cto[0] == P.CONNECT:
                return self._connect(cto)
            if not self.connected:
                return None
            handler = self._handlers.get(cto[0])
            if handler is None:
                return self._err(P.ERR_CMD_UNKNOWN)
            if self.protected & self._needs.get(cto[0], 0):
                return self._err(P.ERR_ACCESS_LOCKED)
            try:
                return handler(cto)
            except _XcpError as exc:
                return self._err(exc.code)
            except (struct.error, IndexError):
                return self._err(P.ERR_CMD_SYNTAX)

    def sample(self, event: int = 0) -> list[bytes]:
        """The DTOs of every running DAQ list on ``event``, sampled from RAM now."""
        out = []
        with self.lock:
            if not self.connected:
                return out
            for dl in self.daq:
                if not dl.running or dl.event != event:
                    continue
                dl.ticks += 1
                if (dl.ticks - 1) % max(1, dl.prescaler):
                    continue
                for i, odt in enumerate(dl.odts):
                    payload = b"".join(self._read(a, n) for a, n in odt)
                    out.append(bytes([dl.first_pid + i]) + payload)
            self.counters["dtos"] += len(out)
        return out

    @property
    def daq_running(self) -> bool:
        return any(dl.running for dl in self.daq)

    # ---- helpers -----------------------------------------------------------------------------------
    def _err(self, code: int) -> bytes:
        self.counters["errors"] += 1
        return bytes([P.PID_ERR, code])

    def _read(self, address: int, n: int) -> bytes:
        off = address - self.ram_base
        if 0 <= off and off + n <= len(self.ram):
            return bytes(self.ram[off:off + n])
        for base, data in self._rom.items():
            if base <= address and address + n <= base + len(data):
                return data[address - base:address - base + n]
        raise _XcpError(P.ERR_ACCESS_DENIED)

    def _write(self, address: int, data: bytes) -> None:
        n = len(data)
        if not any(a <= address and address + n <= a + size for a, size in self.writable):
            raise _XcpError(P.ERR_WRITE_PROTECTED if self._in_ram(address, n) else P.ERR_ACCESS_DENIED)
        off = address - self.ram_base
        self.ram[off:off + n] = data
        self.on_write(address, n)

    def _in_ram(self, address: int, n: int) -> bool:
        off = address - self.ram_base
        return 0 <= off and off + n <= len(self.ram)

    def _daq_list(self, number: int) -> DaqList:
        if not 0 <= number < len(self.daq):
            raise _XcpError(P.ERR_OUT_OF_RANGE)
        return self.daq[number]

    # ---- standard commands -----------------------------------------------------------------------
    def _connect(self, cto: bytes) -> bytes:
        if not self.connected:
            self.protected = (P.RES_CAL_PAG | P.RES_DAQ) if self.key_of is not None else 0
        self.connected = True
        resource = P.RES_CAL_PAG | P.RES_DAQ
        comm_mode_basic = 0x80  # OPTIONAL: GET_COMM_MODE_INFO available; byte granularity, Intel, no block mode
        return struct.pack("<BBBBHBB", P.PID_RES, resource, comm_mode_basic, self.max_cto, self.max_dto,
                           P.PROTOCOL_VERSION[0], P.TRANSPORT_VERSION[0])

    def _disconnect(self, cto: bytes) -> bytes:
        self._stop_all()
        self.connected = False
        self.on_disconnect()
        return bytes([P.PID_RES])

    def _get_status(self, cto: bytes) -> bytes:
        session = 0x40 if self.daq_running else 0x00
        return struct.pack("<BBBBH", P.PID_RES, session, self.protected, 0x00, 0x0000)

    def _get_seed(self, cto: bytes) -> bytes:
        mode, resource = cto[1], cto[2]
        if mode != 0 or resource not in (P.RES_CAL_PAG, P.RES_DAQ, P.RES_STIM, P.RES_PGM, P.RES_DBG):
            raise _XcpError(P.ERR_OUT_OF_RANGE)  # a 4-byte seed always fits: no "remaining part"
        if not self.protected & resource:
            return bytes([P.PID_RES, 0])  # not protected: length 0, no seed
        seed = os.urandom(4)
        self._seed = (resource, seed)
        return bytes([P.PID_RES, len(seed)]) + seed

    def _unlock(self, cto: bytes) -> bytes:
        n = cto[1]
        if self._seed is None or not 1 <= n <= len(cto) - 2:
            raise _XcpError(P.ERR_SEQUENCE)
        resource, seed = self._seed
        self._seed = None
        if bytes(cto[2:2 + n]) != self.key_of(resource, seed):
            self._stop_all()
            self.connected = False  # a wrong key ends the session, as the standard asks
            return self._err(P.ERR_ACCESS_LOCKED)
        self.protected &= ~resource
        return bytes([P.PID_RES, self.protected])

    def _synch(self, cto: bytes) -> bytes:
        return bytes([P.PID_ERR, P.ERR_CMD_SYNCH])

    def _get_comm_mode_info(self, cto: bytes) -> bytes:
        return struct.pack("<BBBBBBBB", P.PID_RES, 0, 0x00, 0, 0, 0, 0, 0x10)

    def _get_id(self, cto: bytes) -> bytes:
        id_type = cto[1]
        address = self._ids.get(id_type)
        if address is None:
            raise _XcpError(P.ERR_OUT_OF_RANGE)
        self.mta = address
        return struct.pack("<BBHI", P.PID_RES, 0x00, 0, len(self._rom[address]))

    def _set_mta(self, cto: bytes) -> bytes:
        (self.mta,) = struct.unpack_from("<I", cto, 4)
        return bytes([P.PID_RES])

    def _upload(self, cto: bytes) -> bytes:
        n = cto[1]
        if not 1 <= n <= self.max_cto - 1:
            raise _XcpError(P.ERR_OUT_OF_RANGE)
        data = self._read(self.mta, n)
        self.mta += n
        return bytes([P.PID_RES]) + data

    def _short_upload(self, cto: bytes) -> bytes:
        n = cto[1]
        if not 1 <= n <= self.max_cto - 1:
            raise _XcpError(P.ERR_OUT_OF_RANGE)
        (address,) = struct.unpack_from("<I", cto, 4)
        data = self._read(address, n)
        self.mta = address + n
        return bytes([P.PID_RES]) + data

    def _level_1(self, cto: bytes) -> bytes:
        if cto[1] != P.GET_VERSION:
            raise _XcpError(P.ERR_CMD_UNKNOWN)
        return bytes([P.PID_RES, 0, *P.PROTOCOL_VERSION, *P.TRANSPORT_VERSION])

    # ---- calibration ----------------------------------------------------------------------------
    def _download(self, cto: bytes) -> bytes:
        n = cto[1]
        if not 1 <= n <= self.max_cto - 2 or len(cto) < 2 + n:
            raise _XcpError(P.ERR_OUT_OF_RANGE)
        self._write(self.mta, bytes(cto[2:2 + n]))
        self.mta += n
        return bytes([P.PID_RES])

    def _short_download(self, cto: bytes) -> bytes:
        n = cto[1]
        if not 1 <= n <= self.max_cto - 8 or len(cto) < 8 + n:
            raise _XcpError(P.ERR_OUT_OF_RANGE)
        (address,) = struct.unpack_from("<I", cto, 4)
        self._write(address, bytes(cto[8:8 + n]))
        self.mta = address + n
        return bytes([P.PID_RES])

    # ---- DAQ: configuration ------------------------------------------------------------------------
    def _stop_all(self) -> None:
        for dl in self.daq:
            dl.running = dl.selected = False

    def _free_daq(self, cto: bytes) -> bytes:
        self.daq, self.daq_ptr = [], None
        return bytes([P.PID_RES])

    def _alloc_daq(self, cto: bytes) -> bytes:
        (count,) = struct.unpack_from("<H", cto, 2)
        if self.daq:
            raise _XcpError(P.ERR_SEQUENCE)
        if count > self.MAX_DAQ_LISTS:
            raise _XcpError(P.ERR_MEMORY_OVERFLOW)
        self.daq = [DaqList() for _ in range(count)]
        return bytes([P.PID_RES])

    def _alloc_odt(self, cto: bytes) -> bytes:
        (number,) = struct.unpack_from("<H", cto, 2)
        count = cto[4]
        dl = self._daq_list(number)
        if dl.odts:
            raise _XcpError(P.ERR_SEQUENCE)
        if sum(len(d.odts) for d in self.daq) + count > P.MAX_DAQ_PID + 1:
            raise _XcpError(P.ERR_MEMORY_OVERFLOW)
        dl.odts = [[] for _ in range(count)]
        pid = 0
        for d in self.daq:  # absolute ODT numbers: the lists' PIDs follow one another
            d.first_pid = pid
            pid += len(d.odts)
        return bytes([P.PID_RES])

    def _alloc_odt_entry(self, cto: bytes) -> bytes:
        (number,) = struct.unpack_from("<H", cto, 2)
        odt, count = cto[4], cto[5]
        dl = self._daq_list(number)
        if not 0 <= odt < len(dl.odts):
            raise _XcpError(P.ERR_OUT_OF_RANGE)
        if dl.odts[odt]:
            raise _XcpError(P.ERR_SEQUENCE)
        dl.odts[odt] = [(0, 0)] * count
        return bytes([P.PID_RES])

    def _set_daq_ptr(self, cto: bytes) -> bytes:
        (number,) = struct.unpack_from("<H", cto, 2)
        odt, entry = cto[4], cto[5]
        dl = self._daq_list(number)
        if dl.running:
            raise _XcpError(P.ERR_DAQ_ACTIVE)
        if not (0 <= odt < len(dl.odts) and 0 <= entry < len(dl.odts[odt])):
            raise _XcpError(P.ERR_OUT_OF_RANGE)
        self.daq_ptr = (number, odt, entry)
        return bytes([P.PID_RES])

    def _write_daq(self, cto: bytes) -> bytes:
        if self.daq_ptr is None:
            raise _XcpError(P.ERR_SEQUENCE)
        bit_offset, size = cto[1], cto[2]
        (address,) = struct.unpack_from("<I", cto, 4)
        number, odt, entry = self.daq_ptr
        entries = self.daq[number].odts[odt]
        if entry >= len(entries):
            raise _XcpError(P.ERR_OUT_OF_RANGE)
        if bit_offset != 0xFF or not 1 <= size <= self.MAX_ODT_ENTRY_SIZE:
            raise _XcpError(P.ERR_OUT_OF_RANGE)  # no bit-wise entries (BIT_STIM) here
        self._read(address, size)  # refuse addresses nobody can read now, not at sampling time
        payload = sum(n for i, (_, n) in enumerate(entries) if i != entry) + size
        if 1 + payload > self.max_dto:
            raise _XcpError(P.ERR_DAQ_CONFIG)
        entries[entry] = (address, size)
        self.daq_ptr = (number, odt, entry + 1)  # WRITE_DAQ post-increments the pointer
        return bytes([P.PID_RES])

    def _set_daq_list_mode(self, cto: bytes) -> bytes:
        mode = cto[1]
        number, event = struct.unpack_from("<HH", cto, 2)
        prescaler, priority = cto[6], cto[7]
        dl = self._daq_list(number)
        if mode & 0x02 or mode & 0x10 or mode & 0x20:
            raise _XcpError(P.ERR_OUT_OF_RANGE)  # STIM, time stamps and PID_OFF are not offered
        if event != 0 or prescaler < 1:
            raise _XcpError(P.ERR_OUT_OF_RANGE)
        dl.mode, dl.event, dl.prescaler, dl.priority = mode, event, prescaler, priority
        return bytes([P.PID_RES])

    def _get_daq_list_mode(self, cto: bytes) -> bytes:
        (number,) = struct.unpack_from("<H", cto, 2)
        dl = self._daq_list(number)
        current = (0x01 if dl.selected else 0) | (0x40 if dl.running else 0) | (dl.mode & 0x32)
        return struct.pack("<BBHHBB", P.PID_RES, current, 0, dl.event, dl.prescaler, dl.priority)

    def _start_stop_daq_list(self, cto: bytes) -> bytes:
        mode = cto[1]
        (number,) = struct.unpack_from("<H", cto, 2)
        dl = self._daq_list(number)
        if mode > 2:
            raise _XcpError(P.ERR_OUT_OF_RANGE)
        if mode in (1, 2) and (not dl.odts or any(n == 0 for odt in dl.odts for _, n in odt)):
            raise _XcpError(P.ERR_DAQ_CONFIG)  # an ODT entry never written
        if mode == 0:
            dl.running = dl.selected = False
        elif mode == 1:
            dl.running, dl.ticks = True, 0
        else:
            dl.selected = True
        return bytes([P.PID_RES, dl.first_pid])

    def _start_stop_synch(self, cto: bytes) -> bytes:
        mode = cto[1]
        if mode == 0:
            self._stop_all()
        elif mode in (1, 2):
            for dl in self.daq:
                if dl.selected:
                    dl.running, dl.ticks = mode == 1, 0
                    dl.selected = False
        else:
            raise _XcpError(P.ERR_OUT_OF_RANGE)
        return bytes([P.PID_RES])

    def _clear_daq_list(self, cto: bytes) -> bytes:
        (number,) = struct.unpack_from("<H", cto, 2)
        dl = self._daq_list(number)
        dl.running = dl.selected = False
        dl.odts = [[(0, 0)] * len(odt) for odt in dl.odts]
        return bytes([P.PID_RES])

    def _get_daq_clock(self, cto: bytes) -> bytes:
        ticks_us = int((time.monotonic() - self._t0) * 1e6) & 0xFFFF_FFFF
        return struct.pack("<BBBBI", P.PID_RES, 0, 0, 0, ticks_us)

    # ---- DAQ: information ----------------------------------------------------------------------------
    def _get_daq_processor_info(self, cto: bytes) -> bytes:
        properties = 0x01 | 0x02  # dynamic configuration, prescaler supported
        key_byte = 0x00  # absolute ODT numbers, address extension free, no optimisation
        return struct.pack("<BBHHBB", P.PID_RES, properties, self.MAX_DAQ_LISTS, 1, 0, key_byte)

    def _get_daq_resolution_info(self, cto: bytes) -> bytes:
        return struct.pack("<BBBBBBH", P.PID_RES, 1, self.MAX_ODT_ENTRY_SIZE, 1, 0, 0x00, 0)

    def _get_daq_list_info(self, cto: bytes) -> bytes:
        (number,) = struct.unpack_from("<H", cto, 2)
        dl = self._daq_list(number)
        properties = 0x04  # DAQ direction only, not predefined, event not fixed
        max_entries = max((len(o) for o in dl.odts), default=0)
        return struct.pack("<BBBBH", P.PID_RES, properties, len(dl.odts), max_entries, 0)

    def _get_daq_event_info(self, cto: bytes) -> bytes:
        (event,) = struct.unpack_from("<H", cto, 2)
        if event != 0:
            raise _XcpError(P.ERR_OUT_OF_RANGE)
        name = self._rom[self._event_name_addr]
        self.mta = self._event_name_addr
        properties = 0x04 | 0x40  # DAQ; consistency on DAQ-list level
        return struct.pack("<BBBBBBB", P.PID_RES, properties, 0xFF, len(name), self.event_cycle_ms,
                           P.TIME_UNIT_1MS, 0)


class _XcpError(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code
