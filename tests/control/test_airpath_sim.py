"""Acceptance of the air-path control on the simulated engine (SimAdapter, pace max).

Issue 4: closed loop with feed-forward, 30 s ramps, smoothing 0.2, at 2000 and 4000 rpm:
RMS tracking error < 2 % of the swept range and up/down ramp rates within 5 %; 3 s
ramps still track; the open-loop law is very nonlinear (time lost in the
throttled-to-boosted transition); injected faults trip the limit monitor, which puts
the cell in the safe state within one control period and fails the sweep.
"""

from __future__ import annotations

import pytest

from adapters.sim import SimAdapter
from cellctl.control.limits import LimitConfig
from cellctl.sweep_runner import run_sweep
from sweeps.schedule import DualRampSweep
from tests.control.spy import Spy

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def engine():
    from simulator import load_engine

    return load_engine()


def sweep_for(engine, speed, ramp, hold=None):
    from cellctl.sweep_range import default_p_max_pa

    limits = LimitConfig.for_engine(engine)
    hold = min(10.0, max(2.0, ramp / 3)) if hold is None else hold
    return DualRampSweep(p_min_pa=30e3, p_max_pa=default_p_max_pa(engine, speed, limits), t_ramp_s=ramp,
                         speed_rpm=speed, t_low_s=hold, t_high_s=hold, smoothing=0.2,
                         dp_th_pa=engine.control.dp_th_default_pa, p_ambient_pa=engine.ambient.p_amb_pa)


def run(engine, sweep, tmp_path, controller="closed", faults=(), open_at=None, limits=None):
    speed0, p0 = open_at or (sweep.speed_rpm, sweep.p_min_pa)
    cell = SimAdapter(engine=engine, pace="max", speed_rpm=speed0, p_im_pa=p0, faults=faults)
    with cell:
        spy = Spy(cell)
        out = run_sweep(spy, sweep, controller=controller, limits=limits or LimitConfig.for_engine(engine),
                        out_path=tmp_path / "s.mf4", metadata={}, engine=engine)
    return out, spy


@pytest.mark.parametrize("speed", [2000.0, 4000.0])
def test_closed_loop_30s_ramps_track_within_2pct_and_ramps_are_symmetric(engine, tmp_path, speed):
    # 4000 rpm starts from the adapter's 2000 rpm: the approach must move and stabilise
    open_at = (2000.0, 50e3) if speed == 4000.0 else None
    out, _ = run(engine, sweep_for(engine, speed, 30.0), tmp_path, open_at=open_at)
    assert out.status == "recorded", out.reason
    tr = out.tracking
    assert tr["rms_error_pct"] < 2.0
    assert abs(tr["rate_asymmetry_pct"]) < 5.0
    # the ramp rate is the target's, not merely symmetric
    assert tr["rate_up_pa_s"] == pytest.approx(tr["target_rate_up_pa_s"], rel=0.05)
    assert out.stability["stable"] and out.stability["speed_error_rpm"] < 25.0
    if open_at:
        assert out.stability["after_s"] > 2.0  # it had to move 2000 rpm


def test_closed_loop_3s_ramps_still_track(engine, tmp_path):
    out, _ = run(engine, sweep_for(engine, 3000.0, 3.0), tmp_path)
    assert out.status == "recorded", out.reason
    assert out.tracking["rms_error_pct"] < 2.0
    assert abs(out.tracking["rate_asymmetry_pct"]) < 10.0


def test_open_loop_is_very_nonlinear_and_stalls_in_the_transition(engine, tmp_path):
    sweep = sweep_for(engine, 3000.0, 30.0)
    opened, _ = run(engine, sweep, tmp_path, controller="open")
    closed, _ = run(engine, sweep, tmp_path / "c", controller="closed")
    assert opened.status == "recorded", opened.reason
    o, c = opened.tracking, closed.tracking
    # the thesis: > 30 % of the test time lost between throttled and boosted (ours: ~30 %)
    assert o["transition_time_frac"] > 0.2 > 10 * c["transition_time_frac"]
    assert o["p_ambient_pa"] - 5e3 < o["transition_p_im_mean_pa"] < o["p_ambient_pa"] + 5e3
    assert o["rms_error_pct"] > 10 * c["rms_error_pct"]
    # p_im crosses the 20-80 % band far slower than the target asks
    assert o["rate_up_pa_s"] < 0.5 * o["target_rate_up_pa_s"]


