"""The cell's data for operator clients: the map so far, recent results, report figures.

Queryables beside :mod:`cellctl.status` (same prefix, same signatures: every reply is
signed with the cell's Ed25519 key over the query's nonce)::

    cell/<id>/map                        the map so far (below)
    cell/<id>/results                    the most recent finished sweeps (<= 50), newest first
    cell/<id>/events/recent              the journal's latest events (<= 100), oldest first, in
                                         the shape of the ``events`` puts (for a client that
                                         joins mid-campaign)
    cell/<id>/results/<sweep_id>/figure  PNG bytes of the sweep's report figure; the selector
                                         parameter ``kind`` picks hysteresis (default),
                                         tracking, actuators or residuals; an error reply
                                         (JSON ``{"ok": false, "error"}``) when not drawn yet

The map::

    {"method": "observer", "speeds_rpm": [...planned...], "p_im_kpa": [...breakpoints...],
     "cam_points": [[ivo_deg, evc_deg], ...],
     "cells": [{"speed_rpm", "ivo_deg", "evc_deg", "p_im_kpa", "eta_v", "sweep_id",
                "source", "flag"}]}

Axes are the campaign's planned speeds and cam points (so a client sees what is still to
come) and p_im breakpoints every ``MAP_STEP_KPA`` over the planned sweep range. A cell is
the analysed (not superseded) dual-ramp curve of its speed in the estimate the campaign
declares (``method``: ``observer``, or its ramp search's ``observer_tlc``, falling back per
sweep to the observer where the correction was refused, as the report does), sampled at the
breakpoint (:func:`cellctl.export.grid.resample_map` along p_im only, never across
speeds); ``source`` names the sweep and the estimate ("s0003 observer DRA"), ``flag`` is
``measured`` or ``interpolated`` (between two points of the sweep's own p_im grid).

Everything is read from the state directory through one kept read-only journal
connection, in the query's thread. These queryables answer anyone who reaches the port
(no credential, like ``status``), and the daemon's control loop shares this process, so
a flood of queries must cost next to nothing:

* each document is built once per journal change and its bytes are kept: the key is
  SQLite's ``PRAGMA data_version`` on the kept connection (it changes whenever another
  connection, the daemon's, commits), so an unchanged journal is never read again;
* each sweep's result file is read once (the map's curves);
* a token bucket (:class:`TokenBucket`, ``QUERY_RATE_PER_S``, burst ``QUERY_BURST``) sits
  in front of all four: beyond it a query gets the error reply "busy, retry" without
  touching the journal or the figures.

Absolute paths of the state directory are not sent: events/recent says them relative to
it (:func:`cellctl.peer_paths.relative_to_state`).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from cellctl.peer_paths import relative_to_state
from cellctl.safe_json import dumps_strict, finite_or_none

log = logging.getLogger("cellctl.status_data")

MAP_STEP_KPA = 10.0
MAX_RESULTS = 50
MAX_EVENTS = 100
FIGURE_KINDS = ("hysteresis", "tracking", "actuators", "residuals")
QUERY_RATE_PER_S = 20.0  # sustained answers per second, all four queryables together
QUERY_BURST = 60  # a few consoles refreshing at once are well inside it


def _breakpoints_kpa(rows) -> list[float]:
    """p_im breakpoints [kPa] every MAP_STEP_KPA over the planned sweeps' range."""
    lo = [r.p_min_pa for r in rows if r.p_min_pa]
    hi = [r.p_max_pa for r in rows if r.p_max_pa]
    if not lo or not hi:
        return []
    start = math.ceil(min(lo) / 1e3 / MAP_STEP_KPA) * MAP_STEP_KPA
    stop = math.floor(max(hi) / 1e3 / MAP_STEP_KPA) * MAP_STEP_KPA
    n = int(round((stop - start) / MAP_STEP_KPA)) + 1
    return [start + i * MAP_STEP_KPA for i in range(max(n, 0))]


