"""DCM 2.0 export (ETAS/Vector "Datenkonservierungsformat"): one KENNFELD per cam point.

Layout written::

    * <provenance comment lines>
    KONSERVIERUNG_FORMAT 2.0

    FUNKTIONEN
      FKT CELLCTL_ETAV "" "eta_v maps measured by cellctl"
    END

    KENNFELD ETAV_IVO20_EVC10 <n_speed> <n_p>
    * <per-map comments: sweeps, filled cells>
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
Map names are ``<prefix>_IVO<ivo>_EVC<evc>`` (:func:`cellctl.export.common.map_name`).
Empty cells: see :mod:`cellctl.export.common` (refused unless filled, filled cells
named in the map's comment lines).
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

from cellctl.export.common import (DEFAULT_PREFIX, atomic_write_text, filled_note, fmt_axis,
                                   fmt_value, map_name, pressure_axis, require_no_empty)
from cellctl.export.grid import ExportGrid

FUNCTION = "CELLCTL_ETAV"
PER_LINE = 6  # values per ST/X / WERT line, as INCA and CANape write them


def _ascii_line(text) -> str:
    """One line of plain ASCII: older DCM readers assume a single-byte code page."""
    return " ".join(str(text).split()).encode("ascii", "replace").decode("ascii")


def _lines(keyword: str, items: list[str]) -> list[str]:
    return [f"  {keyword:<6} " + " ".join(items[i:i + PER_LINE]) for i in range(0, len(items), PER_LINE)]


def dcm_text(grid: ExportGrid, prefix: str = DEFAULT_PREFIX, pressure_unit: str = "kPa",
             header: dict[str, str] | None = None) -> str:
    """The DCM file content for ``grid`` (raises EmptyCellsError if cells are empty)."""
    require_no_empty(grid, "DCM")
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    out = [f"* eta_v maps exported by cellctl {stamp}", f"* method: {grid.method}, dual-ramp averaged",
           f"* X: engine speed [rpm]; Y: intake manifold pressure, absolute [{pressure_unit}]; "
           "W: volumetric efficiency [-]"]
    out += [f"* {_ascii_line(k)}: {_ascii_line(v)}" for k, v in (header or {}).items()]
    out += ["", "KONSERVIERUNG_FORMAT 2.0", "", "FUNKTIONEN",
            f'  FKT {FUNCTION} "" "eta_v maps measured by cellctl"', "END", ""]
    p_axis = pressure_axis(grid, pressure_unit)
    for c, (ivo, evc) in enumerate(grid.cam_points):
        name = map_name(prefix, ivo, evc)
        out.append(f"KENNFELD {name} {grid.speeds_rpm.size} {p_axis.size}")
        ids = sorted({i for s in grid.sweep_id[c].ravel() for i in str(s).split("+") if i})
        out.append(f"* sweeps: {', '.join(ids) if ids else '-'}")
        note = filled_note(grid, c)
        if note:
            out.append(f"* {note}")
        out.append(f'  LANGNAME "Volumetric efficiency, {grid.cam_label(c)} '
                   f'({grid.method}, dual-ramp averaged)"')
        out.append(f"  FUNKTION {FUNCTION}")
        out.append('  EINHEIT_X "rpm"')
        out.append(f'  EINHEIT_Y "{pressure_unit}"')
        out.append('  EINHEIT_W "-"')
        out += _lines("ST/X", [fmt_axis(n) for n in grid.speeds_rpm])
        for j, p in enumerate(p_axis):
            out.append(f"  ST/Y   {fmt_axis(p)}")
            out += _lines("WERT", [fmt_value(v, grid.decimals) for v in grid.eta_v[c, :, j]])
        out += ["END", ""]
    return "\n".join(out)


def write_dcm(grid: ExportGrid, path: Path, prefix: str = DEFAULT_PREFIX, pressure_unit: str = "kPa",
              header: dict[str, str] | None = None) -> Path:
    """Write the DCM file atomically (nothing is written when cells are empty)."""
    return atomic_write_text(Path(path), dcm_text(grid, prefix, pressure_unit, header))
