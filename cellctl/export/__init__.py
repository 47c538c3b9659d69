"""eta_v map exports for calibration tools: tidy CSV, DCM 2.0, ASAM CDFX 2.0.

All three write one :class:`~cellctl.export.grid.ExportGrid`, the map resampled
onto chosen speed / p_im breakpoints, so they hold identical numbers per cell.
Gaps are flagged in the CSV and never silently filled in DCM/CDFX (the policy is
in :mod:`cellctl.export.common`).

>>> grid = resample_map(eta_map, speeds_rpm=[1000, 2000, 3000], p_im_pa=None)
>>> export_grid(grid, "csv", "map.csv")
"""

from __future__ import annotations

from pathlib import Path

from cellctl.export.common import DEFAULT_PREFIX, EmptyCellsError, Labels, map_name
from cellctl.export.grid import FILL_POLICIES, ExportGrid, parse_axis, resample_map

FORMATS: dict[str, str] = {"csv": ".csv", "dcm": ".dcm", "cdfx": ".cdfx"}

__all__ = ["DEFAULT_PREFIX", "EmptyCellsError", "ExportGrid", "FILL_POLICIES", "FORMATS", "Labels",
           "export_grid", "map_name", "parse_axis", "resample_map"]


def export_grid(grid: ExportGrid, fmt: str, path: Path, prefix: str = DEFAULT_PREFIX,
                pressure_unit: str = "kPa", header: dict[str, str] | None = None,
                labels: Labels | None = None) -> Path:
    """Write ``grid`` as ``fmt`` (``csv``, ``dcm`` or ``cdfx``) to ``path``; ``labels``:
    the DCM/CDFX map, axis and function names (default: ``<prefix>_IVO<ivo>_EVC<evc>``)."""
    if fmt == "csv":
        from cellctl.export.csv import write_csv

        return write_csv(grid, path, header)
    if fmt == "dcm":
        from cellctl.export.dcm import write_dcm

        return write_dcm(grid, path, prefix, pressure_unit, header, labels)
    if fmt == "cdfx":
        from cellctl.export.cdfx import write_cdfx

        name = (header or {}).get("campaign", "cellctl_eta_v")
        return write_cdfx(grid, path, prefix, pressure_unit, name=str(name), remarks=header, labels=labels)
    raise ValueError(f"format: {fmt!r} unknown; choose one of {', '.join(FORMATS)}")
