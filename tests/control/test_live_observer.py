"""The live eta_v (issue 15, item 1): the online observer beside the control loop.

The accuracy test runs one short sweep on the simulated engine and compares the live
curve (sent during the sweep) with the offline observer's single-ramp curves of the
same recording: wired to a wrong channel, or to the future, the live curve would not
agree.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from cellctl import live_observer
from cellctl.documents import LiveEtaV
from cellctl.live_observer import LiveObserver
from sweeps.schedule import DualRampSweep


@pytest.fixture(scope="module")
def engine():
    from simulator import load_engine

    return load_engine()


@pytest.fixture(scope="module")
def short_sweep_run(engine, tmp_path_factory):
    from adapters.sim import SimAdapter
    from cellctl.control.limits import LimitConfig
    from cellctl.sweep_range import default_p_max_pa
    from cellctl.sweep_runner import run_sweep

    limits = LimitConfig.for_engine(engine)
    speed = 3000.0
    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=0.95 * default_p_max_pa(engine, speed, limits), t_ramp_s=6.0,
                          speed_rpm=speed, t_low_s=2.0, t_high_s=2.0, smoothing=0.2,
                          dp_th_pa=engine.control.dp_th_default_pa, p_ambient_pa=engine.ambient.p_amb_pa)
    docs = []
    with SimAdapter(engine=engine, pace="max", speed_rpm=speed, p_im_pa=30e3, truth=True) as cell:
        out = run_sweep(cell, sweep, limits=limits, out_path=tmp_path_factory.mktemp("live") / "s.mf4",
                        metadata={"sweep_id": "s1", "attempt": 1}, engine=engine, emit=docs.append)
    assert out.status == "recorded", out.reason
    return sweep, out, docs


def _live_curve(docs, ramp):
    pts = [(p, e) for d in docs if isinstance(d, LiveEtaV) and d.ramp == ramp for p, e in zip(d.p_im_pa, d.eta_v)]
    p, e = map(np.array, zip(*pts))
    return p, e


def test_live_eta_v_agrees_with_the_offline_observer(short_sweep_run):
    from sweeps.analysis import analyze_sweep

    sweep, out, docs = short_sweep_run
    res = analyze_sweep(out.recording_path)
    grid = res.p_im_pa
    for ramp in ("up", "down"):
        p, e = _live_curve(docs, ramp)
        order = np.argsort(p)
        offline = res.curves["observer"][ramp]
        ok = np.isfinite(offline) & (grid >= p.min()) & (grid <= p.max())
        assert ok.sum() >= 8, ramp  # the live curve spans most of the sweep's range
        live_on_grid = np.interp(grid[ok], p[order], e[order])
        err_pct = 100 * (live_on_grid - offline[ok]) / offline[ok]
        # measured 1.5-1.7 % RMS on this sweep (0.3-0.6 % on the demo's 30 s ramps);
        # a wrong channel or a mixed-up ramp is off by tens of percent
        assert np.sqrt(np.mean(err_pct ** 2)) < 3.0, (ramp, err_pct)
        assert np.max(np.abs(err_pct)) < 8.0, (ramp, err_pct)


def test_live_documents_are_preliminary_in_order_and_few(short_sweep_run):
    sweep, out, docs = short_sweep_run
    kinds = [d.kind for d in docs]
    eta = [d for d in docs if isinstance(d, LiveEtaV)]
    assert eta and kinds.index("eta_v") > kinds.index("start") and kinds[-1] == "stop"
    assert all(d.preliminary and d.sweep_id == "s1" and d.attempt == 1 for d in eta)
    assert [d.n_total for d in eta] == sorted(d.n_total for d in eta)
    assert eta[-1].n_total == sum(len(d.p_im_pa) for d in eta)
    assert eta[0].ramp == "up"  # the up ramp's points come first (at pace max, in one or two documents)
    for ramp, sign in (("up", 1), ("down", -1)):
        p, _ = _live_curve(docs, ramp)
        assert len(p) <= live_observer.MAX_BINS
        assert np.all(sign * np.diff(p) > 0)  # each bin once, in the ramp's direction


def test_a_cell_without_geometry_runs_the_sweep_without_live_eta_v(tmp_path):
    from tests.control.test_sweep_runner_fake import fake_cell, go

    docs = []
    out, _ = go(tmp_path, fake_cell(), emit=docs.append)
    assert out.status == "recorded" and any(d.kind == "eta_v" for d in docs)
    cell = fake_cell()
    cell.metadata = lambda: {}  # a cell that tells no manifold volume (and no campaign engine file)
    docs = []
    out, _ = go(tmp_path / "bare", cell, emit=docs.append)
    assert out.status == "recorded" and not any(d.kind == "eta_v" for d in docs)
    assert docs[0].kind == "start" and docs[-1].kind == "stop"


def test_an_observer_that_falls_behind_drops_and_counts_never_blocks(monkeypatch):
    """The loop's hand-over never waits: with the observer thread stuck, chunks are dropped."""
    release = threading.Event()
    monkeypatch.setattr(live_observer, "MAX_QUEUED_CHUNKS", 3)
    monkeypatch.setattr(LiveObserver, "_observe", lambda self: release.wait(10))
    sweep = DualRampSweep(p_min_pa=40e3, p_max_pa=100e3, t_ramp_s=4.0, speed_rpm=2000.0, t_low_s=1.0,
                          t_high_s=1.0)
    meta = {"displacement_m3": 2e-3, "volumes_m3": [1e-3, 2e-3, 3e-3]}
    obs = LiveObserver(sweep, meta, 0.01, lambda d: None, "s1", 1).start()
    values = {"speed_rpm": 2000.0, "p_im_pa": 50e3}
    for k in range(live_observer.CHUNK_SAMPLES * 20):  # 20 chunks into a queue of 3, observer stuck
        obs.add(k * 0.01, values)
    assert obs.dropped_chunks >= 15
    release.set()
    obs.finish(timeout_s=5.0)
    assert obs._thread is not None and not obs._thread.is_alive()


