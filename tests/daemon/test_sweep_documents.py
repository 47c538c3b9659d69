"""The sweep documents (issue 15): one producer, a bus, subscribers, and the zenoh keys.

The runner is driven on the adapters' fake simulator (fast); the zenoh tests put
documents through a real SweepPublisher on loopback and read them back as a client
does, checking every signature.
"""

from __future__ import annotations

import json
import socket
import threading
import time

import pytest

from adapters.zenoh_session import open_session
from cellctl.auth import CellIdentity, CellVerifier
from cellctl.control.limits import LimitConfig, Threshold
from cellctl.documents import (PHASES, TRACE_COLUMNS, DocumentBus, LiveEtaV, SweepProgress, SweepStart,
                               SweepStop, SweepView, document_from_dict)
from cellctl.executor import Executor
from cellctl.journal import Journal
from cellctl.status import CellClient
from cellctl.sweep_publisher import SweepPublisher
from tests.control.test_sweep_runner_fake import fake_cell, go
from tests.daemon.fakes import FakeCell


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    raise AssertionError("condition not reached within timeout")


# -- the producer and the bus -----------------------------------------------------------------
def _check_attempt_order(docs, status):
    kinds = [d.kind for d in docs]
    assert kinds[0] == "start" and kinds[-1] == "stop", kinds
    assert kinds.count("start") == 1 and kinds.count("stop") == 1
    assert set(kinds[1:-1]) <= {"progress", "eta_v"}
    stop = docs[-1]
    assert stop.status == status and stop.sweep_id == "t1"
    progress = [d for d in docs if isinstance(d, SweepProgress)]
    ranks = [PHASES.index(p.phase) for p in progress]
    assert ranks == sorted(ranks), [p.phase for p in progress]  # phases never go back
    fractions = [p.fraction for p in progress]
    assert fractions == sorted(fractions) and all(0.0 <= f <= 1.0 for f in fractions)
    t = [x for p in progress for x in p.trace["t_s"]]
    assert t == sorted(t) and len(t) > 10
    for p in progress:
        assert len({len(p.trace[c]) for c in TRACE_COLUMNS}) == 1  # columns of equal length
    return progress


def test_a_recorded_attempt_emits_start_progress_stop_in_order(tmp_path):
    docs = []
    out, _ = go(tmp_path, fake_cell(), emit=docs.append)
    assert out.status == "recorded", out.reason
    progress = _check_attempt_order(docs, "recorded")
    assert [p.phase for p in progress][0] == "approach" and progress[-1].phase == "write"
    assert docs[-1] is out.document and docs[-1].recording_path == str(tmp_path / "s.mf4")
    assert docs[0].p_min_pa == 40e3 and docs[0].p_max_pa == 150e3 and docs[0].reference is None
    assert {"rms_error_pct"} <= set(docs[-1].tracking)
    # the trace is the recording, decimated: its p_im follows the measured channel
    sweep_rows = [(t, p) for d in progress if d.phase != "approach"
                  for t, p in zip(d.trace["t_s"], d.trace["p_im_target_pa"])]
    assert max(p for _, p in sweep_rows) == pytest.approx(150e3, rel=0.01)


def test_an_aborted_attempt_ends_with_its_stop_document(tmp_path):
    calls = {"n": 0}

    def should_abort():
        calls["n"] += 1
        return "paused by operator (test)" if calls["n"] > 400 else None

    docs = []
    out, _ = go(tmp_path, fake_cell(), emit=docs.append, should_abort=should_abort)
    assert out.status == "aborted"
    _check_attempt_order(docs, "aborted")
    assert docs[-1].reason == "paused by operator (test)"
    assert docs[-1].recording_path.endswith("s.aborted.mf4")


def test_a_failed_attempt_ends_with_its_stop_document(tmp_path):
    docs = []
    out, _ = go(tmp_path, fake_cell(), emit=docs.append,
                limits=LimitConfig(p_boost_max_pa=Threshold(abort_sweep=1.2e5)))
    assert out.status == "failed"
    _check_attempt_order(docs, "failed")
    assert docs[-1].reason.startswith("limit trip")


