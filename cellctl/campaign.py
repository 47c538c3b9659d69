"""The campaign file: what an overnight run characterises, and how (TOML, validated by pydantic).

A campaign is a grid of smoothed dual-ramp MAP sweeps, one per (speed, cam point),
plus everything the daemon needs to run it unattended: the adapter and its
connection, the controller, the limits, the suspenders, the quality gate, the
operator interface (zenoh endpoints and credential) and where the state lives.

Every table rejects unknown keys (a typo is an error, not a silently ignored
setting) and every error names the field and the value, e.g.
``demo.toml: sweeps.speeds_rpm[3]: 9000 rpm exceeds engine limit 6500``; they are
raised as :class:`cellctl.errors.UserError` (one line, exit code 2).
Relative paths in the file are relative to the file's directory.

Pressures (docs/units.md): a key ``<name>_kpa`` takes kPa (``p_min_kpa = 40``) or a value
with its unit (``p_max_kpa = "1.6bar"``); a key ``<name>_pa`` stays Pa, as older files
wrote it (``p_min_pa = 40000.0``), and also takes a value with a unit. Both for one
name is an error. The validated campaign holds Pa (``p_min_pa``) either way.

Minimal file (everything else has a working default)::

    name = "gtdi-baseline"
    [sweeps]
    speeds_rpm = [1500, 3000, 4500]
    cam_points = [[20.0, 10.0]]      # (IVO, EVC) [deg]
"""

from __future__ import annotations

import hashlib
import ipaddress
import math
import os
import re
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from cellctl.errors import UserError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
# physical ranges of a test cell (upper bounds of the campaign's numbers)
MAX_SPEED_RPM = 20000.0
MAX_PRESSURE_PA = 1e6
MAX_RAMP_S = 3600.0
MAX_HOLD_S = 3600.0


class _Strict(BaseModel):
    # strict: a boolean is not a number (``ramp_s = true`` is refused, not read as 1 s) and
    # a string is not a number; no NaN or infinity anywhere. Upper bounds below are what a
    # test cell can physically do, so a typo of a few orders of magnitude is an error.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class CamPoint(_Strict):
    """One cam phasing: intake valve opening and exhaust valve closing [crank deg]."""

    ivo_deg: float = Field(ge=-180.0, le=180.0)
    evc_deg: float = Field(ge=-180.0, le=180.0)

    @model_validator(mode="before")
    @classmethod
    def _from_pair(cls, v: Any) -> Any:
        if isinstance(v, (list, tuple)):
            if len(v) != 2:
                raise ValueError(f"a cam point is [IVO, EVC], got {_short(repr(list(v)))}")
            return {"ivo_deg": v[0], "evc_deg": v[1]}
        return v


class PressureRange(_Strict):
    p_min_pa: float = Field(gt=0, le=MAX_PRESSURE_PA)
    p_max_pa: float = Field(gt=0, le=MAX_PRESSURE_PA)

    @model_validator(mode="after")
    def _ordered(self) -> "PressureRange":
        if self.p_min_pa >= self.p_max_pa:
            raise ValueError(f"p_min_pa {self.p_min_pa:g} must be below p_max_pa {self.p_max_pa:g}")
        return self


class RampRule(_Strict):
    """``ramp_s`` for every speed below ``below_rpm`` (the first matching rule wins)."""

    below_rpm: float = Field(gt=0, le=MAX_SPEED_RPM)
    ramp_s: float = Field(gt=0, le=MAX_RAMP_S)


AUTO = "auto"  # ``ramp_s = "auto"``: the ramp time is found in the cell (cellctl.ramp_search)


def _ramp_value(where: str, v: Any) -> Any:
    """A ramp time [s] or ``"auto"``; any other string is refused naming both choices."""
    if isinstance(v, bool) or (isinstance(v, str) and v != AUTO) or v is None:
        raise ValueError(f"{where}: {_short(repr(v))} is neither a ramp time in seconds nor \"auto\"")
    return v


