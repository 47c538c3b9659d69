"""CDFX export: ASAM CDF 2.0 XML, one ``SW-INSTANCE`` of category ``MAP`` per cam point.

Structure written (element order as in the CDF 2.0 DTD)::

    MSRSW
      SHORT-NAME, CATEGORY CDF20
      SW-SYSTEMS/SW-SYSTEM
        SHORT-NAME cellctl
        SW-INSTANCE-SPEC/SW-INSTANCE-TREE
          SHORT-NAME <campaign>, CATEGORY NO_VCD
          SW-INSTANCE                                  (one per cam point)
            SHORT-NAME ETAV_IVO20_EVC10, LONG-NAME, CATEGORY MAP
            SW-VALUE-CONT
              UNIT-DISPLAY-NAME -
              SW-ARRAYSIZE  V n_speed, V n_p
              SW-VALUES-PHYS
                VG  LABEL <speed>  V eta_v(speed, p_1) ... V eta_v(speed, p_n)   (one VG per speed)
            SW-AXIS-CONTS
              SW-AXIS-CONT  CATEGORY STD_AXIS, UNIT-DISPLAY-NAME rpm, SW-ARRAYSIZE, SW-VALUES-PHYS V...
              SW-AXIS-CONT  CATEGORY STD_AXIS, UNIT-DISPLAY-NAME kPa, SW-ARRAYSIZE, SW-VALUES-PHYS V...
            SW-CS-HISTORY/CS-ENTRY                    (provenance; names filled cells)
              STATE, DATE, CSUS cellctl, REMARK/P ...

The first axis is engine speed, the second manifold pressure; the values are
grouped per speed breakpoint (one ``VG`` each), as calibration tools write MAPs.
A single speed is a ``CURVE`` over manifold pressure (one axis, plain ``V`` values).
Each instance carries ``SW-FEATURE-REF`` (the DCM's FUNKTION). With axis labels
(:class:`cellctl.export.common.Labels`) the axes are ``COM_AXIS`` instances of their
own, referred to by ``SW-INSTANCE-REF``. The REMARK marks every cell measured (M),
interpolated (I) or filled (F), as the CSV's flag column does.
Empty cells: see :mod:`cellctl.export.common`.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from datetime import datetime, timezone
from pathlib import Path

from cellctl.export.common import (DEFAULT_PREFIX, Labels, atomic_write_text, filled_note, flag_notes,
                                   fmt_axis, fmt_value, pressure_axis, require_no_empty)
from cellctl.export.grid import ExportGrid

DOCTYPE = ('<!DOCTYPE MSRSW PUBLIC "-//ASAM//DTD CALIBRATION DATA FORMAT:V2.0.0:LAI:IAI:XML:'
           'CDF200.XSD//EN" "cdf_v2.0.0.sl.dtd">')


def _text(parent: ET.Element, tag: str, text: str) -> ET.Element:
    el = ET.SubElement(parent, tag)
    el.text = text
    return el


def _values(parent: ET.Element, tag: str, items: list[str]) -> ET.Element:
    el = ET.SubElement(parent, tag)
    for t in items:
        _text(el, "V", t)
    return el


def _com_axis(tree: ET.Element, name: str, unit: str, pts, long_name: str, function: str) -> None:
    inst = ET.SubElement(tree, "SW-INSTANCE")
    _text(inst, "SHORT-NAME", name)
    _text(inst, "LONG-NAME", long_name)
    _text(inst, "CATEGORY", "COM_AXIS")
    _text(inst, "SW-FEATURE-REF", function)
    cont = ET.SubElement(inst, "SW-VALUE-CONT")
    _text(cont, "UNIT-DISPLAY-NAME", unit)
    _values(cont, "SW-ARRAYSIZE", [str(len(pts))])
    _values(cont, "SW-VALUES-PHYS", [fmt_axis(x) for x in pts])


def _axis(axes: ET.Element, unit: str, pts, shared: str | None) -> None:
    ax = ET.SubElement(axes, "SW-AXIS-CONT")
    _text(ax, "CATEGORY", "COM_AXIS" if shared else "STD_AXIS")
    _text(ax, "UNIT-DISPLAY-NAME", unit)
    if shared:
        _text(ax, "SW-INSTANCE-REF", shared)
    _values(ax, "SW-ARRAYSIZE", [str(len(pts))])
    _values(ax, "SW-VALUES-PHYS", [fmt_axis(x) for x in pts])


def cdfx_tree(grid: ExportGrid, prefix: str = DEFAULT_PREFIX, pressure_unit: str = "kPa",
              name: str = "cellctl_eta_v", remarks: dict[str, str] | None = None,
              labels: Labels | None = None) -> ET.ElementTree:
    """The CDF 2.0 document for ``grid`` (raises EmptyCellsError if cells are empty)."""
    require_no_empty(grid, "CDFX")
    labels = labels or Labels(prefix=prefix)
    names = labels.check(grid)
    curve = grid.speeds_rpm.size == 1
    name = re.sub(r"[^A-Za-z0-9_]", "_", name) or "cellctl_eta_v"  # SHORT-NAME is an identifier
    if not (name[0].isalpha() or name[0] == "_"):
        name = f"_{name}"
    now = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    root = ET.Element("MSRSW")
    _text(root, "SHORT-NAME", name)
    _text(root, "CATEGORY", "CDF20")
    system = ET.SubElement(ET.SubElement(root, "SW-SYSTEMS"), "SW-SYSTEM")
    _text(system, "SHORT-NAME", "cellctl")
    tree = ET.SubElement(ET.SubElement(system, "SW-INSTANCE-SPEC"), "SW-INSTANCE-TREE")
    _text(tree, "SHORT-NAME", name)
    _text(tree, "CATEGORY", "NO_VCD")
    p_axis = pressure_axis(grid, pressure_unit)
    speed_ref = labels.speed_axis if (labels.speed_axis and labels.p_axis and not curve) else None
    p_ref = labels.p_axis if (labels.p_axis and (curve or labels.speed_axis)) else None
    if speed_ref:
        _com_axis(tree, speed_ref, "rpm", grid.speeds_rpm, "engine speed", labels.function)
    if p_ref:
        _com_axis(tree, p_ref, pressure_unit, p_axis, "intake manifold pressure, absolute", labels.function)
    for c, label in enumerate(names):
        inst = ET.SubElement(tree, "SW-INSTANCE")
        _text(inst, "SHORT-NAME", label)
        at = f" at {fmt_axis(grid.speeds_rpm[0])} rpm" if curve else ""
        _text(inst, "LONG-NAME", f"Volumetric efficiency, {grid.cam_label(c)}{at} "
                                 f"({grid.method}, dual-ramp averaged)")
        _text(inst, "CATEGORY", "CURVE" if curve else "MAP")
        _text(inst, "SW-FEATURE-REF", labels.function)
        cont = ET.SubElement(inst, "SW-VALUE-CONT")
        _text(cont, "UNIT-DISPLAY-NAME", "-")
        if curve:
            _values(cont, "SW-ARRAYSIZE", [str(p_axis.size)])
            _values(cont, "SW-VALUES-PHYS", [fmt_value(v, grid.decimals) for v in grid.eta_v[c, 0, :]])
        else:
            _values(cont, "SW-ARRAYSIZE", [str(grid.speeds_rpm.size), str(p_axis.size)])
            phys = ET.SubElement(cont, "SW-VALUES-PHYS")
            for s, n in enumerate(grid.speeds_rpm):
                vg = ET.SubElement(phys, "VG")
                _text(vg, "LABEL", fmt_axis(n))
                for v in grid.eta_v[c, s, :]:
                    _text(vg, "V", fmt_value(v, grid.decimals))
        axes = ET.SubElement(inst, "SW-AXIS-CONTS")
        if not curve:
            _axis(axes, "rpm", grid.speeds_rpm, speed_ref)
        _axis(axes, pressure_unit, p_axis, p_ref)
        entry = ET.SubElement(ET.SubElement(inst, "SW-CS-HISTORY"), "CS-ENTRY")
        note = filled_note(grid, c)
        # A measured map is preliminary until an engineer has reviewed it in the tool.
        _text(entry, "STATE", "prelimcalibrated")
        _text(entry, "DATE", now)
        _text(entry, "CSUS", "cellctl")
        remark = ET.SubElement(entry, "REMARK")
        ids = sorted({i for sid in grid.sweep_id[c].ravel() for i in str(sid).split("+") if i})
        _text(remark, "P", f"sweeps: {', '.join(ids) if ids else '-'}")
        for k, v in (remarks or {}).items():
            _text(remark, "P", f"{k}: {v}")
        for line in flag_notes(grid, c, pressure_unit):
            _text(remark, "P", line)
        if note:
            _text(remark, "P", note)
    ET.indent(root, space="  ")
    return ET.ElementTree(root)


def cdfx_text(grid: ExportGrid, prefix: str = DEFAULT_PREFIX, pressure_unit: str = "kPa",
              name: str = "cellctl_eta_v", remarks: dict[str, str] | None = None,
              labels: Labels | None = None) -> str:
    body = ET.tostring(cdfx_tree(grid, prefix, pressure_unit, name, remarks, labels).getroot(),
                       encoding="unicode")
    return f'<?xml version="1.0" encoding="UTF-8"?>\n{DOCTYPE}\n{body}\n'


def write_cdfx(grid: ExportGrid, path: Path, prefix: str = DEFAULT_PREFIX, pressure_unit: str = "kPa",
               name: str = "cellctl_eta_v", remarks: dict[str, str] | None = None,
               labels: Labels | None = None) -> Path:
    """Write the CDFX file atomically (nothing is written when cells are empty)."""
    return atomic_write_text(Path(path), cdfx_text(grid, prefix, pressure_unit, name, remarks, labels))
