"""The engine definition file: TOML, validated by pydantic, every field with its unit.

``load_engine(path)`` reads a file and returns an :class:`EngineDefinition`; every
mistake in the file (bad syntax, unknown key, missing field, out-of-range value) is
raised as one :class:`simulator.errors.EngineFileError` line naming the file, the
field path and the problem, e.g. ``gtdi.toml: volumes.boost_m3: must be > 0 (got -0.006)``.
The field descriptions below are the reference of the file format.
"""

from __future__ import annotations

import hashlib
import tomllib
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from simulator.errors import EngineFileError

ENGINES_DIR = Path(__file__).with_name("engines")


def default_engine_path() -> Path:
    """Path of the default engine file (the thesis's 1.0 l GTDI three-cylinder)."""
    return ENGINES_DIR / "gtdi_1l0.toml"


class _Section(BaseModel):
    # strict: booleans are not numbers (``intake_pipe_cells = true`` is refused), strings
    # are not numbers; no NaN or infinity
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


def F(desc: str, **kw):  # noqa: N802 - short alias keeps the tables below readable
    return Field(..., description=desc, **kw)


class Geometry(_Section):
    cylinders: int = F("number of cylinders [-]", ge=1, le=16)
    bore_m: float = F("cylinder bore [m]", gt=0.02, le=0.2)
    stroke_m: float = F("piston stroke [m]", gt=0.02, le=0.2)
    compression_ratio: float = F("geometric compression ratio [-]", gt=1.0, le=25.0)
    intake_duration_deg: float = F("intake valve open duration [deg crank]", ge=180.0, le=320.0)


class Ambient(_Section):
    p_amb_pa: float = F("ambient (cell) pressure [Pa]", ge=5e4, le=1.2e5)
    t_amb_k: float = F("ambient (cell) air temperature [K]", ge=230.0, le=330.0)


class Volumes(_Section):
    intake_m3: float = F("V1: air filter box + pipe to the compressor inlet [m^3]", gt=0.0, le=0.05)
    boost_m3: float = F("V2: compressor outlet to throttle, pipes + intercooler [m^3]", gt=0.0, le=0.05)
    manifold_m3: float = F("V3: intake manifold downstream of the throttle, incl. ports [m^3]", gt=0.0, le=0.05)
    exhaust_manifold_m3: float = F("exhaust manifold up to the turbine [m^3]", gt=0.0, le=0.02)


class GasDynamics(_Section):
    enabled: bool = F("resolve V1 and V2 into cells with gas inertia (false: one lumped cell each)")
    intake_box_fraction: float = F("share of V1 in the filter box [-]", gt=0.0, lt=1.0)
    intake_pipe_length_m: float = F("length of the pipe filter box -> compressor [m]", gt=0.05, le=10.0)
    intake_pipe_cells: int = F("cells the intake pipe is resolved into [-]", ge=1, le=8)
    boost_pipe1_fraction: float = F("share of V2 in the compressor -> intercooler pipe [-]", gt=0.0, lt=1.0)
    boost_pipe1_length_m: float = F("length of the compressor -> intercooler pipe [m]", gt=0.05, le=10.0)
    boost_pipe1_cells: int = F("cells of the compressor -> intercooler pipe [-]", ge=1, le=8)
    cooler_fraction: float = F("share of V2 in the intercooler [-]", gt=0.0, lt=1.0)
    cooler_length_m: float = F("flow length through the intercooler [m]", gt=0.01, le=2.0)
    boost_pipe2_length_m: float = F("length of the intercooler -> throttle pipe [m]", gt=0.05, le=10.0)
    boost_pipe2_cells: int = F("cells of the intercooler -> throttle pipe [-]", ge=1, le=8)
    manifold_runner_fraction: float = F("share of V3 in the runners and ports, a cell of its own the cylinders draw from (0: none) [-]", ge=0.0, lt=0.9)
    runner_length_m: float = F("length of runners + ports (inertance plenum -> runners) [m]", gt=0.02, le=2.0)
    pipe_friction_factor: float = F("Darcy friction factor of the pipes [-]", ge=0.0, le=0.2)
    minor_loss_per_link: float = F("bend / fitting loss coefficient per cell boundary [-]", ge=0.0, le=5.0)
    compressor_duct_length_m: float = F("inertance length of the compressor passage [m]", gt=0.01, le=2.0)
    compressor_duct_area_m2: float = F("cross-section of the compressor passage [m^2]", gt=1e-5, le=0.05)

    @model_validator(mode="after")
    def _fractions(self):
        if self.boost_pipe1_fraction + self.cooler_fraction >= 0.98:
            raise ValueError("boost_pipe1_fraction + cooler_fraction must be < 0.98 "
                             "(the rest of V2 is the intercooler -> throttle pipe)")
        return self