class AutoRampSection(_Strict):
    """``[sweeps.auto_ramp]``: the ramp search of speeds whose ramp is ``"auto"``
    (docs/ramp-search.md derives the defaults).

    Each auto speed's first cam point is swept at ``start_ramp_s`` (scaled to the speed,
    see :meth:`start_for`), then ``factor`` times longer, until two successive dual-ramp
    averages agree within ``agree_rms_pct`` / ``agree_max_pct`` and the longer one passes
    the quality gate's checks; the longer ramp of that pair is the speed's ramp.
    """

    start_ramp_s: float = Field(default=10.0, gt=0, le=MAX_RAMP_S)  # at reference_speed_rpm
    # filling and observer lag last a number of engine cycles: the start ramp of speed n is
    # start_ramp_s * reference_speed_rpm / n (never below min_ramp_s)
    reference_speed_rpm: float = Field(default=3000.0, gt=0, le=MAX_SPEED_RPM)
    min_ramp_s: float = Field(default=5.0, gt=0, le=MAX_RAMP_S)
    factor: float = Field(default=2.0, ge=1.5, le=10.0)
    max_ramp_s: float = Field(default=480.0, gt=0, le=MAX_RAMP_S)
    # agreement of DRA(T) and DRA(factor*T), noise removed [%]; half of the measure of
    # success (RMSE < 1 %, max |e| < 2 %), the margin derived in docs/ramp-search.md
    agree_rms_pct: float = Field(default=0.5, gt=0, le=50.0)
    agree_max_pct: float = Field(default=1.0, gt=0, le=50.0)
    # up/down hysteresis and DRA coverage the decided sweep must meet (the quality gate's
    # checks; [quality]'s own thresholds win when they are set)
    max_hysteresis_rms_pct: float = Field(default=5.0, gt=0, le=100.0)
    min_dra_coverage: float = Field(default=0.8, gt=0, le=1.0)
    # eta_v estimate compared (and the one the campaign's map of auto speeds should use):
    # the thermal-lag corrected observer passes with far shorter ramps; where its model is
    # refused for a sweep, that sweep's plain observer curve is used and the journal says so
    estimate: Literal["observer_tlc", "observer"] = "observer_tlc"
    # false: a speed's search sweeps run back to back and the other speeds wait for its
    # decision (the cell idles for one analysis per step; each search sweep starts from
    # its own speed's wall temperatures); true: other speeds' sweeps run while a search
    # sweep is analysed (docs/ramp-search.md compares both)
    interleave: bool = False
    # steady-state check points per auto speed, held before its first search sweep at the
    # interior levels p_min + (p_max - p_min) (k + 1) / (N + 1): they tell a floor of error
    # (curve right) from a plateau (curve wrong), which no comparison of ramps can
    # (docs/ramp-search.md, "Steady-state check points"); 0: none
    check_points: int = Field(default=0, ge=0, le=5)
    # longest hold of one check point until the thermal state is steady ([control]
    # settle_drift_pct_per_min); a point still drifting then is kept, marked, and not used
    check_hold_max_s: float = Field(default=180.0, gt=0, le=MAX_HOLD_S)

    @model_validator(mode="after")
    def _ordered(self) -> "AutoRampSection":
        if self.min_ramp_s > self.max_ramp_s:
            raise ValueError(f"min_ramp_s: {self.min_ramp_s:g} s is above max_ramp_s {self.max_ramp_s:g} s")
        if self.start_ramp_s > self.max_ramp_s:
            raise ValueError(f"start_ramp_s: {self.start_ramp_s:g} s is above max_ramp_s "
                             f"{self.max_ramp_s:g} s")
        return self

    def check_levels_pa(self, p_min_pa: float, p_max_pa: float) -> list[float]:
        """The p_im levels [Pa] of the check points of a sweep from ``p_min_pa`` to ``p_max_pa``:
        ``check_points`` interior points, evenly spaced (the ends are the ramps' own turning
        points, where the DRA is least certain and the approach already holds p_min)."""
        n = self.check_points
        return [float(p_min_pa + (p_max_pa - p_min_pa) * (k + 1) / (n + 1)) for k in range(n)]

    def start_for(self, speed_rpm: float) -> float:
        """First ramp time of the search at a speed [s] (whole seconds above 10 s)."""
        t = self.start_ramp_s * self.reference_speed_rpm / speed_rpm
        t = float(round(t)) if t >= 10.0 else round(t, 1)
        return min(max(t, self.min_ramp_s), self.max_ramp_s)