def _map_curves(state_dir: Path, rows, cache: dict, method: str) -> tuple[list, dict]:
    """The MapCurves of the sweeps that count in the map (analysed, not superseded), in the
    journal's order, and per sweep the estimate its curve is (``method``, or the plain
    observer where the thermal-lag correction was refused: the report's rule); each result
    file is read once (``cache``: (sweep, result path, method) -> (curve, estimate) or None)."""
    import dataclasses

    from cellctl.report.state import _estimate_of, _load_result
    from sweeps.maps import curve_from_result

    curves, estimates = [], {}
    for r in rows:
        if r.status != "analysed" or r.superseded_by:
            continue
        key = (r.sweep_id, r.result_path, method)
        if key not in cache:
            result, _ = _load_result(state_dir, r)
            cache[key] = None
            if result is not None:
                est, _why = _estimate_of(result, method)
                if est in (result.curves or {}):
                    result.sweep_id = result.sweep_id or r.sweep_id
                    curve = curve_from_result(result, method=est, supersedes=r.parent_id)
                    cache[key] = (dataclasses.replace(curve, method=method), est)
        if cache[key] is not None:
            curves.append(cache[key][0])
            estimates[r.sweep_id] = cache[key][1]
    return curves, estimates


@contextmanager
def _reading(state_dir: Path, journal=None):
    """``journal`` if given (kept open by the caller), else the state directory's, read-only."""
    from cellctl.journal import Journal

    if journal is not None:
        yield journal
        return
    j = Journal.open(state_dir, readonly=True)
    try:
        yield j
    finally:
        j.close()


def map_document(state_dir: Path, cache: dict | None = None, journal=None) -> dict:
    """The map so far of the campaign in ``state_dir`` (module docstring).

    ``cache`` keeps the per-sweep curves between calls, so a long campaign's results are
    read once each, not at every analysed sweep (this runs in the daemon's process);
    ``journal``: an open read-only Journal to read from (else one is opened)."""
    import numpy as np

    from cellctl.export.grid import EMPTY, resample_map
    from sweeps.maps import assemble_map

    from cellctl.report.state import estimate_declared_by

    with _reading(state_dir, journal) as j:
        rows = j.sweeps()
        camp = j.campaign()
    method = estimate_declared_by(getattr(camp, "campaign_toml", None))
    speeds = sorted({float(r.speed_rpm) for r in rows})
    cams = sorted({(float(r.ivo_deg), float(r.evc_deg)) for r in rows})
    p_kpa = _breakpoints_kpa(rows)
    doc = {"method": method, "speeds_rpm": speeds, "p_im_kpa": p_kpa,
           "cam_points": [list(c) for c in cams], "cells": []}
    curves, estimates = _map_curves(Path(state_dir), rows, {} if cache is None else cache, method)
    if not curves or not p_kpa:
        return doc
    eta_map = assemble_map(curves, method=method)
    grid = resample_map(eta_map, speeds_rpm=None, p_im_pa=np.asarray(p_kpa) * 1e3, decimals=4)
    for c, (ivo, evc) in enumerate(grid.cam_points):
        for s, speed in enumerate(grid.speeds_rpm):
            for p, p_pa in enumerate(grid.p_im_pa):
                flag = grid.flag[c, s, p]
                if flag == EMPTY:
                    continue
                sid = str(grid.sweep_id[c, s, p])
                est = estimates.get(sid, method)
                source = (f"{sid} {est} DRA" + (f" (the {method} correction was refused)" if est != method else "")
                          + (", interpolated" if flag != "measured" else ""))
                doc["cells"].append({"speed_rpm": float(speed), "ivo_deg": ivo, "evc_deg": evc,
                                     "p_im_kpa": round(float(p_pa) / 1e3, 3),
                                     "eta_v": finite_or_none(grid.eta_v[c, s, p]), "sweep_id": sid,
                                     "source": source, "flag": str(flag)})
    return doc


