"""The real cell behind the executor: the adapter, one sweep attempt, and the idle probe.

:class:`cellctl.executor.Executor` knows nothing of adapters; the daemon gives it the
two callables made here. ``run_attempt`` runs one attempt of one sweep with
``cellctl.sweep_runner.run_sweep`` (approach, stabilise, dual ramp under the limit
monitor, MDF4 recording); ``probe`` looks at the cell between sweeps and while paused
(on a simulated cell it also advances the virtual clock, so faults end and settle
times pass in cell time).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from cellctl import __version__
from cellctl.campaign import Campaign
from cellctl.errors import UserError
from cellctl.documents import SweepStop
from cellctl.executor import SweepTask
from cellctl.suspenders import Observation


def open_adapter(campaign: Campaign, kind: str, pace: str, pace_explicit: bool,
                 first_speed_rpm: float | None = None):
    """Build and open the campaign's adapter (``adapters.make_adapter``)."""
    from adapters.base import AdapterError, adapter_class, make_adapter
    from adapters.capabilities import SimulatedCell

    opts = dict(campaign.adapter.options)
    try:
        simulated = issubclass(adapter_class(kind), SimulatedCell)
    except AdapterError as exc:
        raise UserError(f"adapter {kind}: {exc}") from None
    if simulated:
        engine = campaign.engine_path()
        opts.setdefault("engine", str(engine) if engine else None)
        opts.setdefault("profile", campaign.engine.profile)
        opts.setdefault("pace", pace)
        opts.setdefault("truth", True)
        faults = opts.get("faults")
        if faults:  # dry runs inject faults from the campaign file: [adapter.options] faults
            from simulator import FaultSpec

            try:
                opts["faults"] = tuple(FaultSpec(**f) if isinstance(f, dict) else f for f in faults)
            except (TypeError, ValueError) as exc:
                raise UserError(f"adapter.options.faults: {exc}") from None
        if first_speed_rpm is not None:
            opts.setdefault("speed_rpm", first_speed_rpm)
    elif pace_explicit:
        opts.setdefault("pace", pace)  # a real cell keeps its adapter's own default
    opts.setdefault("control_period_s", 1.0 / campaign.sweeps.sample_rate_hz)
    try:
        return make_adapter(kind, **opts).open()
    except AdapterError as exc:
        raise UserError(f"adapter {kind}: {exc}") from None


def engine_metadata(engine) -> dict:
    """Geometry of the campaign's engine file, as recording metadata (schema METADATA_KEYS):
    what a user measured (the hot part of V2 from the pipe lengths, not the simulator's split)."""
    from cellctl.calibration import measured_geometry

    try:
        from simulator.layout import R_AIR
    except ImportError:  # pragma: no cover - the simulator package always ships it
        R_AIR = 287.05
    from adapters.sim import engine_file_text

    text = engine_file_text(engine)
    vols, hot = measured_geometry(engine)
    return {"engine_name": engine.name, "engine_file_sha256": getattr(engine, "sha256", None),
            **({"engine_toml": text} if text is not None else {}),
            "displacement_m3": float(engine.displacement_m3),
            "volumes_m3": list(vols), "boost_hot_volume_m3": float(hot),
            "gas_constant_j_kg_k": float(R_AIR)}


