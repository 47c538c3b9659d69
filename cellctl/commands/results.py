"""``cellctl report`` (the campaign's HTML report) and ``cellctl export`` (the eta_v map for
calibration tools: CSV, DCM, CDFX). Both read a state directory; neither changes it,
except ``report`` writing into ``STATE_DIR/report/``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from cellctl.cli_app import app
from cellctl.errors import UserError


@app.command("report")
def report_cmd(
    state_dir: Path = typer.Argument(..., help="The campaign's state directory (holds journal.sqlite)."),
    out: Optional[Path] = typer.Option(None, "--out", help="HTML file to write "
                                       "(default: STATE_DIR/report/index.html); figures go beside it."),
    embed: bool = typer.Option(False, "--embed", help="Embed every figure (one portable HTML file)."),
    method: Optional[str] = typer.Option(None, "--method", help="eta_v estimate of the map: observer | "
                                         "observer_tlc | maf (default: the campaign's: observer_tlc for a "
                                         "ramp_s = \"auto\" search with it, else observer)."),
) -> None:
    """Build the campaign's HTML report (summary, eta_v map, sweep table, events, figures)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from cellctl.report import build_report

    _check_method(method)
    with Progress(TextColumn("figures"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.description}"),
                  transient=True) as bar:
        task = bar.add_task("", total=None)

        def progress(done, total, sweep_id):
            bar.update(task, completed=done, total=total, description=sweep_id or "")

        try:
            path = build_report(state_dir, out=out, progress=progress, embed=embed, method=method)
        except OSError as exc:  # --out in a missing/unwritable place, or a read-only state dir
            raise UserError(_write_error("report", exc)) from None
    typer.echo(str(path))


def _write_error(what: str, exc: OSError) -> str:
    return f"cannot write the {what}: {exc.filename or ''}: {exc.strerror or exc}"


def _check_method(method: str | None) -> None:
    if method is not None and method not in ("observer", "observer_tlc", "maf", "observer_uie", "actual"):
        raise UserError(f"--method: {method!r} unknown; choose observer, observer_tlc or maf "
                        "(observer_uie and actual where the results have them)")


def _check_axes_meet_the_data(eta_map, speed_axis, p_axis) -> None:
    """A breakpoint axis with no point inside the measured range is a mistake (most often
    a unit: ``--p-im 0.4:1.6:0.1`` is 0.4-1.6 kPa), not a file of empty cells."""
    import numpy as np

    values = np.asarray(eta_map.eta_v, dtype=float)
    has = np.isfinite(values)
    if not has.any():
        return  # no data at all: the formats say so themselves
    for axis, native, dim, name, scale, unit, hint in (
            (speed_axis, eta_map.speeds_rpm, (0, 2), "--speeds", 1.0, "rpm", ""),
            (p_axis, eta_map.p_im_pa, (0, 1), "--p-im", 1e3, "kPa",
             "; a number without a unit is kPa (30:230:10, or 0.3:2.3:0.1bar)")):
        if axis is None:
            continue
        native = np.asarray(native, dtype=float)[has.any(axis=dim)]
        lo, hi = native.min(), native.max()
        if not np.any((axis >= lo - 1e-9 * abs(lo)) & (axis <= hi + 1e-9 * abs(hi))):
            raise UserError(f"{name}: {axis.min() / scale:g} .. {axis.max() / scale:g} {unit} lies outside "
                            f"the measured range {lo / scale:g} .. {hi / scale:g} {unit}{hint}")