def test_samples_go_to_the_ramp_of_their_time_and_each_bin_once(monkeypatch):
    """Binning and ramp split alone: a fake chain whose 'eta_v' is the sample's time."""
    import sweeps.online
    from sweeps.schedule import breakpoints, target_at

    dt = 0.01

    class TimeAsEtaV:  # the chain's interface, fed chunk by chunk
        def __init__(self, geometry, r_pa2, config=None):
            self.n_samples = 0

        def feed(self, raw):
            n = raw["p_im_pa"].size
            self.n_samples += n
            return raw["p_im_pa"], (self.n_samples - n + np.arange(n)) * dt

    monkeypatch.setattr(sweeps.online, "CausalObserver", TimeAsEtaV)
    sweep = DualRampSweep(p_min_pa=40e3, p_max_pa=100e3, t_ramp_s=4.0, speed_rpm=2000.0, t_low_s=2.0,
                          t_high_s=2.0)
    docs = []
    obs = LiveObserver(sweep, {"displacement_m3": 2e-3, "volumes_m3": [1e-3, 2e-3, 3e-3]}, dt, docs.append,
                       "s1", 1).start()
    bp = breakpoints(sweep)
    n = int(round(bp.t_sweep / dt)) + 1
    for k in range(n):
        obs.add(k * dt, {"speed_rpm": 2000.0, "p_im_pa": float(target_at(sweep, k * dt))})
    obs.finish()
    t_split = 0.5 * (bp.t3 + bp.t4)
    up = [(p, t) for d in docs if d.ramp == "up" for p, t in zip(d.p_im_pa, d.eta_v)]
    down = [(p, t) for d in docs if d.ramp == "down" for p, t in zip(d.p_im_pa, d.eta_v)]
    assert up and down and obs.error is None
    assert all(t <= t_split for _, t in up) and all(t > t_split for _, t in down)
    # the first and last second are left out: the p_min bin holds t = 1..2 s only (mean 1.5 s)
    assert min(t for _, t in up) > 1.2 and max(t for _, t in down) < bp.t_sweep - 1.2
    for pts, sign in ((up, 1), (down, -1)):
        p = np.array([x for x, _ in pts])
        assert np.all(sign * np.diff(p) > 0)  # each bin once, in the ramp's order
        assert p.min() < 45e3 and p.max() > 95e3  # the whole range


def test_the_live_curve_is_kept_in_the_recording_and_drawn_by_the_report(short_sweep_run, tmp_path,
                                                                         monkeypatch):
    from cellctl.recorder import read_metadata
    from cellctl.report import figures
    from sweeps.analysis import analyze_sweep

    sweep, out, docs = short_sweep_run
    live = read_metadata(out.recording_path)["live_eta_v"]
    assert live["preliminary"] is True
    for ramp in ("up", "down"):
        p, e = _live_curve(docs, ramp)
        assert live[ramp]["p_im_pa"] == list(p) and live[ramp]["eta_v"] == list(e)
    drawn = {}
    monkeypatch.setattr(figures, "_save", lambda fig, path: drawn.setdefault("fig", fig) and path)
    figures.fig_hysteresis(analyze_sweep(out.recording_path), tmp_path / "h.png")
    labels = [line.get_label() for ax in drawn["fig"].axes for line in ax.get_lines()]
    assert "live up (online, preliminary)" in labels and "live down (online, preliminary)" in labels


