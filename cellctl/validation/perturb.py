"""Perturbed engines for ``cellctl validate --perturb FRAC``: the engine in the cell is never
exactly the one in its engine file.

Per seed, each parameter below is multiplied by its own factor drawn uniformly from
``[1 - FRAC, 1 + FRAC]`` (deterministic per seed: the same seed gives the same engine).
The simulated *plant* and its steady-state reference are the perturbed engine, and so is
the cell the feed-forward is learnt and the calibration sweep is run on; the sweep plan
(p_max, limits) and the measured volumes handed to the calibration and the analysis stay
the engine file's, as a user plans and analyses with the file they have. What is perturbed, and why:

* **volumes** (air filter to compressor, boost, intake manifold): a user measures them,
  with an error of several per cent (thesis Sec. 6.3.2); the observer's storage terms
  use the nominal file's volumes, so this is a volume error. The exhaust manifold volume
  is not perturbed: made even 2 % smaller, the simulator's steady-state solver divides
  by zero on ``gtdi_1l0`` (a simulator limitation found here, not fixed);
* **the slow thermal states of the ``[cell]`` section** (intercooler loop capacity,
  port-wall time constant, exhaust-wall and catalyst capacities, the ECU's
  exhaust-temperature model lag): nobody measures them, and they set the thermal lag
  that decides the ramp time on the cell profile;
* **the turbocharger** (compressor map flow scale, turbine flow area, rotor inertia):
  the maps of a real turbocharger scatter between units, and they set the turbo lag
  and the boost a ramp can follow.

Sensor parameters (noise, thermocouple time constants) are not perturbed: the noise is
the seed's job, and the time constants are identified by the analysis.
"""

from __future__ import annotations

#: (section, field) of every perturbed parameter, in the order the factors are drawn:
#: append, never reorder (an existing seed keeps its engine)
PERTURBED: tuple[tuple[str, str], ...] = (
    ("volumes", "intake_m3"),
    ("volumes", "boost_m3"),
    ("volumes", "manifold_m3"),
    ("cell", "intercooler_loop_capacity_j_k"),
    ("cell", "port_wall_tau_s"),
    ("cell", "exhaust_wall_capacity_j_k"),
    ("cell", "catalyst_capacity_j_k"),
    ("cell", "enrichment_model_tau_s"),
    ("compressor", "q_ref_kg_s"),
    ("turbine", "cd_area_m2"),
    ("turbo", "inertia_kg_m2"),
)
#: largest ``--perturb`` accepted: beyond +/-50 % it is another engine, not a scatter
MAX_PERTURB = 0.5


def perturbation_factors(seed: int, frac: float) -> dict[str, float]:
    """``{"section.field": factor}`` for one seed, factors in [1 - frac, 1 + frac]."""
    import numpy as np

    if not 0.0 <= frac <= MAX_PERTURB:
        raise ValueError(f"perturbation {frac!r} must be in [0, {MAX_PERTURB:g}]")
    # a stream of its own (not the sensor-noise stream of the same seed)
    rng = np.random.default_rng([int(seed), 0x9E3779B9])
    draws = rng.uniform(-1.0, 1.0, size=len(PERTURBED))
    return {f"{sec}.{name}": 1.0 + frac * float(u) for (sec, name), u in zip(PERTURBED, draws)}


def perturbed_engine(eng, seed: int, frac: float):
    """``eng`` (an ``EngineDefinition``) with the parameters of ``PERTURBED`` scaled for ``seed``.

    Parameters
    ----------
    eng : simulator.EngineDefinition
        The nominal engine (any profile; without a ``[cell]`` section the displacement-
        sized defaults are perturbed).
    seed : int
        Seed of the draw.
    frac : float
        Half-width of the relative perturbation, 0 .. ``MAX_PERTURB``; 0 returns ``eng``.
    """
    if frac == 0.0:
        return eng
    factors = perturbation_factors(seed, frac)
    sections = {}
    for (sec, name) in PERTURBED:
        base = sections.get(sec)
        if base is None:
            base = getattr(eng, sec)
            if base is None and sec == "cell":  # no [cell] section: the sized defaults
                from simulator.engine_file import scaled_cell_realism

                base = scaled_cell_realism(eng.displacement_m3)
        sections[sec] = base.model_copy(update={name: getattr(base, name) * factors[f"{sec}.{name}"]})
    return eng.model_copy(update=sections)
