"""The limit monitor on synthetic measurements: grades, latching, staleness, frozen sensors."""

from dataclasses import dataclass, field

import pytest
from pydantic import ValidationError

from cellctl.control.limits import LimitConfig, LimitMonitor, Reaction, Threshold


@dataclass
class M:
    time_s: float
    values: dict
    quality: dict = field(default_factory=dict)


BASE = {"speed_rpm": 3000.0, "speed_demand_rpm": 3000.0, "mdot_maf_kg_s": 0.02,
        "p_amb_pa": 1.0e5, "p1_pa": 0.99e5, "t1_k": 300.0, "p2_pa": 1.1e5, "t2_k": 310.0,
        "p_im_pa": 1.0e5, "t_im_k": 310.0, "n_tc_rpm": 1e5, "t_em_k": 1000.0}


def stream(n, dt=0.01, **override):
    """n noisy-but-plausible measurements (values change every sample: not frozen)."""
    for k in range(n):
        v = {c: x * (1 + 1e-6 * ((k * 7919 + i) % 13)) for i, (c, x) in enumerate(BASE.items())}
        v["speed_demand_rpm"] = 3000.0
        for c, f in override.items():
            v[c] = f(k) if callable(f) else f
        yield M(k * dt, v, {c: "ok" for c in v})


def run(mon, measurements):
    events = []
    for m in measurements:
        events += mon.check(m)
    return events


def test_quiet_engine_gives_no_events():
    mon = LimitMonitor(LimitConfig())
    assert run(mon, stream(500)) == []
    assert mon.tripped is None


def test_graded_reactions_and_latching():
    cfg = LimitConfig(p_boost_max_pa=Threshold(warn=2.0e5, abort_sweep=2.2e5, stop_campaign=2.6e5))
    mon = LimitMonitor(cfg)
    ramp = lambda k: 1.5e5 + 1e3 * k  # noqa: E731  1 kPa per sample
    evs = []
    for m in stream(120, p2_pa=ramp):
        new = mon.check(m)
        evs += [(m.values["p2_pa"], e) for e in new]
    kinds = [e.reaction for _, e in evs]
    assert kinds == [Reaction.WARN, Reaction.ABORT_SWEEP, Reaction.STOP_CAMPAIGN]
    # each reacted to at the first sample beyond its threshold, not later
    assert [p for p, _ in evs] == [2.01e5, 2.21e5, 2.61e5]
    assert mon.tripped.reaction is Reaction.STOP_CAMPAIGN and mon.stop_campaign
    assert "p2_pa" in mon.tripped.reason and "stop_campaign" in mon.tripped.reason


def test_warning_reported_once_until_cleared():
    cfg = LimitConfig(p_im_max_pa=Threshold(warn=1.5e5, abort_sweep=3e5))
    mon = LimitMonitor(cfg)
    seq = [1.6e5] * 10 + [1.0e5] * 5 + [1.6e5] * 5
    evs = run(mon, stream(len(seq), p_im_pa=lambda k: seq[k] + k))
    assert [e.reaction for e in evs] == [Reaction.WARN, Reaction.WARN]
    assert mon.tripped is None


def test_abort_latched_even_when_value_returns():
    mon = LimitMonitor(LimitConfig(p_im_max_pa=Threshold(abort_sweep=1.5e5)))
    seq = [1.0e5, 1.6e5, 1.0e5, 1.0e5]
    evs = run(mon, stream(4, p_im_pa=lambda k: seq[k]))
    assert len(evs) == 1 and mon.tripped is not None
    mon.reset()
    assert mon.tripped is None


