"""The rows of the campaign journal (:mod:`cellctl.journal`), as plain frozen dataclasses.

These are what the journal's read API returns, so ``cellctl report``, ``cellctl status``
and the tests depend on them and on nothing of SQLite. Times are ISO 8601 UTC strings.
"""

from __future__ import annotations

import json
import sqlite3
from dataclasses import MISSING, dataclass, fields
from datetime import datetime, timezone
from typing import Any


def utc_now() -> str:
    """Current time as ISO 8601 UTC with milliseconds."""
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


@dataclass(frozen=True)
class CampaignRow:
    name: str
    cell_id: str
    campaign_path: str
    campaign_sha256: str
    campaign_toml: str
    engine_name: str | None
    engine_sha256: str | None
    software_version: str | None
    state: str  # created, running, paused, done, aborted, failed
    created_utc: str
    updated_utc: str


@dataclass(frozen=True)
class SweepRow:
    """One planned sweep. ``definition`` is the full sweep definition (DualRampSweep fields)."""

    sweep_id: str
    seq: int
    speed_rpm: float
    ivo_deg: float
    evc_deg: float
    p_min_pa: float | None
    p_max_pa: float | None
    t_ramp_s: float | None
    est_duration_s: float | None
    definition: dict
    status: str
    attempt: int  # number of the latest attempt (0: never started)
    reason: str | None  # why it failed / was skipped / was last discarded
    recording_path: str | None  # the complete recording of the recorded attempt
    result_path: str | None  # results/<sweep_id>.json once analysed
    started_utc: str | None
    finished_utc: str | None
    parent_id: str | None  # quality-gate re-run: the sweep it repeats
    superseded_by: str | None  # quality-gate re-run that replaces this sweep in the map
    quality_ok: bool | None
    quality_reason: str | None
    # ramp_s = "auto": search (a sweep of the speed's ramp search), held (waits for the
    # speed's ramp), released (runs with the ramp the search chose); None: a fixed ramp
    ramp_search: str | None = None


@dataclass(frozen=True)
class AttemptRow:
    sweep_id: str
    attempt: int
    started_utc: str
    finished_utc: str | None
    outcome: str  # running, recorded, discarded, failed, interrupted
    reason: str | None
    recording_path: str | None


@dataclass(frozen=True)
class OutboxRow:
    sweep_id: str
    attempt: int
    recording_path: str
    enqueued_utc: str
    offers: int
    last_offer_utc: str | None
    acked_utc: str | None


@dataclass(frozen=True)
class ResultRow:
    sweep_id: str
    attempt: int
    result_path: str | None
    summary: dict
    worker: str | None
    received_utc: str


@dataclass(frozen=True)
class EventRow:
    id: int
    time_utc: str
    kind: str
    sweep_id: str | None
    message: str
    data: dict | None


def _row(cls, row: sqlite3.Row, json_cols: dict[str, str] | None = None):
    json_cols = json_cols or {}
    values: dict[str, Any] = {}
    for f in fields(cls):
        src = json_cols.get(f.name)
        if src is not None:
            raw = row[src]
            values[f.name] = json.loads(raw) if raw is not None else None
        elif f.name not in row.keys() and f.default is not MISSING:  # an older journal, read-only
            values[f.name] = f.default
        elif f.name == "quality_ok":
            values[f.name] = None if row[f.name] is None else bool(row[f.name])
        else:
            values[f.name] = row[f.name]
    return cls(**values)
