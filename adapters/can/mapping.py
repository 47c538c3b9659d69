"""A cell's own DBC and a mapping file: which DBC signal carries each schema channel.

The DBC gives each signal's layout, byte order, scale, offset and unit (cantools reads
it: standard or extended ids, little- or big-endian signals, multiplexed messages). The
mapping file (TOML, paths relative to it) adds what the DBC cannot say::

    dbc = "cell.dbc"

    [measurements]                  # schema channel = message and signal
    speed_rpm = { message = "ENG_1", signal = "EngSpd" }
    mdot_maf_kg_s = { message = "ENG_1", signal = "MafFlow", factor = 0.001 }   # g/s -> kg/s
    t_im_k = { message = "PRESS_TEMP", signal = "Temp", mux = 1, offset = 273.15 }  # degC -> K

    [commands]                      # actuator demand = message and signal
    throttle_deg = { message = "BYPASS", signal = "ThrDem", factor = 0.9 }       # % -> deg

    [messages.BYPASS]               # optional, per message
    counter = "AliveCtr"            # rolling counter signal, +1 per frame sent
    crc = "Crc"                     # CRC signal (8 bits, byte aligned) over the other bytes
    crc_algorithm = "Crc8SaeJ1850"  # any crccheck.crc class
    not_available = "all_ones"      # raw all ones = no value (the channel reads stale)

Schema value = DBC physical value * ``factor`` + ``offset`` (defaults 1 and 0), so one
DBC signal may feed several channels, each with its own scaling. ``mux`` picks the
multiplexer value of a multiplexed message. Commands are sent in the order of their
messages in the mapping; a simulated ECU steps its engine when the last one arrives.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from adapters.base import AdapterConfigError
from sweeps import schema

COMMANDS = ("speed_demand_rpm", "throttle_deg", "wastegate", "ivo_deg", "evc_deg")


@dataclass(frozen=True)
class SignalMap:
    """One schema channel in one DBC signal: schema = physical * factor + offset."""

    channel: str
    message: str
    signal: str
    factor: float = 1.0
    offset: float = 0.0
    mux: int | None = None

    def to_schema(self, physical: float) -> float:
        return physical * self.factor + self.offset

    def to_dbc(self, value: float) -> float:
        return (value - self.offset) / self.factor


@dataclass(frozen=True)
class MessageExtras:
    counter: str | None = None
    crc: str | None = None
    crc_algorithm: str = "Crc8SaeJ1850"
    not_available: str | None = None  # "all_ones": a raw value of all ones means "no value" (J1939)


@dataclass
class CanMapping:
    """A loaded mapping: the cantools database and the signal maps, checked against each other."""

    db: Any
    measurements: tuple[SignalMap, ...]
    commands: tuple[SignalMap, ...]
    extras: dict[str, MessageExtras] = field(default_factory=dict)
    source: str = ""

    def frames(self, maps: tuple[SignalMap, ...]) -> list[tuple[str, int | None]]:
        """(message, mux) pairs in first-mention order."""
        out: list[tuple[str, int | None]] = []
        for m in maps:
            if (m.message, m.mux) not in out:
                out.append((m.message, m.mux))
        return out

    def encode(self, message: str, mux: int | None, signals: dict[str, float], counter: int) -> bytes:
        """Physical signal values -> frame data; unnamed signals 0 (clipped into range), the
        counter and CRC filled in."""
        msg = self.db.get_message_by_name(message)
        extras = self.extras.get(message, MessageExtras())
        values: dict[str, float] = {}
        for sig in _signals_for(msg, mux):
            if sig.name == extras.counter:
                values[sig.name] = counter % (1 << sig.length)
            elif sig.name in signals and math.isnan(signals[sig.name]) and extras.not_available and not sig.is_float:
                values[sig.name] = sig.conversion.raw_to_scaled((1 << sig.length) - 1)
            elif sig.name in signals and not (math.isnan(signals[sig.name]) and not sig.is_float):
                values[sig.name] = signals[sig.name]
            else:
                values[sig.name] = _in_range(sig, 0.0)
        if mux is not None:
            values[_mux_signal(msg).name] = mux
        data = bytearray(msg.encode(values, scaling=True, strict=False, padding=False))
        if extras.crc:
            _put_crc(msg, data, extras)
        return bytes(data)

    def decode(self, frame_id: int, is_extended: bool, data: bytes) -> tuple[str, int | None, dict, str | None]:
        """(message, mux, physical values, error kind or None) of one received frame."""
        try:
            msg = self.db.get_message_by_frame_id(frame_id)
        except KeyError:
            return "", None, {}, "unknown"
        if msg.is_extended_frame != is_extended:
            return msg.name, None, {}, "unknown"
        if len(data) < msg.length:
            return msg.name, None, {}, "malformed"
        extras = self.extras.get(msg.name, MessageExtras())
        if extras.crc and not _crc_ok(msg, bytes(data), extras):
            return msg.name, None, {}, "checksum"
        try:
            values = msg.decode(bytes(data), decode_choices=False, scaling=True)
        except Exception:  # noqa: BLE001 - cantools raises several kinds for a bad frame
            return msg.name, None, {}, "malformed"
        mux = int(values[_mux_signal(msg).name]) if msg.is_multiplexed() else None
        if extras.not_available:
            raw = msg.decode(bytes(data), decode_choices=False, scaling=False)
            for sig in _signals_for(msg, mux):
                if not sig.is_float and raw.get(sig.name) == (1 << sig.length) - 1:
                    values[sig.name] = math.nan
        return msg.name, mux, values, None


def _signals_for(msg, mux: int | None) -> list:
    if not msg.is_multiplexed():
        return list(msg.signals)
    return [s for s in msg.signals if not s.is_multiplexer and (s.multiplexer_ids is None or mux in s.multiplexer_ids)]


def _mux_signal(msg):
    return next(s for s in msg.signals if s.is_multiplexer)


def _in_range(sig, value: float) -> float:
    lo = sig.minimum if sig.minimum is not None else value
    hi = sig.maximum if sig.maximum is not None else value
    return min(max(value, lo), hi)


def _crc_byte(msg, extras: MessageExtras) -> int:
    sig = msg.get_signal_by_name(extras.crc)
    if sig.length != 8 or (sig.byte_order == "little_endian" and sig.start % 8) or (
            sig.byte_order == "big_endian" and sig.start % 8 != 7):
        raise AdapterConfigError(f"{msg.name}.{sig.name}: a CRC signal must be one whole byte")
    return sig.start // 8


def _crc_value(msg, data: bytes, extras: MessageExtras) -> int:
    import crccheck.crc

    algo = getattr(crccheck.crc, extras.crc_algorithm)
    pos = _crc_byte(msg, extras)
    return algo.calc(data[:pos] + data[pos + 1:])


def _put_crc(msg, data: bytearray, extras: MessageExtras) -> None:
    data[_crc_byte(msg, extras)] = _crc_value(msg, bytes(data), extras)


def _crc_ok(msg, data: bytes, extras: MessageExtras) -> bool:
    return data[_crc_byte(msg, extras)] == _crc_value(msg, data, extras)


def _signal_maps(table: dict, valid: tuple[str, ...], where: str) -> tuple[SignalMap, ...]:
    out = []
    for channel, spec in table.items():
        if channel not in valid:
            raise AdapterConfigError(f"{where}: {channel!r} is not one of {', '.join(valid)}")
        if isinstance(spec, str):
            message, _, signal = spec.partition(".")
            spec = {"message": message, "signal": signal}
        if not isinstance(spec, dict) or not spec.get("message") or not spec.get("signal"):
            raise AdapterConfigError(f"{where}.{channel}: expected {{ message = ..., signal = ... }}")
        unknown = set(spec) - {"message", "signal", "factor", "offset", "mux"}
        if unknown:
            raise AdapterConfigError(f"{where}.{channel}: unknown keys {', '.join(sorted(unknown))}")
        factor = float(spec.get("factor", 1.0))
        if factor == 0.0:
            raise AdapterConfigError(f"{where}.{channel}: factor must not be 0")
        out.append(SignalMap(channel, spec["message"], spec["signal"], factor, float(spec.get("offset", 0.0)),
                             None if spec.get("mux") is None else int(spec["mux"])))
    return tuple(out)


def load_mapping(path: str | Path, dbc: str | Path | None = None) -> CanMapping:
    """Read and check a mapping file (and its DBC, or ``dbc`` if given); one-line errors."""
    import cantools

    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise AdapterConfigError(f"CAN mapping {path}: {exc}") from None
    dbc_path = Path(dbc) if dbc is not None else None
    if dbc_path is None:
        if "dbc" not in data:
            raise AdapterConfigError(f"CAN mapping {path}: no dbc = FILE (or pass the adapter option dbc)")
        dbc_path = Path(data["dbc"])
        if not dbc_path.is_absolute():
            dbc_path = path.resolve().parent / dbc_path
    try:
        db = cantools.database.load_file(str(dbc_path), strict=False)
    except Exception as exc:  # noqa: BLE001 - cantools raises many kinds for a bad file
        raise AdapterConfigError(f"DBC {dbc_path}: {exc}") from None
    measured = schema.SENSORS + schema.ACTUATORS + schema.TRUTH
    mapping = CanMapping(db, _signal_maps(data.get("measurements", {}), measured, f"{path.name} [measurements]"),
                         _signal_maps(data.get("commands", {}), COMMANDS, f"{path.name} [commands]"),
                         source=str(path))
    for name, spec in data.get("messages", {}).items():
        unknown = set(spec) - {"counter", "crc", "crc_algorithm", "not_available"}
        if unknown:
            raise AdapterConfigError(f"{path.name} [messages.{name}]: unknown keys {', '.join(sorted(unknown))}")
        if spec.get("not_available") not in (None, "all_ones"):
            raise AdapterConfigError(f"{path.name} [messages.{name}]: not_available must be \"all_ones\"")
        mapping.extras[name] = MessageExtras(**spec)
    _check(mapping, path.name)
    return mapping


def _check(mapping: CanMapping, where: str) -> None:
    missing = sorted(set(COMMANDS[:3]) - {m.channel for m in mapping.commands})
    if missing:
        raise AdapterConfigError(f"{where}: [commands] misses {', '.join(missing)}")
    import crccheck.crc

    for m in mapping.measurements + mapping.commands:
        try:
            msg = mapping.db.get_message_by_name(m.message)
        except KeyError:
            raise AdapterConfigError(f"{where}: {m.channel}: the DBC has no message {m.message!r}") from None
        names = {s.name for s in _signals_for(msg, m.mux)}
        if msg.is_multiplexed() and m.mux is None:
            raise AdapterConfigError(f"{where}: {m.channel}: {m.message} is multiplexed: give mux = N")
        if m.signal not in names:
            raise AdapterConfigError(f"{where}: {m.channel}: {m.message} has no signal {m.signal!r}"
                                     + (f" in mux {m.mux}" if m.mux is not None else ""))
    for name, extras in mapping.extras.items():
        try:
            msg = mapping.db.get_message_by_name(name)
        except KeyError:
            raise AdapterConfigError(f"{where}: [messages.{name}]: the DBC has no such message") from None
        for sig in (extras.counter, extras.crc):
            if sig and sig not in {s.name for s in msg.signals}:
                raise AdapterConfigError(f"{where}: [messages.{name}]: no signal {sig!r}")
        if extras.crc:
            if not hasattr(crccheck.crc, extras.crc_algorithm):
                raise AdapterConfigError(f"{where}: [messages.{name}]: unknown crc_algorithm {extras.crc_algorithm!r}")
            _crc_byte(msg, extras)
