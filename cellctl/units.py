"""Pressures as people write them: kPa by default, or with an explicit unit suffix.

One convention for people (docs/units.md): at the command line and in campaign files a
pressure without a unit is in kPa (absolute), and every pressure may carry its unit:
``150kPa``, ``1.5bar``, ``1500mbar``, ``1500hPa``, ``150000Pa``. Code, recordings and
exports stay SI (Pa). A campaign key named ``..._pa`` keeps meaning Pa (older files),
so there the default unit is Pa (:func:`parse_pressure_pa` ``default_unit``).
"""

from __future__ import annotations

import math
import re

from cellctl.errors import UserError

PA_PER_UNIT = {"pa": 1.0, "hpa": 100.0, "mbar": 100.0, "kpa": 1e3, "bar": 1e5, "mpa": 1e6}
UNIT_NAMES = {"pa": "Pa", "hpa": "hPa", "mbar": "mbar", "kpa": "kPa", "bar": "bar", "mpa": "MPa"}
_VALUE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-z]*)\s*$")
EXAMPLES = "e.g. 150, 150kPa, 1.5bar, 150000Pa"
MAX_POINTS = 10000


def _split(text: str, what: str, default_unit: str) -> tuple[float, str | None]:
    m = _VALUE.match(str(text))
    if not m:
        raise UserError(f"{what}: {text!r} is not a pressure ({EXAMPLES}; no unit: {default_unit})")
    unit = m.group(2).lower() or None
    if unit is not None and unit not in PA_PER_UNIT:
        raise UserError(f"{what}: unknown pressure unit {m.group(2)!r} in {text!r} "
                        f"(one of {', '.join(UNIT_NAMES.values())})")
    value = float(m.group(1))
    if not math.isfinite(value):
        raise UserError(f"{what}: {text!r} is not a finite pressure")
    return value, unit


def parse_pressure_pa(text, what: str, default_unit: str = "kPa") -> float:
    """One pressure [Pa] from ``text``: a number in ``default_unit``, or with a unit suffix.

    Parameters
    ----------
    text : str or number
        ``"150"``, ``"150kPa"``, ``"1.5 bar"``, ``"150000Pa"``; a number is in ``default_unit``.
    what : str
        The option or key, for the error message (``--p-min``, ``sweeps.p_min_kpa``).
    default_unit : str
        Unit of a bare number (``kPa`` for people, ``Pa`` for ``..._pa`` keys).

    Raises
    ------
    UserError
        One line naming ``what`` when ``text`` is not a pressure.
    """
    if isinstance(text, bool):
        raise UserError(f"{what}: {text!r} is not a pressure ({EXAMPLES})")
    if isinstance(text, (int, float)):
        value, unit = float(text), None
        if not math.isfinite(value):
            raise UserError(f"{what}: {text!r} is not a finite pressure")
    else:
        value, unit = _split(text, what, default_unit)
    return value * PA_PER_UNIT[unit or default_unit.lower()]


def parse_pressure_axis_pa(text: str, what: str, default_unit: str = "kPa") -> list[float]:
    """Pressures [Pa] from ``start:stop:step`` (stop included when on the step), a
    comma list ``30,50,80`` or one value; each part may carry a unit. A range whose only
    unit is on one part (``0.3:2.0:0.1bar``) is in that unit throughout; in a list, a
    part without a unit is in ``default_unit``.
    """
    text = str(text).strip()
    sep = ":" if ":" in text else ","
    parts = [p for p in text.replace(" ", "").split(sep) if p != ""] if sep == "," else text.split(":")
    if not parts or (sep == ":" and len(parts) != 3):
        raise UserError(f"{what}: expected start:stop:step or a list a,b,c ({EXAMPLES}), got {text!r}")
    split = [_split(p, what, default_unit) for p in parts]
    units = {u for _, u in split if u is not None}
    # a range written with one unit (0.3:2.0:0.1bar) is in that unit; a list part
    # without a unit is in the default unit
    common = units.pop() if sep == ":" and len(units) == 1 else default_unit.lower()
    vals = [v * PA_PER_UNIT[u or common] for v, u in split]
    if sep == ",":
        return sorted(set(vals))
    start, stop, step = vals
    if not step > 0:
        raise UserError(f"{what}: step must be > 0 (got {text!r})")
    if stop < start:
        raise UserError(f"{what}: stop must be >= start (got {text!r})")
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
    if n > MAX_POINTS:
        raise UserError(f"{what}: {n} points is too many (at most {MAX_POINTS})")
    return [round(start + i * step, 6) for i in range(n)]


def check_manifold_pressure_pa(p_pa: float, what: str, lo_pa: float = 5e3, hi_pa: float = 1e6) -> float:
    """``p_pa`` if it is a plausible absolute manifold pressure, else a one-line error that
    says which unit the number was read in (``--p-min 0.3`` is 0.3 kPa, not 0.3 bar)."""
    if not lo_pa <= p_pa <= hi_pa:
        raise UserError(f"{what}: {p_pa / 1e3:g} kPa is not an absolute manifold pressure "
                        f"({lo_pa / 1e3:g} .. {hi_pa / 1e3:g} kPa); a number without a unit is kPa "
                        f"({EXAMPLES})")
    return p_pa


def _convert(value, what: str, default_unit: str):
    if isinstance(value, dict):
        return {k: _convert(v, f"{what}.{k}", default_unit) for k, v in value.items()}
    if isinstance(value, list):
        return [_convert(v, f"{what}[{i}]", default_unit) for i, v in enumerate(value)]
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, str) and not any(c.isalpha() for c in value):
        # in a file a number is written as a number; text must say its unit ("1.5bar")
        raise UserError(f"{what}: {value!r} is text without a unit: write the number {value.strip()} "
                        f"({default_unit}) or give the unit, e.g. \"{value.strip()}{default_unit}\"")
    return parse_pressure_pa(value, what, default_unit)


def pressure_keys_to_pa(data, where: str = ""):
    """A campaign (or limits) table with every pressure key in Pa, for the schema.

    * ``<name>_kpa`` (the convention for people): a number in kPa, or a string with a
      unit; becomes ``<name>_pa``. A table may hold its value (``{warn = 240, ...}``).
    * ``<name>_pa`` (older files, and SI): a number stays Pa; a string with a unit is
      read in that unit.
    * both for one name: a one-line error (which one did the user mean?).
    Keys elsewhere are copied as they are; tables are walked recursively.
    """
    if isinstance(data, list):
        return [pressure_keys_to_pa(v, f"{where}[{i}]") for i, v in enumerate(data)]
    if not isinstance(data, dict):
        return data
    out: dict = {}
    for key, value in data.items():
        path = f"{where}.{key}" if where else str(key)
        if isinstance(key, str) and key.endswith("_kpa"):
            base = key[: -len("_kpa")]
            if f"{base}_pa" in data:
                raise UserError(f"{path}: both {base}_kpa and {base}_pa are given; keep one "
                                "(_kpa: kPa, _pa: Pa)")
            out[f"{base}_pa"] = _convert(value, path, "kPa")
        elif isinstance(key, str) and key.endswith("_pa"):
            out[key] = _convert(value, path, "Pa")
        else:
            out[key] = pressure_keys_to_pa(value, path)
    return out
