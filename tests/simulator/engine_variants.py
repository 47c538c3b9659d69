"""Engine files derived from a shipped one by changing named fields (tests only).

``variant_text(base, {"volumes.boost_m3": 0.01})`` rewrites the ``key = value`` line of
each named field inside its ``[section]``, so the rest of the file (comments, other
sections) stays as shipped; a field that is not in the base file is an error, so a
renamed key cannot silently leave a test on the shipped value.
"""

from __future__ import annotations

import re
from pathlib import Path

from simulator.engine_file import ENGINES_DIR


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(float(value)) if isinstance(value, float) else str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return '"' + str(value) + '"'


def variant_text(base_text: str, changes: dict[str, object]) -> str:
    """``base_text`` with each ``section.key`` (dotted, e.g. ``limits.full_load.speed_rpm``)
    set to its new value."""
    lines = base_text.splitlines()
    for dotted, value in changes.items():
        section, _, key = dotted.rpartition(".")
        current, done = "", False
        for i, line in enumerate(lines):
            head = re.match(r"\s*\[([^\]]+)\]", line)
            if head:
                current = head.group(1).strip()
                continue
            if current == section and re.match(rf"\s*{re.escape(key)}\s*=", line):
                lines[i] = f"{key} = {_toml_value(value)}"
                done = True
                break
        if not done:
            raise KeyError(f"{dotted}: not in the base engine file")
    return "\n".join(lines) + "\n"


def write_variant(tmp_dir: Path, name: str, changes: dict[str, object],
                  base: str = "gtdi_1l0.toml") -> Path:
    """Write a variant of the shipped engine ``base`` to ``tmp_dir/name.toml``."""
    text = variant_text((ENGINES_DIR / base).read_text(), changes)
    path = Path(tmp_dir) / f"{name}.toml"
    path.write_text(text)
    return path


# A 3.0 l six-cylinder with a large turbo and a 10 l boost volume (issue 13, item 2):
# the 2.0 l four-cylinder scaled up; the steady-state solver's fixed wastegate gains
# oscillated on it at 2000 rpm above 1.2 bar.
I6_3L0 = {
    "name": "i6_3l0_test",
    "geometry.cylinders": 6, "geometry.bore_m": 0.086, "geometry.stroke_m": 0.086,
    "volumes.intake_m3": 0.009, "volumes.boost_m3": 0.010, "volumes.manifold_m3": 0.0045,
    "volumes.exhaust_manifold_m3": 0.0016,
    "gas_dynamics.compressor_duct_area_m2": 0.003,
    "air_filter.cd_area_m2": 0.0036,
    "compressor.n_ref_rpm": 140000.0, "compressor.q_ref_kg_s": 0.3,
    "turbine.cd_area_m2": 0.0003, "turbine.wheel_radius_m": 0.029,
    "turbo.inertia_kg_m2": 1.8e-5, "turbo.friction_w_s2": 1.5e-6,
    "wastegate.cd_area_max_m2": 0.0009,
    "throttle.diameter_m": 0.072, "throttle.leak_area_m2": 1.8e-5,
    "intercooler.heat_w_k": 600.0, "intercooler.pressure_drop_flow_kg_s": 0.24,
    "exhaust.wall_heat_w_k": 65.0, "exhaust.wall_capacity_j_k": 300.0,
    "exhaust.wall_loss_w_k": 30.0, "exhaust.ref_flow_kg_s": 0.15,
    "heat_transfer.ref_flow_kg_s": 0.15, "sensors.tc_ref_flow_kg_s": 0.15,
    "limits.turbo_speed_max_rpm": 170000.0,
}
