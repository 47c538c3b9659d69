"""One interface to a test cell, like python-can's ``Bus``: interchangeable back ends.

A :class:`CellAdapter` drives the cell's actuators (dyno speed demand, throttle,
wastegate, intake and exhaust cams) and reads every sensor and actuator channel of
the recording schema (:mod:`sweeps.schema`), each value with a :class:`Quality` flag.
Back ends register under a short name; :func:`make_adapter` builds one from plain
configuration, so the daemon, the CLI and the tests never name a class::

    with make_adapter("sim", pace="max") as cell:
        cell.apply(ActuatorCommand(speed_demand_rpm=3000, throttle_deg=12,
                                   wastegate=1.0, ivo_deg=20, evc_deg=10))
        cell.wait_next()          # one control period later
        m = cell.read()           # Measurement(time_s, values, quality)

The control loop is ``apply -> wait_next -> read``: a command applied before
``wait_next()`` acts during that period and ``read()`` afterwards shows its effect.
``close()`` always drives the cell to the safe state first (OpenTAP's ``Close``
rule), also when the ``with`` block is left by an exception.

Quality of a channel, computed the same way for every back end:

* ``stale``: no fresh value (the back end reports it missing or too old; the value
  is NaN), or a sensor value that has not changed for ``freeze_timeout_s`` of cell
  time (a frozen transducer: real sensors always show some noise);
* ``out_of_range``: outside the channel's plausible range ``[lo, hi]`` of the schema;
* ``ok`` otherwise.
"""

from __future__ import annotations

import importlib
import inspect
import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field, fields
from enum import Enum
from typing import Any, Callable, ClassVar, Iterable, Mapping

from sweeps import schema


class AdapterError(Exception):
    """Base of the adapters' errors that are the user's to fix (one line, no traceback)."""


class AdapterConfigError(AdapterError, ValueError):
    """Bad adapter configuration: unknown kind, bad option, bad value."""


class LinkError(AdapterError):
    """The cell cannot be reached (no bus, no gateway answering)."""


class CommandError(AdapterError, ValueError):
    """An actuator command outside the actuator's range, or not a finite number."""


class Quality(str, Enum):
    OK = "ok"
    STALE = "stale"
    OUT_OF_RANGE = "out_of_range"


#: Channels every adapter measures (schema groups SENSOR and ACTUATOR, in schema order).
MEASURED_CHANNELS: tuple[str, ...] = schema.SENSORS + schema.ACTUATORS


@dataclass(frozen=True)
class ActuatorCommand:
    """Demands for one control period. Units in the names; wastegate 0 closed .. 1 open.

    ``ivo_deg`` / ``evc_deg`` may be None: keep the cams where they are (the last
    commanded position, or the measured one before any command).
    """

    speed_demand_rpm: float
    throttle_deg: float
    wastegate: float
    ivo_deg: float | None = None
    evc_deg: float | None = None

    def as_dict(self) -> dict[str, float | None]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class Measurement:
    """One time-stamped sample of every measured channel.

    Parameters
    ----------
    time_s : cell time of the sample [s] (simulated time for a simulated cell).
    values : channel name -> value in schema units; NaN where no value is available.
        Every channel of :data:`MEASURED_CHANNELS`, plus the ``true_*`` channels when
        the cell is a simulator that provides ground truth.
    quality : channel name -> :class:`Quality`, for the same keys as ``values``.
    """

    time_s: float
    values: dict[str, float]
    quality: dict[str, Quality]

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def ok(self, name: str) -> bool:
        return self.quality.get(name) is Quality.OK

    @property
    def stale(self) -> tuple[str, ...]:
        return tuple(k for k, q in self.quality.items() if q is Quality.STALE)

    @property
    def out_of_range(self) -> tuple[str, ...]:
        return tuple(k for k, q in self.quality.items() if q is Quality.OUT_OF_RANGE)


@dataclass(frozen=True)
class Health:
    """The link and the data at one moment.

    ``faults`` are conditions active now (one line each); ``counters`` are totals since
    open (frames sent/received, malformed, unknown, checksum errors, timeouts...).
    """

    link_ok: bool
    stale: tuple[str, ...] = ()
    faults: tuple[str, ...] = ()
    counters: Mapping[str, int] = field(default_factory=dict)
    time_s: float = math.nan
    cell_state: str = "unknown"

    @property
    def ok(self) -> bool:
        return self.link_ok and not self.stale and not self.faults


