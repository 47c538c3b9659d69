"""The simulated turbocharged engine: air-path physics, sensors, actuators, faults.

Knows nothing of cellctl; the stepping API is in docs/architecture.md. Start with::

    from simulator import load_engine, EngineSimulator, Actuators
    sim = EngineSimulator(load_engine(), seed=0)
    sim.reset(speed_rpm=3000.0, p_im_pa=50e3)
"""

from simulator.engine_file import EngineDefinition, default_engine_path, load_engine
from simulator.engine_sim import Actuators, EngineSimulator, FaultSpec
from simulator.errors import EngineFileError
from simulator.recording import run_schedule
from simulator.steady import SteadyPoint, steady_curve, steady_state

__all__ = ["load_engine", "default_engine_path", "EngineDefinition", "EngineSimulator",
           "Actuators", "FaultSpec", "steady_state", "steady_curve", "SteadyPoint",
           "run_schedule", "EngineFileError"]
