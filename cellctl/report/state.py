"""What a report or an export needs from a state directory, read through the journal API.

:func:`load_state` opens ``STATE_DIR/journal.sqlite`` read-only (a running daemon may
keep writing: SQLite WAL allows it), loads each analysed sweep's
``results/<sweep_id>.json`` as a :class:`sweeps.analysis.SweepResult` and gives every
sweep a verdict a reader can see at a glance:

``good``        analysed, meets the quality criterion;
``bad``         analysed, misses it (and was not re-run);
``superseded``  analysed, missed it, re-run by the quality gate (not in the map);
``failed``      no result (limit trip, analysis failure, ...);
``skipped``, ``pending``, ``running``, ``recorded``: not (yet) analysed.

The quality criterion is the daemon's quality gate (``quality_ok`` in the journal).
Where the gate gave no verdict, the measure of success of method.md 5 is used when
the result has errors against a reference (observer, dual-ramp averaged: RMSE < 1 %,
MAE < 2 %); otherwise the sweep is ``unrated``.

The map (:meth:`CampaignState.eta_map`) is built from the sweeps the journal says
count: ``status == "analysed"`` and not superseded (docs/architecture.md).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

from cellctl.errors import UserError

GOOD, BAD, SUPERSEDED, FAILED, UNRATED = "good", "bad", "superseded", "failed", "unrated"
#: event kinds listed in the report's event table
NOTABLE_EVENTS = ("limit_trip", "suspender", "sweep_failed", "analysis_failed", "sweep_discarded",
                  "sweep_interrupted", "quality_rerun", "sweep_skipped", "command", "command_refused",
                  "campaign_state")


@dataclass
class SweepEntry:
    """One sweep of the campaign with its result (if any) and its verdict."""

    row: object  # cellctl.journal.SweepRow
    result: object | None  # sweeps.analysis.SweepResult
    verdict: str
    reason: str
    attempts: list = field(default_factory=list)  # AttemptRow
    recording: Path | None = None

    @property
    def sweep_id(self) -> str:
        return self.row.sweep_id

    @property
    def in_map(self) -> bool:
        return self.row.status == "analysed" and not self.row.superseded_by and self.result is not None


@dataclass
class CampaignState:
    state_dir: Path
    campaign: object | None  # CampaignRow
    entries: list[SweepEntry]
    events: list  # EventRow
    counts: dict[str, int]
    #: sweep_id -> why the map took its plain observer curve instead of the estimate asked
    fallbacks: dict[str, str] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.campaign.name if self.campaign is not None else self.state_dir.name

    def map_results(self) -> list:
        """SweepResults that count in the map (analysed, not superseded)."""
        return [e.result for e in self.entries if e.in_map]

    def eta_map(self, method: str = "observer", **kwargs):
        """The eta_v map of this campaign (:func:`sweeps.maps.assemble_map`)."""
        from sweeps.maps import assemble_map, curve_from_result

        entries = [e for e in self.entries if e.in_map]
        if not entries:
            raise UserError(f"{self.state_dir}: no analysed sweep yet, so there is no map "
                            f"({self.describe_counts()})")
        used = {e.sweep_id: _estimate_of(e.result, method) for e in entries}
        missing = [sid for sid, (m, _) in used.items() if m not in self._entry(sid).result.curves]
        if missing:
            have = sorted({m for e in entries for m in e.result.curves})
            raise UserError(f"method {method!r}: not in the results of {', '.join(missing[:5])}; "
                            f"available: {', '.join(have)}")
        curves = []
        for e in entries:
            if not e.result.sweep_id:
                e.result.sweep_id = e.sweep_id
            curve = curve_from_result(e.result, method=used[e.sweep_id][0], supersedes=e.row.parent_id)
            curves.append(dataclasses.replace(curve, method=method))
        self.fallbacks = {sid: why for sid, (m, why) in used.items() if m != method}
        return assemble_map(curves, method=method, **kwargs)

    def _entry(self, sweep_id: str) -> SweepEntry:
        return next(e for e in self.entries if e.sweep_id == sweep_id)

    def failed_speeds(self) -> dict[tuple[float, float], dict[float, str]]:
        """(ivo, evc) -> {speed_rpm: note} for speeds without a result in the map."""
        out: dict[tuple[float, float], dict[float, str]] = {}
        have = {(e.row.ivo_deg, e.row.evc_deg, e.row.speed_rpm) for e in self.entries if e.in_map}
        for e in self.entries:
            key = (e.row.ivo_deg, e.row.evc_deg, e.row.speed_rpm)
            if key in have or e.verdict == SUPERSEDED:
                continue
            note = {"failed": "sweep failed", "skipped": "sweep skipped"}.get(e.row.status, "not analysed")
            out.setdefault((e.row.ivo_deg, e.row.evc_deg), {})[float(e.row.speed_rpm)] = note
        return out

    def describe_counts(self) -> str:
        return ", ".join(f"{n} {k}" for k, n in self.counts.items() if n) or "no sweeps"


def _resolve(state_dir: Path, p: str | None, subdir: str) -> Path | None:
    """A path from the journal; a state directory copied elsewhere still finds its files.

    The daemon stores absolute paths; when the directory was moved (say, copied from
    the cell PC to a laptop) the same file name under ``state_dir/subdir`` is used.
    """
    if not p:
        return None
    path = Path(p)
    if not path.is_absolute():
        return state_dir / path
    moved = state_dir / subdir / path.name
    return moved if not path.exists() and moved.exists() else path


def _load_result(state_dir: Path, row):
    from sweeps.analysis import SweepResult

    path = _resolve(state_dir, row.result_path, "results") or state_dir / "results" / f"{row.sweep_id}.json"
    if not path.is_file():
        return None, f"result file missing: {path.name}"
    try:
        data = json.loads(path.read_text())
        if "result" in data and "curves" not in data:  # a bridge payload saved whole
            data = data["result"]
        return SweepResult.from_dict(data), ""
    except (ValueError, KeyError, TypeError) as exc:
        return None, f"result file unreadable: {path.name} ({type(exc).__name__})"


def _verdict(row, result, load_problem: str) -> tuple[str, str]:
    if row.status == "failed":
        return FAILED, row.reason or "failed"
    if row.status in ("skipped", "pending", "running", "recorded"):
        return row.status, row.reason or ""
    if result is None:
        return FAILED, load_problem or "no result"
    if row.superseded_by:
        return SUPERSEDED, f"re-run as {row.superseded_by}" + (f": {row.quality_reason}"
                                                               if row.quality_reason else "")
    if row.quality_ok is not None:
        return (GOOD, row.quality_reason or "passed the quality gate") if row.quality_ok else \
            (BAD, row.quality_reason or "missed the quality gate")
    err = (result.errors or {}).get("observer", {}).get("dra")
    if err:
        from sweeps.metrics import meets_success

        cov = result.reference_coverage
        ok = meets_success(err.get("rmse_pct", float("nan")), err.get("mae_pct", float("nan")),
                           reference_coverage=cov)
        why = (f"observer DRA RMSE {err['rmse_pct']:.2f} %, MAE "
               f"{err['mae_pct']:.2f} % (limits 1 % / 2 %)")
        if not cov >= 1.0 - 1e-9:
            why += f"; reference covers only {100 * cov:.0f} % of the sweep"
        return (GOOD if ok else BAD), why
    return UNRATED, "no quality verdict and no reference"


def load_state(state_dir: str | Path) -> CampaignState:
    """Read a state directory (journal + result files); UserError if it is not one."""
    from cellctl.journal import JOURNAL_FILE, Journal

    state_dir = Path(state_dir).expanduser().resolve()
    if not state_dir.exists():
        raise UserError(f"{state_dir}: no such state directory")
    if not state_dir.is_dir():
        raise UserError(f"{state_dir}: not a directory (give the campaign's --state-dir)")
    if not (state_dir / JOURNAL_FILE).is_file():
        raise UserError(f"{state_dir}: not a cellctl state directory (no {JOURNAL_FILE})")
    try:
        j = Journal.open(state_dir, readonly=True)
    except Exception as exc:  # sqlite3.DatabaseError etc.: a corrupt or foreign file
        if isinstance(exc, UserError):
            raise
        raise UserError(f"{state_dir / JOURNAL_FILE}: cannot read the journal ({exc})") from None
    try:
        campaign, rows, events, counts = j.campaign(), j.sweeps(), j.events(), j.counts()
        attempts: dict[str, list] = {}
        for a in j.attempts():
            attempts.setdefault(a.sweep_id, []).append(a)
    except Exception as exc:
        raise UserError(f"{state_dir / JOURNAL_FILE}: cannot read the journal ({exc})") from None
    finally:
        j.close()
    entries = []
    for row in rows:
        result, problem = (None, "")
        if row.status == "analysed":
            result, problem = _load_result(state_dir, row)
        verdict, reason = _verdict(row, result, problem)
        entries.append(SweepEntry(row, result, verdict, reason, attempts.get(row.sweep_id, []),
                                  _resolve(state_dir, row.recording_path, "recordings")))
    return CampaignState(state_dir, campaign, entries, events, counts)


def seconds_between(a: str | None, b: str | None) -> float | None:
    """Seconds from ISO time ``a`` to ``b`` (None if either is missing)."""
    if not a or not b:
        return None
    return (datetime.fromisoformat(b) - datetime.fromisoformat(a)).total_seconds()


def with_planned_axes(eta_map, speeds_rpm, cam_points):
    """The map widened to every planned speed and cam point; cells without data are NaN.

    A speed whose only sweep failed has no result, so a map assembled from results
    alone would not even have its column: the gap would vanish instead of showing.
    Returns an object with the EtaVMap attributes (the same class when it is a dataclass).
    """
    import dataclasses
    import types

    import numpy as np

    old_s = np.asarray(eta_map.speeds_rpm, dtype=float)
    old_c = [tuple(map(float, c)) for c in eta_map.cam_points]
    new_s = np.unique(np.concatenate([old_s, np.asarray(list(speeds_rpm), dtype=float)]))
    new_c = list(old_c) + [tuple(map(float, c)) for c in cam_points
                           if tuple(map(float, c)) not in old_c]
    if new_s.size == old_s.size and len(new_c) == len(old_c):
        return eta_map
    shape = (len(new_c), new_s.size, np.asarray(eta_map.p_im_pa).size)
    eta = np.full(shape, np.nan)
    cov = np.zeros(shape)
    prov = np.full(shape, "", dtype=object)
    si = np.searchsorted(new_s, old_s)
    old_cov = getattr(eta_map, "coverage", None)
    old_prov = getattr(eta_map, "provenance", None)
    for c in range(len(old_c)):
        eta[c, si] = np.asarray(eta_map.eta_v)[c]
        if old_cov is not None:
            cov[c, si] = np.asarray(old_cov)[c]
        if old_prov is not None and np.shape(old_prov) == np.shape(eta_map.eta_v):
            prov[c, si] = np.asarray(old_prov, dtype=object)[c]
    order = sorted(range(len(new_c)), key=lambda i: new_c[i])  # cam points in order, as assemble_map
    new_c = [new_c[i] for i in order]
    eta, cov, prov = eta[order], cov[order], prov[order]
    fields = dict(speeds_rpm=new_s, cam_points=new_c, eta_v=eta, coverage=cov, provenance=prov)
    if dataclasses.is_dataclass(eta_map):
        if hasattr(eta_map, "cell_method"):
            fields["cell_method"] = None  # recomputed for the new shape
        try:
            return dataclasses.replace(eta_map, **fields)
        except (TypeError, ValueError):
            pass
    return types.SimpleNamespace(p_im_pa=np.asarray(eta_map.p_im_pa, dtype=float),
                                 method=getattr(eta_map, "method", "observer"), **fields)


#: the thermal-lag corrected observer (sweeps.thermal_lag): where a sweep's correction was
#: refused, its curve in a map of this estimate is the plain observer's
TLC = "observer_tlc"


def estimate_used(method: str, curves, thermal_lag: dict | None) -> tuple[str, str]:
    """(the curve a map or a ramp search of ``method`` takes from a sweep's result, why it
    differs or ""): ``observer_tlc`` only where the thermal-lag correction was applied, else
    the sweep's plain observer. ``curves``: the result's curve names; ``thermal_lag``: its
    ``quality.thermal_lag``."""
    if method != TLC:
        return method, ""
    tl = thermal_lag or {}
    if TLC not in curves:
        return "observer", "no thermal-lag result"
    if not tl.get("applied", False):
        return "observer", f"thermal-lag correction refused: {tl.get('reason') or 'not run'}"
    return TLC, ""


def _estimate_of(result, method: str) -> tuple[str, str]:
    """:func:`estimate_used` of a loaded SweepResult."""
    tl = (getattr(result, "quality", None) and result.quality.thermal_lag) or {}
    return estimate_used(method, result.curves, tl)


def declared_estimate(state: CampaignState) -> str:
    """The eta_v estimate the campaign declares: its ramp search's
    (``[sweeps.auto_ramp] estimate``) when a speed's ramp is ``"auto"``, else ``observer``."""
    return estimate_declared_by(getattr(state.campaign, "campaign_toml", None))


