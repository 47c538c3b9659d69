"""The zenoh protocol of a cell: key expressions under ``cell/<id>/io/`` and payload encodings.

Keys (``<id>``: letters, digits, ``_`` and ``-``)
-------------------------------------------------
``cell/<id>/io/cmd``          put, host -> cell: actuator command, JSON (below)
``cell/<id>/io/meas``         put, cell -> host: one measurement, binary (below)
``cell/<id>/io/info``         queryable (cell): JSON snapshot: channel list, encoding,
                              control period, pace, state, last command, counters,
                              recording metadata of the engine
``cell/<id>/io/alive``        liveliness token of the cell; gone when its process dies
``cell/<id>/io/sim/inject``   queryable (simulated cells): JSON fault spec -> ``{"ok": true}``
                              or an error reply with a one-line reason
``cell/<id>/io/sim/reset``    queryable (simulated cells): JSON ``{"speed_rpm", "p_im_pa",
                              "ivo_deg", "evc_deg"}`` -> re-settle there, clear faults

The ``cell/<id>/`` prefix is shared with the daemon's status keys; ``io/`` keeps the
cell's I/O apart from them.

Command payload (JSON, UTF-8), easy to send by hand::

    {"seq": 17, "mode": "RUN", "speed_demand_rpm": 3000.0, "throttle_deg": 12.5,
     "wastegate": 0.4, "ivo_deg": 20.0, "evc_deg": 10.0}

``mode``: ``RUN`` follow the demands, ``SAFE`` go to the safe state (the demands
then carry the host's safe values), ``HOLD`` keep the demands as they are.
``seq`` increases by one per command; the cell echoes the last one it acted on.

Measurement payload (``cellctl-meas/1``, little endian)::

    offset size  field
    0      4     magic b"CMEA"
    4      1     version (1)
    5      1     state: 0 SAFE, 1 RUN, 2 HOLD, 3 FAULT
    6      2     n: number of channels (uint16)
    8      4     CRC-32 (zlib) of the channel list, "\\n"-joined UTF-8 names (uint32)
    12     4     seq of the last command acted on (uint32)
    16     8     step: control periods since reset (int64)
    24     8     time_s: cell time [s] (float64)
    32     8n    values (float64) in the order of the channel list; NaN = not available

The channel list is in ``io/info`` (``"channels"``); the CRC in every sample lets a
receiver with a different list drop the sample instead of mis-assigning values.
"""

from __future__ import annotations

import json
import math
import re
import struct
import zlib
from dataclasses import dataclass
from typing import Any, Sequence

ENCODING = "cellctl-meas/1"
MAGIC = b"CMEA"
VERSION = 1
_HEADER = struct.Struct("<4sBBHIIqd")
STATES = ("SAFE", "RUN", "HOLD", "FAULT")
MODES = ("SAFE", "RUN", "HOLD")
COMMAND_FIELDS = ("speed_demand_rpm", "throttle_deg", "wastegate", "ivo_deg", "evc_deg")
_CELL_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


class ProtocolError(ValueError):
    """A payload that does not follow this protocol (counted and dropped by receivers)."""


def check_cell_id(cell_id: str) -> str:
    if not isinstance(cell_id, str) or not _CELL_ID.match(cell_id):
        raise ValueError(f"cell id must be 1-64 letters, digits, '_' or '-', not {cell_id!r}")
    return cell_id


@dataclass(frozen=True)
class Keys:
    cell_id: str

    def __post_init__(self) -> None:
        check_cell_id(self.cell_id)

    @property
    def prefix(self) -> str:
        return f"cell/{self.cell_id}/io"

    @property
    def cmd(self) -> str:
        return f"{self.prefix}/cmd"

    @property
    def meas(self) -> str:
        return f"{self.prefix}/meas"

    @property
    def info(self) -> str:
        return f"{self.prefix}/info"

    @property
    def alive(self) -> str:
        return f"{self.prefix}/alive"

    @property
    def inject(self) -> str:
        return f"{self.prefix}/sim/inject"

    @property
    def reset(self) -> str:
        return f"{self.prefix}/sim/reset"


def channels_crc(channels: Sequence[str]) -> int:
    return zlib.crc32("\n".join(channels).encode())


@dataclass(frozen=True)
class MeasSample:
    state: str
    seq_echo: int
    step: int
    time_s: float
    values: dict[str, float]


def encode_meas(channels: Sequence[str], crc: int, values: dict[str, float], state: str, seq_echo: int,
                step: int, time_s: float) -> bytes:
    header = _HEADER.pack(MAGIC, VERSION, STATES.index(state), len(channels), crc, seq_echo & 0xFFFFFFFF,
                          step, time_s)
    return header + struct.pack(f"<{len(channels)}d", *(float(values.get(c, math.nan)) for c in channels))


def decode_meas(payload: bytes, channels: Sequence[str], crc: int) -> MeasSample:
    if len(payload) < _HEADER.size:
        raise ProtocolError(f"measurement of {len(payload)} bytes is shorter than its header")
    magic, version, state, n, got_crc, seq, step, time_s = _HEADER.unpack_from(payload)
    if magic != MAGIC or version != VERSION:
        raise ProtocolError(f"not a {ENCODING} measurement (magic {magic!r}, version {version})")
    if got_crc != crc or n != len(channels):
        raise ProtocolError("measurement channel list differs from the one announced in io/info")
    if len(payload) != _HEADER.size + 8 * n or state >= len(STATES):
        raise ProtocolError(f"measurement length {len(payload)} / state {state} do not match")
    values = struct.unpack_from(f"<{n}d", payload, _HEADER.size)
    return MeasSample(STATES[state], seq, step, time_s, dict(zip(channels, values)))


def encode_command(seq: int, mode: str, demands: dict[str, float | None]) -> bytes:
    body: dict[str, Any] = {"seq": int(seq), "mode": mode}
    body.update({k: (None if demands.get(k) is None else float(demands[k])) for k in COMMAND_FIELDS})
    return json.dumps(body).encode()


def decode_command(payload: bytes) -> dict[str, Any]:
    """The command dict; ProtocolError unless it is well formed (numbers finite, mode known)."""
    try:
        body = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ProtocolError(f"command is not JSON: {exc}") from None
    if not isinstance(body, dict) or body.get("mode") not in MODES or not isinstance(body.get("seq"), int):
        raise ProtocolError("command needs an integer 'seq' and 'mode' RUN, SAFE or HOLD")
    for k in COMMAND_FIELDS:
        v = body.get(k)
        if body["mode"] != "HOLD" and (not isinstance(v, (int, float)) or isinstance(v, bool)
                                       or not math.isfinite(v)):
            raise ProtocolError(f"command field {k!r} must be a finite number, got {v!r}")
    return body


def to_json_dict(obj: Any) -> dict[str, Any]:
    """A fault spec (pydantic model, dataclass or dict) as a JSON-ready dict."""
    import dataclasses

    if hasattr(obj, "model_dump"):
        return obj.model_dump(mode="json")
    if dataclasses.is_dataclass(obj):
        return dataclasses.asdict(obj)
    if isinstance(obj, dict):
        return dict(obj)
    raise TypeError(f"cannot send {type(obj).__name__} as a fault spec")
