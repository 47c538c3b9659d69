"""A tiny stand-in for simulator.EngineSimulator: same methods, crude first-order physics.

Used where a test is about the adapters' plumbing, not the engine: it is fast to build
(no numba compile) and its behaviour is obvious from the code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sweeps import schema


@dataclass
class FakeFault:
    kind: str  # "freeze" | "dropout"
    channel: str
    start_s: float = 0.0


class FakeSimulator:
    def __init__(self, seed: int = 0) -> None:
        self._rng = np.random.default_rng(seed)
        self.time_s = 0.0
        self.faults: list[FakeFault] = []
        self.commands: list = []
        self.reset()

    def reset(self, speed_rpm=2000.0, ivo_deg=None, evc_deg=None, p_im_pa=50e3):
        self.time_s = 0.0
        self.speed = speed_rpm
        self.demand = {"speed_demand_rpm": speed_rpm, "throttle_deg": 10.0, "wastegate": 1.0,
                       "ivo_deg": 20.0 if ivo_deg is None else ivo_deg,
                       "evc_deg": 10.0 if evc_deg is None else evc_deg}
        self.pos = dict(self.demand)
        self.p_im = p_im_pa
        self._frozen: dict[str, float] = {}

    def command(self, act):
        self.commands.append(act)
        self.demand = {k: float(getattr(act, k)) for k in self.demand}

    def advance(self, dt_s: float):
        a = 1.0 - math.exp(-dt_s / 0.05)
        for k in ("throttle_deg", "wastegate", "ivo_deg", "evc_deg"):
            self.pos[k] += a * (self.demand[k] - self.pos[k])
        self.pos["speed_demand_rpm"] = self.demand["speed_demand_rpm"]
        self.speed += (1.0 - math.exp(-dt_s / 0.2)) * (self.demand["speed_demand_rpm"] - self.speed)
        target = 100e3 * math.sqrt(max(self.pos["throttle_deg"], 0.5) / 90.0) * (1.0 + 1.2 * (1.0 - self.pos["wastegate"]))
        self.p_im += (1.0 - math.exp(-dt_s / 0.1)) * (target - self.p_im)
        self.time_s += dt_s

    def truth(self) -> dict[str, float]:
        out = {name: 0.0 for name in schema.TRUTH}
        out.update(true_p_im_pa=self.p_im, true_t_im_k=300.0, true_eta_v=0.9,
                   true_mdot_cyl_kg_s=0.9 * self.p_im * 1e-3 * self.speed / 120 / (287 * 300),
                   true_m1_kg=1.2e-3, true_m2_kg=2e-3, true_m3_kg=1e-3, true_t1_k=298.0, true_t2_k=310.0)
        return out

    def sensors(self) -> dict[str, float]:
        n = self._rng.normal
        p2 = max(self.p_im + 5e3, 101e3)
        v = {
            "speed_rpm": self.speed + n(0, 1.0), "mdot_maf_kg_s": self.truth()["true_mdot_cyl_kg_s"] + n(0, 1e-5),
            "p_amb_pa": 100e3 + n(0, 20), "t_amb_k": 298.0 + n(0, 0.05), "p1_pa": 99e3 + n(0, 20),
            "t1_k": 298.0 + n(0, 0.05), "p2_pa": p2 + n(0, 50), "t2_k": 310.0 + n(0, 0.05),
            "t_c_out_k": 330.0 + n(0, 0.05), "p_im_pa": self.p_im + n(0, 50), "t_im_k": 300.0 + n(0, 0.05),
            "p_em_pa": 1.1 * p2 + n(0, 50), "t_em_k": 900.0 + n(0, 0.5), "n_tc_rpm": 5e4 + n(0, 100),
        }
        v.update(self.pos)
        for f in self.faults:
            if self.time_s >= f.start_s:
                if f.kind == "freeze":
                    v[f.channel] = self._frozen.setdefault(f.channel, v[f.channel])
                elif f.kind == "dropout":
                    v[f.channel] = math.nan
        return v

    def inject(self, fault):
        self.faults.append(fault)

    def clear_faults(self):
        self.faults.clear()

    def metadata(self) -> dict:
        return {"producer": "fake", "engine_name": "fake", "displacement_m3": 1e-3,
                "volumes_m3": [1e-3, 2e-3, 1e-3], "gas_constant_j_kg_k": 287.0,
                "idle_speed_rpm": 900.0, "idle_throttle_deg": 1.5}