class EngineSection(_Strict):
    file: str | None = Field(default=None, max_length=4096)  # engine definition TOML; None: the default engine
    # realism of the simulated engine: "cell" adds what a real test cell adds (slow walls,
    # coolant, catalyst, ECU enrichment, sensor realities); "ideal" is the thesis's simulation
    profile: Literal["cell", "ideal"] = "cell"


class AdapterSection(_Strict):
    kind: str = "sim"  # a registered back end (adapters.base.available_adapters)
    pace: str = "max"  # simulated cells: max | realtime | xN
    options: dict[str, Any] = Field(default_factory=dict)  # passed to adapters.make_adapter

    @field_validator("kind")
    @classmethod
    def _kind(cls, v: str) -> str:
        from adapters.base import available_adapters

        if v not in available_adapters():
            raise ValueError(f"unknown adapter {v!r}; choose one of {', '.join(available_adapters())}")
        return v

    @field_validator("pace")
    @classmethod
    def _pace(cls, v: str) -> str:
        parse_pace(v)
        return v


class SweepsSection(_Strict):
    speeds_rpm: list[float] = Field(min_length=1)
    cam_points: list[CamPoint] = Field(default_factory=list)  # empty: the engine's default cams
    p_min_pa: float | None = Field(default=None, gt=0, le=MAX_PRESSURE_PA)  # None: from the engine's limits
    p_max_pa: float | None = Field(default=None, gt=0, le=MAX_PRESSURE_PA)
    pressure_per_speed: dict[str, PressureRange] = Field(default_factory=dict)  # key: speed [rpm]
    ramp_s: float | Literal["auto"] = Field(default=30.0)  # "auto": found in the cell
    ramp_per_speed: dict[str, float | Literal["auto"]] = Field(default_factory=dict)  # key: speed [rpm]
    ramp_rules: list[RampRule] = Field(default_factory=list)
    auto_ramp: AutoRampSection = Field(default_factory=AutoRampSection)
    smoothing: float = Field(default=0.2, ge=0.0, le=1.0)
    t_low_s: float = Field(default=5.0, ge=0, le=MAX_HOLD_S)
    t_high_s: float = Field(default=5.0, ge=0, le=MAX_HOLD_S)
    dp_th_pa: float = Field(default=10000.0, ge=0, le=1e5)
    sample_rate_hz: float = Field(default=100.0, ge=1.0, le=10000.0)
    p_ambient_pa: float = Field(default=101325.0, ge=5e4, le=1.2e5)

    @field_validator("speeds_rpm")
    @classmethod
    def _speeds(cls, v: list[float]) -> list[float]:
        for i, s in enumerate(v):
            if s <= 0:
                raise ValueError(f"speeds_rpm[{i}]: {s:g} rpm must be positive")
            if s > MAX_SPEED_RPM:
                raise ValueError(f"speeds_rpm[{i}]: {s:g} rpm is beyond any engine ({MAX_SPEED_RPM:g} rpm)")
        seen: set[float] = set()
        for i, s in enumerate(v):
            if s in seen:
                raise ValueError(f"speeds_rpm[{i}]: {s:g} rpm is listed twice")
            seen.add(s)
        return v

    @field_validator("ramp_s", mode="before")
    @classmethod
    def _ramp_s(cls, v: Any) -> Any:
        v = _ramp_value("ramp_s", v)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and not 0 < v <= MAX_RAMP_S:
            raise ValueError(f"ramp_s: {v:g} s must be positive and at most {MAX_RAMP_S:g} s")
        return v

    @field_validator("ramp_per_speed", mode="before")
    @classmethod
    def _ramp_values(cls, v: Any) -> Any:
        if isinstance(v, dict):
            for k, r in v.items():
                _ramp_value(f"ramp_per_speed[{k}]", r)
        return v

    @field_validator("pressure_per_speed", "ramp_per_speed")
    @classmethod
    def _speed_keys(cls, v: dict) -> dict:
        for k in v:
            try:
                float(k)
            except ValueError:
                raise ValueError(f"key {k!r} is not a speed in rpm") from None
        return v

    @model_validator(mode="after")
    def _checks(self) -> "SweepsSection":
        if self.p_min_pa is not None and self.p_max_pa is not None and self.p_min_pa >= self.p_max_pa:
            raise ValueError(f"p_min_pa {self.p_min_pa:g} must be below p_max_pa {self.p_max_pa:g}")
        speeds = set(self.speeds_rpm)
        for table in ("pressure_per_speed", "ramp_per_speed"):
            for k in getattr(self, table):
                if float(k) not in speeds:
                    raise ValueError(f"{table}[{k}]: {k} rpm is not in speeds_rpm")
        for k, r in self.ramp_per_speed.items():
            if r == AUTO:
                continue
            if r <= 0:
                raise ValueError(f"ramp_per_speed[{k}]: {r:g} s must be positive")
            if r > MAX_RAMP_S:
                raise ValueError(f"ramp_per_speed[{k}]: {r:g} s is longer than {MAX_RAMP_S:g} s")
        return self

    def ramp_for(self, speed_rpm: float) -> float | str:
        """Ramp time [s] at a speed: explicit per-speed value, else the first rule, else
        ramp_s; ``"auto"`` where the ramp is found in the cell (:meth:`is_auto`)."""
        for k, r in self.ramp_per_speed.items():
            if float(k) == speed_rpm:
                return r
        for rule in sorted(self.ramp_rules, key=lambda r: r.below_rpm):
            if speed_rpm < rule.below_rpm:
                return rule.ramp_s
        return self.ramp_s

    def is_auto(self, speed_rpm: float) -> bool:
        """The speed's ramp time is searched in the cell (``"auto"``)."""
        return self.ramp_for(speed_rpm) == AUTO

    def pressure_for(self, speed_rpm: float) -> tuple[float | None, float | None]:
        for k, pr in self.pressure_per_speed.items():
            if float(k) == speed_rpm:
                return pr.p_min_pa, pr.p_max_pa
        return self.p_min_pa, self.p_max_pa