def test_a_raising_subscriber_does_not_stop_the_sweep(tmp_path):
    bus = DocumentBus()
    seen = []

    def broken_display(doc):
        raise RuntimeError("display bug")

    bus.subscribe(broken_display)
    bus.subscribe(seen.append)
    out, _ = go(tmp_path, fake_cell(), emit=bus)
    assert out.status == "recorded", out.reason
    assert seen[0].kind == "start" and seen[-1].kind == "stop"
    assert sum(bus.errors.values()) == len(seen)  # every document reached both; each raise counted
    # a bare callable that raises is put behind a bus of its own
    out, _ = go(tmp_path / "bare", fake_cell(), emit=broken_display)
    assert out.status == "recorded", out.reason


def test_unsubscribe_stops_delivery():
    bus, seen = DocumentBus(), []
    off = bus.subscribe(seen.append)
    bus.emit(SweepStop("failed"))
    off()
    bus.emit(SweepStop("failed"))
    assert len(seen) == 1


def test_documents_round_trip_through_json():
    docs = [SweepStart("s1", 2, 2000.0, 10.0, -5.0, 4.0, 45e3, 110e3, 20.0, "2026-01-01T00:00:00+00:00",
                       {"p_im_pa": [45e3, 50e3], "eta_v": [0.8, None]}),
            SweepProgress("s1", 2, "sweep", 0.5, 7.0, {c: [1.0] for c in TRACE_COLUMNS}),
            LiveEtaV("s1", 2, "up", [50e3], [0.81], 1),
            SweepStop("recorded", None, "/x.mf4", False, "s1", 2, {"rms_error_pct": 1.0})]
    for d in docs:
        wire = json.loads(json.dumps(d.to_dict()))
        assert wire["kind"] == d.kind and wire["sweep_id"] == "s1" and wire["attempt"] == 2
        assert document_from_dict({**wire, "seq": 3}) == d
    assert docs[2].to_dict()["preliminary"] is True
    with pytest.raises(ValueError):
        document_from_dict({"kind": "nonsense"})


def test_the_executor_ends_every_attempt_with_a_stop_document(tmp_path):
    """A run_attempt that raises or never emits (a set-up failure) still closes the attempt."""
    j = Journal.open(tmp_path)
    j.init_campaign(name="c", cell_id="x", campaign_path="c", campaign_sha256="h", campaign_toml="",
                    engine_name=None, engine_sha256=None, software_version="0",
                    sweeps=[{"sweep_id": f"s{i}", "seq": i, "est_duration_s": 1.0,
                             "definition": {"speed_rpm": 1000.0, "ivo_deg": 0.0, "evc_deg": 0.0}}
                            for i in range(2)])
    cell = FakeCell(sweep_s=0.02)

    def run_attempt(task, should_abort, emit):
        if task.sweep_id == "s0":
            raise RuntimeError("cell on fire")
        return cell.run_attempt(task, should_abort, emit)

    bus, seen = DocumentBus(), []
    bus.subscribe(seen.append)
    ex = Executor(j, run_attempt, bus=bus, recording_path_for=lambda sid, a: str(tmp_path / f"{sid}.mf4"))
    assert ex.run() == "completed"
    stops = [d for d in seen if isinstance(d, SweepStop)]
    assert [(s.sweep_id, s.status) for s in stops] == [("s0", "failed"), ("s1", "recorded")]
    assert "cell on fire" in stops[0].reason and stops[1].attempt == 1
    assert j.sweep("s0").status == "failed" and j.sweep("s1").status == "recorded"


def test_the_late_joiner_view_keeps_the_whole_trace_evenly_decimated():
    view = SweepView(max_rows=100)
    view.add(SweepStart("s1", 1, 2000.0, 0.0, 0.0, 4.0, 45e3, 110e3, 20.0, "t"))
    for k in range(50):
        view.add(SweepProgress("s1", 1, "sweep", k / 50, k * 0.5,
                               {c: [float(10 * k + i) for i in range(10)] for c in TRACE_COLUMNS}))
    view.add(LiveEtaV("s1", 1, "up", [50e3, 60e3], [0.8, 0.82], 2))
    d = view.to_dict()
    t = d["trace"]["t_s"]
    assert 50 <= len(t) <= 100 and t[0] == 0.0 and t[-1] >= 480
    steps = {b - a for a, b in zip(t, t[1:])}
    assert len(steps) == 1  # even decimation, no gap
    assert d["eta_v"]["up"]["eta_v"] == [0.8, 0.82] and d["eta_v"]["down"]["eta_v"] == []
    view.add(SweepStart("s1", 2, 2000.0, 0.0, 0.0, 4.0, 45e3, 110e3, 20.0, "t"))
    assert view.to_dict()["trace"]["t_s"] == [] and view.to_dict()["start"]["attempt"] == 2