def _trip_checks(out, spy, limit):
    assert out.status == "failed" and limit in out.reason
    i_safe = next(i for i, e in enumerate(spy.log) if e[0] == "safe")
    trip = next(e for e in out.trips if e.reaction.value == "abort_sweep")
    last_read = max(i for i, e in enumerate(spy.log[:i_safe]) if e[0] == "read")
    # reacted to in the period of the measurement that tripped: no wait, no command between
    assert spy.log[last_read][1].time_s == pytest.approx(trip.time_s)
    assert [e[0] for e in spy.log[last_read + 1:i_safe]] == []
    assert not any(e[0] == "apply" for e in spy.log[i_safe:])
    return trip


def test_wastegate_stuck_closed_overboost_trips_to_safe_state(engine, tmp_path):
    """The overboost limit on its own (actuator-response limit off): a real overpressure
    trips once it persisted (50 ms: 5 samples at 100 Hz), safe state in that period."""
    from cellctl.control.limits import Threshold
    from simulator import FaultSpec

    sweep = sweep_for(engine, 3000.0, 10.0, hold=2.0)
    limits = LimitConfig.for_engine(engine, wastegate_follow=Threshold())
    out, spy = run(engine, sweep, tmp_path, faults=(FaultSpec(kind="wastegate_stuck_closed", start_s=3.0),),
                   limits=limits)
    trip = _trip_checks(out, spy, "p_boost_max_pa")
    assert trip.channel == "p2_pa" and trip.value > limits.p_boost_max_pa.abort_sweep
    # detected once the persistence is met: the five samples before were all over the limit,
    # every earlier one within it
    reads = [e[1] for e in spy.log if e[0] == "read"]
    over = [m.values["p2_pa"] > trip.threshold for m in reads]
    first_over = over.index(True)
    assert len(reads) - 1 - first_over <= 5 and all(over[first_over:])
    assert spy.inner.last_command.wastegate == 1.0 and spy.inner.last_command.throttle_deg == spy.inner.safe.idle_throttle_deg
    assert out.recording_path.name == "s.failed.mf4"


def test_wastegate_stuck_closed_is_caught_as_an_actuator_fault_before_it_overboosts(engine, tmp_path):
    from simulator import FaultSpec

    sweep = sweep_for(engine, 3000.0, 10.0, hold=2.0)
    out, spy = run(engine, sweep, tmp_path, faults=(FaultSpec(kind="wastegate_stuck_closed", start_s=3.0),))
    trip = _trip_checks(out, spy, "wastegate_follow")
    assert "does not follow its demand" in trip.reason
    reads = [e[1] for e in spy.log if e[0] == "read"]
    assert all(m.values["p2_pa"] < LimitConfig.for_engine(engine).p_boost_max_pa.warn for m in reads)


@pytest.mark.parametrize("fault", ["stuck_actuator:wastegate@15", "stuck_actuator:throttle_deg@25"])
def test_stuck_actuator_fails_the_attempt_with_the_reason(engine, tmp_path, fault):
    """Issue 12 item 7: a stuck wastegate (15 s) or throttle (25 s) recorded a "good" sweep."""
    from simulator import FaultSpec

    head, start = fault.split("@")
    kind, channel = head.split(":")
    sweep = sweep_for(engine, 3000.0, 10.0, hold=10.0)
    out, spy = run(engine, sweep, tmp_path, faults=(FaultSpec(kind=kind, channel=channel, start_s=float(start)),))
    limit = {"wastegate": "wastegate_follow", "throttle_deg": "throttle_follow_deg"}[channel]
    trip = _trip_checks(out, spy, limit)
    assert "actuator stuck" in trip.reason and trip.time_s < float(start) + 10.0