def results_document(state_dir: Path, limit: int = MAX_RESULTS, journal=None) -> dict:
    """The most recent finished sweeps (analysed, failed, skipped), newest first."""
    with _reading(state_dir, journal) as j:
        rows = {r.sweep_id: r for r in j.sweeps()}
        summaries = {r.sweep_id: (r.summary, r.received_utc) for r in j.results()}
    done = [r for r in rows.values() if r.status in ("analysed", "failed", "skipped")]
    done.sort(key=lambda r: (summaries.get(r.sweep_id, (None, ""))[1] or r.finished_utc or "", r.seq),
              reverse=True)
    out = []
    for r in done[:limit]:
        summary, received = summaries.get(r.sweep_id, ({}, None))
        verdict, reason = _verdict(r)
        out.append({"sweep_id": r.sweep_id, "status": r.status, "verdict": verdict, "reason": reason,
                    "speed_rpm": r.speed_rpm, "ivo_deg": r.ivo_deg, "evc_deg": r.evc_deg,
                    "t_ramp_s": r.t_ramp_s, "quality_ok": r.quality_ok, "quality_reason": r.quality_reason,
                    "rmse_pct": finite_or_none(summary.get("observer_dra_rmse_pct")),
                    "mae_pct": finite_or_none(summary.get("observer_dra_mae_pct")),
                    "hysteresis_rms_pct": finite_or_none(summary.get("hysteresis_rms_pct")),
                    "superseded_by": r.superseded_by, "finished_utc": r.finished_utc,
                    "analysed_utc": received, "figure": r.status == "analysed"})
    return {"results": out, "total": len(done)}


def events_document(state_dir: Path, limit: int = MAX_EVENTS, journal=None) -> dict:
    """The journal's latest events as ``{"events": [{"time", "kind", "message", "data"}]}``,
    paths in them relative to the state directory (a peer learns no absolute path)."""
    from datetime import datetime

    with _reading(state_dir, journal) as j:
        rows = j.events()[-limit:]
    out = []
    for e in rows:
        try:
            t = datetime.fromisoformat(e.time_utc).timestamp()
        except (TypeError, ValueError):
            t = None
        out.append(relative_to_state(
            {"time": t, "kind": e.kind, "message": e.message,
             "data": {**(e.data or {}), **({"sweep_id": e.sweep_id} if e.sweep_id else {})}}, state_dir))
    return {"events": out}


def _verdict(row) -> tuple[str, str]:
    """The report's verdict words (:mod:`cellctl.report.state`) from the journal row alone."""
    if row.status != "analysed":
        return row.status, row.reason or ""
    if row.superseded_by:
        return "superseded", f"re-run as {row.superseded_by}: {row.quality_reason or ''}".rstrip(": ")
    if row.quality_ok is None:
        return "unrated", "no quality verdict"
    return ("good", row.quality_reason or "passed the quality gate") if row.quality_ok else \
        ("bad", row.quality_reason or "missed the quality gate")


def figure_path(state_dir: Path, sweep_id: str, kind: str) -> Path:
    """Where the report's figure cache keeps the sweep's figure of ``kind``."""
    from cellctl.report.figure_cache import file_stem

    return Path(state_dir) / "report" / "figures" / f"{file_stem(sweep_id)}_{kind}.png"


class TokenBucket:
    """At most ``burst`` at once, refilled at ``rate_per_s``; thread-safe.

    Parameters
    ----------
    rate_per_s : float
        Tokens added per second.
    burst : int
        The bucket's size (and its content at the start).
    """

    def __init__(self, rate_per_s: float, burst: int, clock=time.monotonic):
        self.rate_per_s = float(rate_per_s)
        self.burst = float(burst)
        self._clock = clock
        self._tokens = float(burst)
        self._t = clock()
        self._lock = threading.Lock()
        self.refused = 0

    def take(self) -> bool:
        """One token if there is one (True), else False (counted in ``refused``)."""
        with self._lock:
            now = self._clock()
            self._tokens = min(self.burst, self._tokens + (now - self._t) * self.rate_per_s)
            self._t = now
            if self._tokens >= 1.0:
                self._tokens -= 1.0
                return True
            self.refused += 1
            return False


