"""run_sweep's state machine on the adapters' fake simulator (fast, no numba):
reaction within the period, abort/fail bookkeeping, what is written where."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adapters.sim import SimAdapter
from cellctl.control.limits import LimitConfig, Threshold
from cellctl.recorder import read_metadata
from cellctl.sweep_runner import StabilityCriteria, run_sweep
from sweeps import schema
from sweeps.schedule import DualRampSweep
from tests.adapters.fake_sim import FakeFault, FakeSimulator
from tests.control.spy import Spy

SWEEP = DualRampSweep(p_min_pa=40e3, p_max_pa=150e3, t_ramp_s=5.0, speed_rpm=2000.0, t_low_s=1.0,
                      t_high_s=1.0, p_ambient_pa=100e3)
QUICK = StabilityCriteria(window_s=0.5, min_time_s=0.5, p_im_std_min_pa=1000.0, timeout_s=20.0)


def fake_cell(faults=()):
    sim = FakeSimulator(seed=3)
    for f in faults:
        sim.inject(f)
    return SimAdapter(simulator=sim, actuators_factory=lambda c: c, speed_rpm=1500.0, p_im_pa=45e3)


def go(tmp_path, cell, **kw):
    kw.setdefault("limits", LimitConfig())
    kw.setdefault("stability", QUICK)
    with cell:
        spy = Spy(cell, kw.pop("fail_after_reads", None))
        out = run_sweep(spy, kw.pop("sweep", SWEEP), out_path=tmp_path / "s.mf4",
                        metadata={"sweep_id": "t1"}, **kw)
    return out, spy


def test_complete_sweep_is_recorded_with_every_channel(tmp_path):
    from sweeps.recording_io import read_recording

    out, spy = go(tmp_path, fake_cell())
    assert out.status == "recorded", out.reason
    assert out.recording_path == tmp_path / "s.mf4"
    df, md = read_recording(out.recording_path)
    want = set(schema.SENSORS + schema.ACTUATORS + schema.TRUTH) | {"p_im_target_pa", "p_boost_target_pa"}
    assert want <= set(df.columns)
    n_expected = int(round(SWEEP.t_low_s * 2 + SWEEP.t_high_s + 2 * SWEEP.t_ramp_s) / 0.01) + 1
    assert len(df) == n_expected
    assert np.allclose(np.diff(df["time_s"]), 0.01)
    assert df["p_im_target_pa"].iloc[0] == pytest.approx(40e3) and df["p_im_target_pa"].max() == pytest.approx(150e3)
    assert md["sweep_id"] == "t1" and md["status"] == "recorded" and md["sample_rate_hz"] == pytest.approx(100)
    assert md["sweep"]["p_max_pa"] == 150e3 and md["stability"]["stable"] is True
    assert md["control"]["controller"] == "closed"
    assert {"rms_error_pct", "rate_asymmetry_pct", "transition_time_frac"} <= set(out.tracking)
    # the loop is apply -> wait -> read, never two applies without a wait
    kinds = [e[0] for e in spy.log]
    assert "safe" not in kinds
    assert all(not (a == "apply" and b == "apply") for a, b in zip(kinds, kinds[1:]))


def test_limit_trip_goes_safe_in_the_same_period_and_fails_the_sweep(tmp_path):
    limits = LimitConfig(p_boost_max_pa=Threshold(warn=1.15e5, abort_sweep=1.2e5))
    out, spy = go(tmp_path, fake_cell(), limits=limits)
    assert out.status == "failed"
    assert "p_boost_max_pa" in out.reason and "p2_pa" in out.reason
    assert [e.reaction.value for e in out.trips] == ["warn", "abort_sweep"]
    # the measurement that tripped is the last read; the very next call is the safe state
    i_safe = next(i for i, e in enumerate(spy.log) if e[0] == "safe")
    last_read = max(i for i, e in enumerate(spy.log[:i_safe]) if e[0] == "read")
    assert spy.log[last_read][1].values["p2_pa"] > 1.2e5
    assert all(e[0] != "wait" for e in spy.log[last_read:i_safe])
    assert all(e[0] == "read" and e[1].values["p2_pa"] <= 1.2e5
               for e in spy.log[:last_read] if e[0] == "read")
    assert not any(e[0] == "apply" for e in spy.log[i_safe:])
    assert not (tmp_path / "s.mf4").exists()
    assert out.recording_path == tmp_path / "s.failed.mf4"
    md = read_metadata(out.recording_path)
    assert md["status"] == "failed" and md["trips"][-1]["reaction"] == "abort_sweep"


def test_plan_cannot_override_the_limits(tmp_path):
    """A sweep that asks for more than the p_im limit is stopped by the monitor."""
    sweep = DualRampSweep(p_min_pa=40e3, p_max_pa=150e3, t_ramp_s=5.0, speed_rpm=2000.0, t_low_s=1.0,
                          t_high_s=1.0, p_ambient_pa=100e3)
    out, _ = go(tmp_path, fake_cell(), sweep=sweep,
                limits=LimitConfig(p_im_max_pa=Threshold(abort_sweep=1.3e5)))
    assert out.status == "failed" and "p_im_max_pa" in out.reason


def test_stop_campaign_grade_is_reported(tmp_path):
    limits = LimitConfig(p_im_max_pa=Threshold(stop_campaign=1.2e5))
    out, _ = go(tmp_path, fake_cell(), limits=limits)
    assert out.status == "failed" and out.stop_campaign


def test_should_abort_discards_the_attempt(tmp_path):
    calls = {"n": 0}

    def should_abort():
        calls["n"] += 1
        return "operator pause" if calls["n"] > 400 else None

    out, spy = go(tmp_path, fake_cell(), should_abort=should_abort)
    assert out.status == "aborted" and out.reason == "operator pause"
    assert spy.log[-1] == ("safe",)
    assert not (tmp_path / "s.mf4").exists() and out.recording_path == tmp_path / "s.aborted.mf4"
    assert calls["n"] == 401  # polled every period, stopped at once


@pytest.mark.parametrize("kind", ["dropout", "freeze"])
def test_dropped_or_frozen_sensor_trips(tmp_path, kind):
    out, _ = go(tmp_path, fake_cell([FakeFault(kind, "p_im_pa", start_s=4.0)]))
    assert out.status == "failed"
    assert ("stale_s" in out.reason or "frozen_s" in out.reason) and "p_im_pa" in out.reason
    trip = [e for e in out.trips if e.reaction.value == "abort_sweep"][0]
    assert 4.0 < trip.time_s < 4.0 + 0.6 + 0.02


def test_unstable_operating_point_times_out(tmp_path):
    crit = StabilityCriteria(window_s=0.5, min_time_s=0.5, speed_range_rpm=1e-9, timeout_s=2.0)
    out, spy = go(tmp_path, fake_cell(), stability=crit)
    assert out.status == "failed" and "not stable within 2 s" in out.reason
    assert out.stability["stable"] is False
    assert spy.log[-1] == ("safe",) and out.recording_path is None


def test_link_loss_fails_the_sweep_safely_and_keeps_the_data(tmp_path):
    out, spy = go(tmp_path, fake_cell(), fail_after_reads=600)
    assert out.status == "failed" and "link lost" in out.reason
    assert spy.log[-1] == ("safe",)
    assert out.recording_path == tmp_path / "s.failed.mf4" and out.recording_path.exists()


def test_mismatched_sample_time_is_refused(tmp_path):
    sweep = DualRampSweep(p_min_pa=40e3, p_max_pa=150e3, t_ramp_s=5.0, speed_rpm=2000.0,
                          sample_time_s=0.02)
    with pytest.raises(ValueError, match="control period"):
        go(tmp_path, fake_cell(), sweep=sweep)


def test_progress_reported_in_phases(tmp_path):
    seen = []
    out, _ = go(tmp_path, fake_cell(),
                emit=lambda d: seen.append((d.fraction, d.phase)) if d.kind == "progress" else None)
    phases = [p for _, p in seen]
    assert phases[0] == "approach" and "sweep" in phases and phases[-1] == "write"
    fr = [f for f, p in seen if p == "sweep"]
    assert fr == sorted(fr) and 0.9 < max(fr) <= 1.0 and not any(math.isnan(f) for f in fr)


def test_tripping_sample_is_in_the_partial_recording(tmp_path):
    from sweeps.recording_io import read_recording

    limits = LimitConfig(p_boost_max_pa=Threshold(abort_sweep=1.2e5))
    out, spy = go(tmp_path, fake_cell(), limits=limits)
    df, md = read_recording(out.recording_path)
    assert df["p2_pa"].iloc[-1] > 1.2e5 and (df["p2_pa"].iloc[:-1] <= 1.2e5).all()
    assert md["trips"][-1]["value"] == pytest.approx(df["p2_pa"].iloc[-1])


def test_keyboard_interrupt_goes_safe_keeps_the_data_and_propagates(tmp_path):
    calls = {"n": 0}

    def should_abort():
        calls["n"] += 1
        if calls["n"] > 300:
            raise KeyboardInterrupt
        return None

    with pytest.raises(KeyboardInterrupt):
        go(tmp_path, fake_cell(), should_abort=should_abort)
    assert (tmp_path / "s.aborted.mf4").exists() and not (tmp_path / "s.mf4").exists()
    assert read_metadata(tmp_path / "s.aborted.mf4")["reason"].endswith("interrupted (KeyboardInterrupt)")


def test_cams_are_moved_and_checked_before_the_sweep(tmp_path):
    sweep = DualRampSweep(p_min_pa=40e3, p_max_pa=150e3, t_ramp_s=3.0, speed_rpm=2500.0, t_low_s=0.5,
                          t_high_s=0.5, p_ambient_pa=100e3, ivo_deg=30.0, evc_deg=-5.0)
    out, spy = go(tmp_path, fake_cell(), sweep=sweep)
    assert out.status == "recorded", out.reason
    assert out.stability["ivo_error_deg"] < 1.0 and out.stability["evc_error_deg"] < 1.0
    applies = [e[1] for e in spy.log if e[0] == "apply"]
    assert all(c.ivo_deg == 30.0 and c.evc_deg == -5.0 and c.speed_demand_rpm == 2500.0 for c in applies)


def test_checkpoints_leave_a_partial_file_during_the_sweep_only(tmp_path):
    seen = []

    def on_document(doc):
        if doc.kind == "progress" and doc.phase == "sweep" and doc.fraction > 0.5:
            seen.append((tmp_path / "s.mf4.part").exists())

    out, _ = go(tmp_path, fake_cell(), emit=on_document, checkpoint_s=0.0)
    assert out.status == "recorded" and any(seen)
    assert (tmp_path / "s.mf4").exists() and not (tmp_path / "s.mf4.part").exists()
    limits = LimitConfig(p_boost_max_pa=Threshold(abort_sweep=1.2e5))
    out, _ = go(tmp_path / "f", fake_cell(), limits=limits, checkpoint_s=0.0)
    assert out.status == "failed" and not (tmp_path / "f" / "s.mf4.part").exists()
