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
