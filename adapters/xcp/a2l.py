"""The A2L of the simulated ECU (generated from :mod:`adapters.xcp.definitions`), and the
reader that takes any ECU's A2L apart with pya2ldb into :class:`EcuObject` records.

Only what a bypass master needs is read: each MEASUREMENT's and CHARACTERISTIC (VALUE)'s
address, data type, byte order, conversion and limits. Conversions an actuator or a
measurement of cellctl can use are the linear ones: IDENTICAL, LINEAR (COEFFS_LINEAR
a b: phys = a*raw + b) and RAT_FUNC with the linear subset of its COEFFS (raw = (b*phys
+ c) / f); any other conversion of a mapped object is refused with its name.
"""

from __future__ import annotations

import logging
import math
import tempfile
from pathlib import Path

from adapters.base import AdapterConfigError
from adapters.xcp import definitions as d
from adapters.xcp.definitions import EcuObject


def _quiet(record: logging.LogRecord) -> bool:
    return record.levelno >= logging.ERROR


_QUIET = _quiet  # a filter, kept by the logger when pya2l sets its level again


def _q(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _limits(obj: EcuObject) -> str:
    return f"{obj.lo:.9g} {obj.hi:.9g}"


def generate(project: str = "cellctl_sim_ecu") -> str:
    """A2L text (ASAP2 1.71) describing the simulated ECU's measurements and demands."""
    out = ["ASAP2_VERSION 1 71", f"/begin PROJECT {project} {_q('cellctl simulated engine ECU')}",
           '  /begin HEADER "" VERSION "1" /end HEADER',
           f"  /begin MODULE SIM_ECU {_q('simulated engine behind XCP (cellctl sim-xcp-ecu)')}",
           '    /begin A2ML block "IF_DATA" taggedunion if_data { "CELLCTL" struct { uint; }; }; /end A2ML',
           '    /begin MOD_COMMON "" BYTE_ORDER MSB_LAST ALIGNMENT_BYTE 1 ALIGNMENT_WORD 2 '
           'ALIGNMENT_LONG 4 ALIGNMENT_FLOAT32_IEEE 4 /end MOD_COMMON',
           '    /begin MOD_PAR ""',
           f'      /begin MEMORY_SEGMENT ecu_ram "ECU RAM" DATA RAM INTERN 0x{d.RAM_BASE:X} 0x{d.RAM_SIZE:X} '
           '-1 -1 -1 -1 -1 /end MEMORY_SEGMENT',
           '    /end MOD_PAR',
           '    /begin COMPU_METHOD CM_IDENTICAL "" IDENTICAL "%10.4" "" /end COMPU_METHOD']
    for obj in d.MEASUREMENTS + d.CHARACTERISTICS:
        if obj.compu_method != "CM_IDENTICAL":
            out.append(f"    /begin COMPU_METHOD {obj.compu_method} {_q('raw ' + obj.dtype + ' to ' + obj.unit)} "
                       f"LINEAR \"%10.4\" {_q(obj.unit)} COEFFS_LINEAR {obj.factor:.9g} {obj.offset:.9g} "
                       "/end COMPU_METHOD")
    for dtype in sorted({o.dtype for o in d.CHARACTERISTICS}):
        out.append(f"    /begin RECORD_LAYOUT RL_{dtype} FNC_VALUES 1 {dtype} COLUMN_DIR DIRECT /end RECORD_LAYOUT")
    for obj in d.MEASUREMENTS:
        out += [f"    /begin MEASUREMENT {obj.name} {_q(obj.description)} {obj.dtype} {obj.compu_method} 0 0 "
                f"{_limits(obj)}",
                f"      ECU_ADDRESS 0x{obj.address:X}", f"      PHYS_UNIT {_q(obj.unit)}",
                "    /end MEASUREMENT"]
    for obj in d.CHARACTERISTICS:
        out += [f"    /begin CHARACTERISTIC {obj.name} {_q(obj.description)} VALUE 0x{obj.address:X} RL_{obj.dtype} "
                f"0 {obj.compu_method} {_limits(obj)}", f"      PHYS_UNIT {_q(obj.unit)}", "    /end CHARACTERISTIC"]
    out += ["  /end MODULE", "/end PROJECT", ""]
    return "\n".join(line for line in out if line)


def write(path: str | Path) -> Path:
    """Write the simulated ECU's A2L to ``path``."""
    path = Path(path)
    path.write_text(generate(), encoding="latin-1")
    return path


def _conversion(cm, name: str) -> tuple[float, float]:
    """(factor, offset) of a linear COMPU_METHOD, phys = raw * factor + offset."""
    if cm is None or cm.conversionType == "IDENTICAL":
        return 1.0, 0.0
    if cm.conversionType == "LINEAR" and cm.coeffs_linear is not None:
        return float(cm.coeffs_linear.a), float(cm.coeffs_linear.b)
    if cm.conversionType == "RAT_FUNC" and cm.coeffs is not None:
        c = cm.coeffs
        if c.a == 0 and c.d == 0 and c.e == 0 and c.b != 0 and c.f != 0:  # raw = (b*phys + c) / f
            return float(c.f) / float(c.b), -float(c.c) / float(c.b)
    raise AdapterConfigError(f"A2L object {name}: conversion {cm.name} ({cm.conversionType}) is not linear; "
                             "cellctl maps IDENTICAL, LINEAR and linear RAT_FUNC conversions only")


def read(path: str | Path, names: set[str] | None = None) -> tuple[dict[str, EcuObject], str]:
    """(name -> EcuObject, struct byte order "<" or ">") of an A2L file's MEASUREMENTs and VALUE
    CHARACTERISTICs (only ``names`` if given).

    Raises AdapterConfigError for a file pya2ldb cannot parse.
    """
    import pya2l
    from pya2l import model

    for name in ("pya2l.A2LDB", "pya2l.AMLParser", "pya2l.IfDataParser"):
        logger = logging.getLogger(name)  # pya2l resets their levels to INFO on every parse
        if _QUIET not in logger.filters:
            logger.addFilter(_QUIET)
    path = Path(path)
    if not path.is_file():
        raise AdapterConfigError(f"A2L file {path}: no such file")
    with tempfile.TemporaryDirectory() as tmp:
        try:
            session = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR",
                                       output_dir=tmp, encoding="latin-1")
        except Exception as exc:  # noqa: BLE001 - the parser's errors are the file's
            raise AdapterConfigError(f"A2L file {path}: cannot parse it: {exc}") from None
        compu = {cm.name: cm for cm in session.query(model.CompuMethod).all()}
        layouts = {rl.name: rl for rl in session.query(model.RecordLayout).all()}
        byte_order = "<"
        common = session.query(model.ModCommon).first()
        if common is not None and common.byte_order is not None and common.byte_order.byteOrder in (
                "MSB_FIRST", "BIG_ENDIAN"):
            byte_order = ">"
        out: dict[str, EcuObject] = {}
        for m in session.query(model.Measurement).all():
            if names is not None and m.name not in names:
                continue
            if m.ecu_address is None:
                raise AdapterConfigError(f"A2L MEASUREMENT {m.name} has no ECU_ADDRESS")
            factor, offset = _conversion(compu.get(m.conversion), m.name)
            unit = m.phys_unit.unit if m.phys_unit is not None else getattr(compu.get(m.conversion), "unit", "")
            out[m.name] = EcuObject(m.name, int(m.ecu_address.address), str(m.datatype), unit or "",
                                    m.longIdentifier or "", factor, offset, float(m.lowerLimit),
                                    float(m.upperLimit))
        for c in session.query(model.Characteristic).all():
            if (names is not None and c.name not in names) or c.type != "VALUE":
                continue
            rl = layouts.get(c.deposit)
            if rl is None or rl.fnc_values is None:
                raise AdapterConfigError(f"A2L CHARACTERISTIC {c.name}: record layout {c.deposit} has no FNC_VALUES")
            factor, offset = _conversion(compu.get(c.conversion), c.name)
            unit = c.phys_unit.unit if c.phys_unit is not None else getattr(compu.get(c.conversion), "unit", "")
            out[c.name] = EcuObject(c.name, int(c.address), str(rl.fnc_values.datatype), unit or "",
                                    c.longIdentifier or "", factor, offset, float(c.lowerLimit), float(c.upperLimit))
        session.close()
    for obj in out.values():
        if obj.dtype not in d.DTYPE_SIZE:
            raise AdapterConfigError(f"A2L object {obj.name}: data type {obj.dtype} is not supported")
        if not (math.isfinite(obj.factor) and obj.factor != 0.0):
            raise AdapterConfigError(f"A2L object {obj.name}: conversion factor {obj.factor} is not usable")
    return out, byte_order