class AirFilter(_Section):
    cd_area_m2: float = F("effective flow area Cd*A of the air filter, incompressible (3.5) [m^2]", gt=0.0, le=0.05)
    linear_below_pa: float = F("pressure drop below which the flow law is linearised [Pa]", gt=0.0, le=2000.0)


class Compressor(_Section):
    """Map regression: PI^((g-1)/g) - 1 = head * (u^2 - (q/zero_head_flow)^2), u = N_corr/n_ref,
    q = mdot_corr/q_ref; eta = eta_max - flow_curv*(q - flow_opt*u)^2 - speed_curv*(u - speed_opt)^2."""

    n_ref_rpm: float = F("reference shaft speed of the map regression [rpm]", gt=1e4, le=5e5)
    q_ref_kg_s: float = F("reference corrected mass flow of the map regression [kg/s]", gt=0.0, le=2.0)
    head: float = F("isentropic head coefficient at u = 1, q = 0 [-]", gt=0.0, le=2.0)
    zero_head_flow: float = F("normalised flow q at which the head vanishes at u = 1 [-]", gt=0.0, le=10.0)
    eta_max: float = F("peak isentropic efficiency [-]", gt=0.3, le=0.9)
    eta_min: float = F("floor of the isentropic efficiency [-]", gt=0.05, le=0.8)
    eta_flow_opt: float = F("q/u of peak efficiency [-]", gt=0.0, le=5.0)
    eta_flow_curv: float = F("efficiency loss per (q - opt)^2 [-]", ge=0.0, le=10.0)
    eta_speed_opt: float = F("u of peak efficiency [-]", gt=0.0, le=2.0)
    eta_speed_curv: float = F("efficiency loss per (u - opt)^2 [-]", ge=0.0, le=10.0)
    t_ref_k: float = F("reference temperature of the corrected quantities [K]", gt=200.0, le=350.0)
    p_ref_pa: float = F("reference pressure of the corrected flow [Pa]", gt=5e4, le=1.2e5)


class Turbine(_Section):
    cd_area_m2: float = F("effective nozzle area of the turbine, flow map (3.12) [m^2]", gt=0.0, le=0.01)
    wheel_radius_m: float = F("turbine wheel tip radius for the blade speed ratio [m]", gt=0.005, le=0.1)
    eta_max: float = F("peak turbine efficiency [-]", gt=0.2, le=0.9)
    bsr_opt: float = F("blade speed ratio of peak efficiency [-]", gt=0.2, le=1.2)


class Turbo(_Section):
    inertia_kg_m2: float = F("shaft + wheels polar inertia J_t [kg m^2]", gt=0.0, le=1e-3)
    friction_w_s2: float = F("bearing friction k_fr, loss power = k_fr * omega^2 [W s^2]", ge=0.0, le=1e-4)
    speed_floor_rpm: float = F("shaft speed below which the power balance is not divided by omega [rpm]", gt=0.0, le=5e4)


class Wastegate(_Section):
    cd_area_max_m2: float = F("effective area of the fully open wastegate [m^2]", gt=0.0, le=0.01)
    tau_s: float = F("actuator lag time constant [s]", gt=0.0, le=2.0)
    rate_per_s: float = F("actuator rate limit [opening fraction / s]", gt=0.0, le=100.0)


class Exhaust(_Section):
    gamma: float = F("ratio of specific heats of exhaust gas [-]", gt=1.1, le=1.4)
    afr: float = F("air-fuel mass ratio (fuel adds to the exhaust flow) [-]", gt=5.0, le=30.0)
    t_out_base_k: float = F("cylinder exhaust gas temperature at 0 rpm, 0 bar (regression) [K]", gt=300.0, le=1500.0)
    t_out_per_krpm_k: float = F("exhaust gas temperature rise per 1000 rpm [K]", ge=0.0, le=300.0)
    t_out_per_bar_k: float = F("exhaust gas temperature rise per bar of p_im [K]", ge=0.0, le=500.0)
    backpressure_pa_s2_kg2: float = F("downstream system: p_es = p_amb + k * mdot^2 [Pa s^2/kg^2]", ge=0.0, le=1e8)
    wall_lag_enabled: bool = F("exhaust wall temperature is a slow state (false: always settled)")
    wall_heat_w_k: float = F("gas-to-wall heat transfer h*A at the reference flow [W/K]", ge=0.0, le=1000.0)
    wall_capacity_j_k: float = F("thermal capacity of the manifold wall: the slow exhaust temperature [J/K]", gt=0.0, le=1e6)
    wall_loss_w_k: float = F("wall-to-cell heat loss [W/K]", ge=0.0, le=1000.0)
    ref_flow_kg_s: float = F("reference flow of the heat transfer coefficient [kg/s]", ge=1e-4, le=1.0)


