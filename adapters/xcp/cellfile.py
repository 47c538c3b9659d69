"""The XCP cell file (TOML): how to reach the ECU, its A2L, and which A2L object carries
each schema channel. Relative paths are relative to the cell file. Example (the
simulated ECU of ``cellctl sim-xcp-ecu`` over UDP)::

    [transport]
    layer = "eth"                 # eth | can
    host = "127.0.0.1"            # eth: the ECU's address and port
    port = 5555
    protocol = "UDP"              # UDP | TCP
    # layer = "can": interface = "socketcan", channel = "can0", bitrate = 500000,
    #                can_id_master = 0x7E0, can_id_slave = 0x7E1 (bit 31: extended id)
    timeout_s = 0.5               # one XCP command's answer, s (pyxcp's Transport.timeout)

    [xcp]
    a2l = "ecu.a2l"
    # seed_n_key = "my_keys:compute_key"   # python function (resource, seed) -> key
    # seed_n_key_dll = "SeedNKey.so"       # or pyxcp's seed-and-key library
    event = 0                     # DAQ event channel (one sample per control period)
    prescaler = 1

    [measurements]                # schema channel = A2L MEASUREMENT
    speed_rpm = "Meas_speed_rpm"

    [demands]                     # actuator = A2L CHARACTERISTIC (VALUE)
    throttle_deg = "Cal_throttle_deg"

    [handshake]                   # all optional
    counter = "Cal_cmd_counter"              # written after the demands; applies them
    counter_echo = "Meas_cmd_counter_echo"   # the ECU's echo: lock-step and freshness
    time_s = "Meas_ecu_time_s"               # the ECU's clock
    bypass_active = "Meas_bypass_active"     # 1 while the ECU obeys the master
"""

from __future__ import annotations

import importlib
import tomllib
from pathlib import Path
from typing import Any, Callable, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from adapters.base import AdapterConfigError
from sweeps import schema

DEMANDS = ("speed_demand_rpm", "throttle_deg", "wastegate", "ivo_deg", "evc_deg")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class TransportSection(_Strict):
    layer: Literal["eth", "can"] = "eth"
    host: str = "127.0.0.1"
    port: int = Field(default=5555, ge=1, le=65535)
    protocol: Literal["UDP", "TCP"] = "UDP"
    interface: str | None = None
    channel: Any = None
    bitrate: int | None = Field(default=None, gt=0)
    can_id_master: int = 0x7E0
    can_id_slave: int = 0x7E1
    fd: bool = False
    timeout_s: float = Field(default=0.5, gt=0, le=30)


class XcpSection(_Strict):
    a2l: str
    seed_n_key: str | None = None
    seed_n_key_dll: str | None = None
    event: int = Field(default=0, ge=0, le=0xFFFF)
    prescaler: int = Field(default=1, ge=1, le=255)


class HandshakeSection(_Strict):
    counter: str | None = None
    counter_echo: str | None = None
    time_s: str | None = None
    bypass_active: str | None = None


class CellFile(_Strict):
    transport: TransportSection = Field(default_factory=TransportSection)
    xcp: XcpSection
    measurements: dict[str, str]
    demands: dict[str, str]
    handshake: HandshakeSection = Field(default_factory=HandshakeSection)
    base_dir: Path = Path(".")

    @field_validator("measurements")
    @classmethod
    def _measured(cls, v: dict[str, str]) -> dict[str, str]:
        bad = sorted(set(v) - set(schema.SENSORS + schema.ACTUATORS + schema.TRUTH))
        if bad:
            raise ValueError(f"not schema channels: {', '.join(bad)}")
        return v

    @field_validator("demands")
    @classmethod
    def _demands(cls, v: dict[str, str]) -> dict[str, str]:
        bad = sorted(set(v) - set(DEMANDS))
        missing = sorted(set(DEMANDS[:3]) - set(v))
        if bad:
            raise ValueError(f"not actuator demands: {', '.join(bad)} (valid: {', '.join(DEMANDS)})")
        if missing:
            raise ValueError(f"missing demands: {', '.join(missing)}")
        return v

    @property
    def a2l_path(self) -> Path:
        p = Path(self.xcp.a2l)
        return p if p.is_absolute() else self.base_dir / p

    def object_names(self) -> set[str]:
        hs = self.handshake
        return set(self.measurements.values()) | set(self.demands.values()) | {
            n for n in (hs.counter, hs.counter_echo, hs.time_s, hs.bypass_active) if n}

    def seed_n_key_function(self) -> Callable | None:
        if not self.xcp.seed_n_key:
            return None
        module, _, name = self.xcp.seed_n_key.partition(":")
        try:
            return getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError, ValueError) as exc:
            raise AdapterConfigError(f"xcp.seed_n_key {self.xcp.seed_n_key!r}: {exc}") from None


def load_cell_file(source: str | Path | dict) -> CellFile:
    """A cell file from a path or an already parsed table; one-line AdapterConfigError."""
    where = "cell file"
    if isinstance(source, dict):
        data, base = dict(source), Path(source.get("base_dir", "."))
    else:
        path = Path(source)
        where = f"cell file {path}"
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise AdapterConfigError(f"{where}: {exc}") from None
        base = path.resolve().parent
    data["base_dir"] = base
    try:
        return CellFile.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(x) for x in err["loc"])
        raise AdapterConfigError(f"{where}: {loc}: {err['msg'].removeprefix('Value error, ')}") from None


def simulated_ecu_cell(a2l_path: str | Path, listen: str, timeout_s: float = 0.5,
                       can_ids: tuple[int, int] = (0x7E0, 0x7E1)) -> dict:
    """The cell-file table for ``cellctl sim-xcp-ecu`` serving on ``listen`` (udp/... or can/IF:CH)."""
    from adapters.xcp import definitions as d

    if listen.startswith("can/"):
        interface, _, channel = listen[4:].partition(":")
        transport = {"layer": "can", "interface": interface, "channel": channel, "can_id_master": can_ids[0],
                     "can_id_slave": can_ids[1], "timeout_s": timeout_s}
    else:
        host, _, port = listen.removeprefix("udp/").rpartition(":")
        transport = {"layer": "eth", "host": host, "port": int(port), "protocol": "UDP", "timeout_s": timeout_s}
    measured = schema.SENSORS + schema.ACTUATORS + schema.TRUTH
    return {"transport": transport, "xcp": {"a2l": str(a2l_path)},
            "measurements": {n: f"Meas_{n}" for n in measured if f"Meas_{n}" in d.BY_NAME},
            "demands": {n: f"Cal_{n}" for n in DEMANDS},
            "handshake": {"counter": "Cal_cmd_counter", "counter_echo": "Meas_cmd_counter_echo",
                          "time_s": "Meas_ecu_time_s", "bypass_active": "Meas_bypass_active"}}