class ControlSection(_Strict):
    mode: Literal["closed", "open"] = "closed"
    settle_s: float = Field(default=2.0, ge=0, le=MAX_HOLD_S)  # stabilise at the operating point before a ramp
    # "steady": after settle_s, hold on until the thermal drifts end (the air charge at p_min
    # stops creeping as the walls the last sweep heated cool; cellctl.control.steady_state),
    # at most settle_max_s more; "fixed": settle_s and no more
    settle: Literal["fixed", "steady"] = "fixed"
    settle_max_s: float = Field(default=180.0, gt=0, le=MAX_HOLD_S)
    settle_drift_pct_per_min: float = Field(default=0.6, gt=0, le=100.0)
    # simulated cell, closed loop: feed-forward learnt from a first slow sweep on the PIDs
    # alone (a real cell's), the simulator's exact steady state, or none (cellctl.calibration)
    feedforward: Literal["learned", "exact", "none"] = "learned"


class LimitsSection(_Strict):
    """Limits enforced by the limit monitor; ``None``: the engine file's limit."""

    speed_max_rpm: float | None = Field(default=None, gt=0, le=MAX_SPEED_RPM)
    p_im_max_pa: float | None = Field(default=None, gt=0, le=MAX_PRESSURE_PA)
    p_im_min_pa: float | None = Field(default=None, gt=0, le=MAX_PRESSURE_PA)
    p2_max_pa: float | None = Field(default=None, gt=0, le=MAX_PRESSURE_PA)
    n_tc_max_rpm: float | None = Field(default=None, gt=0, le=5e5)
    t_em_max_k: float | None = Field(default=None, gt=0, le=2000.0)
    stale_timeout_s: float | None = Field(default=None, gt=0, le=60.0)
    on_trip: Literal["next_sweep", "stop_campaign"] = "next_sweep"