class Throttle(_Section):
    diameter_m: float = F("throttle bore [m]", gt=0.01, le=0.15)
    cd: float = F("discharge coefficient (3.2) [-]", gt=0.3, le=1.0)
    closed_plate_deg: float = F("plate angle to the bore normal at the closed stop [deg]", ge=0.0, le=20.0)
    leak_area_m2: float = F("leakage area at the closed stop [m^2]", ge=0.0, le=1e-4)
    tau_s: float = F("actuator lag time constant [s]", gt=0.0, le=1.0)
    rate_deg_s: float = F("actuator rate limit [deg/s]", gt=0.0, le=5000.0)


class HeatTransfer(_Section):
    """Wall heat transfer (3.24) Qdot = h*A*(T_w - T), h*A = hA_ref*(|mdot|/ref_flow)^exponent."""

    enabled: bool = F("wall heat transfer in intake pipe, boost pipes and manifold (false: adiabatic)")
    ref_flow_kg_s: float = F("reference flow of the h*A values [kg/s]", ge=1e-4, le=1.0)
    exponent: float = F("flow exponent of h*A (turbulent pipe flow ~0.8) [-]", ge=0.0, le=1.5)
    floor_fraction: float = F("h*A floor as a fraction of the reference (natural convection) [-]", ge=0.0, le=1.0)
    intake_w_k: float = F("h*A of the whole intake pipe V1 [W/K]", ge=0.0, le=500.0)
    intake_wall_k: float = F("intake pipe wall temperature [K]", gt=230.0, le=500.0)
    boost_hot_w_k: float = F("h*A of the compressor -> intercooler pipe [W/K]", ge=0.0, le=500.0)
    boost_hot_wall_k: float = F("compressor -> intercooler pipe wall temperature [K]", gt=230.0, le=600.0)
    boost_cold_w_k: float = F("h*A of the intercooler -> throttle pipe [W/K]", ge=0.0, le=500.0)
    boost_cold_wall_k: float = F("intercooler -> throttle pipe wall temperature [K]", gt=230.0, le=500.0)
    manifold_w_k: float = F("h*A of the intake manifold [W/K]", ge=0.0, le=500.0)
    manifold_wall_k: float = F("intake manifold wall temperature (engine-heated) [K]", gt=230.0, le=500.0)
    runner_w_k: float = F("h*A of the runners + ports, whose wall is the port wall of volumetric_efficiency [W/K]", ge=0.0, le=500.0)


class Intercooler(_Section):
    coolant_k: float = F("coolant temperature of the (air-to-water) intercooler [K]", gt=230.0, le=400.0)
    heat_w_k: float = F("h*A air to coolant at the heat-transfer reference flow [W/K]", ge=0.0, le=5000.0)
    pressure_drop_pa: float = F("pressure drop at the reference flow and density [Pa]", ge=0.0, le=5e4)
    pressure_drop_flow_kg_s: float = F("reference flow of the pressure drop [kg/s]", ge=1e-4, le=1.0)
    pressure_drop_density_kg_m3: float = F("reference density of the pressure drop [kg/m^3]", gt=0.1, le=10.0)