def test_the_start_documents_reference_is_the_simulators_steady_state(engine):
    """SweepStart.reference: the simulated engine's curve, also for a sweep that names no cams."""
    from cellctl.sim_reference import reference_curve

    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=150e3, t_ramp_s=30.0, speed_rpm=3000.0)
    assert sweep.ivo_deg is None
    ref = reference_curve(engine, "cell", sweep)
    assert ref is not None and ref["p_im_pa"][0] == 30e3 and ref["p_im_pa"][-1] == 150e3
    eta = [e for e in ref["eta_v"] if e is not None]
    assert len(eta) > 30 and 0.5 < min(eta) and max(eta) < 1.3


def test_cellctl_analyze_prints_how_far_the_live_curve_was_from_the_result(short_sweep_run, capsys,
                                                                           monkeypatch):
    from cellctl.cli import main
    from sweeps.analysis import analyze_sweep
    from sweeps.online import agreement_with_offline

    sweep, out, docs = short_sweep_run
    res = analyze_sweep(out.recording_path)
    figures = agreement_with_offline(res.metadata["live_eta_v"], res.p_im_pa, res.curves["observer"])
    assert set(figures) == {"up", "down"} and all(rms < 3.0 for rms, _ in figures.values())
    monkeypatch.setenv("COLUMNS", "160")
    try:
        code = main(["analyze", str(out.recording_path)])
    except SystemExit as exc:
        code = exc.code
    text = capsys.readouterr().out
    assert code in (0, None)
    for ramp, (rms, worst) in figures.items():
        assert f"live eta_v {ramp} vs observer {ramp}" in text and f"{rms:.2f} / {worst:.2f}" in text


def test_no_live_point_follows_the_stop_document():
    """An observer that did not finish in time cannot send after the attempt's stop."""
    from cellctl.attempt_documents import AttemptDocuments
    from cellctl.sweep_runner import SweepOutcome

    docs = []
    att = AttemptDocuments(docs.append, "s1", 1, 0.01)
    att._emit_live(LiveEtaV("s1", 1, "up", [50e3], [0.8], 1))
    att.stop(SweepOutcome(status="aborted", reason="operator"))
    att._emit_live(LiveEtaV("s1", 1, "down", [60e3], [0.8], 2))  # late, from the observer's thread
    assert [d.kind for d in docs] == ["eta_v", "stop"]


def test_live_observer_work_per_new_sample_does_not_grow_with_the_sweep(monkeypatch):
    """Security review F4 (/work/notes/attack.md): every run (each 0.1 s) re-ran the chain over
    ALL samples so far, so a 600 s sweep at 100 Hz made one run 25-75 ms and stalled the
    control loop's thread by up to 36 ms. The chain goes on from its states instead: each
    sample passes the low pass once per channel, however many runs the sweep has."""
    import sweeps.filters
    from sweeps.online import ONLINE_CHANNELS
    from sweeps.schedule import target_at

    filtered = []
    lowpass = sweeps.filters.first_order_lowpass

    def counting_lowpass(y, a, *state):
        filtered.append(len(y))
        return lowpass(y, a, *state)

    monkeypatch.setattr(sweeps.filters, "first_order_lowpass", counting_lowpass)
    dt = 0.01
    sweep = DualRampSweep(p_min_pa=40e3, p_max_pa=100e3, t_ramp_s=80.0, speed_rpm=2000.0, t_low_s=2.0,
                          t_high_s=2.0)
    docs = []
    obs = LiveObserver(sweep, {"displacement_m3": 2e-3, "volumes_m3": [1e-3, 2e-3, 3e-3]}, dt, docs.append,
                       "s1", 1)
    obs._cols = len(ONLINE_CHANNELS) + 1
    obs._reset()
    n = 16400  # the whole 164 s sweep at 100 Hz
    rng = np.random.default_rng(0)
    for k0 in range(0, n, 100):  # a run every 100 samples (each 0.1 s would be every 10)
        rows = []
        for k in range(k0, k0 + 100):
            p = float(target_at(sweep, k * dt)) + rng.normal(0, 100)
            rows.append((k * dt, 2000.0, 0.03 * p / 1e5, 99e3, 300.0, 98e3, 300.0, p, 300.0, float("nan")))
        obs._append(rows)
        obs._observe()
    obs._flush(final=True)
    assert obs.error is None and obs.runs > 100
    passes_per_sample_and_channel = sum(filtered) / (n * len(ONLINE_CHANNELS))
    assert passes_per_sample_and_channel <= 1.0, f"{passes_per_sample_and_channel:.1f} low-pass passes per sample"
    eta = [e for d in docs for e in d.eta_v]
    assert len(eta) > 50 and np.all(np.isfinite(eta))  # and the curve is still there
