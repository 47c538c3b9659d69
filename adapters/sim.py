"""SimAdapter: the simulated engine in this process, on a virtual clock.

``wait_next()`` integrates the simulator over one control period ``dt``; the pace
decides how that relates to the wall clock: ``"max"`` (no sleeping: a 100 s sweep
takes as long as the simulator needs to compute it), ``"realtime"``, or ``"x<N>"``
(N times real time, e.g. ``"x10"``). Fault injection (:class:`simulator.FaultSpec`)
passes straight through to the simulator, so limit-monitor tests can freeze a sensor
or stick the wastegate closed.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from adapters.base import ActuatorCommand, AdapterConfigError, CellAdapter, Health, SafeState
from adapters.pacing import Pacer
from sweeps import schema


def engine_idle_values(engine: Any) -> dict[str, float]:
    """The safe state's idle speed / throttle from an engine definition's ``[limits]``, if any."""
    out: dict[str, float] = {}
    limits = getattr(engine, "limits", None)
    for ours, theirs in (("idle_speed_rpm", "idle_rpm"), ("idle_throttle_deg", "throttle_idle_deg")):
        value = getattr(limits, theirs, None) if limits is not None else None
        if value is not None:
            out[ours] = float(value)
    return out


def engine_file_text(engine: Any) -> str | None:
    """The engine definition file's text, for a recording to carry (``engine_toml``).

    Read back from ``engine.path`` and kept only if its SHA-256 is the definition's own
    (``engine.sha256``): a file edited since it was loaded is not the engine that ran.
    ``None`` when there is no such file (a definition built in code).
    """
    import hashlib
    from pathlib import Path

    path, sha = getattr(engine, "path", ""), getattr(engine, "sha256", "")
    if not path or not sha:
        return None
    try:
        raw = Path(path).read_bytes()
    except OSError:
        return None
    if hashlib.sha256(raw).hexdigest() != sha:
        return None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return None


def simulator_metadata(sim: Any, engine: Any = None) -> dict[str, Any]:
    """Recording metadata of a simulator plus the engine's idle values (for the safe state)
    and the engine definition itself (``engine_toml``), so the recording can be analysed
    against the engine it was made on."""
    meta = dict(sim.metadata())
    eng = engine if engine is not None else getattr(sim, "eng", None)
    text = engine_file_text(eng)
    if text is not None:
        meta["engine_toml"] = text
    meta.update(engine_idle_values(eng))
    meta.setdefault("producer", "simulator")
    return meta


def build_simulator(engine: Any = None, seed: int = 0, profile: str | None = None) -> tuple[Any, Any]:
    """(EngineDefinition, EngineSimulator) from an engine file path, a definition or None (default).

    ``profile`` is the simulator's realism profile (``"cell"``, ``"ideal"``); None keeps a
    definition's own and gives a file the default, ``"cell"``: a dry run must be as hard
    as the real cell it plans for.
    """
    from simulator import EngineSimulator, load_engine
    from simulator.engine_file import DEFAULT_PROFILE

    if (engine is not None and not isinstance(engine, (str, bytes)) and hasattr(engine, "name")
            and not hasattr(engine, "__fspath__")):
        eng = engine.with_profile(profile) if profile is not None and hasattr(engine, "with_profile") else engine
    else:
        eng = load_engine(engine, profile=profile or DEFAULT_PROFILE)
    return eng, EngineSimulator(eng, seed=seed)


def to_actuators(cmd: ActuatorCommand) -> Any:
    from simulator import Actuators

    return Actuators(throttle_deg=cmd.throttle_deg, wastegate=cmd.wastegate,
                     speed_demand_rpm=cmd.speed_demand_rpm, ivo_deg=cmd.ivo_deg, evc_deg=cmd.evc_deg)


class SimAdapter(CellAdapter):
    """The simulated engine as a cell.

    Parameters
    ----------
    engine : engine TOML path, an ``EngineDefinition``, or None for the default engine.
    profile : realism profile of the simulated engine, ``"cell"`` or ``"ideal"``; None:
        a definition's own, ``"cell"`` for a file (see :func:`build_simulator`).
    seed : sensor-noise seed.
    control_period_s : ``dt`` [s] of one ``wait_next()``.
    pace : ``"max"`` | ``"realtime"`` | ``"x<N>"``.
    speed_rpm, p_im_pa, ivo_deg, evc_deg : the settled operating point after open().
    truth : also return the simulator's ``true_*`` channels in every measurement.
    faults : FaultSpecs injected right after open().
    simulator : an already built simulator object (same methods as EngineSimulator);
        overrides ``engine``/``seed``. Tests use it for fakes.
    actuators_factory : callable ActuatorCommand -> the simulator's command object
        (default: ``simulator.Actuators``).
    """

    kind = "sim"

    def __init__(self, engine: Any = None, seed: int = 0, control_period_s: float = 0.01,
                 pace: str | float = "max", speed_rpm: float = 2000.0, p_im_pa: float = 50e3,
                 ivo_deg: float | None = None, evc_deg: float | None = None, truth: bool = True,
                 faults: tuple = (), simulator: Any = None, actuators_factory: Any = None,
                 freeze_timeout_s: float | None = 0.5, safe: SafeState | None = None,
                 profile: str | None = None) -> None:
        super().__init__(control_period_s=control_period_s, freeze_timeout_s=freeze_timeout_s, safe=safe)
        self._pacer = Pacer(pace, self.control_period_s)
        if not (math.isfinite(speed_rpm) and speed_rpm >= 0.0 and math.isfinite(p_im_pa) and p_im_pa > 0.0):
            raise AdapterConfigError(f"bad initial point speed_rpm={speed_rpm!r}, p_im_pa={p_im_pa!r}")
        if profile is not None and profile not in ("cell", "ideal"):
            raise AdapterConfigError(f"profile must be cell or ideal, not {profile!r}")
        self._profile = profile
        self._engine_arg = engine
        self._seed = int(seed)
        self._initial = dict(speed_rpm=float(speed_rpm), ivo_deg=ivo_deg, evc_deg=evc_deg, p_im_pa=float(p_im_pa))
        self._truth = bool(truth)
        self._faults = tuple(faults)
        self._sim = simulator
        self._engine = None
        self._to_actuators = actuators_factory or to_actuators
        self._steps = 0
        self._meta: dict[str, Any] = {}

    @property
    def simulator(self) -> Any:
        """The simulator object (for inspection in tests; do not drive it behind the adapter's back)."""
        return self._sim

    def inject(self, fault: Any) -> None:
        """Pass a ``simulator.FaultSpec`` through to the simulator."""
        self._require_open()
        self._sim.inject(fault)

    def clear_faults(self) -> None:
        self._require_open()
        self._sim.clear_faults()

    # ---- hooks -------------------------------------------------------------------------
    def _open(self) -> None:
        if self._sim is None:
            self._engine, self._sim = build_simulator(self._engine_arg, self._seed, self._profile)
        self._sim.reset(**self._initial)
        for fault in self._faults:
            try:
                self._sim.inject(fault)
            except ValueError as exc:  # a fault given with the adapter's configuration
                raise AdapterConfigError(f"sim adapter: fault {fault.kind!r}: {exc}") from None
        meta = simulator_metadata(self._sim, self._engine)
        meta["adapter"] = "sim"
        meta["control_period_s"] = self.control_period_s
        self._meta = meta
        self._steps = 0
        self._pacer.start()

    def _close(self) -> None:
        pass  # nothing to release: the simulator object lives on (tests may inspect it)

    def _apply(self, cmd: ActuatorCommand, safe: bool) -> None:
        self._sim.command(self._to_actuators(cmd))

    def _read(self) -> tuple[float, dict[str, float]]:
        sensors = self._sim.sensors()
        values = {name: float(sensors.get(name, math.nan)) for name in schema.SENSORS + schema.ACTUATORS}
        if self._truth:
            truth = self._sim.truth()
            values.update({name: float(truth.get(name, math.nan)) for name in schema.TRUTH})
        return float(self._sim.time_s), values

    def _wait_next(self) -> None:
        self._sim.advance(self.control_period_s)
        self._steps += 1
        self._pacer.tick()

    def _health(self) -> Health:
        m = self.read()
        return Health(link_ok=True, stale=m.stale, faults=(), time_s=m.time_s, cell_state="run",
                      counters={"steps": self._steps, "overruns": self._pacer.overruns})

    def _metadata(self) -> Mapping[str, Any]:
        return self._meta