class VolumetricEfficiency(_Section):
    """The engine's true eta_v (see simulator.physics.eta_v_true for the formula)."""

    peak: float = F("eta_v of the speed/cam term at its optimum [-]", gt=0.3, le=1.2)
    peak_speed_rpm: float = F("speed of the tuning peak [rpm]", gt=500.0, le=10000.0)
    speed_curv_per_krpm2: float = F("loss per (1000 rpm)^2 away from the peak [-]", ge=0.0, le=0.1)
    ivc_opt_deg: float = F("optimum intake closing after BDC at 0 rpm [deg crank]", ge=-30.0, le=120.0)
    ivc_opt_per_krpm: float = F("optimum intake closing shift per 1000 rpm [deg crank]", ge=0.0, le=30.0)
    ivc_curv_per_10deg2: float = F("loss per (10 deg)^2 of intake closing away from optimum [-]", ge=0.0, le=0.1)
    overlap_backflow_per_10deg: float = F("residual backflow amplification per 10 deg valve overlap [-]", ge=0.0, le=2.0)
    t_im_ref_k: float = F("reference manifold temperature of eta_v ~ sqrt(T_im) (6.1) [K]", gt=230.0, le=400.0)
    t_em_ref_k: float = F("reference exhaust temperature of the residual-gas term [K]", gt=400.0, le=1500.0)
    exhaust_temp_sensitivity: float = F("relative eta_v change per relative T_em change, times residual fraction [-]", ge=0.0, le=5.0)
    transient_enabled: bool = F("eta_v responds to dp_im/dt (pressure at IVC != cycle mean on a slope)")
    slope_lead_cycles: float = F("lead of the trapping pressure over the cycle mean [engine cycles]", ge=0.0, le=2.0)
    port_wall_enabled: bool = F("charge heating by port/cylinder walls whose temperature lags the load")
    port_wall_tau_s: float = F("time constant of the port wall temperature [s]", gt=0.0, le=300.0)
    port_wall_base_k: float = F("port wall temperature at zero load [K]", gt=250.0, le=600.0)
    port_wall_rise_k_per_bar: float = F("rise of the settled port wall temperature per bar of p_im [K]", ge=0.0, le=200.0)
    port_heating_per_100k: float = F("relative eta_v loss per 100 K of port wall above base, at 1000 rpm [-]", ge=0.0, le=0.5)
    port_heating_speed_exponent: float = F("the loss scales as (1000 rpm / n)^exponent (residence time) [-]", ge=0.0, le=3.0)


class Cams(_Section):
    ivo_default_deg: float = F("default intake valve opening before TDC [deg crank]", ge=-60.0, le=80.0)
    evc_default_deg: float = F("default exhaust valve closing after TDC [deg crank]", ge=-60.0, le=80.0)
    ivo_min_deg: float = F("lowest IVO of the phaser range [deg crank]", ge=-60.0, le=80.0)
    ivo_max_deg: float = F("highest IVO [deg crank]", ge=-60.0, le=80.0)
    evc_min_deg: float = F("lowest EVC [deg crank]", ge=-60.0, le=80.0)
    evc_max_deg: float = F("highest EVC [deg crank]", ge=-60.0, le=80.0)
    tau_s: float = F("phaser lag time constant [s]", gt=0.0, le=2.0)
    rate_deg_s: float = F("phaser rate limit [deg crank / s]", gt=0.0, le=2000.0)

    @model_validator(mode="after")
    def _ranges(self):
        if not (self.ivo_min_deg <= self.ivo_default_deg <= self.ivo_max_deg):
            raise ValueError("ivo_default_deg must lie in [ivo_min_deg, ivo_max_deg]")
        if not (self.evc_min_deg <= self.evc_default_deg <= self.evc_max_deg):
            raise ValueError("evc_default_deg must lie in [evc_min_deg, evc_max_deg]")
        return self


class Dyno(_Section):
    tau_s: float = F("speed control lag time constant [s]", gt=0.0, le=5.0)
    rate_rpm_s: float = F("speed control rate limit [rpm/s]", gt=0.0, le=1e5)