def test_dropped_sensor_trips_stale_after_timeout():
    cfg = LimitConfig(stale_s=Threshold(warn=0.05, abort_sweep=0.205))
    mon = LimitMonitor(cfg)
    ms = list(stream(100))
    for m in ms[50:]:
        m.values["p_im_pa"] = float("nan")
        m.quality["p_im_pa"] = "stale"
    evs = run(mon, ms)
    assert [e.reaction for e in evs] == [Reaction.WARN, Reaction.ABORT_SWEEP]
    ab = evs[1]
    assert ab.channel == "p_im_pa" and ab.limit == "stale_s"
    # last fresh at 0.49 s; abort at the first sample older than 0.2 s
    assert ab.time_s == pytest.approx(0.70)


def test_stale_quality_with_a_value_still_counts_as_stale():
    mon = LimitMonitor(LimitConfig(stale_s=Threshold(abort_sweep=0.1)))
    ms = list(stream(40))
    for m in ms[10:]:
        m.quality["speed_rpm"] = "stale"  # adapter repeats the last value but flags it
    run(mon, ms)
    assert mon.tripped is not None and mon.tripped.channel == "speed_rpm"


def test_missing_monitored_channel_is_stale():
    mon = LimitMonitor(LimitConfig(stale_s=Threshold(abort_sweep=0.1)))
    ms = list(stream(40))
    for m in ms[5:]:
        del m.values["t_im_k"]
    run(mon, ms)
    assert mon.tripped is not None and mon.tripped.channel == "t_im_k"


def test_frozen_sensor_trips():
    mon = LimitMonitor(LimitConfig(frozen_s=Threshold(abort_sweep=0.305)))
    ms = list(stream(100))
    for m in ms[40:]:
        m.values["p2_pa"] = 123456.0
    run(mon, ms)
    assert mon.tripped is not None and mon.tripped.limit == "frozen_s"
    assert mon.tripped.channel == "p2_pa"
    assert mon.tripped.time_s == pytest.approx(0.71)


def test_speed_deviation_armed_only_after_demand_settles():
    cfg = LimitConfig(speed_deviation_rpm=Threshold(abort_sweep=200.0), speed_deviation_arm_s=1.0)
    mon = LimitMonitor(cfg)
    # demand steps from 1000 to 3000 at k=0; speed follows slowly over 0.8 s: no trip
    ms = list(stream(300, speed_demand_rpm=3000.0,
                     speed_rpm=lambda k: min(3000.0, 1000.0 + 25.0 * k) + 0.1 * (k % 3)))
    assert run(mon, ms) == []
    # the dyno loses speed while the demand is steady: trip
    mon2 = LimitMonitor(cfg)
    ms = list(stream(300, speed_rpm=lambda k: 3000.0 - (0.1 * (k % 3) if k < 150 else 400.0 + k * 1e-3)))
    run(mon2, ms)
    assert mon2.tripped is not None and mon2.tripped.limit == "speed_deviation_rpm"


def test_turbo_speed_and_exhaust_temperature():
    mon = LimitMonitor(LimitConfig(n_tc_max_rpm=Threshold(abort_sweep=2e5)))
    run(mon, stream(5, n_tc_rpm=2.1e5 + 1))
    assert mon.tripped.limit == "n_tc_max_rpm"
    mon = LimitMonitor(LimitConfig(t_em_max_k=Threshold(warn=1100.0)))
    evs = run(mon, stream(5, t_em_k=lambda k: 1150.0 + k))
    assert [e.limit for e in evs] == ["t_em_max_k"] and mon.tripped is None


def test_config_rejects_unordered_thresholds_and_unknown_keys():
    with pytest.raises(ValidationError):
        Threshold(warn=3.0, abort_sweep=2.0)
    with pytest.raises(ValidationError):
        LimitConfig(p_im_max=Threshold())


def test_config_is_frozen_so_nothing_can_loosen_it_at_run_time():
    cfg = LimitConfig()
    with pytest.raises(ValidationError):
        cfg.p_im_max_pa = Threshold(abort_sweep=1e9)


