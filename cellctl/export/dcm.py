"""DCM 2.0 export (ETAS/Vector "Datenkonservierungsformat"): one map per cam point.

Layout written (several speeds)::

    * <provenance comment lines>
    KONSERVIERUNG_FORMAT 2.0

    FUNKTIONEN
      FKT CELLCTL_ETAV "" "eta_v maps measured by cellctl"
    END

    KENNFELD ETAV_IVO20_EVC10 <n_speed> <n_p>
    * <per-map comments: sweeps, cell flags M/I/F per p_im row, filled cells>
      LANGNAME "Volumetric efficiency, IVO 20 degCA / EVC 10 degCA (observer, dual-ramp averaged)"
      FUNKTION CELLCTL_ETAV
      EINHEIT_X "rpm"
      EINHEIT_Y "kPa"
      EINHEIT_W "-"
      ST/X   1000 2000 3000 ...          (speed breakpoints, <= 6 per line)
      ST/Y   30                          (one pressure breakpoint ...)
      WERT   0.712345 0.745678 ...       (... and eta_v at every speed for it)
      ...
    END

X is engine speed, Y manifold pressure (absolute, unit configurable), W eta_v.
A single speed is a curve over p_im: ``KENNLINIE <name> <n_p>`` with ``ST/X`` the
pressures. With axis labels (:class:`cellctl.export.common.Labels`) the axes are
written once as ``STUETZSTELLENVERTEILUNG`` and the maps become ``GRUPPENKENNFELD`` /
``GRUPPENKENNLINIE`` naming them in ``*SSTX`` / ``*SSTY`` lines, as INCA writes them.
Map names come from the label template (default ``<prefix>_IVO<ivo>_EVC<evc>``).
Empty cells: see :mod:`cellctl.export.common` (refused unless filled, filled and
interpolated cells marked in the map's comment lines).
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from cellctl.export.common import (DEFAULT_PREFIX, Labels, atomic_write_text, filled_note, flag_notes,
                                   fmt_axis, fmt_value, pressure_axis, require_no_empty)
from cellctl.export.grid import ExportGrid

FUNCTION = "CELLCTL_ETAV"
PER_LINE = 6  # values per ST/X / WERT line, as INCA and CANape write them


def _ascii_line(text) -> str:
    """One line of plain ASCII: older DCM readers assume a single-byte code page."""
    return " ".join(str(text).split()).encode("ascii", "replace").decode("ascii")


def _lines(keyword: str, items: list[str]) -> list[str]:
    return [f"  {keyword:<6} " + " ".join(items[i:i + PER_LINE]) for i in range(0, len(items), PER_LINE)]


def _axis_block(name: str, unit: str, values, long_name: str, function: str) -> list[str]:
    return ([f"STUETZSTELLENVERTEILUNG {name} {len(values)}", f'  LANGNAME "{long_name}"',
             f"  FUNKTION {function}", f'  EINHEIT_X "{unit}"']
            + _lines("ST/X", [fmt_axis(v) for v in values]) + ["END", ""])


def dcm_text(grid: ExportGrid, prefix: str = DEFAULT_PREFIX, pressure_unit: str = "kPa",
             header: dict[str, str] | None = None, labels: Labels | None = None) -> str:
    """The DCM file content for ``grid`` (raises EmptyCellsError if cells are empty)."""
    require_no_empty(grid, "DCM")
    labels = labels or Labels(prefix=prefix)
    names = labels.check(grid)
    curve = grid.speeds_rpm.size == 1
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    out = [f"* eta_v maps exported by cellctl {stamp}", f"* method: {grid.method}, dual-ramp averaged",
           f"* X: engine speed [rpm]; Y: intake manifold pressure, absolute [{pressure_unit}]; "
           "W: volumetric efficiency [-]" if not curve else
           f"* one speed ({fmt_axis(grid.speeds_rpm[0])} rpm): curves over X: intake manifold "
           f"pressure, absolute [{pressure_unit}]; W: volumetric efficiency [-]"]
    out += [f"* {_ascii_line(k)}: {_ascii_line(v)}" for k, v in (header or {}).items()]
    out += ["", "KONSERVIERUNG_FORMAT 2.0", "", "FUNKTIONEN",
            f'  FKT {labels.function} "" "eta_v maps measured by cellctl"', "END", ""]
    p_axis = pressure_axis(grid, pressure_unit)
    if labels.speed_axis and not curve:
        out += _axis_block(labels.speed_axis, "rpm", grid.speeds_rpm, "engine speed", labels.function)
    if labels.p_axis:
        out += _axis_block(labels.p_axis, pressure_unit, p_axis, "intake manifold pressure, absolute",
                           labels.function)
    for c, name in enumerate(names):
        out += _map_block(grid, c, name, p_axis, pressure_unit, labels, curve)
    return "\n".join(out)


def _map_block(grid, c, name, p_axis, pressure_unit, labels, curve) -> list[str]:
    group = bool(labels.p_axis) and (curve or bool(labels.speed_axis))
    if curve:
        head = f"{'GRUPPENKENNLINIE' if group else 'KENNLINIE'} {name} {p_axis.size}"
    else:
        head = f"{'GRUPPENKENNFELD' if group else 'KENNFELD'} {name} {grid.speeds_rpm.size} {p_axis.size}"
    out = [head]
    ids = sorted({i for s in grid.sweep_id[c].ravel() for i in str(s).split("+") if i})
    out.append(f"* sweeps: {', '.join(ids) if ids else '-'}")
    out += [f"* {line}" for line in flag_notes(grid, c, pressure_unit)]
    note = filled_note(grid, c)
    if note:
        out.append(f"* {note}")
    at = f" at {fmt_axis(grid.speeds_rpm[0])} rpm" if curve else ""
    out.append(f'  LANGNAME "Volumetric efficiency, {grid.cam_label(c)}{at} '
               f'({grid.method}, dual-ramp averaged)"')
    out.append(f"  FUNKTION {labels.function}")
    if curve:
        out += [f'  EINHEIT_X "{pressure_unit}"', '  EINHEIT_W "-"']
        if group:
            out.append(f"*SSTX {labels.p_axis}")
        out += _lines("ST/X", [fmt_axis(p) for p in p_axis])
        out += _lines("WERT", [fmt_value(v, grid.decimals) for v in np.ravel(grid.eta_v[c, 0, :])])
        return out + ["END", ""]
    out += ['  EINHEIT_X "rpm"', f'  EINHEIT_Y "{pressure_unit}"', '  EINHEIT_W "-"']
    if group:
        out += [f"*SSTX {labels.speed_axis}", f"*SSTY {labels.p_axis}"]
    out += _lines("ST/X", [fmt_axis(n) for n in grid.speeds_rpm])
    for j, p in enumerate(p_axis):
        out.append(f"  ST/Y   {fmt_axis(p)}")
        out += _lines("WERT", [fmt_value(v, grid.decimals) for v in grid.eta_v[c, :, j]])
    return out + ["END", ""]


def write_dcm(grid: ExportGrid, path: Path, prefix: str = DEFAULT_PREFIX, pressure_unit: str = "kPa",
              header: dict[str, str] | None = None, labels: Labels | None = None) -> Path:
    """Write the DCM file atomically (nothing is written when cells are empty)."""
    return atomic_write_text(Path(path), dcm_text(grid, prefix, pressure_unit, header, labels))
