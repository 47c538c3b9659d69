"""The simulated turbocharged engine: air-path physics, sensors, actuators, faults.

Knows nothing of cellctl; the stepping API is in docs/architecture.md. Start with::

    from simulator import load_engine, EngineSimulator, Actuators
    sim = EngineSimulator(load_engine(), seed=0)
    sim.reset(speed_rpm=3000.0, p_im_pa=50e3)
"""

from simulator._jitcache import invalidate_stale_cache

invalidate_stale_cache()

from simulator.engine_file import EngineDefinition, default_engine_path, load_engine  # noqa: E402
from simulator.engine_sim import Actuators, EngineSimulator, FaultSpec  # noqa: E402
from simulator.errors import EngineFileError  # noqa: E402
from simulator.recording import run_schedule  # noqa: E402
from simulator.steady import SteadyPoint, steady_curve, steady_state  # noqa: E402

__all__ = ["load_engine", "default_engine_path", "EngineDefinition", "EngineSimulator",
           "Actuators", "FaultSpec", "steady_state", "steady_curve", "SteadyPoint",
           "run_schedule", "EngineFileError"]