def make_run_attempt(adapter, campaign: Campaign, engine, limits,
                     publish: Callable[[str, str, dict], None], engine_file=None):
    """``run_attempt(task, should_abort, emit) -> SweepStop`` on a real cell.

    ``engine`` builds the feed-forward maps (simulated cells); ``engine_file`` (the
    campaign's engine definition) fills the geometry a real cell cannot send (a CAN
    ECU knows no manifold volume), so every recording can be analysed on its own.
    """
    from cellctl.control.stability import StabilityCriteria
    from cellctl.sweep_runner import run_sweep
    from sweeps.schedule import DualRampSweep

    def reference_for(sweep):
        if engine is None or not campaign.analysis.sim_reference:
            return None  # a real cell has no steady-state truth
        from cellctl.sim_reference import reference_curve

        return reference_curve(engine, campaign.engine.profile, sweep)

    # `[control] settle_s`: hold at the sweep's p_min at least this long before the ramp.
    # The walls left by the previous sweep (another speed, another load) must relax to the
    # new point; the thermal-lag analysis assumes walls settled at the start
    # (sweeps.thermal_lag, w(0) = p(0)). The timeout grows with it: the hold is not a failure.
    settle_s = float(campaign.control.settle_s)
    base_stability = StabilityCriteria()
    stability = StabilityCriteria(min_time_s=max(settle_s, base_stability.min_time_s),
                                  timeout_s=base_stability.timeout_s + settle_s)
    # one thermal steady-state test, two holds: `[control] settle = "steady"` before the ramp,
    # and `[sweeps.auto_ramp] check_points` before a speed's first search sweep
    from dataclasses import replace

    from cellctl.control.steady_state import SteadyStateCriteria
    from cellctl.ramp_search_hook import sweep_definition

    check_steady = SteadyStateCriteria(max_charge_drift_pct_per_min=campaign.control.settle_drift_pct_per_min,
                                       max_s=campaign.sweeps.auto_ramp.check_hold_max_s)
    steady = replace(check_steady, max_s=campaign.control.settle_max_s) \
        if campaign.control.settle == "steady" else None
    known = adapter.metadata()
    base = {k: v for k, v in engine_metadata(engine_file).items() if k not in known} \
        if engine_file is not None else {}

    def run_attempt(task: SweepTask, should_abort, emit) -> SweepStop:
        definition, check_points_pa = sweep_definition(task.definition)
        sweep = DualRampSweep.from_dict(definition)
        feedforward = None  # open loop / no engine: run_sweep's own rule
        if engine is not None and campaign.control.mode == "closed":
            from cellctl.calibration import resolve_feedforward

            try:
                feedforward = resolve_feedforward(campaign.control.feedforward, engine, sweep, limits)
            except RuntimeError as exc:  # the learning sweep did not record
                return SweepStop("failed", f"feed-forward: {exc}", sweep_id=task.sweep_id, attempt=task.attempt)
        md = {**base, "campaign": campaign.name, "campaign_sha256": campaign.sha256,
              "cell_id": campaign.cell_id, "sweep_id": task.sweep_id, "attempt": task.attempt,
              "software_version": __version__}
        out = run_sweep(adapter, sweep, controller=campaign.control.mode, limits=limits,
                        out_path=task.recording_path, metadata=md, should_abort=should_abort,
                        emit=emit, engine=engine, feedforward=feedforward,
                        est_duration_s=task.est_duration_s or None, reference=reference_for(sweep),
                        stop_campaign_on_trip=campaign.limits.on_trip == "stop_campaign",
                        stability=stability, steady=steady, check_points_pa=check_points_pa,
                        check_steady=check_steady)
        if out.stability.get("steady") is False:  # the ramp started on a still-drifting cell
            drift = out.stability.get("steady_charge_drift_pct_per_min")
            what = f"air charge still drifting {drift:+.2f} %/min" if isinstance(drift, float) and \
                math.isfinite(drift) else "air charge not judged (no finite MAF, T_im or p_im)"
            publish("settle_not_steady",
                    f"{task.sweep_id}: {what} after "
                    f"{out.stability.get('settle_s', 0.0):.0f} s at p_min (settle_max_s); ramp started anyway",
                    {"sweep_id": task.sweep_id, **{k: v for k, v in out.stability.items() if k.startswith("steady")}})
        for e in out.trips:
            d = e.to_dict()
            publish("limit_trip", f"{task.sweep_id}: {d.get('reason', e)}", {"sweep_id": task.sweep_id, **d})
        return out.document
    return run_attempt


def make_probe(adapter, advance_s: float, channels) -> Callable[[], Observation]:
    """One look at the cell, ``advance_s`` of cell time after the last one."""
    n = max(1, int(round(advance_s / adapter.control_period_s)))

    from adapters.base import AdapterError

    def probe() -> Observation:
        try:
            for _ in range(n):
                adapter.wait_next()
            m = adapter.read()
            h = adapter.health()
        except AdapterError:  # a back end that reports a lost link by raising (XCP): link down
            return Observation(float("nan"), {}, {}, False)
        q = {k: getattr(v, "value", str(v)) for k, v in m.quality.items() if k in channels}
        return Observation(m.time_s, dict(m.values), q, bool(h.link_ok))
    return probe
