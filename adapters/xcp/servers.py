"""XCP transports of the simulated ECU: XCP on Ethernet (UDP) and XCP on CAN (python-can).

XCP on Ethernet frames every packet as ``LEN (2 bytes) CTR (2 bytes) packet``, Intel
byte order; one datagram may carry several. The slave answers, and sends its DTOs, to
the address the last command came from. XCP on CAN sends one packet per frame: commands
on ``can_id_master``, responses and DTOs on ``can_id_slave`` (bit 31 set: extended id,
pyxcp's convention).
"""

from __future__ import annotations

import socket
import struct
import threading
from typing import Any, Callable

from adapters.base import LinkError
from adapters.service_thread import ServiceThread

_ETH_HEADER = struct.Struct("<HH")
CAN_EXTENDED_FLAG = 0x8000_0000
UDP_MAX_CTO, UDP_MAX_DTO = 255, 1400
CAN_MAX_CTO, CAN_MAX_DTO = 8, 8


def parse_listen(text: str) -> tuple[str, str, int]:
    """``udp/HOST:PORT`` -> ("udp", host, port); LinkError (one line) for anything else."""
    proto, sep, rest = text.partition("/")
    host, colon, port = rest.rpartition(":")
    if not sep or proto.lower() != "udp" or not colon or not port.isdigit() or not host:
        raise LinkError(f"--listen {text!r}: expected udp/HOST:PORT, e.g. udp/127.0.0.1:5555")
    return "udp", host, int(port)


class UdpServer:
    """Serves ``handle(cto) -> response`` on a UDP socket; ``send(dto)`` goes to the last master."""

    def __init__(self, handle: Callable[[bytes], bytes | None], host: str = "127.0.0.1", port: int = 5555) -> None:
        self.handle = handle
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise LinkError(f"cannot listen on udp/{host}:{port}: {exc.strerror or exc}") from None
        self._sock.settimeout(0.1)
        self.address = self._sock.getsockname()
        self._peer: Any = None
        self._ctr = 0
        self._tx_lock = threading.Lock()
        self._service = ServiceThread("cellctl-xcp-udp")
        self._stop = self._service.stopping
        self.counters = {"rx_packets": 0, "tx_packets": 0, "malformed": 0}

    def start(self) -> "UdpServer":
        self._service.start_thread(self._serve)
        return self

    def stop(self) -> None:
        self._service.stop_thread()
        self._sock.close()

    def send(self, packet: bytes) -> None:
        peer = self._peer
        if peer is None:
            return
        with self._tx_lock:
            frame = _ETH_HEADER.pack(len(packet), self._ctr) + packet
            self._ctr = (self._ctr + 1) & 0xFFFF
            try:
                self._sock.sendto(frame, peer)
                self.counters["tx_packets"] += 1
            except OSError:
                pass  # the master is gone: nothing to tell

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, peer = self._sock.recvfrom(65535)
            except socket.timeout:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            pos = 0
            while pos + 4 <= len(data):
                length, _ = _ETH_HEADER.unpack_from(data, pos)
                packet = data[pos + 4:pos + 4 + length]
                pos += 4 + length
                if length == 0 or len(packet) < length:
                    self.counters["malformed"] += 1
                    break
                self.counters["rx_packets"] += 1
                self._peer = peer
                response = self.handle(packet)
                if response is not None:
                    self.send(response)


class CanServer:
    """Serves ``handle`` on a python-can bus: commands on ``can_id_master``, answers on ``can_id_slave``."""

    def __init__(self, handle: Callable[[bytes], bytes | None], can_id_master: int, can_id_slave: int,
                 interface: str = "virtual", channel: Any = None, bus: Any = None, **bus_kwargs: Any) -> None:
        import can

        self.handle = handle
        self._can = can
        self.rx_id, self.rx_ext = can_id_master & 0x1FFF_FFFF, bool(can_id_master & CAN_EXTENDED_FLAG)
        self.tx_id, self.tx_ext = can_id_slave & 0x1FFF_FFFF, bool(can_id_slave & CAN_EXTENDED_FLAG)
        self._given_bus = bus
        if bus is None:
            try:
                bus = can.Bus(interface=interface, channel=channel, **bus_kwargs)
            except (can.CanError, OSError, ValueError, ImportError) as exc:
                raise LinkError(f"cannot open CAN bus {interface}:{channel}: {exc}") from None
        self._bus = bus
        self._service = ServiceThread("cellctl-xcp-can")
        self._stop = self._service.stopping
        self._tx_lock = threading.Lock()
        self.counters = {"rx_packets": 0, "tx_packets": 0, "tx_errors": 0}

    def start(self) -> "CanServer":
        self._service.start_thread(self._serve)
        return self

    def stop(self) -> None:
        self._service.stop_thread()
        if self._given_bus is None:
            self._bus.shutdown()

    def send(self, packet: bytes) -> None:
        msg = self._can.Message(arbitration_id=self.tx_id, is_extended_id=self.tx_ext, data=packet)
        with self._tx_lock:
            try:
                self._bus.send(msg, timeout=0.05)
                self.counters["tx_packets"] += 1
            except (self._can.CanError, OSError):
                self.counters["tx_errors"] += 1

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._bus.recv(timeout=0.05)
            except (self._can.CanError, OSError):
                continue
            if msg is None or msg.arbitration_id != self.rx_id or msg.is_extended_id != self.rx_ext:
                continue
            self.counters["rx_packets"] += 1
            response = self.handle(bytes(msg.data))
            if response is not None:
                self.send(response)