def quality_of(name: str, value: float) -> Quality:
    """Quality of one value against the schema's plausible range (NaN -> stale)."""
    if not math.isfinite(value):
        return Quality.STALE
    ch = schema.CHANNELS.get(name)
    if ch is not None and ((ch.lo is not None and value < ch.lo) or (ch.hi is not None and value > ch.hi)):
        return Quality.OUT_OF_RANGE
    return Quality.OK


def check_command(cmd: ActuatorCommand) -> None:
    """Raise :class:`CommandError` unless every given demand is finite and in range."""
    for name, value in cmd.as_dict().items():
        if value is None:
            continue
        ch = schema.CHANNELS[name]
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise CommandError(f"{name} must be a finite number, got {value!r}")
        if (ch.lo is not None and value < ch.lo) or (ch.hi is not None and value > ch.hi):
            raise CommandError(f"{name} = {value} outside the actuator range [{ch.lo}, {ch.hi}] {ch.unit}")


def parse_pace(pace: str | float) -> float:
    """Pace as a multiple of real time: ``"max"`` -> inf, ``"realtime"`` -> 1, ``"x4"`` -> 4."""
    if isinstance(pace, (int, float)) and not isinstance(pace, bool):
        factor = float(pace)
    else:
        text = str(pace).strip().lower()
        if text == "max":
            return math.inf
        if text in ("realtime", "real-time", "rt", "x1"):
            return 1.0
        try:
            factor = float(text[1:]) if text.startswith("x") else math.nan
        except ValueError:
            factor = math.nan
    if not (factor > 0.0):
        raise AdapterConfigError(f"pace must be 'max', 'realtime' or 'x<N>' (N > 0, e.g. x10), not {pace!r}")
    return factor


@dataclass(frozen=True)
class SafeState:
    """The safe state: throttle at its idle position, wastegate open, speed to idle."""

    idle_speed_rpm: float = 1000.0
    idle_throttle_deg: float = 2.0

    def command(self) -> ActuatorCommand:
        return ActuatorCommand(speed_demand_rpm=self.idle_speed_rpm, throttle_deg=self.idle_throttle_deg,
                               wastegate=1.0)


@dataclass
class _Run:
    """A run of identical values of one channel (frozen-sensor detection)."""

    value: float
    since_s: float
    last_s: float
    reads: int


