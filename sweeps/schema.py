"""The recording schema: channel names, units and metadata of a recorded sweep.

Defined once, here. The simulator's sensor channels, every adapter's measurement,
the recorder's MDF4 files and the analysis all use these names, so a recording from
any producer (simulated engine, CAN cell, zenoh cell) can be analysed the same way.

Conventions
-----------
* SI units throughout, with the unit in the name: ``_pa`` pascal (absolute),
  ``_k`` kelvin, ``_kg_s`` kilogram per second, ``_rpm`` revolutions per minute,
  ``_deg`` degree, ``_s`` second. ``wastegate`` is the fraction open, 0 (closed)
  to 1 (fully open).
* Pressures are absolute. A cell with gauge transducers records gauge + the
  absolute ambient sensor, which is what the simulator's sensor model does too.
* Volume numbering follows method.md Sec. 2: 1 intake pipe (air filter to
  compressor inlet), 2 boost volume (compressor outlet to throttle), 3 intake
  manifold (``p_im`` / ``t_im``).
* ``true_*`` channels are ground truth that only the simulator can provide. They
  are recorded beside the sensor channels, never mixed into them, and analysis
  uses them only to compute errors ("actual" eta_v).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class Group(str, Enum):
    SENSOR = "sensor"  # what a real cell measures
    ACTUATOR = "actuator"  # measured (or commanded) actuator positions
    TARGET = "target"  # set points produced by the schedule
    TRUTH = "truth"  # simulator ground truth


@dataclass(frozen=True)
class Channel:
    name: str
    unit: str
    group: Group
    description: str
    required: bool = False  # required by analyze_sweep
    lo: float | None = None  # plausible physical range, for out-of-range quality flags
    hi: float | None = None


TIME = "time_s"

_CHANNELS: tuple[Channel, ...] = (
    # --- sensors -------------------------------------------------------------
    Channel("speed_rpm", "rpm", Group.SENSOR, "engine speed (dyno encoder)", True, 0.0, 10000.0),
    Channel("mdot_maf_kg_s", "kg/s", Group.SENSOR,
            "air mass flow at the MAF meter, upstream of the air filter", True, 0.0, 1.0),
    Channel("p_amb_pa", "Pa", Group.SENSOR, "ambient pressure (absolute sensor)", True, 5e4, 1.2e5),
    Channel("t_amb_k", "K", Group.SENSOR, "ambient temperature", False, 200.0, 350.0),
    Channel("p1_pa", "Pa", Group.SENSOR, "intake pipe pressure at compressor inlet", True, 3e4, 1.3e5),
    Channel("t1_k", "K", Group.SENSOR, "intake pipe temperature at compressor inlet (thermocouple)", True, 200.0, 400.0),
    Channel("p2_pa", "Pa", Group.SENSOR, "boost pressure at throttle inlet", True, 3e4, 4e5),
    Channel("t2_k", "K", Group.SENSOR, "boost temperature at intercooler outlet (thermocouple)", True, 200.0, 500.0),
    Channel("t_c_out_k", "K", Group.SENSOR, "compressor outlet temperature (thermocouple)", False, 200.0, 550.0),
    Channel("p_im_pa", "Pa", Group.SENSOR, "intake manifold pressure", True, 1e4, 4e5),
    Channel("t_im_k", "K", Group.SENSOR, "intake manifold temperature (thermocouple)", True, 200.0, 450.0),
    Channel("p_em_pa", "Pa", Group.SENSOR, "exhaust manifold pressure", False, 5e4, 5e5),
    Channel("t_em_k", "K", Group.SENSOR, "exhaust manifold temperature", False, 300.0, 1400.0),
    Channel("n_tc_rpm", "rpm", Group.SENSOR, "turbocharger shaft speed", False, 0.0, 3.0e5),
    # --- actuators (positions as measured) -------------------------------------
    Channel("throttle_deg", "deg", Group.ACTUATOR, "throttle plate angle, 0 = closed stop", False, 0.0, 90.0),
    Channel("wastegate", "1", Group.ACTUATOR, "wastegate opening fraction, 0 closed .. 1 open", False, 0.0, 1.0),
    Channel("ivo_deg", "degCA", Group.ACTUATOR, "intake valve opening, crank degrees before TDC", True, -60.0, 80.0),
    Channel("evc_deg", "degCA", Group.ACTUATOR, "exhaust valve closing, crank degrees after TDC", True, -60.0, 80.0),
    Channel("speed_demand_rpm", "rpm", Group.ACTUATOR, "dyno speed demand", False, 0.0, 10000.0),
    # --- targets ----------------------------------------------------------------
    Channel("p_im_target_pa", "Pa", Group.TARGET, "manifold pressure target of the sweep schedule", False),
    Channel("p_boost_target_pa", "Pa", Group.TARGET, "boost pressure target (6.22)", False),
    # --- simulator ground truth -------------------------------------------------
    Channel("true_mdot_c_kg_s", "kg/s", Group.TRUTH, "true compressor mass flow"),
    Channel("true_mdot_th_kg_s", "kg/s", Group.TRUTH, "true throttle mass flow"),
    Channel("true_mdot_cyl_kg_s", "kg/s", Group.TRUTH, "true cylinder (trapped) air mass flow"),
    Channel("true_eta_v", "1", Group.TRUTH, "true (transient) volumetric efficiency, ref. to p_im and T_im"),
    Channel("true_m1_kg", "kg", Group.TRUTH, "true air mass in the intake pipe"),
    Channel("true_m2_kg", "kg", Group.TRUTH, "true air mass in the boost volume"),
    Channel("true_m3_kg", "kg", Group.TRUTH, "true air mass in the intake manifold"),
    Channel("true_p_im_pa", "Pa", Group.TRUTH, "true mean manifold pressure"),
    Channel("true_t_im_k", "K", Group.TRUTH, "true mean manifold gas temperature"),
    Channel("true_t1_k", "K", Group.TRUTH, "true gas temperature at the T1 sensor"),
    Channel("true_t2_k", "K", Group.TRUTH, "true gas temperature at the T2 sensor"),
)

CHANNELS: dict[str, Channel] = {c.name: c for c in _CHANNELS}
REQUIRED: tuple[str, ...] = tuple(c.name for c in _CHANNELS if c.required)
SENSORS: tuple[str, ...] = tuple(c.name for c in _CHANNELS if c.group is Group.SENSOR)
ACTUATORS: tuple[str, ...] = tuple(c.name for c in _CHANNELS if c.group is Group.ACTUATOR)
TRUTH: tuple[str, ...] = tuple(c.name for c in _CHANNELS if c.group is Group.TRUTH)


def unit_of(name: str) -> str:
    """Unit string of a schema channel (``"s"`` for the time base)."""
    if name == TIME:
        return "s"
    return CHANNELS[name].unit


# Metadata keys every recording carries (MDF4 header comment / DataFrame.attrs).
# Values are JSON-serialisable. Analysis reads the geometry from here, so a
# recording is self-contained.
METADATA_KEYS: dict[str, str] = {
    "schema_version": "version of this schema (int)",
    "producer": "'simulator', 'can', 'zenoh', ... and its version",
    "engine_name": "engine definition name",
    "engine_file_sha256": "hash of the engine definition file",
    "engine_toml": "the engine definition file itself (TOML text), when the cell ran from one: "
                   "what `cellctl analyze` scores a simulated recording against",
    "displacement_m3": "total swept volume V_d [m^3]",
    "volumes_m3": "[V1, V2, V3]: intake pipe, boost volume, manifold [m^3]",
    "boost_hot_volume_m3": "optional: part of V2 from the compressor outlet to the intercooler [m^3] "
                           "(charge at t_c_out_k; 0 or absent: one temperature for V2)",
    "gas_constant_j_kg_k": "specific gas constant of air used [J/(kg K)]",
    "simulator_profile": "optional, simulated cells only: the realism profile, 'cell' or 'ideal' "
                         "(scoring uses it to rebuild the same reference; the analysis never does)",
    "sample_rate_hz": "recording sample rate [Hz]",
    "sweep": "the sweep definition (dict): speed_rpm, ivo_deg, evc_deg, p_min_pa, "
             "p_max_pa, t_ramp_s, t_low_s, t_high_s, smoothing, dp_th_pa, breakpoints_s",
    "campaign": "campaign name / id, if recorded by the daemon",
    "sweep_id": "sweep id, if recorded by the daemon",
    "attempt": "attempt number, if recorded by the daemon",
    "software_version": "cellctl version",
    "start_time_utc": "ISO 8601",
    "end_time_utc": "ISO 8601",
    "live_eta_v": "optional: the online observer's preliminary eta_v during the sweep, "
                  "{preliminary, up: {p_im_pa, eta_v}, down: {...}} (the report draws it; never "
                  "an input of the analysis, which is the result of record)",
    "check_points": "optional: steady-state check points held before the sweep, one dict per level: "
                    "level_pa, stable, steady, hold_s [s of cell time], the steady window's means "
                    "(speed_rpm, p_im_pa, t_im_k, mdot_maf_kg_s, p_em_pa, t_em_k), n_samples, "
                    "mdot_maf_se_kg_s and its steady_* drift figures (sweeps.check_points)",
}
SCHEMA_VERSION = 1