def test_stuck_throttle_without_position_feedback_fails_on_tracking(engine, tmp_path):
    """A cell that reports no throttle position: the tracking limit sees the effect."""
    from cellctl.control.limits import Threshold
    from simulator import FaultSpec

    sweep = sweep_for(engine, 3000.0, 10.0, hold=10.0)
    limits = LimitConfig.for_engine(engine, throttle_follow_deg=Threshold(), wastegate_follow=Threshold())
    out, spy = run(engine, sweep, tmp_path, limits=limits,
                   faults=(FaultSpec(kind="stuck_actuator", channel="throttle_deg", start_s=25.0),))
    assert out.status == "failed" and "tracking_error_pct" in out.reason, out.reason


@pytest.mark.parametrize("kind, channel", [("freeze", "p_im_pa"), ("dropout", "p2_pa")])
def test_frozen_or_dropped_sensor_trips_stale(engine, tmp_path, kind, channel):
    from simulator import FaultSpec

    sweep = sweep_for(engine, 3000.0, 10.0, hold=2.0)
    out, spy = run(engine, sweep, tmp_path, faults=(FaultSpec(kind=kind, channel=channel, start_s=4.0),))
    trip = _trip_checks(out, spy, "_s abort_sweep")
    assert trip.limit in ("stale_s", "frozen_s") and trip.channel == channel
    assert 4.0 < trip.time_s <= 4.0 + 0.55


def test_feedforward_learnt_from_a_recorded_sweep_tracks_fast_ramps(engine, tmp_path):
    """The real-cell path: maps from an earlier (slow) recorded sweep, no engine model."""
    from cellctl.control.feedforward import maps_from_recording
    from sweeps.recording_io import read_recording

    slow, _ = run(engine, sweep_for(engine, 3000.0, 30.0, hold=2.0), tmp_path / "slow")
    df, _ = read_recording(slow.recording_path)
    ff = maps_from_recording(df, source="slow sweep")
    fast = sweep_for(engine, 3000.0, 3.0)
    cell = SimAdapter(engine=engine, pace="max", speed_rpm=3000.0, p_im_pa=30e3)
    with cell:
        learnt = run_sweep(cell, fast, limits=LimitConfig.for_engine(engine), out_path=tmp_path / "f.mf4",
                           metadata={}, feedforward=ff)
    with SimAdapter(engine=engine, pace="max", speed_rpm=3000.0, p_im_pa=30e3) as cell:
        bare = run_sweep(cell, fast, limits=LimitConfig.for_engine(engine), out_path=tmp_path / "b.mf4",
                         metadata={}, feedforward=False)
    assert learnt.status == bare.status == "recorded"
    assert learnt.tracking["rms_error_pct"] < 2.0
    assert bare.tracking["rms_error_pct"] > 2 * learnt.tracking["rms_error_pct"]


@pytest.mark.parametrize("kind, channel", [("dropout", "t_em_k"), ("freeze", "t_em_k"),
                                           ("dropout", "n_tc_rpm"), ("freeze", "n_tc_rpm")])
def test_dead_exhaust_or_turbo_speed_sensor_fails_the_sweep(engine, tmp_path, kind, channel):
    """Issue 12 item 6: `cellctl sweep --speed 3000 --ramp 10 --fault dropout:t_em_k@25`
    recorded a good sweep with t_em NaN for more than half of it."""
    from simulator import FaultSpec

    sweep = sweep_for(engine, 3000.0, 10.0, hold=10.0)
    out, spy = run(engine, sweep, tmp_path, faults=(FaultSpec(kind=kind, channel=channel, start_s=25.0),))
    trip = _trip_checks(out, spy, "_s abort_sweep")
    assert trip.channel == channel and "cannot be judged" in trip.reason
    # dropout: stale after 0.25 s; freeze: the adapter flags it stale after 0.5 s (or the
    # monitor's own freeze window, 2 s for the thermocouple)
    assert 25.0 < trip.time_s <= 25.0 + 2.05