class CellAdapter(ABC):
    """A test cell: actuators in, measured channels out. Subclasses implement the ``_`` hooks.

    Parameters
    ----------
    control_period_s : the control period ``dt`` [s] that ``wait_next()`` advances by.
    freeze_timeout_s : a sensor whose value is bit-identical for this long [s of cell
        time] is flagged stale (frozen transducer). None disables the check.
    safe : the safe state; None -> from the cell's metadata (engine idle values) or defaults.
    """

    kind: ClassVar[str] = "?"

    def __init__(self, control_period_s: float = 0.01, freeze_timeout_s: float | None = 0.5,
                 safe: SafeState | None = None) -> None:
        if not (control_period_s > 0.0 and math.isfinite(control_period_s)):
            raise AdapterConfigError(f"control_period_s must be > 0, not {control_period_s!r}")
        if freeze_timeout_s is not None and not freeze_timeout_s > 0.0:
            raise AdapterConfigError(f"freeze_timeout_s must be > 0 or None, not {freeze_timeout_s!r}")
        self.control_period_s = float(control_period_s)
        self.freeze_timeout_s = freeze_timeout_s
        self._safe_override = safe
        self._safe: SafeState = safe or SafeState()
        self._is_open = False
        self._last_cmd: ActuatorCommand | None = None
        self._frozen_since: dict[str, _Run] = {}
        self._last_values: Mapping[str, float] = {}

    # ---- lifecycle -------------------------------------------------------------------
    def open(self) -> "CellAdapter":
        if not self._is_open:
            self._last_cmd, self._last_values, self._frozen_since = None, {}, {}
            self._open()
            self._is_open = True
            if self._safe_override is None:
                md = self.metadata()
                self._safe = SafeState(
                    idle_speed_rpm=float(md.get("idle_speed_rpm", SafeState.idle_speed_rpm)),
                    idle_throttle_deg=float(md.get("idle_throttle_deg", SafeState.idle_throttle_deg)))
        return self

    def close(self) -> None:
        """Drive to the safe state, then release the cell. Idempotent; never raises for the link."""
        if not self._is_open:
            return
        try:
            self.safe_state()
        finally:
            self._is_open = False
            self._close()

    @property
    def is_open(self) -> bool:
        return self._is_open

    def __enter__(self) -> "CellAdapter":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- the control loop ---------------------------------------------------------------
    def apply(self, cmd: ActuatorCommand) -> None:
        """Set the demands for the coming control period(s). Raises CommandError when out of range."""
        self._require_open()
        check_command(cmd)
        cmd = self._fill_cams(cmd)
        self._last_cmd = cmd
        self._apply(cmd, safe=False)

    def safe_state(self) -> None:
        """Throttle to idle, wastegate open, speed demand to idle, cams held; takes effect now."""
        self._require_open()
        cmd = self._fill_cams(self._safe.command(), strict=False)
        self._last_cmd = cmd
        self._apply(cmd, safe=True)

    def read(self) -> Measurement:
        """The latest measurement, each channel with its quality."""
        self._require_open()
        time_s, values = self._read()
        quality = {}
        for name, value in values.items():
            q = quality_of(name, value)
            if q is not Quality.STALE and self._frozen(name, value, time_s):
                q = Quality.STALE
            quality[name] = q
        self._last_values = values
        return Measurement(time_s=time_s, values=dict(values), quality=quality)

    def wait_next(self) -> None:
        """Advance to the start of the next control period (virtual clock or wall-clock deadline)."""
        self._require_open()
        self._wait_next()

    def health(self) -> Health:
        self._require_open()
        return self._health()

    def metadata(self) -> dict[str, Any]:
        """Recording metadata the cell knows (engine, geometry, producer; see schema.METADATA_KEYS)."""
        return dict(self._metadata())

    @property
    def safe(self) -> SafeState:
        return self._safe

    @property
    def last_command(self) -> ActuatorCommand | None:
        return self._last_cmd

    # ---- helpers -------------------------------------------------------------------------
    def _require_open(self) -> None:
        if not self._is_open:
            raise AdapterError(f"{self.kind} adapter is not open (use it in a 'with' block or call open())")

    def _fill_cams(self, cmd: ActuatorCommand, strict: bool = True) -> ActuatorCommand:
        """Replace None cams by the held position; ``strict=False`` (safe state) never raises."""
        if cmd.ivo_deg is not None and cmd.evc_deg is not None:
            return cmd
        prev = self._last_cmd
        values = self._last_values

        def pick(name: str, given: float | None) -> float:
            if given is not None:
                return given
            if prev is not None and getattr(prev, name) is not None:
                return getattr(prev, name)
            v = values.get(name, math.nan) if values else math.nan
            if not math.isfinite(v):
                try:
                    v = self._read()[1].get(name, math.nan)
                except Exception:  # the link may be down while going safe
                    v = math.nan
            if not math.isfinite(v):
                if strict:
                    raise CommandError(f"{name} not given and the current cam position is unknown")
                v = float(self._metadata().get(f"default_{name}", 0.0))
            return v

        return ActuatorCommand(cmd.speed_demand_rpm, cmd.throttle_deg, cmd.wastegate,
                               pick("ivo_deg", cmd.ivo_deg), pick("evc_deg", cmd.evc_deg))

    def _frozen(self, name: str, value: float, time_s: float) -> bool:
        """Bit-identical for freeze_timeout_s of cell time, seen in at least half of the periods
        in between (two sparse reads that happen to agree are not a frozen sensor)."""
        if self.freeze_timeout_s is None or name not in schema.SENSORS:
            return False
        run = self._frozen_since.get(name)
        if run is None or run.value != value or time_s < run.last_s:
            self._frozen_since[name] = _Run(value, time_s, time_s, 1)
            return False
        if time_s > run.last_s:
            run.reads += 1
            run.last_s = time_s
        min_reads = max(3, math.ceil(0.5 * self.freeze_timeout_s / self.control_period_s))
        return time_s - run.since_s >= self.freeze_timeout_s and run.reads >= min_reads

    # ---- hooks for back ends -----------------------------------------------------------
    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _close(self) -> None: ...

    @abstractmethod
    def _apply(self, cmd: ActuatorCommand, safe: bool) -> None:
        """Send the (complete) command; ``safe`` marks the safe-state command."""

    @abstractmethod
    def _read(self) -> tuple[float, dict[str, float]]:
        """(cell time [s], channel -> value, NaN where missing or older than the stale timeout)."""

    @abstractmethod
    def _wait_next(self) -> None: ...

    @abstractmethod
    def _health(self) -> Health: ...

    @abstractmethod
    def _metadata(self) -> Mapping[str, Any]: ...


