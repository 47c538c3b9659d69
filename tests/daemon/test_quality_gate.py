"""Quality gate: a sweep whose analysis misses the criterion is re-run with a longer ramp.

Runs the daemon on the fake cell with a fake analysis whose hysteresis shrinks with
the ramp time (injected: these tests are about the re-queue logic and its budget).
"""


from cellctl.campaign import QualitySection
from cellctl.daemon import Daemon
from cellctl.quality_gate import verdict
from tests.daemon.fakes import FakeCell, fake_analyze, fake_campaign


def slow_ramps_are_better(request: dict) -> dict:
    res = fake_analyze(request)
    res["quality"]["hysteresis_rms_pct"] = 6.0 / request["definition"]["t_ramp_s"]  # 3 s -> 2 %
    return res


def test_verdict():
    q = QualitySection(max_hysteresis_rms_pct=1.0, min_dra_coverage=0.8)
    assert verdict({"hysteresis_rms_pct": 0.5, "dra_coverage_fraction": 0.9}, q) == (True, None)
    ok, why = verdict({"hysteresis_rms_pct": 2.0, "dra_coverage_fraction": 0.5}, q)
    assert not ok and why == "up/down hysteresis 2.00 % RMS > 1 %; DRA coverage 50% < 80%"
    assert verdict({}, QualitySection()) == (None, None)


def test_failing_sweep_rerun_with_longer_ramp_within_budget(tmp_path, free_port):
    extra = "[quality]\nmax_hysteresis_rms_pct = 1.0\nrerun_budget = 1\nramp_factor = 2.0\n"
    camp = fake_campaign(tmp_path / "st", free_port, speeds=(2000, 3000), extra=extra)
    cell = FakeCell(sweep_s=0.05)
    d = Daemon(camp, run_attempt=cell.run_attempt, probe=cell.probe, analyze=slow_ramps_are_better)
    d.prepare()
    assert d.run() == "completed"
    j = d.journal
    rows = {s.sweep_id: s for s in j.sweeps()}
    # the first sweep missed (2 % > 1 %) and was re-run right after itself with a 6 s ramp
    assert list(rows) == ["n2000_ivo10_evc10", "n2000_ivo10_evc10_q1", "n3000_ivo10_evc10"]
    parent, rerun = rows["n2000_ivo10_evc10"], rows["n2000_ivo10_evc10_q1"]
    assert parent.quality_ok is False and parent.superseded_by == rerun.sweep_id
    assert rerun.t_ramp_s == 6.0 and rerun.quality_ok is True and rerun.parent_id == parent.sweep_id
    # analysis is asynchronous: the next sweep may already run when the verdict comes; the
    # re-run is then the next one to start (it sorts right behind its parent)
    ran = [sid for sid, _ in cell.attempts]
    assert sorted(ran) == sorted(rows) and ran.index(rerun.sweep_id) > ran.index(parent.sweep_id)
    # the budget (1) was used up: the second miss is kept, flagged, and not re-run
    last = rows["n3000_ivo10_evc10"]
    assert last.quality_ok is False and last.superseded_by is None
    assert any("budget (1) used up" in e.message for e in j.events(kind="quality_gate"))
    # the map takes every analysed sweep that is not superseded
    in_map = [s.sweep_id for s in j.sweeps() if s.status == "analysed" and s.superseded_by is None]
    assert in_map == ["n2000_ivo10_evc10_q1", "n3000_ivo10_evc10"]