def test_for_engine_reads_engine_limits():
    class Lim:
        p_im_max_pa = 2.0e5
        p2_max_pa = 2.3e5

    class Eng:
        limits = Lim()

    cfg = LimitConfig.for_engine(Eng())
    assert cfg.p_im_max_pa.abort_sweep == 2.0e5 and cfg.p_im_max_pa.warn < 2.0e5
    assert cfg.p_boost_max_pa.abort_sweep == 2.3e5
    assert cfg.n_tc_max_rpm == LimitConfig().n_tc_max_rpm


def test_noise_at_the_warning_threshold_warns_once():
    mon = LimitMonitor(LimitConfig(p_im_max_pa=Threshold(warn=1.5e5, abort_sweep=3e5)))
    evs = run(mon, stream(200, p_im_pa=lambda k: 1.5e5 + (400.0 if k % 2 else -400.0)))
    assert len(evs) == 1


# ---------------------------------------------------------------- issue 12 item 6: dead limit sensors
DEAD = {
    "nan": lambda m, ch: m.values.__setitem__(ch, float("nan")),
    "missing": lambda m, ch: m.values.pop(ch),
    "flagged_stale": lambda m, ch: m.quality.__setitem__(ch, "stale"),
    "frozen": lambda m, ch: m.values.__setitem__(ch, 1234.5),
}


@pytest.mark.parametrize("how", sorted(DEAD))
@pytest.mark.parametrize("channel, limit", [("t_em_k", "t_em_max_k"), ("n_tc_rpm", "n_tc_max_rpm"),
                                            ("p_im_pa", "p_im_max_pa"), ("p2_pa", "p_boost_max_pa"),
                                            ("speed_rpm", "speed_deviation_rpm")])
def test_a_dead_limit_sensor_fails_the_attempt_never_switches_its_limit_off(channel, limit, how):
    # even with no channel configured for the health checks, a limit's own channel is watched
    cfg = LimitConfig(stale_channels=(), frozen_channels=(), frozen_slow_channels=())
    mon = LimitMonitor(cfg)
    ms = list(stream(400))
    for m in ms[100:]:
        DEAD[how](m, channel)
    run(mon, ms)
    assert mon.tripped is not None and mon.tripped.reaction is Reaction.ABORT_SWEEP, how
    assert mon.tripped.channel == channel and mon.tripped.limit in ("stale_s", "frozen_s", "frozen_slow_s")
    assert f"{limit} cannot be judged" in mon.tripped.reason
    assert mon.tripped.time_s <= 1.0 + 0.51 + 1e-9  # within the freeze window (the longest check)


def test_a_lost_speed_demand_does_not_disarm_the_speed_deviation_limit():
    mon = LimitMonitor(LimitConfig(stale_channels=()))
    ms = list(stream(200))
    for m in ms[50:]:
        m.values["speed_demand_rpm"] = float("nan")
    run(mon, ms)
    assert mon.tripped.limit == "stale_s" and mon.tripped.channel == "speed_demand_rpm"
    assert "speed_deviation_rpm cannot be judged" in mon.tripped.reason


def test_exhaust_thermocouple_has_a_longer_freeze_window():
    mon = LimitMonitor(LimitConfig())
    ms = list(stream(400))
    for m in ms[100:]:
        m.values["t_em_k"] = 1000.0
    run(mon, ms)
    assert mon.tripped.limit == "frozen_slow_s" and mon.tripped.time_s == pytest.approx(3.01)


def test_a_disabled_limit_does_not_need_its_sensor():
    mon = LimitMonitor(LimitConfig(t_em_max_k=Threshold(), frozen_slow_channels=()))
    ms = list(stream(300))
    for m in ms[50:]:
        m.values["t_em_k"] = float("nan")
    assert run(mon, ms) == [] and mon.tripped is None