# ---- registry: kind -> "module:Class", imported on first use (python-can's BACKENDS) -------
#: Entry-point group through which other packages add back ends, as python-can's
#: ``can.interface``: ``[project.entry-points."cellctl.adapters"] mycell = "pkg.mod:MyAdapter"``.
ENTRY_POINT_GROUP = "cellctl.adapters"

#: The back ends shipped here (also declared as entry points in pyproject.toml, so an
#: installation without its metadata, e.g. a source tree on PYTHONPATH, still has them).
BACKENDS: dict[str, str] = {
    "sim": "adapters.sim:SimAdapter",
    "can": "adapters.can:CanAdapter",
    "zenoh": "adapters.zenoh_adapter:ZenohAdapter",
    "xcp": "adapters.xcp:XcpAdapter",
    "can-dbc": "adapters.can.mapped:DbcCanAdapter",
}


def _entry_point_backends() -> dict[str, str]:
    from importlib.metadata import entry_points

    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}


def available_adapters() -> tuple[str, ...]:
    """Every registered back end's name, sorted: shipped, entry points, register_adapter()."""
    return tuple(sorted({**_entry_point_backends(), **BACKENDS}))


def register_adapter(kind: str, target: str | type[CellAdapter]) -> None:
    """Register a back end under ``kind``: a CellAdapter subclass or its ``"module:Class"``."""
    if isinstance(target, type):
        target = f"{target.__module__}:{target.__qualname__}"
    BACKENDS[kind] = target


def adapter_class(kind: str) -> type[CellAdapter]:
    """The class registered as ``kind`` (imported now); AdapterConfigError names the valid kinds."""
    target = BACKENDS.get(kind) or _entry_point_backends().get(kind)
    if target is None:
        raise AdapterConfigError(f"unknown adapter {kind!r}; choose one of {', '.join(available_adapters())}")
    module_name, _, class_name = target.partition(":")
    try:
        cls = getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError) as exc:
        raise AdapterConfigError(f"adapter {kind!r}: cannot load {target}: {exc}") from None
    if not (isinstance(cls, type) and issubclass(cls, CellAdapter)):
        raise AdapterConfigError(f"adapter {kind!r}: {target} is not a CellAdapter")
    return cls


def accepts_option(kind_or_cls: str | type[CellAdapter], name: str) -> bool:
    """Whether the back end's constructor takes the keyword ``name`` (campaign context such as
    the engine file or the sweep's starting point goes only to back ends that take it)."""
    cls = adapter_class(kind_or_cls) if isinstance(kind_or_cls, str) else kind_or_cls
    params = inspect.signature(cls).parameters
    return name in params or any(p.kind is p.VAR_KEYWORD for p in params.values())


def parse_adapter_options(pairs: Iterable[str]) -> dict[str, Any]:
    """``["key=value", ...]`` -> options for :func:`make_adapter` (python-can's ``--bus-kwargs``).

    A value is read as a TOML value when it is one (``3``, ``0.5``, ``true``, ``"text"``,
    ``[1, 2]``), else kept as the plain string (``channel=can0``).
    """
    import tomllib

    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise AdapterConfigError(f"adapter option {pair!r}: expected KEY=VALUE with KEY a name")
        try:
            out[key] = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = text.strip()
    return out


def make_adapter(kind: str, **config: Any) -> CellAdapter:
    """Build (not open) the adapter registered as ``kind`` from keyword configuration."""
    cls = adapter_class(kind)
    try:  # an unknown keyword is the user's configuration mistake, not our bug
        inspect.signature(cls).bind(**config)
    except TypeError as exc:
        raise AdapterConfigError(f"{kind} adapter: {exc}") from None
    return cls(**config)


def first_round_trip(exchange: Callable[[float], bool], timeout_s: float, try_s: float = 0.25) -> bool:
    """Retry a remote cell's first command/measurement round trip in short tries.

    Right after a link opens, the first command (or its answer) can go nowhere: zenoh
    declarations are still propagating, and a CAN cell that kept running while the host
    restarted rejects our first frame as a repeated counter. ``exchange(timeout)`` sends
    one command and returns whether its answer came; a retry costs one control period.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        if exchange(min(try_s, timeout_s)):
            return True
        if time.monotonic() >= deadline:
            return False