@app.command("export")
def export_cmd(
    state_dir: Path = typer.Argument(..., help="The campaign's state directory (holds journal.sqlite)."),
    fmt: str = typer.Option("csv", "--format", "-f", help="csv | dcm | cdfx."),
    out: Optional[Path] = typer.Option(None, "--out", help="File to write (default: "
                                       "STATE_DIR/export/eta_v_<method>.<ext>)."),
    speeds: Optional[str] = typer.Option(None, "--speeds", help="Speed breakpoints in rpm: "
                                         "1000,2000,3000 or start:stop:step (default: the measured speeds)."),
    p_im: Optional[str] = typer.Option(None, "--p-im", help="Manifold-pressure breakpoints, kPa absolute "
                                       "unless a unit is given: 30,50,80 or 30:230:10 or 0.3:2.3:0.1bar "
                                       "(default: the analysis grid). A grid outside the measured range is an error."),
    method: Optional[str] = typer.Option(None, "--method", help="eta_v estimate: observer | observer_tlc | "
                                         "maf (default: the campaign's, as the report)."),
    fill: Optional[str] = typer.Option(None, "--fill", help="nearest-p: hold the nearest measured p_im of "
                                       "the same speed curve in empty cells (marked F in the file); none: "
                                       "refuse empty cells. Default: nearest-p for DCM/CDFX (which cannot "
                                       "hold a gap), none for CSV (which flags them)."),
    prefix: str = typer.Option("ETAV", "--prefix", help="Map name prefix: <prefix>_IVO<ivo>_EVC<evc>."),
    name_template: str = typer.Option("{prefix}_IVO{ivo}_EVC{evc}", "--name-template", help="DCM/CDFX map "
                                      "label per cam point, to match your A2L: fields {prefix} {ivo} {evc} "
                                      "{n} (cam point number), e.g. KF_ETAV_CAM{n}. Checked against the "
                                      "A2L/DCM naming rules."),
    axis_names: Optional[str] = typer.Option(None, "--axis-names", help="SPEED_AXIS,PIM_AXIS: A2L labels of "
                                             "shared axes (DCM STUETZSTELLENVERTEILUNG, CDFX COM_AXIS); "
                                             "default: axes inside each map."),
    function: str = typer.Option("CELLCTL_ETAV", "--function", help="DCM FUNKTION / CDFX SW-FEATURE-REF."),
    pressure_unit: str = typer.Option("kPa", "--pressure-unit", help="Unit of the DCM/CDFX pressure "
                                      "axis: Pa | hPa | kPa | bar."),
) -> None:
    """Export the eta_v map, one table per cam point, for calibration tools."""
    from cellctl.export import FILL_POLICIES, FORMATS, export_grid, parse_axis, resample_map
    from cellctl.export.common import pressure_scale
    from cellctl.report.state import campaign_map, declared_estimate, load_state

    if fmt not in FORMATS:
        raise UserError(f"--format: {fmt!r} unknown; choose one of {', '.join(FORMATS)}")
    if fill is not None and fill not in FILL_POLICIES + ("none",):
        raise UserError(f"--fill: {fill!r} unknown; choose {', '.join(FILL_POLICIES + ('none',))}")
    if fill is None:  # DCM/CDFX have no gap value: fill (and mark) by default, so it works as printed
        fill = "nearest-p" if fmt in ("dcm", "cdfx") else "none"
    fill_policy = None if fill == "none" else fill
    from cellctl.export import Labels

    axes = [a.strip() for a in axis_names.split(",")] if axis_names else [None, None]
    if len(axes) != 2:
        raise UserError(f"--axis-names: {axis_names!r} must be two labels SPEED_AXIS,PIM_AXIS")
    labels = Labels(prefix=prefix, map_template=name_template, speed_axis=axes[0], p_axis=axes[1],
                    function=function)
    _check_method(method)
    pressure_scale(pressure_unit)
    try:
        speed_axis = parse_axis(speeds, "--speeds")
    except ValueError as exc:
        raise UserError(str(exc)) from None
    p_axis = None
    if p_im is not None and p_im.strip():
        import numpy as np

        from cellctl.units import parse_pressure_axis_pa

        p_axis = np.unique(np.asarray(parse_pressure_axis_pa(p_im, "--p-im"), dtype=float))
    for axis, name, unit in ((speed_axis, "--speeds", "rpm"), (p_axis, "--p-im", "kPa absolute")):
        if axis is not None and axis.min() <= 0:
            raise UserError(f"{name}: {axis.min() / (1e3 if name == '--p-im' else 1):g} {unit} "
                            "is not a breakpoint; every value must be > 0")
    if p_axis is not None and p_axis.max() > 1e6:
        raise UserError(f"--p-im: {p_axis.max() / 1e3:g} kPa is not a manifold pressure; "
                        "--p-im takes kPa (e.g. 30:230:10)")
    state = load_state(state_dir)
    method = method or declared_estimate(state)
    eta_map = campaign_map(state, method)
    _check_axes_meet_the_data(eta_map, speed_axis, p_axis)
    grid = resample_map(eta_map, speeds_rpm=speed_axis, p_im_pa=p_axis, fill=fill_policy)
    if fmt in ("dcm", "cdfx"):
        labels.check(grid)  # bad names: one line before anything is written
    header = {"campaign": state.name, "state_dir": str(state.state_dir),
              "sweeps_in_map": str(sum(1 for e in state.entries if e.in_map)),
              "empty_cells": str(int((grid.flag == "empty").sum())),
              "filled_cells": str(int((grid.flag == "filled").sum()))}
    path = (out.expanduser().resolve() if out is not None
            else state.state_dir / "export" / f"eta_v_{method}{FORMATS[fmt]}")
    if path.is_dir():
        raise UserError(f"--out {path}: is a directory; give the file to write")
    try:
        written = export_grid(grid, fmt, path, prefix=prefix, pressure_unit=pressure_unit, header=header,
                              labels=labels)
    except OSError as exc:  # --out a directory, in a missing or unwritable place
        raise UserError(_write_error("export", exc)) from None
    n_empty = int((grid.flag == "empty").sum())
    n_filled = int((grid.flag == "filled").sum())
    if n_filled:
        typer.echo(f"cellctl: {n_filled} cells not measured, held from the nearest measured p_im of "
                   f"their curve and marked F/filled in the file: {grid.describe('filled')} "
                   "(--fill none refuses instead)", err=True)
    if n_empty:
        typer.echo(f"cellctl: {n_empty} cells without data, flagged 'empty': {grid.describe('empty')}",
                   err=True)
    typer.echo(str(written))