class StatusData:
    """Serves the map, results and figure queryables of one daemon on its StatusServer.

    Parameters
    ----------
    server : cellctl.status.StatusServer
        Signs the replies (its cell identity) and owns the queryables' lifetime.
    state_dir : Path
        The campaign's state directory (journal, results, report/figures).
    rate_per_s, burst : float, int
        The token bucket in front of the queryables (module docstring).
    """

    def __init__(self, server, state_dir: Path, rate_per_s: float = QUERY_RATE_PER_S, burst: int = QUERY_BURST):
        self.server = server
        self.state_dir = Path(state_dir)
        self.bucket = TokenBucket(rate_per_s, burst)
        self._lock = threading.Lock()  # one document built at a time; the others wait for its bytes
        self._journal = None  # kept open: its data_version says whether anything changed
        self._docs: dict[str, tuple[int, object]] = {}  # name -> (data_version, value)
        self._curves: dict = {}  # (sweep_id, result path) -> MapCurve: each result read once
        self.builds = 0  # documents built from the journal (the rest came from the cache)

    def start(self) -> "StatusData":
        s = self.server
        s.serve(s.key("map"), self._on_map)
        s.serve(s.key("results"), self._on_results)
        s.serve(s.key("results", "*", "figure"), self._on_figure)
        s.serve(s.key("events", "recent"), self._on_events)
        return self

    def _cached(self, name: str, build):
        """``build(journal)``'s value, rebuilt only when the journal changed since it was built."""
        from cellctl.journal import Journal

        with self._lock:
            if self._journal is None:
                self._journal = Journal.open(self.state_dir, readonly=True)
            version = self._journal._query("PRAGMA data_version")[0][0]
            hit = self._docs.get(name)
            if hit is not None and hit[0] == version:
                return hit[1]
            value = build(self._journal)
            self.builds += 1
            self._docs[name] = (version, value)
            return value

    def map_bytes(self) -> bytes:
        return self._cached("map", lambda j: dumps_strict(map_document(self.state_dir, self._curves, j)))

    def results_bytes(self) -> bytes:
        return self._cached("results", lambda j: dumps_strict(results_document(self.state_dir, journal=j)))

    def events_bytes(self) -> bytes:
        return self._cached("events", lambda j: dumps_strict(events_document(self.state_dir, journal=j)))

    def sweep_statuses(self) -> dict[str, str]:
        return self._cached("statuses", lambda j: {r.sweep_id: r.status for r in j.sweeps()})

    def close(self) -> None:
        with self._lock:
            if self._journal is not None:
                self._journal.close()
                self._journal = None

    def _reply_error(self, query, message: str) -> None:
        # signed like every other reply: an unsigned error is what any peer can send, so
        # clients treat one as "no answer from the cell" (docs/security.md, finding F2)
        self.server._reply_signed(query, str(query.key_expr), dumps_strict({"ok": False, "error": message}))

    def _admitted(self, query) -> bool:
        """The token bucket: False (and the query answered "busy") beyond the rate."""
        if self.bucket.take():
            return True
        self._reply_error(query, "busy, retry: too many queries for the cell's data right now")
        return False

    def _serve_document(self, query, name: str, key: str, build) -> None:
        if not self._admitted(query):
            return
        try:
            body = build()
        except Exception as exc:  # a query must get an answer, never a silent timeout
            log.warning("%s query failed: %s", name, exc)
            self._reply_error(query, f"{name} not available: {type(exc).__name__}: {exc}")
            return
        self.server._reply_signed(query, key, body)

    def _on_map(self, query) -> None:
        self._serve_document(query, "map", self.server.key("map"), self.map_bytes)

    def _on_results(self, query) -> None:
        self._serve_document(query, "results", self.server.key("results"), self.results_bytes)

    def _on_events(self, query) -> None:
        self._serve_document(query, "events", self.server.key("events", "recent"), self.events_bytes)

    def _on_figure(self, query) -> None:
        if not self._admitted(query):
            return
        key = str(query.key_expr)
        parts = key.split("/")
        # cell/<id>/results/<sweep_id>/figure; the sweep id must be one of the journal's
        sweep_id = parts[3] if len(parts) == 5 else ""
        kind = query.parameters.get("kind") if query.parameters is not None else None
        kind = kind or FIGURE_KINDS[0]
        if kind not in FIGURE_KINDS:
            self._reply_error(query, f"kind: {kind!r} is not one of {', '.join(FIGURE_KINDS)}")
            return
        try:
            known = self.sweep_statuses()
        except Exception as exc:
            log.warning("figure query failed: %s", exc)
            self._reply_error(query, f"figure not available: {type(exc).__name__}: {exc}")
            return
        if sweep_id not in known:
            self._reply_error(query, f"no sweep {sweep_id!r} in this campaign")
            return
        path = figure_path(self.state_dir, sweep_id, kind)
        if not path.is_file():
            why = "not analysed" if known[sweep_id] != "analysed" else \
                "not drawn yet (the daemon draws each sweep's figures after its analysis when it runs with --report)"
            self._reply_error(query, f"{sweep_id}: {kind} figure {why}")
            return
        self.server._reply_signed(query, key, path.read_bytes())
