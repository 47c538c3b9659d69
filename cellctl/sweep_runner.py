"""One dual-ramp sweep end to end on any cell adapter: the seam the daemon calls.

:func:`run_sweep` is a small state machine over the adapter's control loop
(``apply -> wait_next -> read``, one pass per control period):

1. **approach**: demand the sweep's speed and cams and hold the manifold at ``p_min``
   under the chosen controller;
2. **stabilise**: CyFlex-style stability criteria over a sliding window (range of
   speed, deviation of speed and p_im from their targets, standard deviation of p_im,
   cam deviation), with a timeout; the verdict is stored in the metadata;
3. **sweep**: follow the smoothed dual-ramp target (6.4)-(6.16) and the boost target
   (6.22), recording every measured channel plus the targets at the control rate;
4. **write**: the MDF4 file (:mod:`cellctl.recorder`), tracking figures in the metadata.

What happens is told in documents (:mod:`cellctl.documents`) emitted to ``emit`` (a
:class:`~cellctl.documents.DocumentBus`): one :class:`SweepStart`, then a
:class:`SweepProgress` about every ``PROGRESS_EVERY_S`` of cell time with the decimated
trace since the previous one, the online observer's :class:`LiveEtaV` points while it
runs, and one :class:`SweepStop`, last, whatever the ending (the stop document is also
``SweepOutcome.document``, the outcome the executor acts on).

Every period, in every phase, before any command is computed: the limit monitor
checks the measurement (with the actuator demands in force, for the actuator-response
limits, and in a closed-loop sweep phase the p_im target, for the tracking limit), and
``should_abort()`` is polled. A severe trip (abort_sweep
or stop_campaign) sends the safe state *in the same period* and ends the attempt as
``"failed"``; a reason from ``should_abort`` sends the safe state and ends it as
``"aborted"`` (the daemon re-runs it). Only a complete sweep is written to
``out_path``; a failed or aborted attempt's partial data go to
``<stem>.failed.mf4`` / ``<stem>.aborted.mf4`` beside it, so a file at ``out_path``
always means a complete recording.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from cellctl.control.limits import LimitConfig, LimitEvent, LimitMonitor, Reaction
from cellctl.control.stability import StabilityCriteria, StabilityWindow
from cellctl.control.steady_state import SteadyStateCriteria, SteadyStateWindow
from cellctl.attempt_documents import AttemptDocuments
from cellctl.documents import Document
from sweeps import schema
from sweeps.schedule import DualRampSweep, boost_target, breakpoints, target_at

RECORDED = "recorded"
ABORTED = "aborted"
FAILED = "failed"
PROGRESS_EVERY_S = 0.5  # of cell time


@dataclass
class SweepOutcome:
    """What became of one sweep attempt.

    Attributes
    ----------
    status : ``"recorded"`` | ``"aborted"`` | ``"failed"``.
    reason : one line; empty when recorded.
    recording_path : the MDF4 file written (partial for aborted/failed), or None.
    tracking : figures of :func:`cellctl.control.tracking.tracking_metrics` (recorded
        sweeps; partial ones get the figures of what was recorded when possible).
    trips : every limit event of the attempt (warnings too), oldest first.
    stop_campaign : a stop_campaign-grade limit tripped: the daemon must stop.
    stability : the stability verdict of the operating point.
    """

    status: str
    reason: str = ""
    recording_path: Path | None = None
    tracking: dict = field(default_factory=dict)
    trips: list[LimitEvent] = field(default_factory=list)
    stop_campaign: bool = False
    stability: dict = field(default_factory=dict)
    document: SweepStop | None = None  # the stop document emitted for this attempt

    def to_dict(self) -> dict:
        return {"status": self.status, "reason": self.reason,
                "recording_path": None if self.recording_path is None else str(self.recording_path),
                "tracking": self.tracking, "trips": [e.to_dict() for e in self.trips],
                "stop_campaign": self.stop_campaign, "stability": self.stability}


class _Stop(Exception):
    def __init__(self, status: str, reason: str):
        super().__init__(reason)
        self.status, self.reason = status, reason


def _recording_channels(values) -> list[str]:
    measured = [c for c in schema.SENSORS + schema.ACTUATORS]
    truth = [c for c in schema.TRUTH if c in values]
    return measured + ["p_im_target_pa", "p_boost_target_pa"] + truth


def _side_path(out_path: Path, status: str) -> Path:
    return out_path.with_name(f"{out_path.stem}.{status}{out_path.suffix}")


def run_sweep(adapter, sweep: DualRampSweep, *, controller: str = "closed", limits: LimitConfig,
              out_path, metadata: dict | None = None,
              should_abort: Callable[[], str | None] = lambda: None,
              emit: Callable[[Document], None] | None = None,
              feedforward=None, gains=None, engine=None,
              stability: StabilityCriteria = StabilityCriteria(),
              steady: SteadyStateCriteria | None = None,
              checkpoint_s: float | None = 5.0, reference: dict | None = None,
              est_duration_s: float | None = None, stop_campaign_on_trip: bool = False,
              live_eta_v: bool = True, check_points_pa=(),
              check_steady: SteadyStateCriteria = SteadyStateCriteria()) -> SweepOutcome:
    """Run one dual-ramp sweep on an open adapter and record it (see the module docstring).

    Parameters
    ----------
    adapter : adapters.base.CellAdapter, open.
    sweep : the sweep definition; its ``sample_time_s`` must equal the adapter's
        control period (one recorded sample per period).
    controller : ``"closed"`` (PID + feed-forward, the default) or ``"open"``.
    limits : the limit configuration (the plan cannot change it).
    out_path : destination ``.mf4`` of the complete recording.
    metadata : recording metadata from the caller (campaign, sweep_id, attempt...);
        merged over the adapter's metadata.
    should_abort : polled every period; a returned reason ends the attempt as aborted.
    emit : where the attempt's documents go (module docstring), usually a DocumentBus's
        ``emit``; the attempt is named by ``metadata``'s ``sweep_id`` and ``attempt``.
        Progress phases: ``approach``, ``stabilise``, ``sweep``, ``write``.
    feedforward : FeedForwardMaps, a path to a saved map (.json) or to an earlier
        recording (.mf4, maps learnt by ``maps_from_recording``), None: built from ``engine``
        (or the adapter's engine, for a simulated cell) at this sweep's speed, cams and
        dp_th, or False: no feed-forward (PID alone; closed loop only).
    gains : AirPathGains, a gains-file path, or None for the tuned defaults.
    engine : engine definition or path used to build the feed-forward maps.
    stability : the stability criteria of the operating point.
    steady : with it, also hold at p_min until the thermal drifts have ended
        (:class:`cellctl.control.steady_state.SteadyStateCriteria`), at most its ``max_s``.
    checkpoint_s : every this many seconds of *wall* time, the data so far are written
        to ``<out_path>.part`` (MDF4), so a crash of the process loses at most that much;
        None: never. At pace max a sweep takes about a second and is never checkpointed.
    reference : the steady-state curve for the start document (simulated cells), or None.
    est_duration_s : the start document's estimate (default: the dual ramp's own length).
    stop_campaign_on_trip : any limit trip that fails the attempt stops the campaign
        (the campaign's ``limits.on_trip = "stop_campaign"``), not only stop_campaign-grade ones.
    live_eta_v : run the online observer during the dual ramp (:mod:`cellctl.live_observer`)
        and emit its preliminary eta_v; it needs the geometry in the adapter's metadata or
        ``metadata`` (displacement_m3, volumes_m3), else it is left out.
    check_points_pa : p_im levels [Pa] of steady-state check points held *before* the
        approach, in turn (:func:`_hold_check_points`); their window means go into the
        recording's metadata as ``check_points`` (``[sweeps.auto_ramp] check_points``).
    check_steady : when a check point's thermal state is steady; its ``max_s`` ends the hold.

    Returns
    -------
    SweepOutcome
    """
    from cellctl.control.airpath import load_gains

    out_path = Path(out_path)
    if controller not in ("closed", "open"):
        raise ValueError(f"controller must be 'closed' or 'open', not {controller!r}")
    dt = float(getattr(adapter, "control_period_s", sweep.sample_time_s))
    if abs(dt - sweep.sample_time_s) > 1e-9:
        raise ValueError(f"sweep sample_time_s {sweep.sample_time_s} s differs from the adapter's "
                         f"control period {dt} s")
    if gains is None or isinstance(gains, (str, Path)):
        gains = load_gains(gains)
    # The open-loop law is for strategies without a throttle reserve (thesis 6.5.1): its
    # end points come from wide-open-throttle steady state, i.e. maps at dp_th = 0.
    ff_sweep = sweep if controller == "closed" else replace(sweep, dp_th_pa=0.0)
    ff = _resolve_feedforward(feedforward, engine, adapter, ff_sweep)
    monitor = LimitMonitor(limits)
    started_utc = datetime.now(timezone.utc).isoformat()
    wall0 = time.monotonic()
    bp = breakpoints(sweep)
    t_total = bp.t_sweep
    phase = "approach"
    buf = None
    stab = StabilityWindow(stability, sweep, dt)
    stab_info: dict = {}
    check_info: list[dict] = []  # the steady check points held before the approach
    p_amb = sweep.p_ambient_pa
    status, reason = RECORDED, ""
    md_in = metadata or {}
    ctrl = _make_controller(controller, sweep, ff, gains, p_amb)  # a bad setup raises here, cell untouched
    docs = AttemptDocuments(emit, str(md_in.get("sweep_id", "")), int(md_in.get("attempt", 0) or 0), dt)
    if live_eta_v:
        docs.prepare_observer(sweep, {**_adapter_metadata(adapter), **md_in}, dt)
    docs.start(sweep, started_utc, est_duration_s if est_duration_s is not None else t_total, reference)

    demand_in_force: dict[str, float] = {}  # the last command sent: what the actuators should show
    p_range_pa = sweep.p_max_pa - sweep.p_min_pa

    def guard(m, record=None, p_im_target_pa=None) -> None:
        """Limits and operator first, every period: react before computing any command.

        ``record`` stores the measurement that ended the attempt (sweep phase), so the
        recording shows what tripped. ``p_im_target_pa`` (closed-loop sweep phase) arms
        the tracking limit; the demand in force arms the actuator-response limits.
        """
        monitor.check(m, demand=demand_in_force, p_im_target_pa=p_im_target_pa, p_range_pa=p_range_pa)
        if monitor.tripped is not None and monitor.tripped.reaction is not Reaction.WARN:
            adapter.safe_state()
            if record is not None:
                record(m)
            raise _Stop(FAILED, f"limit trip: {monitor.tripped.reason}")
        why = should_abort()
        if why:
            adapter.safe_state()
            if record is not None:
                record(m)
            raise _Stop(ABORTED, str(why))

    interrupted: BaseException | None = None
    try:
        m = adapter.read()
        # ---------------------------------------------------------------- check points
        if check_points_pa:
            m, p_amb = _hold_check_points(adapter, m, sweep, check_points_pa, ctrl, stability, check_steady,
                                          guard, docs, demand_in_force, dt, p_amb, check_info)
        # ---------------------------------------------------------------- approach
        m, p_amb = _approach(adapter, m, sweep, ctrl, stab, stability, steady, guard, docs,
                             demand_in_force, dt, p_amb, stab_info)
        if controller == "open":  # the law's ambient is the measured one
            ctrl = _make_controller(controller, sweep, ff, gains, p_amb)
        # ---------------------------------------------------------------- sweep
        phase = "sweep"
        buf_channels = _recording_channels(m.values)
        from cellctl.recorder import RecordingBuffer

        buf = RecordingBuffer(buf_channels, capacity=int(t_total / dt) + 8)
        t0 = m.time_s
        docs.begin_sweep(t0)
        next_progress = 0.0
        next_checkpoint = time.monotonic() + (checkpoint_s or 0.0)

        def record_last(m_last) -> None:
            t_last = m_last.time_s - t0
            p = float(target_at(sweep, t_last))
            row = dict(m_last.values)
            row["p_im_target_pa"] = p
            row["p_boost_target_pa"] = float(boost_target(p, sweep.dp_th_pa, p_amb))
            buf.append(t_last, row)

        if hasattr(ctrl, "set_schedule"):
            def schedule(t_s: float, _amb=p_amb) -> tuple[float, float]:
                p = float(target_at(sweep, t_s))
                return p, float(boost_target(p, sweep.dp_th_pa, _amb))

            ctrl.set_schedule(schedule)
        while True:
            t_rel = m.time_s - t0
            p_now = float(target_at(sweep, t_rel))
            # the open-loop law is known not to track (thesis 7.3.1): its actuators are watched
            guard(m, record_last, p_now if controller == "closed" else None)
            v = m.values
            p_tgt, p_boost = _apply(adapter, ctrl, sweep, p_now, p_amb, v, dt, t_rel, demand=demand_in_force)
            row = dict(v)
            row["p_im_target_pa"], row["p_boost_target_pa"] = p_tgt, p_boost
            buf.append(t_rel, row)
            docs.sample(m, p_tgt)
            if t_rel >= t_total - 0.5 * dt:
                break
            if t_rel >= next_progress:
                docs.progress(min(t_rel / t_total, 1.0), phase, m.time_s)
                next_progress += PROGRESS_EVERY_S
                if checkpoint_s is not None and time.monotonic() >= next_checkpoint:
                    _checkpoint(buf, out_path, sweep, metadata)
                    next_checkpoint = time.monotonic() + checkpoint_s
            adapter.wait_next()
            m = adapter.read()
    except _Stop as stop:
        status, reason = stop.status, stop.reason
    except Exception as exc:  # a dead link or a cell fault: go safe, keep the data
        status, reason = FAILED, f"{phase}: {type(exc).__name__}: {exc}"
        try:
            adapter.safe_state()
        except Exception as exc2:  # noqa: BLE001 - report both, raise neither
            reason += f" (safe state failed too: {exc2})"
    except BaseException as exc:  # KeyboardInterrupt: safe first, keep the data, then propagate
        interrupted = exc
        status, reason = ABORTED, f"{phase}: interrupted ({type(exc).__name__})"
        try:
            adapter.safe_state()
        except Exception:  # noqa: BLE001 - the interrupt is what the caller must see
            pass

    # -------------------------------------------------------------------- write
    from cellctl.control.tracking import tracking_metrics

    tracking: dict = {}
    if buf is not None and len(buf) > 10:
        try:
            tracking = tracking_metrics(buf.column("time_s"), buf.column("p_im_pa"),
                                        buf.column("p_im_target_pa"), sweep, p_amb)
        except Exception:  # partial data: figures are a courtesy
            tracking = {}
    tripped = status == FAILED and reason.startswith("limit trip")
    outcome = SweepOutcome(status=status, reason=reason, tracking=tracking, trips=list(monitor.events),
                           stop_campaign=monitor.stop_campaign or (stop_campaign_on_trip and tripped),
                           stability=stab_info)
    docs.end_sweep()  # the live observer's last points, before the file is written
    if buf is not None and len(buf) > 0:
        docs.progress(1.0, "write", t0 + float(buf.column("time_s")[-1]))
        md = _metadata(adapter, sweep, metadata, dt, ctrl, outcome, started_utc, wall0, p_amb)
        if check_info:
            md["check_points"] = check_info
        live = docs.live_curve()
        if live is not None:  # kept with the data, for the report; the analysis never reads it
            md["live_eta_v"] = live
        from cellctl.recorder import write_recording

        path = out_path if status == RECORDED else _side_path(out_path, status)
        try:
            outcome.recording_path = write_recording(buf.to_frame(md), path, md)
        except (OSError, TypeError, ValueError) as exc:  # disk full, unserialisable metadata
            outcome.status = FAILED
            outcome.reason = (reason + "; " if reason else "") + f"recording not written: {exc}"
    if status != RECORDED:  # the partial data are in <stem>.<status>.mf4 now
        Path(str(out_path) + ".part").unlink(missing_ok=True)
    outcome.document = docs.stop(outcome)
    if interrupted is not None:
        raise interrupted
    return outcome


def _approach(adapter, m, sweep, ctrl, stab: StabilityWindow, stability: StabilityCriteria,
              steady: SteadyStateCriteria | None, guard, docs, demand_in_force: dict, dt: float,
              p_amb: float, info: dict):
    """Hold the cell at the sweep's p_min until the operating point is stable and, with
    ``steady``, until the thermal drifts have ended (:mod:`cellctl.control.steady_state`).

    Returns ``(last measurement, smoothed ambient pressure)`` and fills ``info`` (the
    recording's ``stability`` metadata) either way. Raises
    ``_Stop`` when the point is not stable within ``stability.timeout_s``; a thermal state
    still drifting after ``steady.max_s`` starts the ramp anyway and says so
    (``stability["steady"] = False``): a slow wall is not a failed cell.
    """
    t_start = m.time_s
    next_progress = 0.0
    docs.progress(0.0, "approach", m.time_s)
    thermal = SteadyStateWindow(steady, dt) if steady is not None else None
    t_stable = None  # when the operating point was first stable
    is_steady = False
    while True:
        guard(m)
        v = m.values
        stab.add(v)
        docs.sample(m, sweep.p_min_pa)
        t_rel = m.time_s - t_start
        if t_stable is None:
            if t_rel >= stability.min_time_s and stab.stable():
                t_stable = t_rel
                if thermal is None:
                    break
            elif t_rel > stability.timeout_s:
                adapter.safe_state()
                info.update({"stable": False, "after_s": t_rel, **stab.last})
                raise _Stop(FAILED, f"operating point not stable within {stability.timeout_s:.0f} s "
                                    f"({_describe(stab.last)})")
        if thermal is not None:
            thermal.add(m.time_s, v)
            if t_stable is not None and t_rel - t_stable >= steady.min_s:
                is_steady = thermal.steady()
                if is_steady or t_rel - t_stable >= steady.max_s:
                    break
        p_amb = _smoothed_ambient(v, p_amb, t_rel == 0.0, ctrl)
        _apply(adapter, ctrl, sweep, sweep.p_min_pa, p_amb, v, dt, demand=demand_in_force)
        if t_rel >= next_progress:
            # past the shortest approach, the loop is only waiting for the point to settle
            docs.progress(0.0, "stabilise" if t_rel >= stability.min_time_s else "approach", m.time_s)
            next_progress += PROGRESS_EVERY_S
        adapter.wait_next()
        m = adapter.read()
    info.update({"stable": True, "after_s": m.time_s - t_start, **stab.last})
    if thermal is not None:
        info.update({"steady": is_steady, "settle_s": m.time_s - t_start - t_stable,
                     **{f"steady_{k}": val for k, val in thermal.last.items()}})
    return m, p_amb


def _hold_check_points(adapter, m, sweep, levels_pa, ctrl, stability: StabilityCriteria,
                       steady: SteadyStateCriteria, guard, docs, demand_in_force: dict, dt: float,
                       p_amb: float, points: list):
    """Hold the cell at each steady-state check point level in turn, before the approach.

    At each level the closed-loop p_im target is the level (the approach's own command);
    once the operating point is stable (a :class:`StabilityWindow` of the sweep moved to
    that level, with the stability window's tolerances but no settle time, its p_im
    ripple floor scaled with the level), a
    :class:`SteadyStateWindow` runs until the air charge stops drifting or ``steady.max_s``
    has passed. Each point appended to ``points`` is the window's means of the sensor
    channels (:meth:`SteadyStateWindow.means`) plus ``level_pa``, ``stable``, ``steady`` and
    ``hold_s`` (cell time at the level, for the accounting of cell time). A point that is
    not stable within ``stability.timeout_s`` or never steady is kept, marked, and the
    sweep goes on: the decision does not use it (``cellctl.ramp_search.decide``). Limits
    and the operator stay armed (``guard``). Returns ``(last measurement, ambient)``.
    """
    base = StabilityCriteria()
    for level in levels_pa:
        level = float(level)
        # no settle here (that is the approach's); the p_im ripple (firing pulsation) grows
        # with p_im, so its floor is scaled from p_min to the level (1000 rpm, cell profile:
        # 620 Pa std at 52 kPa, where the approach's 500 Pa floor would never pass)
        crit = replace(stability, min_time_s=base.min_time_s, timeout_s=base.timeout_s,
                       p_im_std_min_pa=stability.p_im_std_min_pa * max(level / sweep.p_min_pa, 1.0))
        stab = StabilityWindow(crit, replace(sweep, p_min_pa=level), dt)
        thermal = SteadyStateWindow(steady, dt)
        t_start, t_stable, is_steady = m.time_s, None, False
        docs.progress(0.0, "check_point", m.time_s)
        while True:
            guard(m)
            v = m.values
            stab.add(v)
            docs.sample(m, level)
            t_rel = m.time_s - t_start
            if t_stable is None and t_rel >= crit.min_time_s and stab.stable():
                t_stable = t_rel
            if t_stable is not None:
                thermal.add(m.time_s, v)
                held = t_rel - t_stable
                if held >= steady.min_s and thermal.steady():
                    is_steady = True
                    break
                if held >= steady.max_s:
                    break
            elif t_rel > crit.timeout_s:
                break
            p_amb = _smoothed_ambient(v, p_amb, t_rel == 0.0, ctrl)
            _apply(adapter, ctrl, sweep, level, p_amb, v, dt, demand=demand_in_force)
            adapter.wait_next()
            m = adapter.read()
        means = thermal.means() if t_stable is not None else {}
        points.append({"level_pa": level, "stable": t_stable is not None, "steady": is_steady,
                       "hold_s": float(m.time_s - t_start),
                       **({} if t_stable is not None else {f"stability_{k}": x for k, x in stab.last.items()}),
                       **{k: (float(x) if math.isfinite(x) else None) for k, x in means.items()},
                       **{f"steady_{k}": (float(x) if math.isfinite(x) else None)
                          for k, x in thermal.last.items()}})
    return m, p_amb


def _smoothed_ambient(values, p_amb: float, first: bool, ctrl) -> float:
    """The ambient pressure for (6.22), smoothed: the real ambient, not a nominal one, and
    not the sensor's noise. The controller gets it too."""
    amb = values.get("p_amb_pa", math.nan)
    if math.isfinite(amb):
        p_amb = amb if first else p_amb + 0.02 * (amb - p_amb)
        if hasattr(ctrl, "p_ambient_pa"):
            ctrl.p_ambient_pa = p_amb
    return p_amb


def _checkpoint(buf, out_path: Path, sweep, metadata) -> None:
    """The data so far as ``<out_path>.part``; a failing checkpoint must not stop the sweep."""
    from cellctl.recorder import write_recording

    md = {**(metadata or {}), "status": "partial", "sweep": sweep.to_dict(),
          "schema_version": schema.SCHEMA_VERSION}
    try:
        write_recording(buf.to_frame(md), out_path, md, checkpoint=True)
    except Exception:  # noqa: BLE001 - disk trouble shows at the final write
        pass


def _apply(adapter, ctrl, sweep, p_tgt: float, p_amb: float, values, dt: float,
           t_s: float | None = None, demand: dict | None = None) -> tuple[float, float]:
    """Compute and send one command; ``demand`` (if given) is updated with what was sent."""
    from adapters.base import ActuatorCommand

    p_boost = float(boost_target(p_tgt, sweep.dp_th_pa, p_amb))
    th, wg = ctrl.step(p_tgt, p_boost, sweep.speed_rpm, values, dt, t_s)
    adapter.apply(ActuatorCommand(speed_demand_rpm=sweep.speed_rpm, throttle_deg=th, wastegate=wg,
                                  ivo_deg=sweep.ivo_deg, evc_deg=sweep.evc_deg))
    if demand is not None:
        demand["throttle_deg"], demand["wastegate"] = float(th), float(wg)
    return p_tgt, p_boost


def _describe(d: dict) -> str:
    return ", ".join(f"{k} {v:.4g}" for k, v in d.items()) or "no complete window"


def _make_controller(kind: str, sweep, ff, gains, p_amb: float):
    from cellctl.control.airpath import ClosedLoopController, OpenLoopController, open_loop_law_for

    if kind == "closed":
        return ClosedLoopController(gains, ff, p_ambient_pa=p_amb)
    if ff is None:
        raise ValueError("the open-loop law needs steady-state data for its end points: "
                         "give feedforward= or engine=")
    return OpenLoopController(open_loop_law_for(sweep, ff, p_amb))


_FF_CACHE: dict[tuple, Any] = {}


def _resolve_feedforward(feedforward, engine, adapter, sweep):
    """FeedForwardMaps from the argument, a file, or the engine's steady state (cached)."""
    from cellctl.control.feedforward import FeedForwardMaps

    if feedforward is False:  # explicitly none: PID alone (the thesis's first variant)
        return None
    if isinstance(feedforward, FeedForwardMaps):
        return feedforward
    if isinstance(feedforward, (str, Path)):
        if str(feedforward).lower().endswith(".mf4"):  # learn the maps from an earlier sweep
            from cellctl.control.feedforward import maps_from_recording
            from sweeps.recording_io import read_recording

            df, _ = read_recording(feedforward)
            return maps_from_recording(df, source=str(feedforward))
        return FeedForwardMaps.load(feedforward)
    if engine is None:
        sim = getattr(adapter, "simulator", None)
        engine = getattr(adapter, "engine", None) or getattr(sim, "engine", None) or getattr(sim, "eng", None)
    if engine is None:
        return None
    if isinstance(engine, (str, Path)):
        from simulator import load_engine

        engine = load_engine(engine)
    return feedforward_for_sweep(engine, sweep)


def feedforward_for_sweep(engine, sweep, n_pressures: int = 24):
    """Feed-forward maps for one sweep from the engine's steady state (cached per point).

    The sweep runs at one speed, so one speed row is enough (the map holds its value
    across speed); pressures span the sweep's range plus margin, solved at the sweep's
    throttle reserve and cams.
    """
    from cellctl.control.feedforward import maps_from_steady_state

    key = (getattr(engine, "name", id(engine)), id(engine), sweep.speed_rpm, sweep.ivo_deg,
           sweep.evc_deg, sweep.dp_th_pa, sweep.p_min_pa, sweep.p_max_pa)
    if key not in _FF_CACHE:
        rng = sweep.p_max_pa - sweep.p_min_pa
        p = np.linspace(max(sweep.p_min_pa - 0.05 * rng, 0.5 * sweep.p_min_pa),
                        sweep.p_max_pa + 0.05 * rng, n_pressures)
        speeds = [sweep.speed_rpm]
        _FF_CACHE[key] = maps_from_steady_state(engine, speeds, p, dp_th_pa=sweep.dp_th_pa,
                                                ivo_deg=sweep.ivo_deg, evc_deg=sweep.evc_deg)
    return _FF_CACHE[key]


def _adapter_metadata(adapter) -> dict:
    try:
        return dict(adapter.metadata())
    except Exception:  # noqa: BLE001 - metadata must not lose the recording
        return {}


def _metadata(adapter, sweep, metadata, dt, ctrl, outcome, started_utc, wall0, p_amb) -> dict:
    import cellctl

    md: dict = _adapter_metadata(adapter)
    md.update({"schema_version": schema.SCHEMA_VERSION, "sample_rate_hz": 1.0 / dt,
               "sweep": sweep.to_dict(), "software_version": cellctl.__version__,
               "start_time_utc": started_utc, "end_time_utc": datetime.now(timezone.utc).isoformat(),
               "wall_time_s": time.monotonic() - wall0, "p_ambient_measured_pa": p_amb})
    md["control"] = ctrl.describe() if ctrl is not None else {}
    md.update({"status": outcome.status, "reason": outcome.reason, "tracking": outcome.tracking,
               "trips": [e.to_dict() for e in outcome.trips], "stability": outcome.stability})
    md.update(metadata or {})
    return md
