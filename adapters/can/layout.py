"""The CAN frame layout, defined once here; ``adapters/cellctl.dbc`` is generated from it.

Regenerate the DBC after editing this file (a test fails while they differ)::

    python -m adapters.can.layout --write

Conventions of every frame (classic CAN, 8 bytes, 11-bit ids, Intel byte order):

* signals are packed from bit 0 in the order listed; the signal names are the
  recording-schema channel names, with their units, except in the command frames:
  a demand is named ``cmd_<channel>`` (``cmd_throttle_deg``), so a bus log decodes the
  demand and the measured position to two channels (:func:`channel_of` maps back);
  no signal name is in two frames;
* bits 52..55 ``counter``: rolling 0..15, +1 per transmission of that frame;
  bits 56..63 ``crc``: CRC-8 SAE J1850 (poly 0x1D, init 0xFF, final XOR 0xFF) over the
  frame id (2 bytes, little endian) followed by data bytes 0..6 (AUTOSAR E2E-style);
* in a signal carrying a schema channel, a raw value of all ones (unsigned) or the
  most negative raw value (signed) means "not available" (J1939 convention): the
  receiver marks that channel stale. Counters and enumerations have no such code;
* the DBC carries the usual attributes: ``BusType`` "CAN", and per frame
  ``GenMsgSendType`` "Cyclic" and ``GenMsgCycleTime`` [ms];
* the DBC [min|max] of a signal is its hard range: the schema's plausible range
  widened by a quarter of its span on each side, clipped to what the bits can carry.
  A decoded value outside it makes the whole frame "out of range": counted, dropped.
  Values inside it but outside the schema range arrive flagged ``out_of_range``.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

from sweeps import schema

DBC_PATH = Path(__file__).resolve().parent.parent / "cellctl.dbc"
COUNTER_START, COUNTER_BITS = 52, 4
CRC_START, CRC_BITS = 56, 8
PAYLOAD_BITS = COUNTER_START
HOST, CELL = "CELLCTL", "CELL"  # DBC nodes: the automation host and the cell (ECU / gateway)

CMD_PREFIX = "cmd_"  # command-frame signal = CMD_PREFIX + the channel it demands
MODES = {0: "SAFE", 1: "RUN", 2: "HOLD"}  # command mode: HOLD = keep the demands as they are
STATES = {0: "SAFE", 1: "RUN", 2: "HOLD", 3: "FAULT"}  # cell state reported in CELL_STATUS


def channel_of(signal_name: str) -> str:
    """The schema channel a DBC signal carries: ``cmd_throttle_deg`` -> ``throttle_deg``
    (a name that is not ``cmd_`` + a channel, e.g. ``cmd_counter_echo``, stays as it is)."""
    rest = signal_name[len(CMD_PREFIX):]
    return rest if signal_name.startswith(CMD_PREFIX) and rest in schema.CHANNELS else signal_name


@dataclass(frozen=True)
class SignalSpec:
    name: str
    bits: int
    scale: float
    signed: bool = False
    unit: str | None = None  # None -> the schema unit
    comment: str | None = None  # None -> the schema description
    choices: dict[int, str] | None = None
    hard_range: tuple[float, float] | None = None  # None -> derived from the schema range

    def encodable(self) -> tuple[float, float]:
        """Physical range the raw bits carry, excluding the not-available code."""
        na = 1 if channel_of(self.name) in schema.CHANNELS else 0
        if self.signed:
            return (-(2 ** (self.bits - 1)) + na) * self.scale, (2 ** (self.bits - 1) - 1) * self.scale
        return 0.0, (2**self.bits - 1 - na) * self.scale

    def limits(self) -> tuple[float, float]:
        lo_enc, hi_enc = self.encodable()
        if self.hard_range is not None:
            return self.hard_range
        ch = schema.CHANNELS.get(channel_of(self.name))
        if ch is None or ch.lo is None or ch.hi is None:
            return lo_enc, hi_enc
        margin = 0.25 * (ch.hi - ch.lo)
        return max(ch.lo - margin, lo_enc), min(ch.hi + margin, hi_enc)


@dataclass(frozen=True)
class FrameSpec:
    frame_id: int
    name: str
    sender: str
    signals: tuple[SignalSpec, ...]
    comment: str
    cycle_ms: int = 10


def _p(name: str) -> SignalSpec:  # absolute pressure, 2 Pa, 0 .. 524 kPa
    return SignalSpec(name, 18, 2.0)


def _t(name: str) -> SignalSpec:  # temperature, 0.025 K, 0 .. 1638 K
    return SignalSpec(name, 16, 0.025)


def _cam(name: str) -> SignalSpec:  # crank degrees, 0.005 deg, +-163 deg
    return SignalSpec(name, 16, 0.005, signed=True)


def _flow(name: str) -> SignalSpec:  # mass flow, 1e-7 kg/s, +-0.84 kg/s
    return SignalSpec(name, 24, 1e-7, signed=True)


def _mass(name: str) -> SignalSpec:  # gas mass, 2e-9 kg, 0 .. 33 g
    return SignalSpec(name, 24, 2e-9)


COMMAND_FRAMES: tuple[FrameSpec, ...] = (
    FrameSpec(0x100, "CELLCTL_CMD_ACT", HOST, (
        SignalSpec("cmd_throttle_deg", 16, 0.002, comment="throttle angle demand, 0 = closed stop"),
        SignalSpec("cmd_wastegate", 16, 2e-5, comment="wastegate opening demand, 0 closed .. 1 open"),
        SignalSpec("cmd_speed_demand_rpm", 16, 0.25, comment="dyno speed demand"),
        SignalSpec("mode", 4, 1.0, unit="", comment="SAFE: go to the safe state; RUN: follow the demands; "
                   "HOLD: keep the current demands", choices=MODES, hard_range=(0, 2)),
    ), "Actuator demands. Sent every control period; in lock-step operation each reception "
       "advances a simulated cell by one control period."),
    FrameSpec(0x101, "CELLCTL_CMD_CAM", HOST, (
        SignalSpec("cmd_ivo_deg", 16, 0.005, signed=True, comment="intake valve opening demand, deg before TDC"),
        SignalSpec("cmd_evc_deg", 16, 0.005, signed=True, comment="exhaust valve closing demand, deg after TDC"),
    ), "Cam phasing demands. Sent every control period, before CELLCTL_CMD_ACT."),
)

MEASUREMENT_FRAMES: tuple[FrameSpec, ...] = (
    FrameSpec(0x200, "CELL_MEAS_SPEED", CELL, (SignalSpec("speed_rpm", 20, 0.01),
                                               SignalSpec("speed_demand_rpm", 20, 0.01)), "Engine speed."),
    FrameSpec(0x201, "CELL_MEAS_AIR", CELL, (SignalSpec("mdot_maf_kg_s", 24, 1e-7),
                                             SignalSpec("n_tc_rpm", 20, 0.5)), "MAF and turbocharger speed."),
    FrameSpec(0x202, "CELL_MEAS_INTAKE", CELL, (_p("p_amb_pa"), _t("t_amb_k"), _p("p1_pa")),
              "Ambient and intake pipe."),
    FrameSpec(0x203, "CELL_MEAS_BOOST", CELL, (_p("p2_pa"), _t("t2_k"), _t("t1_k")),
              "Boost volume; intake pipe temperature."),
    FrameSpec(0x204, "CELL_MEAS_MANIFOLD", CELL, (_p("p_im_pa"), _t("t_im_k"), _t("t_c_out_k")),
              "Intake manifold; compressor outlet temperature."),
    FrameSpec(0x205, "CELL_MEAS_EXHAUST", CELL, (_p("p_em_pa"), _t("t_em_k")), "Exhaust manifold."),
    FrameSpec(0x206, "CELL_MEAS_ACT", CELL, (SignalSpec("throttle_deg", 16, 0.002),
                                             SignalSpec("wastegate", 16, 2e-5)), "Measured actuator positions."),
    FrameSpec(0x207, "CELL_MEAS_CAM", CELL, (_cam("ivo_deg"), _cam("evc_deg")), "Measured cam positions."),
)

STATUS_FRAME = FrameSpec(0x20F, "CELL_STATUS", CELL, (
    SignalSpec("cell_time_ms", 32, 1.0, unit="ms", comment="cell clock (simulated time for a simulator)",
               hard_range=(0, 2**32 - 2)),
    SignalSpec("cmd_counter_echo", 4, 1.0, unit="", comment="counter of the last CELLCTL_CMD_ACT acted on",
               hard_range=(0, 15)),
    SignalSpec("state", 4, 1.0, unit="", comment="cell state", choices=STATES, hard_range=(0, 3)),
), "Cell status. Sent after the measurement frames of each control period, so its arrival "
   "marks a complete set.")

TRUTH_FRAMES: tuple[FrameSpec, ...] = (
    FrameSpec(0x300, "SIM_TRUTH_FLOW", CELL, (_flow("true_mdot_c_kg_s"), _flow("true_mdot_th_kg_s")),
              "Simulator ground truth (simulated cells only)."),
    FrameSpec(0x301, "SIM_TRUTH_CYL", CELL, (_flow("true_mdot_cyl_kg_s"), SignalSpec("true_eta_v", 24, 1e-6, True)),
              "Simulator ground truth (simulated cells only)."),
    FrameSpec(0x302, "SIM_TRUTH_MASS", CELL, (_mass("true_m1_kg"), _mass("true_m2_kg")),
              "Simulator ground truth (simulated cells only)."),
    FrameSpec(0x303, "SIM_TRUTH_MANIFOLD", CELL, (_mass("true_m3_kg"), _t("true_t_im_k")),
              "Simulator ground truth (simulated cells only)."),
    FrameSpec(0x304, "SIM_TRUTH_STATE", CELL, (_p("true_p_im_pa"), _t("true_t1_k"), _t("true_t2_k")),
              "Simulator ground truth (simulated cells only)."),
)

ALL_FRAMES: tuple[FrameSpec, ...] = COMMAND_FRAMES + MEASUREMENT_FRAMES + (STATUS_FRAME,) + TRUTH_FRAMES


def check_layout() -> None:
    """Raise ValueError if a frame overflows its payload bits or a channel is missing."""
    for f in ALL_FRAMES:
        used = sum(s.bits for s in f.signals)
        if used > PAYLOAD_BITS:
            raise ValueError(f"{f.name}: {used} payload bits > {PAYLOAD_BITS}")
    seen: dict[str, str] = {}
    for f in ALL_FRAMES:
        for s in f.signals:
            if s.name in seen:
                raise ValueError(f"signal {s.name} is in {seen[s.name]} and {f.name}: a bus log "
                                 "would decode both to one channel")
            seen[s.name] = f.name
    carried = {s.name for f in MEASUREMENT_FRAMES + TRUTH_FRAMES for s in f.signals}
    missing = set(schema.SENSORS + schema.ACTUATORS + schema.TRUTH) - carried
    if missing:
        raise ValueError(f"channels without a CAN signal: {sorted(missing)}")


def build_database():
    """The cantools Database of :data:`ALL_FRAMES`."""
    from cantools.database.can import Database, Message, Node, Signal
    from cantools.database.conversion import BaseConversion

    check_layout()
    messages = []
    for f in ALL_FRAMES:
        receiver = CELL if f.sender == HOST else HOST
        signals, start = [], 0
        for s in f.signals:
            ch = schema.CHANNELS.get(channel_of(s.name))
            lo, hi = s.limits()
            signals.append(Signal(
                s.name, start, s.bits, is_signed=s.signed,
                conversion=BaseConversion.factory(scale=s.scale, offset=0, choices=s.choices),
                minimum=round(lo, 9), maximum=round(hi, 9),
                unit=s.unit if s.unit is not None else (ch.unit if ch else ""),
                comment=s.comment if s.comment is not None else (ch.description if ch else None),
                receivers=[receiver]))
            start += s.bits
        signals.append(Signal("counter", COUNTER_START, COUNTER_BITS, minimum=0, maximum=15, unit="",
                              comment="rolling counter, +1 per transmission", receivers=[receiver]))
        signals.append(Signal("crc", CRC_START, CRC_BITS, minimum=0, maximum=255, unit="",
                              comment="CRC-8 SAE J1850 over frame id (2 bytes LE) + bytes 0..6",
                              receivers=[receiver]))
        messages.append(Message(f.frame_id, f.name, 8, signals, comment=f.comment, senders=[f.sender],
                                cycle_time=f.cycle_ms, send_type="Cyclic",
                                dbc_specifics=_message_attributes(f)))
    nodes = [Node(HOST, "cellctl automation host"), Node(CELL, "test cell: ECU / automation system / simulated-ECU gateway")]
    return Database(messages, nodes=nodes, version="cellctl-1", dbc_specifics=_database_attributes())


SEND_TYPES = ["Cyclic", "NotUsed", "IfActive", "NoMsgSendType"]  # GenMsgSendType, Vector's usual order


def _attribute_definitions():
    from collections import OrderedDict

    from cantools.database.can.formats.dbc.dbc_attribute_definition import DbcAttributeDefinition as Def

    return OrderedDict([
        ("BusType", Def("BusType", default_value="CAN", kind=None, type_name="STRING")),
        ("GenMsgSendType", Def("GenMsgSendType", default_value="Cyclic", kind="BO_", type_name="ENUM",
                               choices=SEND_TYPES)),
        ("GenMsgCycleTime", Def("GenMsgCycleTime", default_value=0, kind="BO_", type_name="INT",
                                minimum=0, maximum=65535)),
    ])


def _database_attributes():
    from collections import OrderedDict

    from cantools.database.can.formats.dbc import DbcSpecifics
    from cantools.database.can.formats.dbc.dbc_attribute import DbcAttribute

    defs = _attribute_definitions()
    return DbcSpecifics(attributes=OrderedDict([("BusType", DbcAttribute("CAN", defs["BusType"]))]),
                        attribute_definitions=defs)


def _message_attributes(f: FrameSpec):
    from collections import OrderedDict

    from cantools.database.can.formats.dbc import DbcSpecifics
    from cantools.database.can.formats.dbc.dbc_attribute import DbcAttribute

    defs = _attribute_definitions()
    return DbcSpecifics(attributes=OrderedDict([
        ("GenMsgSendType", DbcAttribute(SEND_TYPES.index("Cyclic"), defs["GenMsgSendType"])),
        ("GenMsgCycleTime", DbcAttribute(f.cycle_ms, defs["GenMsgCycleTime"]))]))


def dbc_text() -> str:
    return build_database().as_dbc_string().replace("\r\n", "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Generate adapters/cellctl.dbc from adapters/can/layout.py.")
    parser.add_argument("--write", action="store_true", help=f"write {DBC_PATH} (default: print)")
    args = parser.parse_args(argv)
    text = dbc_text()
    if args.write:
        DBC_PATH.write_text(text)
        print(f"wrote {DBC_PATH}")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