# ---------------------------------------------------------------- issue 12 item 8: persistence
def test_a_single_sample_glitch_does_not_trip_but_a_lasting_exceedance_does():
    cfg = LimitConfig()  # p_im: stop at 280 kPa, persistence 50 ms, immediate 312.5 kPa
    spike = LimitMonitor(cfg)
    # +60 kPa for one 10 ms sample on 225 kPa: beyond the stop level, below the immediate one
    evs = run(spike, stream(200, p_im_pa=lambda k: 2.25e5 + k + (0.6e5 if k == 100 else 0.0)))
    assert spike.tripped is None and evs == []
    real = LimitMonitor(cfg)
    run(real, stream(200, p_im_pa=lambda k: 2.0e5 + (0.9e5 + k if k >= 100 else k)))
    assert real.tripped.reaction is Reaction.STOP_CAMPAIGN
    # 5 samples of 10 ms beyond the threshold: reacts on the 5th, not the first
    assert real.tripped.time_s == pytest.approx(1.04) and "for 0.05 s" in real.tripped.reason


def test_a_chattering_exceedance_reacts_like_a_steady_one():
    mon = LimitMonitor(LimitConfig(p_im_max_pa=Threshold(abort_sweep=2.5e5, persist_s=0.05)))
    run(mon, stream(300, p_im_pa=lambda k: 2.6e5 if k >= 100 and k % 2 else 2.4e5 + k))
    assert mon.tripped is not None and mon.tripped.time_s < 1.15


def test_beyond_the_immediate_level_the_limit_reacts_at_once():
    mon = LimitMonitor(LimitConfig())
    run(mon, stream(200, p_im_pa=lambda k: 3.2e5 if k == 100 else 2.0e5 + k))
    assert mon.tripped.reaction is Reaction.STOP_CAMPAIGN and mon.tripped.time_s == pytest.approx(1.0)
    assert "immediate" in mon.tripped.reason


def test_engine_limits_carry_the_persistence_of_each_limit():
    class Lim:
        p_im_max_pa, boost_max_pa, turbo_speed_max_rpm, t_exhaust_max_k = 2.3e5, 2.5e5, 2.4e5, 1300.0

    class Eng:
        limits = Lim()

    cfg = LimitConfig.for_engine(Eng())
    assert cfg.p_im_max_pa.persist_s == 0.05 and cfg.p_im_max_pa.immediate == pytest.approx(1.25 * 2.3e5)
    assert cfg.t_em_max_k.persist_s == 0.5 and cfg.t_em_max_k.immediate is None


def test_thresholds_refuse_booleans_and_non_finite_values():
    for bad in ({"abort_sweep": True}, {"warn": float("nan")}, {"stop_campaign": float("inf")},
                {"persist_s": -1.0}, {"abort_sweep": 1.0, "immediate": 0.5}):
        with pytest.raises(ValidationError):
            Threshold(**bad)


# ---------------------------------------------------------------- issue 12 item 7: actuator response
def _follow(mon, demand, position, n=200, start=50):
    for m in stream(n):
        k = round(m.time_s / 0.01)
        m.values["throttle_deg"] = position(k) if k >= start else demand
        mon.check(m, demand={"throttle_deg": demand, "wastegate": m.values.get("wastegate", 0.5)})


def test_an_actuator_that_does_not_follow_its_demand_fails_the_attempt():
    mon = LimitMonitor(LimitConfig())
    _follow(mon, 20.0, lambda k: 12.0)
    assert mon.tripped.limit == "throttle_follow_deg" and "actuator stuck" in mon.tripped.reason
    assert mon.tripped.time_s == pytest.approx(0.99)  # 0.5 s after it stopped following
    lagging = LimitMonitor(LimitConfig())  # a normal lag of 0.2 s after a step is no fault
    _follow(lagging, 20.0, lambda k: 12.0 if k < 70 else 20.0)
    assert lagging.tripped is None


def test_persistent_tracking_error_fails_the_attempt():
    mon = LimitMonitor(LimitConfig())
    for m in stream(400):
        mon.check(m, p_im_target_pa=1.0e5 + (0.5e5 if m.time_s >= 1.0 else 0.0), p_range_pa=1.5e5)
    assert mon.tripped.limit == "tracking_error_pct" and mon.tripped.time_s == pytest.approx(2.99)