class Sensors(_Section):
    maf_t90_s: float = F("MAF meter T90 response time [s]", gt=0.0, le=1.0)
    maf_noise_frac: float = F("MAF noise, standard deviation relative to reading [-]", ge=0.0, le=0.1)
    maf_gain_error: float = F("MAF gain error (0.01 = reads 1 % high) [-]", ge=-0.1, le=0.1)
    maf_pulsation_frac: float = F("MAF pulsation amplitude at firing frequency, relative [-]", ge=0.0, le=0.2)
    p1_range_pa: float = F("span of the low-range gauge transducer on p1 [Pa]", gt=0.0, le=1e6)
    p_range_pa: float = F("span of the gauge transducers on p2, p_im, p_em [Pa]", gt=0.0, le=2e6)
    pressure_noise_frac_of_range: float = F("pressure noise standard deviation relative to span [-]", ge=0.0, le=0.05)
    p_amb_noise_pa: float = F("absolute ambient sensor noise standard deviation [Pa]", ge=0.0, le=1000.0)
    firing_ripple_frac: float = F("p_im ripple amplitude at firing frequency, relative [-]", ge=0.0, le=0.2)
    cycle_variation_frac: float = F("cycle-to-cycle random variation of p_im / MAF readings, std relative [-]", ge=0.0, le=0.1)
    tc_bare_tau_s: float = F("bare-wire thermocouple time constant at the reference flow [s]", gt=0.0, le=10.0)
    tc_shielded_tau_s: float = F("shielded thermocouple time constant at the reference flow [s]", gt=0.0, le=60.0)
    tc_ref_flow_kg_s: float = F("reference flow of the thermocouple time constants [kg/s]", ge=1e-4, le=1.0)
    tc_flow_exponent: float = F("tau ~ (ref_flow/|mdot|)^exponent [-]", ge=0.0, le=1.5)
    tc_noise_k: float = F("thermocouple noise standard deviation [K]", ge=0.0, le=5.0)
    t1_type: Literal["bare", "shielded"] = F("thermocouple type at the compressor inlet")
    t2_type: Literal["bare", "shielded"] = F("thermocouple type at the intercooler outlet")
    t_c_out_type: Literal["bare", "shielded"] = F("thermocouple type at the compressor outlet")
    t_im_type: Literal["bare", "shielded"] = F("thermocouple type in the manifold")
    t_em_type: Literal["bare", "shielded"] = F("thermocouple type in the exhaust manifold")
    speed_noise_rpm: float = F("speed encoder noise standard deviation [rpm]", ge=0.0, le=100.0)
    turbo_speed_noise_rpm: float = F("turbo speed sensor noise standard deviation [rpm]", ge=0.0, le=5000.0)


class FullLoad(_Section):
    speed_rpm: list[float] = F("speeds of the full-load p_im limit curve [rpm], increasing")
    p_im_max_pa: list[float] = F("maximum manifold pressure at those speeds [Pa]")

    @model_validator(mode="after")
    def _curve(self):
        if len(self.speed_rpm) != len(self.p_im_max_pa) or len(self.speed_rpm) < 2:
            raise ValueError("speed_rpm and p_im_max_pa must have the same length >= 2")
        if any(b <= a for a, b in zip(self.speed_rpm, self.speed_rpm[1:])):
            raise ValueError("speed_rpm must be strictly increasing")
        return self


class Limits(_Section):
    idle_rpm: float = F("idle speed, the safe-state speed [rpm]", gt=0.0, le=3000.0)
    speed_min_rpm: float = F("lowest speed a sweep may run at [rpm]", gt=0.0, le=5000.0)
    speed_max_rpm: float = F("highest permitted speed [rpm]", gt=0.0, le=12000.0)
    p_im_min_pa: float = F("lowest permitted manifold pressure [Pa]", gt=0.0, le=1e5)
    p_im_max_pa: float = F("highest permitted manifold pressure at any speed [Pa]", gt=0.0, le=5e5)
    boost_max_pa: float = F("highest permitted boost pressure p2 [Pa]", gt=0.0, le=5e5)
    turbo_speed_max_rpm: float = F("highest permitted turbo shaft speed [rpm]", gt=0.0, le=5e5)
    t_exhaust_max_k: float = F("highest permitted exhaust manifold temperature [K]", gt=500.0, le=1500.0)
    throttle_idle_deg: float = F("throttle angle of the safe state [deg]", ge=0.0, le=90.0)
    throttle_wot_deg: float = F("throttle angle of wide open [deg]", gt=10.0, le=90.0)
    full_load: FullLoad = F("full-load manifold pressure limit curve")

    @model_validator(mode="after")
    def _ordered(self):
        if not self.idle_rpm < self.speed_max_rpm:
            raise ValueError("idle_rpm must be < speed_max_rpm")
        if not self.speed_min_rpm < self.speed_max_rpm:
            raise ValueError("speed_min_rpm must be < speed_max_rpm")
        if not self.p_im_min_pa < self.p_im_max_pa:
            raise ValueError("p_im_min_pa must be < p_im_max_pa")
        if not self.throttle_idle_deg < self.throttle_wot_deg:
            raise ValueError("throttle_idle_deg must be < throttle_wot_deg")
        if max(self.full_load.p_im_max_pa) > self.p_im_max_pa:
            raise ValueError("full_load.p_im_max_pa must not exceed p_im_max_pa")
        return self