class SuspendersSection(_Strict):
    """Conditions that pause the campaign and resume it once cleared (see cellctl.suspenders)."""

    sensor_stale: bool = True
    adapter_link: bool = True
    operator_lock: bool = True  # STATE_DIR/operator.lock present -> paused
    limit_warning_fraction: float | None = Field(default=0.95, gt=0, le=1.0)  # of each limit
    hysteresis_fraction: float = Field(default=0.03, ge=0, lt=0.5)
    settle_s: float = Field(default=5.0, ge=0, le=MAX_HOLD_S)  # clear this long before resuming
    poll_s: float = Field(default=0.1, ge=0.001, le=60.0)


class QualitySection(_Strict):
    """Quality gate: re-run a sweep with a longer ramp when its analysis misses a criterion."""

    max_hysteresis_rms_pct: float | None = Field(default=None, gt=0, le=100.0)
    min_dra_coverage: float | None = Field(default=None, gt=0, le=1.0)
    rerun_budget: int = Field(default=0, ge=0, le=100000)  # extra sweeps allowed in the whole campaign
    max_reruns_per_sweep: int = Field(default=1, ge=0, le=100)
    ramp_factor: float = Field(default=2.0, gt=1.0, le=100.0)
    max_ramp_s: float = Field(default=600.0, gt=0, le=MAX_RAMP_S)
    # a re-run also has to agree with the sweep it repeats, by the ramp search's criterion
    # ([sweeps.auto_ramp] agree_rms_pct / agree_max_pct / estimate; docs/ramp-search.md);
    # else it is re-run again, within the budget
    converge: bool = False


class OperatorSection(_Strict):
    endpoints: list[str] = Field(default_factory=lambda: [DEFAULT_ENDPOINT])
    credential: str | None = None  # the secret itself (prefer credential_file or credential_env)
    credential_file: str | None = None
    credential_env: str | None = None  # name of an environment variable holding it
    status_period_s: float = Field(default=1.0, ge=0.01, le=3600.0)
    allow_remote: bool = False  # listen on non-loopback endpoints
    tls_dir: str | None = None  # ca.pem, cell.pem, cell.key for tls/ endpoints (`cellctl certs`)
    bind_wait_s: float = Field(default=30.0, ge=0, le=3600)  # retry a taken endpoint this long

    @model_validator(mode="after")
    def _loopback(self) -> "OperatorSection":
        for i, ep in enumerate(self.endpoints):
            m = re.fullmatch(r"(tcp|udp|tls|quic)/(\[[^\]]+\]|[^:]+):(\d+)", ep)
            if not m:
                raise ValueError(f"endpoints[{i}]: {ep!r} is not like tcp/127.0.0.1:7447")
            host = m.group(2).strip("[]")
            if not 0 < int(m.group(3)) < 65536:
                # port 0 would bind a port no one knows: the daemon's own worker, workers
                # elsewhere and operators all connect to the endpoint as written
                raise ValueError(f"endpoints[{i}]: {ep!r}: the port must be 1-65535 (clients and "
                                 "workers connect to the port written here)")
            if not self.allow_remote and not _is_loopback(host):
                raise ValueError(f"endpoints[{i}]: {ep!r} is not loopback; set allow_remote = true "
                                 "to let other machines connect")
        if self.credential is not None and len(self.credential) < 8:
            raise ValueError("credential: must be at least 8 characters")
        return self