def estimate_declared_by(text: str | None) -> str:
    """:func:`declared_estimate` of a campaign file's text (the journal keeps it)."""
    from cellctl.campaign import parse_campaign

    if not text:
        return "observer"
    try:
        camp = parse_campaign(text, source="campaign.toml")
    except Exception:  # noqa: BLE001 - an older or hand-edited file: the thesis's estimate
        return "observer"
    if any(camp.sweeps.is_auto(n) for n in camp.sweeps.speeds_rpm):
        return camp.sweeps.auto_ramp.estimate
    return "observer"


def campaign_map(state: CampaignState, method: str | None = None, **kwargs):
    """The campaign's eta_v map on every planned speed and cam point (gaps as NaN).

    ``method`` None: the estimate the campaign declares (:func:`declared_estimate`). A
    cell whose sweep fell back to the plain observer says so in ``cell_method``."""
    import numpy as np

    method = method or declared_estimate(state)
    m = state.eta_map(method, **kwargs)
    speeds = [e.row.speed_rpm for e in state.entries]
    cams = [(e.row.ivo_deg, e.row.evc_deg) for e in state.entries]
    m = with_planned_axes(m, speeds, cams)
    cell_method = getattr(m, "cell_method", None)
    if state.fallbacks and cell_method is not None:
        prov = np.asarray(m.provenance, dtype=object)
        for sid, why in state.fallbacks.items():
            cell_method[prov == sid] = f"observer ({why})"
    return m