class CellRealism(_Section):
    """What a real test cell adds to the engine: the ``cell`` realism profile.

    Each effect can be switched off on its own; with ``--profile ideal`` none of them
    acts (the simulated engine behaves as the thesis's simulation chapter). Capacities
    and conductances are physical sizes; the time constant of each state is C / UA.
    Defaults are sized for a 1.0 l engine; :func:`scaled_cell_realism` sizes them for
    an engine file without a ``[cell]`` section.
    """

    # --- thermal transients -----------------------------------------------------------
    intercooler_loop_enabled: bool = Field(True, description="intercooler core + coolant loop are a slow thermal state (false: coolant at intercooler.coolant_k)")
    intercooler_loop_capacity_j_k: float = Field(30e3, description="heat capacity of the intercooler core and its coolant loop [J/K]", gt=0.0, le=1e7)
    intercooler_loop_ua_w_k: float = Field(900.0, description="heat removed by the cell's coolant conditioning, per K above intercooler.coolant_k [W/K]", gt=0.0, le=1e5)
    port_wall_tau_s: float = Field(10.0, description="time constant of the port / combustion-chamber wall temperature at 3000 rpm [s]", gt=0.0, le=3600.0)
    port_wall_tau_speed_exponent: float = Field(0.8, description="tau ~ (3000 rpm / n)^exponent: gas-side heat transfer grows with gas velocity^0.8 [-]", ge=0.0, le=2.0)
    port_wall_rise_k_per_bar: float = Field(60.0, description="rise of the settled port / chamber wall temperature per bar of p_im (valve heads and chamber surfaces swing by ~100 K over a sweep) [K]", ge=0.0, le=200.0)
    port_heating_per_100k: float = Field(0.26, description="relative eta_v loss per 100 K of port / chamber wall above base, at 1000 rpm and 1 bar: charge heating by the walls and by the hotter residual gas they leave [-]", ge=0.0, le=0.5)
    port_heating_speed_exponent: float = Field(1.5, description="the loss scales as (1000 rpm / n)^exponent (residence time) [-]", ge=0.0, le=3.0)
    port_heating_load_exponent: float = Field(1.0, description="the loss scales as (1 bar / p_im)^exponent (heat per kg of a smaller charge) [-]", ge=0.0, le=2.0)
    manifold_wall_follows_port: float = Field(0.5, description="share of the port wall's excursion that the intake manifold wall follows (heated by the head) [-]", ge=0.0, le=1.0)
    exhaust_temp_sensitivity: float = Field(0.12, description="hot residual gas: relative eta_v change per relative exhaust-manifold temperature change, times residual fraction; replaces volumetric_efficiency.exhaust_temp_sensitivity [-]", ge=0.0, le=5.0)
    exhaust_wall_capacity_j_k: float = Field(2500.0, description="heat capacity of the exhaust manifold wall (cast / head-integrated: minutes) [J/K]", gt=0.0, le=1e6)
    catalyst_enabled: bool = Field(True, description="turbine housing + catalyst are a slow thermal state that sets the exhaust back-pressure")
    catalyst_capacity_j_k: float = Field(3000.0, description="heat capacity of the turbine housing and catalyst [J/K]", gt=0.0, le=1e6)
    catalyst_heat_w_k: float = Field(40.0, description="gas-to-catalyst h*A at exhaust.ref_flow_kg_s [W/K]", gt=0.0, le=1e4)
    catalyst_loss_w_k: float = Field(4.0, description="catalyst-to-cell heat loss [W/K]", ge=0.0, le=1e4)
    catalyst_ref_k: float = Field(850.0, description="catalyst temperature at which exhaust.backpressure_pa_s2_kg2 holds; back-pressure ~ T_cat / ref (gas density) [K]", gt=300.0, le=1500.0)
    # --- the ECU of a calibrated engine at high load ----------------------------------
    enrichment_enabled: bool = Field(True, description="component-protection enrichment above an exhaust-temperature threshold of the ECU's model")
    enrichment_threshold_k: float = Field(1120.0, description="ECU-modelled exhaust temperature above which the mixture is enriched [K]", gt=500.0, le=1600.0)
    enrichment_lambda_per_100k: float = Field(0.12, description="lambda reduction per 100 K of modelled exhaust temperature above the threshold [-]", ge=0.0, le=1.0)
    enrichment_lambda_min: float = Field(0.82, description="richest lambda of the protection [-]", gt=0.5, le=1.0)
    enrichment_model_tau_s: float = Field(20.0, description="time constant of the ECU's exhaust-temperature model (component temperature) [s]", gt=0.0, le=600.0)
    charge_cooling_per_rich: float = Field(0.05, description="GDI charge cooling: relative eta_v gain per unit of (1/lambda - 1) [-]", ge=0.0, le=0.5)
    enrichment_t_exhaust_drop_k: float = Field(350.0, description="exhaust gas temperature drop per unit of (1/lambda - 1) [K]", ge=0.0, le=2000.0)
    # --- measurement realities ----------------------------------------------------------
    maf_pulsation_bias_at_1000rpm: float = Field(0.004, description="MAF reverse-flow / pulsation over-reading at 1000 rpm and p_im = ambient, relative; ~ (p_im/p_amb)^2 (1000/n)^2 [-]", ge=0.0, le=0.1)
    pressure_drift_pa: float = Field(60.0, description="amplitude of the slow zero drift of each gauge pressure transducer [Pa]", ge=0.0, le=5000.0)
    pressure_drift_period_s: float = Field(1800.0, description="period of that drift [s]", gt=10.0, le=1e6)
    cycle_variation_at_1000rpm_frac: float = Field(0.006, description="cycle-to-cycle variation of p_im / MAF at 1000 rpm, std relative; falls as 1000/n to sensors.cycle_variation_frac [-]", ge=0.0, le=0.1)
    dyno_speed_variation_at_1000rpm: float = Field(4.0, description="amplitude of the dyno's speed oscillation at 1000 rpm, falling as 1000/n [rpm]", ge=0.0, le=100.0)