class AnalysisSection(_Strict):
    options: dict[str, Any] = Field(default_factory=dict)  # sweeps.analysis.AnalysisConfig fields
    sim_reference: bool = True  # sim adapter: errors against the simulator's steady state
    # cell calibration JSON (`cellctl calibrate`); none: on the sim adapter, identified on a
    # calibration sweep of the engine, elsewhere the analysis defaults
    calibration: str | None = None

    @field_validator("options")
    @classmethod
    def _options(cls, v: dict) -> dict:
        """Known AnalysisConfig fields only; a number where the default is one (no booleans,
        no NaN or infinity): checked at plan time, not when the first sweep is analysed."""
        from dataclasses import fields as dc_fields

        from sweeps.errors import SweepDefinitionError
        from sweeps.sweep_result import AnalysisConfig

        defaults = AnalysisConfig()
        for f in dc_fields(AnalysisConfig):
            if f.name not in v:
                continue
            given, default = v[f.name], getattr(defaults, f.name)
            numeric = isinstance(default, (int, float)) and not isinstance(default, bool)
            if numeric and given is not None and (isinstance(given, bool) or not isinstance(given, (int, float))
                                                   or not math.isfinite(given)):
                raise ValueError(f"{f.name}: must be a finite number, not {given!r}")
        try:
            AnalysisConfig.from_dict(v, strict=True)
        except (SweepDefinitionError, TypeError, ValueError) as exc:
            raise ValueError(str(exc)) from None
        return v


class BridgeSection(_Strict):
    in_process_worker: bool = True  # False: analysis only by `cellctl worker` processes
    reoffer_s: float = Field(default=15.0, ge=0.1, le=3600.0)  # re-publish unacknowledged sweeps this often


class Campaign(_Strict):
    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    cell_id: str = Field(default="cell1", pattern=r"^[A-Za-z0-9_-]+$")
    description: str = ""
    state_dir: str | None = Field(default=None, max_length=4096)  # None: ./cellctl-state/<name>
    engine: EngineSection = Field(default_factory=EngineSection)
    adapter: AdapterSection = Field(default_factory=AdapterSection)
    sweeps: SweepsSection
    control: ControlSection = Field(default_factory=ControlSection)
    limits: LimitsSection = Field(default_factory=LimitsSection)
    suspenders: SuspendersSection = Field(default_factory=SuspendersSection)
    quality: QualitySection = Field(default_factory=QualitySection)
    operator: OperatorSection = Field(default_factory=OperatorSection)
    analysis: AnalysisSection = Field(default_factory=AnalysisSection)
    bridge: BridgeSection = Field(default_factory=BridgeSection)

    # Where the file came from (set by load_campaign, not part of the TOML).
    source_path: str | None = Field(default=None, exclude=True)
    source_text: str = Field(default="", exclude=True)

    @property
    def base_dir(self) -> Path:
        return Path(self.source_path).parent if self.source_path else Path.cwd()

    def resolve(self, p: str | None) -> Path | None:
        if p is None:
            return None
        q = Path(os.path.expanduser(p))
        return q if q.is_absolute() else self.base_dir / q

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.source_text.encode()).hexdigest()

    def state_path(self, override: str | Path | None = None) -> Path:
        if override is not None:
            return Path(override)
        if self.state_dir is not None:
            return self.resolve(self.state_dir)
        return Path.cwd() / "cellctl-state" / self.name

    def engine_path(self) -> Path | None:
        return self.resolve(self.engine.file)

    def configured_credential(self) -> str | None:
        """The operator credential from the file, a file it names, or an env variable."""
        op = self.operator
        if op.credential is not None:
            return op.credential
        if op.credential_file is not None:
            path = self.resolve(op.credential_file)
            try:
                mode = path.stat().st_mode & 0o777
                text = path.read_text().strip()
            except OSError as exc:
                raise UserError(f"operator.credential_file: cannot read {path}: {exc.strerror}") from None
            if mode & 0o077:
                raise UserError(f"operator.credential_file: {path} can be read by other users (mode "
                                f"{mode:04o}); `chmod 600 {path}` and change the credential")
            return text
        if op.credential_env is not None:
            val = os.environ.get(op.credential_env)
            if not val:
                raise UserError(f"operator.credential_env: environment variable {op.credential_env} "
                                "is not set")
            return val
        return None


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def parse_pace(pace: str) -> float | None:
    """``max`` -> None (as fast as possible), ``realtime`` -> 1.0, ``x10`` -> 10.0."""
    if pace == "max":
        return None
    if pace == "realtime":
        return 1.0
    m = re.fullmatch(r"x(\d+(?:\.\d+)?)", pace)
    if m and float(m.group(1)) > 0:
        return float(m.group(1))
    raise ValueError(f"pace {pace!r}: use max, realtime or xN (e.g. x10)")


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _short(text: str, limit: int = 80) -> str:
    """A value as it fits in one line of an error message."""
    return text if len(text) <= limit else f"{text[:limit // 2]}...{text[-20:]} ({len(text)} characters)"


