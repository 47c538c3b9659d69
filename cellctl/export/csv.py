"""Tidy CSV export: one row per (cam point, speed, p_im) cell, gaps flagged, never filled.

Columns
-------
``ivo_deg, evc_deg`` cam point [degCA]; ``speed_rpm`` [rpm]; ``p_im_pa`` [Pa, absolute];
``eta_v`` [-] (empty where there is no data); ``flag`` (``measured``,
``interpolated``, ``filled``, ``empty``: see :mod:`cellctl.export.grid`);
``coverage`` (samples behind the value; 0 for filled/empty cells); ``sweep_id``
(``+``-joined when interpolated from several sweeps); ``method`` (eta_v estimate).

Lines starting with ``#`` at the top are provenance comments; read the file with
``pandas.read_csv(path, comment="#")``.
"""

from __future__ import annotations

import io
from pathlib import Path

import pandas as pd

from cellctl.export.common import atomic_write_text, fmt_axis, fmt_value
from cellctl.export.grid import ExportGrid

COLUMNS = ("ivo_deg", "evc_deg", "speed_rpm", "p_im_pa", "eta_v", "flag", "coverage",
           "sweep_id", "method")


def grid_to_frame(grid: ExportGrid) -> pd.DataFrame:
    """The grid as a tidy DataFrame with :data:`COLUMNS` (eta_v NaN where empty)."""
    rows = []
    for c, (ivo, evc) in enumerate(grid.cam_points):
        for s, n in enumerate(grid.speeds_rpm):
            for j, p in enumerate(grid.p_im_pa):
                rows.append((ivo, evc, float(n), float(p), float(grid.eta_v[c, s, j]),
                             str(grid.flag[c, s, j]), float(grid.coverage[c, s, j]),
                             str(grid.sweep_id[c, s, j]), grid.method_of(c, s, j)))
    return pd.DataFrame(rows, columns=list(COLUMNS))


def write_csv(grid: ExportGrid, path: Path, header: dict[str, str] | None = None) -> Path:
    """Write the tidy CSV (module docstring) atomically; returns ``path``."""
    buf = io.StringIO()
    for k, v in (header or {}).items():
        buf.write(f"# {k}: {' '.join(str(v).split())}\n")  # one line each, whatever the name holds
    buf.write(",".join(COLUMNS) + "\n")
    d = grid.decimals
    for c, (ivo, evc) in enumerate(grid.cam_points):
        for s, n in enumerate(grid.speeds_rpm):
            for j, p in enumerate(grid.p_im_pa):
                eta = grid.eta_v[c, s, j]
                eta_txt = "" if eta != eta else fmt_value(eta, d)
                sid = str(grid.sweep_id[c, s, j]).replace(",", ";")
                buf.write(",".join((fmt_axis(ivo), fmt_axis(evc), fmt_axis(n), fmt_axis(p), eta_txt,
                                    str(grid.flag[c, s, j]), fmt_axis(grid.coverage[c, s, j]),
                                    sid, grid.method_of(c, s, j).replace(",", ";"))) + "\n")
    return atomic_write_text(Path(path), buf.getvalue())