def scaled_cell_realism(displacement_m3: float) -> "CellRealism":
    """The default ``[cell]`` section sized for an engine of ``displacement_m3``.

    Heat capacities and conductances scale with displacement (metal and coolant mass,
    heat flows both grow with engine size), so time constants stay those of the 1.0 l
    defaults; intensive quantities (temperatures, fractions) are unchanged.
    """
    base = CellRealism()
    k = max(displacement_m3 / 1.0e-3, 0.1)
    return base.model_copy(update={
        "intercooler_loop_capacity_j_k": base.intercooler_loop_capacity_j_k * k,
        "intercooler_loop_ua_w_k": base.intercooler_loop_ua_w_k * k,
        "exhaust_wall_capacity_j_k": base.exhaust_wall_capacity_j_k * k,
        "catalyst_capacity_j_k": base.catalyst_capacity_j_k * k,
        "catalyst_heat_w_k": base.catalyst_heat_w_k * k,
        "catalyst_loss_w_k": base.catalyst_loss_w_k * k,
    })


#: realism profiles of the simulated engine: ``ideal`` is the thesis's simulation chapter,
#: ``cell`` adds what a real test cell adds (the engine file's ``[cell]`` section)
PROFILES: tuple[str, ...] = ("cell", "ideal")
DEFAULT_PROFILE = "cell"


class Control(_Section):
    dp_th_default_pa: float = F("default throttle pressure reserve dp_th of the boost strategy (6.21) [Pa]", ge=0.0, le=1e5)


class Numerics(_Section):
    dt_s: float = F("fixed internal integration step [s]", gt=1e-6, le=1e-3)