# -- over zenoh ------------------------------------------------------------------------------------
@pytest.fixture
def cell_network():
    port = _free_port()
    cell = open_session(listen=[f"tcp/127.0.0.1:{port}"])
    client = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    yield port, cell, client
    client.close()
    cell.close()


def _attempt(bus, n_progress=40, attempt=1):
    bus.emit(SweepStart("s7", attempt, 2000.0, 10.0, 10.0, 4.0, 45e3, 110e3, 20.0, "t",
                        {"p_im_pa": [45e3, 110e3], "eta_v": [0.8, float("nan")]}))
    for k in range(n_progress):
        bus.emit(SweepProgress("s7", attempt, "sweep", k / n_progress, float(k),
                               {c: [float(k)] for c in TRACE_COLUMNS}))
        bus.emit(LiveEtaV("s7", attempt, "up" if k < n_progress // 2 else "down", [45e3 + k], [0.8], k + 1))
    bus.emit(SweepStop("recorded", None, "/r.mf4", False, "s7", attempt, {"rms_error_pct": float("nan")}))


def test_sweep_keys_are_signed_batched_and_answer_a_late_joiner(cell_network):
    port, cell, session = cell_network
    ident, bus = CellIdentity.generate(), DocumentBus()
    pub = SweepPublisher(cell, "c1", ident, bus, min_interval_s=0.25).start()
    client = CellClient(session, "c1", timeout_s=3.0, cell_key=ident.public_b64)
    got, raw = [], []
    sub = client.subscribe("sweep/*", got.append)
    verifier = CellVerifier(ident.public_b64)
    raw_sub = session.declare_subscriber("cell/c1/sweep/**", lambda s: raw.append(
        (str(s.key_expr), verifier.check(s.key_expr, s.payload, s.attachment))))
    time.sleep(0.5)  # the subscriptions reach the cell
    try:
        _attempt(bus)
        wait_for(lambda: got and got[-1]["kind"] == "stop")
        kinds = [g["kind"] for g in got]
        assert kinds[0] == "start" and kinds[-1] == "stop"
        assert [g["seq"] for g in got] == list(range(len(got)))  # per attempt, from 0, no gap
        # 40 progress documents within a few ms: batched into a few puts, the trace whole
        assert 1 <= kinds.count("progress") <= 4
        assert [x for g in got if g["kind"] == "progress" for x in g["trace"]["t_s"]] == \
            [float(k) for k in range(40)]
        up = [x for g in got if g["kind"] == "eta_v" and g["ramp"] == "up" for x in g["p_im_pa"]]
        assert up == [45e3 + k for k in range(20)] and all(g["preliminary"] for g in got if g["kind"] == "eta_v")
        assert got[0]["reference"]["eta_v"] == [0.8, None]  # strict JSON: NaN is null
        wait_for(lambda: len(raw) == len(got))
        assert all(why is None for _, why in raw), raw  # every put verifies with the cell's key
        assert {k for k, _ in raw} == {f"cell/c1/sweep/{k}" for k in ("start", "progress", "eta_v", "stop")}

        cur = client.sweep_current()  # signed reply to this query's nonce (CellClient checks)
        assert cur["start"]["sweep_id"] == "s7" and cur["stop"]["status"] == "recorded"
        assert cur["trace"]["t_s"] == [float(k) for k in range(40)]
        assert cur["eta_v"]["down"]["p_im_pa"] == [45e3 + k for k in range(20, 40)]
        assert cur["progress"]["fraction"] == pytest.approx(39 / 40)

        # a forged document on the cell's key is dropped by the client
        n = len(got)
        session.put("cell/c1/sweep/progress", json.dumps({"kind": "progress", "seq": 0}).encode())
        wait_for(lambda: client.dropped >= 1)
        assert len(got) == n

        _attempt(bus, n_progress=2, attempt=2)  # a new attempt counts from 0 again
        wait_for(lambda: got[-1]["kind"] == "stop" and got[-1]["attempt"] == 2)
        assert [g["seq"] for g in got[n:]] == list(range(len(got) - n))
    finally:
        sub.undeclare()
        raw_sub.undeclare()
        pub.stop()


def test_progress_is_put_at_most_every_interval_of_wall_time(cell_network):
    port, cell, session = cell_network
    ident, bus = CellIdentity.generate(), DocumentBus()
    pub = SweepPublisher(cell, "c2", ident, bus, min_interval_s=0.25)
    sent = []  # (kind, wall time) of every put, as the publisher makes it
    real_put = pub._put
    pub._put = lambda kind, body: (sent.append((kind, time.monotonic())), real_put(kind, body))
    pub.start()
    try:
        bus.emit(SweepStart("s1", 1, 2000.0, 0.0, 0.0, 4.0, 45e3, 110e3, 20.0, "t"))
        end = time.monotonic() + 1.5
        k = 0
        while time.monotonic() < end:  # a fast simulated sweep: hundreds of documents a second
            bus.emit(SweepProgress("s1", 1, "sweep", 0.0, k * 0.5, {c: [float(k)] for c in TRACE_COLUMNS}))
            k += 1
            time.sleep(0.002)
        bus.emit(SweepStop("recorded", sweep_id="s1", attempt=1))
        wait_for(lambda: sent and sent[-1][0] == "stop")
        times = [t for kind, t in sent if kind == "progress"]
        assert k > 100 and 2 <= len(times) <= 9, (k, len(times))
        gaps = [b - a for a, b in zip(times[:-1], times[1:-1])]  # the last one is flushed by the stop
        assert all(g >= 0.24 for g in gaps), gaps
    finally:
        pub.stop()


def test_the_real_daemon_publishes_a_sweep_with_its_live_eta_v_and_reference(tmp_path):
    """End to end on the simulated cell: documents over zenoh, signed, in order, eta_v included."""
    from cellctl.campaign import load_campaign
    from cellctl.daemon import Daemon

    port = _free_port()
    f = tmp_path / "camp.toml"
    f.write_text(f'''name = "docs"
cell_id = "docs{port}"
state_dir = "state"
[sweeps]
speeds_rpm = [3000]
cam_points = [[10, 10]]
p_min_pa = 45000
p_max_pa = 110000
ramp_s = 4.0
t_low_s = 2
t_high_s = 2
[operator]
endpoints = ["tcp/127.0.0.1:{port}"]
status_period_s = 0.5
''')
    camp = load_campaign(f)
    d = Daemon(camp, pace="x4")
    d.prepare()
    t = threading.Thread(target=d.run, daemon=True)
    t.start()
    wait_for(lambda: d.status is not None, 30)
    session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    try:
        client = CellClient(session, camp.cell_id, timeout_s=3.0, cell_key=d.identity.public_b64)
        got, mid = [], []
        sub = client.subscribe("sweep/*", got.append)
        wait_for(lambda: any(g["kind"] == "eta_v" for g in got) or any(g["kind"] == "stop" for g in got), 60)
        mid.append(client.sweep_current())  # a page opened mid-sweep
        wait_for(lambda: got and got[-1]["kind"] == "stop", 60)
        t.join(120)
        sub.undeclare()
    finally:
        session.close()
    assert not t.is_alive()
    kinds = [g["kind"] for g in got]
    assert kinds[0] == "start" and kinds[-1] == "stop" and "eta_v" in kinds and "progress" in kinds
    assert [g["seq"] for g in got] == list(range(len(got)))
    ref = got[0]["reference"]  # a simulated cell: its steady state rides along
    assert ref is not None and len(ref["p_im_pa"]) == len(ref["eta_v"]) > 10
    eta = [e for g in got if g["kind"] == "eta_v" for e in g["eta_v"]]
    assert 0.3 < min(eta) and max(eta) < 1.5 and all(g["preliminary"] for g in got if g["kind"] == "eta_v")
    assert got[-1]["status"] == "recorded" and client.dropped == 0
    assert mid[0] is not None and mid[0]["start"]["sweep_id"] == got[0]["sweep_id"]
    assert len(mid[0]["trace"]["t_s"]) > 0
