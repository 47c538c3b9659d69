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
import re
import string
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cellctl.errors import UserError
from cellctl.export.grid import EMPTY, FILLED, INTERPOLATED, MEASURED, PRESSURE_UNITS, ExportGrid

DEFAULT_PREFIX = "ETAV"
DEFAULT_TEMPLATE = "{prefix}_IVO{ivo}_EVC{evc}"
DEFAULT_FUNCTION = "CELLCTL_ETAV"
# ASAP2 (ASAM MCD-2 MC) identifier, which DCM and CDFX labels must be to match an A2L:
# a letter or _, then letters, digits, _ and . (structure members); at most 1024 chars
LABEL_RULE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.]{0,1023}$")
TEMPLATE_FIELDS = {"prefix", "ivo", "evc", "n"}
FLAG_LETTER = {MEASURED: "M", INTERPOLATED: "I", FILLED: "F", EMPTY: "-"}


def check_label(name: str, what: str) -> str:
    """``name`` if it is a valid ASAP2 / DCM label, else a one-line UserError."""
    if not LABEL_RULE.match(name or ""):
        raise UserError(f"{what}: {name!r} is not a valid A2L/DCM label (a letter or _, then letters, "
                        "digits, _ or .; at most 1024 characters)")
    return name


@dataclass(frozen=True)
class Labels:
    """The names written into DCM / CDFX, settable to the A2L labels of the user's ECU.

    ``map_template`` names one cam point's map: fields ``{prefix}``, ``{ivo}``, ``{evc}``
    (``-10.5`` written ``m10p5``) and ``{n}`` (1-based cam point number), e.g.
    ``"KF_ETAV_CAM{n}"`` or the default ``"{prefix}_IVO{ivo}_EVC{evc}"``. ``speed_axis``
    and ``p_axis``, if given, are shared axes (DCM STUETZSTELLENVERTEILUNG, CDFX
    COM_AXIS) the maps refer to; ``function`` is the DCM FUNKTION / CDFX SW-FEATURE-REF.
    """

    prefix: str = DEFAULT_PREFIX
    map_template: str = DEFAULT_TEMPLATE
    speed_axis: str | None = None
    p_axis: str | None = None
    function: str = DEFAULT_FUNCTION

    def map_name(self, cam: int, ivo_deg: float, evc_deg: float) -> str:
        fields = {name for _, name, _, _ in string.Formatter().parse(self.map_template) if name is not None}
        unknown = fields - TEMPLATE_FIELDS
        if unknown:
            raise UserError(f"--name-template: unknown field {{{sorted(unknown)[0]}}} in {self.map_template!r} "
                            f"(fields: {', '.join('{' + f + '}' for f in sorted(TEMPLATE_FIELDS))})")
        name = self.map_template.format(prefix=self.prefix, ivo=_num_token(ivo_deg),
                                        evc=_num_token(evc_deg), n=cam + 1)
        return check_label(name, "--name-template")

    def check(self, grid: ExportGrid) -> list[str]:
        """Every map name of ``grid`` (checked, and distinct), after checking the others."""
        check_label(self.prefix, "--prefix")
        check_label(self.function, "--function")
        for name, what in ((self.speed_axis, "--axis-names"), (self.p_axis, "--axis-names")):
            if name is not None:
                check_label(name, what)
        names = [self.map_name(c, ivo, evc) for c, (ivo, evc) in enumerate(grid.cam_points)]
        taken = [n for n in (self.speed_axis, self.p_axis) if n]
        for i, n in enumerate(names):
            if n in names[:i] or n in taken:
                raise UserError(f"--name-template: {self.map_template!r} gives the label {n!r} twice: "
                                "include {ivo} and {evc} or {n}")
        if self.speed_axis and self.speed_axis == self.p_axis:
            raise UserError(f"--axis-names: the speed and p_im axes need two labels, not {self.p_axis!r} twice")
        return names


def flag_notes(grid: ExportGrid, cam: int, pressure_unit: str) -> list[str]:
    """Lines that mark, cell by cell, what is measured (M), interpolated (I) and filled (F),
    as the CSV's ``flag`` column does: one line per p_im breakpoint, one letter per speed."""
    flags = grid.flag[cam]
    if np.all(flags == MEASURED):
        return ["cells: all measured (on the analysis grid of a recorded sweep)"]
    out = [f"cells: M measured, I interpolated between measured points, F filled (not measured); "
           f"rows p_im [{pressure_unit}], columns speed {' '.join(fmt_axis(n) for n in grid.speeds_rpm)} rpm"]
    for j, p in enumerate(pressure_axis(grid, pressure_unit)):
        out.append(f"{fmt_axis(p)}: " + " ".join(FLAG_LETTER[str(f)] for f in flags[:, j]))
    n_i = int(np.count_nonzero(flags == INTERPOLATED))
    if n_i:
        out.append(f"interpolated ({n_i} cells): {grid.describe(INTERPOLATED, cam=cam, limit=50)}")
    return out


class EmptyCellsError(UserError):
    """The map has cells without data and the format cannot hold a gap."""


def _num_token(x: float) -> str:
    """A cam angle as identifier text: 20 -> ``20``, -10.5 -> ``m10p5``."""
    txt = f"{x:g}"
    return txt.replace("-", "m").replace(".", "p")


def map_name(prefix: str, ivo_deg: float, evc_deg: float) -> str:  # the default Labels' name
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
