"""Frames <-> physical values through the DBC (cantools), with counter, CRC and validity checks.

Both ends use :class:`FrameCodec`: the adapter encodes commands and decodes
measurements, the simulated-ECU gateway the other way round. Decoding never raises
for a bad frame on the bus; it returns a :class:`FrameError` naming what was wrong,
and the receiver counts it and drops the frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from adapters.can import layout
from sweeps.schema import CHANNELS

FRAME_ERRORS = ("unknown", "malformed", "checksum", "out_of_range", "counter_repeat")


def _crc8_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return table


_CRC_TABLE = _crc8_table()


def crc8_j1850(frame_id: int, data7: bytes) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over the id (2 bytes LE) and bytes 0..6."""
    crc = 0xFF
    for b in bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF)) + bytes(data7):
        crc = _CRC_TABLE[crc ^ b]
    return crc ^ 0xFF


@dataclass(frozen=True)
class FrameError:
    kind: str  # one of FRAME_ERRORS
    frame_id: int
    detail: str


@dataclass(frozen=True)
class DecodedFrame:
    frame_id: int
    name: str
    counter: int
    values: dict[str, float]  # physical; NaN = not available


@dataclass
class _Sig:
    name: str  # in the DBC
    channel: str  # in the values of encode / decode (layout.channel_of)
    scale: float
    lo: float
    hi: float
    na_raw: int | None
    raw_lo: int
    raw_hi: int


@dataclass
class _Msg:
    frame_id: int
    name: str
    message: object
    signals: list[_Sig] = field(default_factory=list)


class FrameCodec:
    """Encoder/decoder for the frames of a DBC laid out by :mod:`adapters.can.layout`."""

    def __init__(self, dbc_path: str | Path | None = None) -> None:
        import cantools

        path = Path(dbc_path) if dbc_path is not None else layout.DBC_PATH
        self.db = cantools.database.load_file(str(path), database_format="dbc")
        self._by_id: dict[int, _Msg] = {}
        for message in self.db.messages:
            entry = _Msg(message.frame_id, message.name, message)
            for s in message.signals:
                if s.name in ("counter", "crc"):
                    continue
                # "not available" codes exist only for signals that carry a schema channel;
                # counters and enumerations use every raw value
                channel = layout.channel_of(s.name)
                na = (-(2 ** (s.length - 1)) if s.is_signed else 2**s.length - 1) if channel in CHANNELS else None
                raw_lo = -(2 ** (s.length - 1)) + (na is not None) if s.is_signed else 0
                raw_hi = 2 ** (s.length - 1) - 1 if s.is_signed else 2**s.length - 1 - (na is not None)
                entry.signals.append(_Sig(s.name, channel, float(s.scale), float(s.minimum), float(s.maximum), na,
                                          raw_lo, raw_hi))
            self._by_id[message.frame_id] = entry
        self._by_name = {m.name: m for m in self._by_id.values()}

    def frame_id(self, name: str) -> int:
        return self._by_name[name].frame_id

    def signal_names(self, name: str) -> list[str]:
        """The channels frame ``name`` carries (the keys of its values)."""
        return [s.channel for s in self._by_name[name].signals]

    # ---- encode ----------------------------------------------------------------------------
    def encode(self, name: str, values: Mapping[str, float], counter: int) -> bytes:
        """8 data bytes of frame ``name``: values clamped to the hard range, NaN -> not available."""
        entry = self._by_name[name]
        raw: dict[str, int] = {"counter": counter & 0xF, "crc": 0}
        for s in entry.signals:
            v = float(values[s.channel])
            if not math.isfinite(v):
                if s.na_raw is None:
                    raise ValueError(f"{name}: {s.name} needs a value (no 'not available' code)")
                raw[s.name] = s.na_raw
                continue
            r = round(min(max(v, s.lo), s.hi) / s.scale)
            raw[s.name] = min(max(r, s.raw_lo), s.raw_hi)
        data = bytearray(entry.message.encode(raw, scaling=False, strict=False, padding=False))
        data[7] = crc8_j1850(entry.frame_id, bytes(data[:7]))
        return bytes(data)

    # ---- decode ----------------------------------------------------------------------------
    def decode(self, frame_id: int, data: bytes, is_extended_id: bool = False,
               is_remote_frame: bool = False, is_error_frame: bool = False) -> DecodedFrame | FrameError:
        entry = self._by_id.get(frame_id)
        if entry is None or is_extended_id:
            return FrameError("unknown", frame_id, f"unknown frame id 0x{frame_id:X}")
        if is_remote_frame or is_error_frame or len(data) != 8:
            return FrameError("malformed", frame_id, f"{entry.name}: dlc {len(data)}, remote/error frame")
        if crc8_j1850(frame_id, bytes(data[:7])) != data[7]:
            return FrameError("checksum", frame_id, f"{entry.name}: bad CRC")
        raw = entry.message.decode(bytes(data), decode_choices=False, scaling=False)
        values: dict[str, float] = {}
        for s in entry.signals:
            r = int(raw[s.name])
            if r == s.na_raw:
                values[s.channel] = math.nan
                continue
            v = r * s.scale
            if v < s.lo - 0.5 * s.scale or v > s.hi + 0.5 * s.scale:
                return FrameError("out_of_range", frame_id, f"{entry.name}: {s.name} = {v:g} outside "
                                  f"[{s.lo:g}, {s.hi:g}]")
            values[s.channel] = v
        return DecodedFrame(frame_id, entry.name, int(raw["counter"]), values)


class CounterCheck:
    """Rolling-counter supervision per frame id.

    A repeated counter is a repeated (stuck) frame: rejected. A jump means frames were
    lost in between: accepted, counted in ``lost``.
    """

    def __init__(self) -> None:
        self._last: dict[int, int] = {}
        self.lost = 0

    def accept(self, frame_id: int, counter: int) -> bool:
        last = self._last.get(frame_id)
        self._last[frame_id] = counter
        if last is None:
            return True
        if counter == last:
            return False
        gap = (counter - last) % 16
        if gap != 1:
            self.lost += gap - 1
        return True

    def reset(self) -> None:
        self._last.clear()