class EngineDefinition(_Section):
    """A validated engine definition. ``path`` and ``sha256`` are set by :func:`load_engine`."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)
    name: str = F("engine name, recorded in every recording's metadata", min_length=1)
    description: str = Field("", description="free text describing the engine")
    geometry: Geometry
    ambient: Ambient
    volumes: Volumes
    gas_dynamics: GasDynamics
    air_filter: AirFilter
    compressor: Compressor
    turbine: Turbine
    turbo: Turbo
    wastegate: Wastegate
    exhaust: Exhaust
    throttle: Throttle
    heat_transfer: HeatTransfer
    intercooler: Intercooler
    volumetric_efficiency: VolumetricEfficiency
    cams: Cams
    dyno: Dyno
    sensors: Sensors
    limits: Limits
    control: Control
    numerics: Numerics
    cell: CellRealism | None = Field(None, description="what a real test cell adds (the `cell` profile); absent: sized from the displacement")
    profile: Literal["ideal", "cell"] = Field("ideal", description="realism profile in force (set by with_profile, not in the file)")
    path: str = Field("", description="file the definition was read from (set by load_engine)")
    sha256: str = Field("", description="SHA-256 of the file bytes (set by load_engine)")

    @property
    def realism(self) -> CellRealism | None:
        """The ``[cell]`` effects in force: None under the ``ideal`` profile."""
        if self.profile != "cell":
            return None
        return self.cell if self.cell is not None else scaled_cell_realism(self.displacement_m3)

    def with_profile(self, profile: str | None) -> "EngineDefinition":
        """This engine under realism ``profile`` (``"ideal"`` or ``"cell"``; None: unchanged).

        Raises
        ------
        EngineFileError
            For an unknown profile name (one line naming the valid ones).
        """
        if profile is None or profile == self.profile:
            return self
        if profile not in PROFILES:
            raise EngineFileError(f"unknown simulator profile {profile!r} (one of {', '.join(PROFILES)})")
        return self.model_copy(update={"profile": profile})

    @property
    def displacement_m3(self) -> float:
        """Total swept volume V_d [m^3]."""
        g = self.geometry
        return g.cylinders * 3.141592653589793 / 4.0 * g.bore_m ** 2 * g.stroke_m

    @property
    def volumes_m3(self) -> tuple[float, float, float]:
        """Lumped physical volumes (V1, V2, V3) [m^3], as the observer should use them."""
        v = self.volumes
        return (v.intake_m3, v.boost_m3, v.manifold_m3)

    @property
    def boost_hot_volume_m3(self) -> float:
        """Part of V2 from the compressor outlet to the intercooler [m^3] (its charge is at
        compressor outlet temperature); 0 when the boost volume is one lumped cell."""
        gd = self.gas_dynamics
        return self.volumes.boost_m3 * gd.boost_pipe1_fraction if gd.enabled else 0.0


class _Shown:
    """A value as an error message shows it: its repr, cut to one short line."""

    def __init__(self, value):
        self.text = repr(value)

    def __repr__(self) -> str:
        t = self.text
        return t if len(t) <= 80 else f"{t[:40]}...{t[-15:]} ({len(t)} characters)"


def _format_error(fname: str, exc: ValidationError) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
    kind = err["type"]
    ctx = err.get("ctx") or {}
    got = _Shown(err.get("input"))
    if kind == "missing":
        problem = "missing field"
    elif kind == "extra_forbidden":
        problem = "unknown key"
    elif kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<",
              "less_than_equal": "<="}[kind]
        bound = next(iter(ctx.values())) if ctx else "?"
        problem = f"must be {op} {bound} (got {got!r})"
    elif kind == "value_error":
        problem = str(ctx.get("error", err["msg"]))
    else:
        problem = f"{err['msg'].lower()} (got {got!r})"
    more = len(exc.errors()) - 1
    suffix = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
    return f"{fname}: {loc}: {problem}{suffix}"


def load_engine(path: str | Path | None = None, profile: str | None = None) -> EngineDefinition:
    """Read and validate an engine definition file.

    Parameters
    ----------
    path : file path, or None for :func:`default_engine_path`.
    profile : realism profile, ``"cell"`` or ``"ideal"`` (see :class:`CellRealism`);
        None: ``"ideal"``, the plain physics (commands that plan from the result pass
        ``DEFAULT_PROFILE``).

    Raises
    ------
    EngineFileError
        One line: ``<file>: <field.path>: <problem>``.
    """
    p = Path(path) if path is not None else default_engine_path()
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise EngineFileError(f"{p}: no such engine file") from None
    except OSError as exc:
        raise EngineFileError(f"{p}: cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise EngineFileError(f"{p.name}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise EngineFileError(f"{p.name}: TOML syntax error: {exc}") from None
    except RecursionError:  # tomllib recurses per nesting level
        raise EngineFileError(f"{p.name}: not an engine file: nested too deeply") from None
    for key in ("path", "sha256", "profile"):
        if key in data:
            raise EngineFileError(f"{p.name}: {key}: unknown key (set by the loader"
                                  f"{'; choose it with --profile or [engine] profile' if key == 'profile' else ''})")
    data["path"] = str(p.resolve())
    data["sha256"] = hashlib.sha256(raw).hexdigest()
    try:
        eng = EngineDefinition.model_validate(data)
    except RecursionError:
        raise EngineFileError(f"{p.name}: not an engine file: nested too deeply") from None
    except ValidationError as exc:
        raise EngineFileError(_format_error(p.name, exc)) from None
    return eng.with_profile(profile)
