"""Asymmetric sweeps (t_ramp_down_s != t_ramp_s) in the accounting and the quality gate
(issue 12 item 17)."""

import pytest

from cellctl.campaign import QualitySection
from cellctl.journal import Journal
from cellctl.quality_gate import maybe_requeue
from sweeps.accounting import compare_test_time, dual_ramp_sweep_time_s
from sweeps.schedule import DualRampSweep, breakpoints


def test_compare_test_time_counts_the_down_ramp():
    asym = {r.reference: r for r in compare_test_time(10, 10, 30, t_ramp_down_s=90)}
    sym = {r.reference: r for r in compare_test_time(10, 10, 30)}
    for ref in ("steady_state", "dual_slow_ramp", "single_slow_ramp"):
        assert asym[ref].t_sweep_s == 2 * 10 + 10 + 30 + 90  # (9.3) with its own down-ramp
        assert sym[ref].t_sweep_s == 2 * 10 + 10 + 30 + 30
        assert asym[ref].saving_s == pytest.approx(sym[ref].saving_s - 60)
    # the same duration the schedule itself runs for
    sweep = DualRampSweep(p_min_pa=3e4, p_max_pa=2e5, t_ramp_s=30, t_ramp_down_s=90, speed_rpm=2000,
                          t_low_s=10, t_high_s=10)
    assert asym["steady_state"].t_sweep_s == pytest.approx(breakpoints(sweep).t_sweep)
    assert dual_ramp_sweep_time_s(10, 10, 30, 90) == 150


def _journal_with(tmp_path, definition, est_s):
    j = Journal.open(tmp_path)
    j.init_campaign(name="c", cell_id="x", campaign_path="c.toml", campaign_sha256="h", campaign_toml="",
                    engine_name="e", engine_sha256=None, software_version="0",
                    sweeps=[{"sweep_id": "s0", "seq": 0, "est_duration_s": est_s, "definition": definition}])
    return j


@pytest.mark.parametrize("down_s", [60.0, 15.0])
def test_quality_gate_rerun_of_an_asymmetric_sweep_stretches_both_ramps(tmp_path, down_s):
    d = {"speed_rpm": 2000.0, "ivo_deg": 10.0, "evc_deg": 10.0, "p_min_pa": 3e4, "p_max_pa": 2e5,
         "t_ramp_s": 30.0, "t_ramp_down_s": down_s, "t_low_s": 5.0, "t_high_s": 5.0}
    est = 2 * 5.0 + 5.0 + 30.0 + down_s
    j = _journal_with(tmp_path, d, est)
    q = QualitySection(max_hysteresis_rms_pct=1.0, rerun_budget=1, ramp_factor=2.0)
    rid = maybe_requeue(j, j.sweep("s0"), False, "hysteresis 3 % > 1 %", q)
    assert rid == "s0_q1"
    rerun = j.sweep(rid)
    assert rerun.definition["t_ramp_s"] == 60.0
    assert rerun.definition["t_ramp_down_s"] == 2 * down_s  # not its old down-ramp
    # the estimate grows by both ramps' growth: the new schedule's own duration
    assert rerun.est_duration_s == pytest.approx(2 * 5.0 + 5.0 + 60.0 + 2 * down_s)
    j.close()


def test_quality_gate_rerun_of_a_symmetric_sweep_stays_symmetric(tmp_path):
    d = {"speed_rpm": 2000.0, "ivo_deg": 10.0, "evc_deg": 10.0, "t_ramp_s": 30.0, "t_low_s": 5.0,
         "t_high_s": 5.0}
    j = _journal_with(tmp_path, d, 15.0 + 60.0)
    rid = maybe_requeue(j, j.sweep("s0"), False, "miss", QualitySection(rerun_budget=1))
    rerun = j.sweep(rid)
    assert rerun.definition["t_ramp_s"] == 60.0 and rerun.definition.get("t_ramp_down_s") is None
    assert rerun.est_duration_s == pytest.approx(15.0 + 120.0)
    j.close()