def format_validation_error(source: str, exc: ValidationError) -> str:
    """One line: ``file: field.path[i]: message (got value)`` for the first error."""
    err = exc.errors()[0]
    where = _loc(tuple(p for p in err["loc"] if p not in ("function-after", "function-before")))
    msg = err["msg"].removeprefix("Value error, ")
    # Our own validators already name the sub-field ("speeds_rpm[3]: ..."): join, not repeat.
    m = re.match(r"([A-Za-z_]+)(\[[^\]]*\])?: ", msg)
    if m:
        parent = where
        if where.rsplit(".", 1)[-1] == m.group(1):
            parent = where.rsplit(".", 1)[0] if "." in where else ""
        return f"{source}: {parent + '.' if parent else ''}{msg}"
    got = ""
    if err["type"] == "extra_forbidden":
        msg = "unknown setting"
    elif err["type"] == "missing":
        msg = "required setting is missing"
    elif "input" in err and not isinstance(err["input"], (dict, list)):
        got = f" (got {_short(repr(err['input']))})"
    prefix = f"{where}: " if where else ""
    return f"{source}: {prefix}{msg}{got}"


def parse_campaign(text: str, source: str = "<campaign>", path: str | None = None) -> Campaign:
    """Parse and validate campaign TOML text; ``UserError`` naming the field on failure."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:  # tomllib recurses per nesting level
        raise UserError(f"{source}: not a campaign file: nested too deeply") from None
    from cellctl.units import pressure_keys_to_pa

    try:
        data = pressure_keys_to_pa(data)
    except UserError as exc:
        raise UserError(f"{source}: {exc}") from None
    try:
        camp = Campaign.model_validate(data)
    except RecursionError:
        raise UserError(f"{source}: not a campaign file: nested too deeply") from None
    except ValidationError as exc:
        raise UserError(format_validation_error(source, exc)) from None
    return camp.model_copy(update={"source_path": path, "source_text": text})


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign file."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise UserError(f"{p}: campaign file not found") from None
    except OSError as exc:
        raise UserError(f"{p}: cannot read campaign file: {exc.strerror}") from None
    except UnicodeDecodeError:
        # a binary file given by mistake, most often a recording in place of the campaign
        kind = "an MDF4 recording" if p.read_bytes()[:3] == b"MDF" else "binary, not UTF-8 text"
        raise UserError(f"{p}: not a campaign TOML file ({kind})") from None
    camp = parse_campaign(text, source=p.name, path=str(p.resolve()))
    check_inline_secret(camp, p)
    return camp


def check_inline_secret(camp: Campaign, path: Path) -> None:
    """Refuse an inline credential in a file other users can read: the secret is exposed
    already, and a warning would scroll by unseen in an unattended service's log."""
    if camp.operator.credential is None:
        return
    mode = path.stat().st_mode & 0o777
    if mode & 0o077:
        raise UserError(f"{path.name}: operator.credential is inline in a file other users can read "
                        f"(mode {mode:04o}); `chmod 600 {path}` (and change the credential), or use "
                        "operator.credential_file")


def demo_campaign_path() -> Path:
    """The shipped demo campaign (``cellctl/campaigns/demo.toml``)."""
    return Path(__file__).parent / "campaigns" / "demo.toml"
