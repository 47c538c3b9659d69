"""The simulated ECU's memory, defined once: its A2L and its XCP slave are made from this.

An ECU exposes its measurements and calibration values at addresses; its A2L file says
what lies where (data type, conversion to physical units, limits). The simulated ECU
has a small RAM image at :data:`RAM_BASE`:

* one FLOAT32 measurement per recording-schema channel (``Meas_<channel>``), the echo
  of the last applied demand counter (``Meas_cmd_counter_echo``, UWORD), who is in
  charge (``Meas_bypass_active``, UBYTE) and the ECU's time (``Meas_ecu_time_s``);
* the bypass demands (``Cal_<demand>``), UWORD raw values with a linear conversion as
  an ECU stores them, and last the demand counter ``Cal_cmd_counter``: a master writes
  the whole block with one DOWNLOAD (one SHORT_DOWNLOAD over Ethernet), and writing
  the counter is what applies the block (and, in lock-step, advances the engine).

Names are the ECU's, not cellctl's: a cell file maps schema channels to them
(:mod:`adapters.xcp.cellfile`), as it would for a real ECU's A2L.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from sweeps import schema

RAM_BASE = 0x0001_0000
EVENT_NAME = "10ms"  # the event channel the DAQ list runs on (one per control period)
DEMAND_NAMES = ("speed_demand_rpm", "throttle_deg", "wastegate", "ivo_deg", "evc_deg")
# In RAM the demands that change every period during a sweep come last, next to the
# counter: a master that writes only what changed then writes one 6-byte run (one
# SET_MTA + one DOWNLOAD on CAN).
_DEMAND_RAM_ORDER = ("speed_demand_rpm", "ivo_deg", "evc_deg", "throttle_deg", "wastegate")


@dataclass(frozen=True)
class EcuObject:
    """One A2L object: a MEASUREMENT or a CHARACTERISTIC (VALUE) in the ECU's RAM.

    ``phys = raw * factor + offset``; ``lo``/``hi`` physical limits; ``dtype`` an A2L
    data type (FLOAT32_IEEE, UWORD).
    """

    name: str
    address: int
    dtype: str
    unit: str
    description: str
    factor: float = 1.0
    offset: float = 0.0
    lo: float = -1e12
    hi: float = 1e12

    @property
    def size(self) -> int:
        return DTYPE_SIZE[self.dtype]

    @property
    def compu_method(self) -> str:
        return "CM_IDENTICAL" if (self.factor, self.offset) == (1.0, 0.0) else f"CM_{self.name}"


DTYPE_SIZE = {"UBYTE": 1, "SBYTE": 1, "UWORD": 2, "SWORD": 2, "ULONG": 4, "SLONG": 4,
              "FLOAT32_IEEE": 4, "FLOAT64_IEEE": 8}
DTYPE_STRUCT = {"UBYTE": "B", "SBYTE": "b", "UWORD": "H", "SWORD": "h", "ULONG": "I", "SLONG": "i",
                "FLOAT32_IEEE": "f", "FLOAT64_IEEE": "d"}

# Demand conversions: raw UWORD 0..65535 covers the actuator range with margin.
_DEMAND_SCALING = {  # name: (factor, offset)
    "speed_demand_rpm": (0.25, 0.0),      # 0 .. 16384 rpm, 0.25 rpm steps
    "throttle_deg": (0.002, 0.0),         # 0 .. 131 deg
    "wastegate": (2e-5, 0.0),             # 0 .. 1.31
    "ivo_deg": (0.004, -100.0),           # -100 .. 162 degCA
    "evc_deg": (0.004, -100.0),
}


def _build() -> tuple[tuple[EcuObject, ...], tuple[EcuObject, ...]]:
    measured = schema.SENSORS + schema.ACTUATORS + schema.TRUTH
    meas, addr = [], RAM_BASE
    meas.append(EcuObject("Meas_cmd_counter_echo", addr, "UWORD", "", "demand counter of the last applied demand block"))
    meas.append(EcuObject("Meas_bypass_active", addr + 2, "UBYTE", "", "1: the master's demands apply, 0: the ECU's own",
                          lo=0.0, hi=1.0))
    meas.append(EcuObject("Meas_ecu_time_s", addr + 8, "FLOAT64_IEEE", "s", "ECU time (engine time of the last step)"))
    addr += 16  # keep the floats aligned
    for name in measured:
        ch = schema.CHANNELS[name]
        meas.append(EcuObject(f"Meas_{name}", addr, "FLOAT32_IEEE", ch.unit, ch.description))
        addr += 4
    cal = []
    addr = RAM_BASE + 0x400
    for name in _DEMAND_RAM_ORDER:
        ch = schema.CHANNELS[name]
        factor, offset = _DEMAND_SCALING[name]
        cal.append(EcuObject(f"Cal_{name}", addr, "UWORD", ch.unit, f"bypass demand: {ch.description}",
                             factor=factor, offset=offset, lo=float(ch.lo), hi=float(ch.hi)))
        addr += 2
    cal.append(EcuObject("Cal_cmd_counter", addr, "UWORD", "", "demand counter: writing it applies the demand block",
                         lo=0.0, hi=65535.0))
    return tuple(meas), tuple(cal)


MEASUREMENTS, CHARACTERISTICS = _build()
RAM_SIZE = 0x800
BY_NAME = {o.name: o for o in MEASUREMENTS + CHARACTERISTICS}


def pack(obj: EcuObject, phys: float, byte_order: str = "<") -> bytes:
    """Physical value -> the raw bytes at ``obj``'s address (rounded, clipped to the type)."""
    fmt = DTYPE_STRUCT[obj.dtype]
    raw = (phys - obj.offset) / obj.factor
    if fmt not in "fd":
        bits = 8 * obj.size
        lo, hi = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if fmt.islower() else (0, 2 ** bits - 1)
        raw = int(min(max(round(raw), lo), hi))
    return struct.pack(byte_order + fmt, raw)


def unpack(obj: EcuObject, data: bytes, byte_order: str = "<") -> float:
    """Raw bytes -> physical value."""
    (raw,) = struct.unpack(byte_order + DTYPE_STRUCT[obj.dtype], data[:obj.size])
    return raw * obj.factor + obj.offset
