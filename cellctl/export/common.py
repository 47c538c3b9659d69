"""What the three writers share: map names, number format, the empty-cell policy, atomic files.

Empty-cell policy (DCM and CDFX)
--------------------------------
DCM and CDFX have no "no data" value: every cell of a KENNFELD / MAP is a number
that a calibration tool will flash into an ECU. A sentinel (0, -1, 9999) would be
read as a real eta_v by every tool and, if overlooked, would end up fuelling an
engine, so we never write one. Instead:

* by default the export **refuses** when any cell is empty, with one line that names
  the empty cells per speed curve and says how to proceed;
* with ``fill="nearest-p"`` (``--fill nearest-p``) empty cells hold the nearest
  measured value of their own speed curve (see :mod:`cellctl.export.grid`), and
  every filled cell is named inside the file (DCM comment lines, CDFX
  ``SW-CS-HISTORY`` remark) so the gap survives the round trip into the tool;
* a speed curve with no data at all (a failed sweep) cannot be filled; export it by
  re-running the sweep or by leaving that speed out with ``--speeds``.

The CSV can hold gaps, so it always writes every cell with its ``flag``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cellctl.errors import UserError
from cellctl.export.grid import EMPTY, FILLED, PRESSURE_UNITS, ExportGrid

DEFAULT_PREFIX = "ETAV"


class EmptyCellsError(UserError):
    """The map has cells without data and the format cannot hold a gap."""


def _num_token(x: float) -> str:
    """A cam angle as identifier text: 20 -> ``20``, -10.5 -> ``m10p5``."""
    txt = f"{x:g}"
    return txt.replace("-", "m").replace(".", "p")


def map_name(prefix: str, ivo_deg: float, evc_deg: float) -> str:
    """ECU label of one cam point's map: ``<prefix>_IVO<ivo>_EVC<evc>``.

    Minus signs become ``m`` and decimal points ``p`` so the name is a valid
    A2L/C identifier: ``ETAV_IVOm10p5_EVC20`` is IVO -10.5, EVC 20 degCA.
    """
    if not prefix or not (prefix[0].isalpha() or prefix[0] == "_") or not all(
        ch.isalnum() or ch == "_" for ch in prefix
    ):
        raise UserError(f"prefix: {prefix!r} is not a valid label prefix (letters, digits, _; "
                        "starts with a letter)")
    return f"{prefix}_IVO{_num_token(ivo_deg)}_EVC{_num_token(evc_deg)}"


def fmt_value(x: float, decimals: int) -> str:
    """A map value as written in every format (fixed decimals, exactly re-readable)."""
    return f"{float(x):.{decimals}f}"


def fmt_axis(x: float) -> str:
    """An axis breakpoint: shortest text that reads back to the same float."""
    x = float(x)
    return str(int(x)) if x.is_integer() and abs(x) < 1e15 else repr(x)


def pressure_scale(unit: str) -> float:
    """Pa per ``unit``; one-line UserError for an unknown unit."""
    try:
        return PRESSURE_UNITS[unit]
    except KeyError:
        raise UserError(f"pressure unit: {unit!r} unknown; choose one of "
                        f"{', '.join(PRESSURE_UNITS)}") from None


def pressure_axis(grid: ExportGrid, unit: str) -> np.ndarray:
    """The grid's p_im breakpoints in ``unit``, rounded to 6 significant decimals."""
    return np.round(grid.p_im_pa / pressure_scale(unit), 6)


def require_no_empty(grid: ExportGrid, fmt: str) -> None:
    """Refuse (EmptyCellsError, one line) when ``grid`` still has empty cells."""
    n_empty = int(np.count_nonzero(grid.flag == EMPTY))
    if n_empty == 0:
        return
    hint = ("no sweep reached those pressures or a sweep is missing: narrow the axes with "
            "--speeds/--p-im, re-run the sweeps, or pass --fill nearest-p to hold the nearest "
            "measured p_im of each curve (named in the file)")
    if any(np.all(grid.flag[c, s] == EMPTY) for c in range(grid.flag.shape[0])
           for s in range(grid.flag.shape[1])):
        hint = ("a whole speed curve has no data (failed or missing sweep): re-run it or leave "
                "that speed out with --speeds; --fill nearest-p only fills within a curve")
    raise EmptyCellsError(
        f"{fmt} cannot hold empty cells and {n_empty} of {grid.flag.size} have no data "
        f"({grid.describe(EMPTY)}): {hint}"
    )


def filled_note(grid: ExportGrid, cam: int) -> str | None:
    """Text naming the filled cells of one cam point, or None."""
    if not np.any(grid.flag[cam] == FILLED):
        return None
    return ("NOT MEASURED, held from the nearest measured p_im of the same curve (--fill "
            f"nearest-p): {grid.describe(FILLED, cam=cam, limit=50)}")


def atomic_write_text(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` via ``path.part`` + fsync + rename (never a half file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path
