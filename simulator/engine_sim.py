"""The stepping API: ``EngineSimulator`` (set actuators, advance, read sensors and truth).

A control loop does, each period::

    sim.command(Actuators(throttle_deg=12.0, wastegate=1.0))
    sim.advance(0.01)                  # whole internal steps, one compiled call
    s = sim.sensors(); t = sim.truth()

``advance`` accumulates the requested time and runs whole internal steps
(``numerics.dt_s``), so asking for periods that are not a multiple of the step keeps
the long-run clock right. Faults (:class:`FaultSpec`) on sensors act on the readings;
faults on actuators are switched at the start of the ``advance`` call in which they
begin or end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from simulator import layout as L
from simulator.engine_file import EngineDefinition
from simulator.integrator import N_CTL, advance_steps
from simulator.model import TRUTH_CHANNELS, compiled, read_truth
from simulator.sensors import CHANNELS, noise_params, read_sensors

PRODUCER = "simulator 0.1.0"

FaultKind = Literal["freeze", "dropout", "spike", "drift", "stuck_actuator",
                    "wastegate_stuck_closed"]
_ACTUATOR_FLAGS = {"throttle_deg": L.S_STUCK_TH, "wastegate": L.S_STUCK_WG,
                   "speed_demand_rpm": L.S_STUCK_N, "speed_rpm": L.S_STUCK_N,
                   "ivo_deg": L.S_STUCK_CAM, "evc_deg": L.S_STUCK_CAM}


@dataclass(frozen=True)
class Actuators:
    """Actuator demands; ``None`` keeps the current demand.

    throttle_deg: 0 (closed stop) .. 90 (wide open) [deg]; wastegate: opening fraction
    0 (closed, max boost) .. 1 (open); speed_demand_rpm: dyno speed demand [rpm];
    ivo_deg / evc_deg: cam timing, IVO before / EVC after TDC [deg crank].
    Demands are clipped to the engine's physical ranges.
    """

    throttle_deg: float | None = None
    wastegate: float | None = None
    speed_demand_rpm: float | None = None
    ivo_deg: float | None = None
    evc_deg: float | None = None


@dataclass(frozen=True)
class FaultSpec:
    """A fault to inject.

    kind:
      * ``freeze``  sensor ``channel`` keeps the value it read at ``start_s``;
      * ``dropout`` sensor ``channel`` reads NaN (no value) from ``start_s`` to ``end_s``;
      * ``spike``   ``magnitude`` [channel unit] added from ``start_s`` to ``end_s``
        (default: one 10 ms sample);
      * ``drift``   bias growing at ``magnitude`` [channel unit per second] after ``start_s``;
      * ``stuck_actuator`` actuator ``channel`` (throttle_deg, wastegate, speed_demand_rpm,
        ivo_deg/evc_deg: both cams) stops where it is at ``start_s``;
      * ``wastegate_stuck_closed`` the wastegate closes and stays closed (overboost).
    ``end_s`` None: until :meth:`EngineSimulator.clear_faults`.
    """

    kind: FaultKind
    channel: str = ""
    start_s: float = 0.0
    end_s: float | None = None
    magnitude: float = 0.0

    def __post_init__(self) -> None:
        # refused here, so a campaign file, a zenoh inject request and the CLI all get one
        # line instead of a fault that never starts (NaN) or has already begun (< 0)
        for name in ("start_s", "end_s", "magnitude"):
            v = getattr(self, name)
            if v is None and name == "end_s":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"fault {name} must be a finite number, not {v!r}")
        if self.start_s < 0:
            raise ValueError(f"fault start_s must be >= 0 s, not {self.start_s!r}")
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"fault end_s {self.end_s!r} must be after start_s {self.start_s!r}")

    def active(self, t_s: float) -> bool:
        end = self.end_s
        if end is None and self.kind == "spike":
            end = self.start_s + 0.01
        return t_s >= self.start_s - 1e-12 and (end is None or t_s < end - 1e-12)


class EngineSimulator:
    """The simulated engine in a test cell (see the module docstring)."""

    def __init__(self, eng: EngineDefinition, seed: int = 0):
        self.eng = eng
        self.seed = int(seed) & 0x7FFFFFFFFFFFFFFF
        self._ce = compiled(eng)
        self._noise = noise_params(self._ce)
        self._ctl = np.zeros(N_CTL)
        self._buf_s = np.zeros(len(CHANNELS))
        self._buf_t = np.zeros(len(TRUTH_CHANNELS))
        self._faults: list[FaultSpec] = []
        self._frozen: dict[int, float] = {}
        self._dt = float(self._ce.P[L.P_DT])
        self._speed_hi = 1.1 * eng.limits.speed_max_rpm
        c = eng.cams
        self._ivo_lo, self._ivo_hi, self._evc_lo, self._evc_hi = (
            c.ivo_min_deg, c.ivo_max_deg, c.evc_min_deg, c.evc_max_deg)
        self.reset()

    # ---- state -------------------------------------------------------------------------
    def reset(self, speed_rpm: float = 3000.0, ivo_deg: float | None = None,
              evc_deg: float | None = None, p_im_pa: float = 50e3,
              dp_th_pa: float | None = None) -> None:
        """Settle at the operating point (steady state), clear all faults, clock to 0.

        The actuator demands are the settled positions; ``self.steady_point`` is the
        :class:`SteadyPoint` (``reached`` False if the engine cannot get there).
        """
        from simulator.steady import steady_state

        pt = steady_state(self.eng, speed_rpm, p_im_pa, ivo_deg, evc_deg, dp_th_pa)
        self._x = pt.state.copy()
        self._x[self._ce.os + L.S_STEPS] = 0.0
        self._wk = self._ce.new_work()
        self._t_req = 0.0
        self._steps = 0
        self._faults.clear()
        self._frozen.clear()
        self.steady_point = pt

    @property
    def time_s(self) -> float:
        """Simulated time since the last reset [s]."""
        return self._steps * self._dt

    @property
    def dt_internal_s(self) -> float:
        """The fixed internal integration step [s]."""
        return self._dt

    def command(self, act: Actuators) -> None:
        """Set actuator demands (the actuators follow with their lag and rate limits).

        Demands outside the physical range are clipped; a non-finite demand is refused
        (ValueError) rather than allowed to poison the state.
        """
        x, s = self._x, self._ce.os
        for value, slot, lo, hi in ((act.throttle_deg, L.S_D_TH, 0.0, 90.0),
                                    (act.wastegate, L.S_D_WG, 0.0, 1.0),
                                    (act.speed_demand_rpm, L.S_D_N, 0.0, self._speed_hi),
                                    (act.ivo_deg, L.S_D_IVO, self._ivo_lo, self._ivo_hi),
                                    (act.evc_deg, L.S_D_EVC, self._evc_lo, self._evc_hi)):
            if value is None:
                continue
            v = float(value)
            if not math.isfinite(v):
                raise ValueError(f"command: non-finite actuator demand {v!r}")
            x[s + slot] = lo if v < lo else (hi if v > hi else v)

    def advance(self, dt_s: float) -> None:
        """Integrate ``dt_s`` seconds (whole internal steps, one compiled call)."""
        if not (dt_s >= 0.0) or math.isinf(dt_s):
            raise ValueError(f"advance: dt_s must be a finite time >= 0 (got {dt_s!r})")
        self._t_req += dt_s
        n = int(round(self._t_req / self._dt)) - self._steps
        if self._faults:
            self._apply_actuator_faults()
        if n > 0:
            ce = self._ce
            advance_steps(self._x, ce.P, ce.cells, ce.links, ce.lay, n, self._ctl, self._wk)
            self._steps += n

    # ---- readings ----------------------------------------------------------------------
    def sensors(self) -> dict[str, float]:
        """Instrument readings: the schema's SENSOR and ACTUATOR channels (absolute Pa)."""
        read_sensors(self._x, self._ce.cells, self._ce.lay, self._noise, self.seed, self._buf_s)
        if self._faults:
            self._apply_sensor_faults(self._buf_s)
        return dict(zip(CHANNELS, self._buf_s.tolist()))

    def truth(self) -> dict[str, float]:
        """Ground truth: the schema's TRUTH channels (never mixed into sensors())."""
        read_truth(self._x, self._ce.cells, self._ce.lay, self._buf_t)
        return dict(zip(TRUTH_CHANNELS, self._buf_t.tolist()))

    def state_summary(self) -> dict[str, float]:
        """Every named physical quantity of the current state (true values, SI)."""
        from simulator.model import state_summary

        return state_summary(self._ce, self._x)

    def metadata(self) -> dict:
        """Recording metadata (schema METADATA_KEYS) describing this engine."""
        eng = self.eng
        return {
            "schema_version": 1,
            "producer": PRODUCER,
            "engine_name": eng.name,
            "engine_file_sha256": eng.sha256,
            "displacement_m3": eng.displacement_m3,
            "volumes_m3": list(eng.volumes_m3),
            "boost_hot_volume_m3": eng.boost_hot_volume_m3,
            "gas_constant_j_kg_k": L.R_AIR,
            "seed": self.seed,
            "simulator_profile": eng.profile,
        }

    # ---- faults --------------------------------------------------------------------------
    def inject(self, fault: FaultSpec) -> None:
        """Add a fault (see :class:`FaultSpec`)."""
        if fault.kind in ("freeze", "dropout", "spike", "drift"):
            if fault.channel not in CHANNELS:
                raise ValueError(f"inject: unknown sensor channel {fault.channel!r}")
        elif fault.kind == "stuck_actuator":
            if fault.channel not in _ACTUATOR_FLAGS:
                raise ValueError(f"inject: unknown actuator {fault.channel!r} "
                                 f"(one of {', '.join(sorted(_ACTUATOR_FLAGS))})")
        elif fault.kind != "wastegate_stuck_closed":
            raise ValueError(f"inject: unknown fault kind {fault.kind!r}")
        self._faults.append(fault)
        self._apply_actuator_faults()

    def clear_faults(self) -> None:
        """Remove every fault; stuck actuators move again."""
        self._faults.clear()
        self._frozen.clear()
        s = self._ce.os
        for k in (L.S_STUCK_TH, L.S_STUCK_WG, L.S_STUCK_N, L.S_STUCK_CAM, L.S_WG_FORCED_CLOSED):
            self._x[s + k] = 0.0

    def _apply_actuator_faults(self) -> None:
        t, s = self.time_s, self._ce.os
        flags = dict.fromkeys((L.S_STUCK_TH, L.S_STUCK_WG, L.S_STUCK_N, L.S_STUCK_CAM,
                               L.S_WG_FORCED_CLOSED), 0.0)
        for f in self._faults:
            if f.kind == "stuck_actuator" and f.active(t):
                flags[_ACTUATOR_FLAGS[f.channel]] = 1.0
            elif f.kind == "wastegate_stuck_closed" and f.active(t):
                flags[L.S_WG_FORCED_CLOSED] = 1.0
        for k, v in flags.items():
            self._x[s + k] = v

    def _apply_sensor_faults(self, buf: np.ndarray) -> None:
        t = self.time_s
        for fid, f in enumerate(self._faults):
            if f.kind not in ("freeze", "dropout", "spike", "drift") or not f.active(t):
                if f.kind == "freeze":
                    self._frozen.pop(fid, None)
                continue
            i = CHANNELS.index(f.channel)
            if f.kind == "freeze":
                buf[i] = self._frozen.setdefault(fid, float(buf[i]))
            elif f.kind == "dropout":
                buf[i] = math.nan
            elif f.kind == "spike":
                buf[i] += f.magnitude
            else:
                buf[i] += f.magnitude * (t - f.start_s)
