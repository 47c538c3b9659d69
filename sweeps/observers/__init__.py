"""Air-path observers (method.md Sec. 3): what the MAF meter cannot see.

* :mod:`.mass_uie` - offline mass-based unknown-input observer (5.7)-(5.13): the
  default for recorded, filtered data.
* :mod:`.isothermal` - the pressure-based isothermal variant (5.2), for comparison.
* :mod:`.aekf` - online AEKF chain (5.14)-(5.19): noisy data, sample by sample;
  RTS smoother for offline use.
* :mod:`.thermocouple` - gas temperature behind a lagging sensor (5.20)-(5.24).
* :mod:`.tuning` - q_theta auto-tuning on steady-state data (6.2)-(6.3).
* :mod:`.unknown_input` - the chapter-4 building blocks (4.4)-(4.8).
* :mod:`.lumped_model` - a synthetic recording from the observers' own model (tests).
"""

from sweeps.observers.aekf import (AekfChainResult, AekfTuning, aekf_boost_volume, aekf_case_study,
                                   aekf_chain, aekf_intake_pipe, aekf_manifold, aekf_step,
                                   compressible_flow_function, innovation_statistics, psi, rts_smooth)
from sweeps.observers.isothermal import isothermal_error, isothermal_outflow, isothermal_uie_chain
from sweeps.observers.mass_uie import (AirPathFlows, cylinder_flow_speed_density, eta_v_from_cylinder_flow,
                                       mass_balance_outflow, mass_uie_chain, volume_mass)
from sweeps.observers.thermocouple import (reconstruct_gas_temperature_offline,
                                           reconstruct_gas_temperature_online, simulate_thermocouple,
                                           thermocouple_time_constant)
from sweeps.observers.tuning import TuningResult, parameter_sample_variance, tune_aekf_chain, tune_q_theta
from sweeps.observers.unknown_input import backward_difference, high_gain_uio_input, model_inversion_input

__all__ = [
    "AekfChainResult", "AekfTuning", "aekf_boost_volume", "aekf_case_study", "aekf_chain",
    "aekf_intake_pipe", "aekf_manifold", "aekf_step", "compressible_flow_function", "innovation_statistics",
    "psi", "rts_smooth",
    "isothermal_error", "isothermal_outflow", "isothermal_uie_chain",
    "AirPathFlows", "cylinder_flow_speed_density", "eta_v_from_cylinder_flow", "mass_balance_outflow",
    "mass_uie_chain", "volume_mass",
    "reconstruct_gas_temperature_offline", "reconstruct_gas_temperature_online", "simulate_thermocouple",
    "thermocouple_time_constant",
    "TuningResult", "parameter_sample_variance", "tune_aekf_chain", "tune_q_theta",
    "backward_difference", "high_gain_uio_input", "model_inversion_input",
]
