"""Peers learn no absolute path of the state directory (security review, "Informational").

Status, events, the sweep documents and the data queryables answer anyone who reaches the
cell's port: what they say about files is relative to the state directory. The journal and
the local documents keep absolute paths (the report, the worker on this machine use them).
"""

from __future__ import annotations

import json
import threading
from types import SimpleNamespace

from cellctl.documents import DocumentBus, SweepStart, SweepStop


def test_paths_relative_to_the_state_directory(tmp_path):
    from cellctl.peer_paths import peer_path, relative_to_state

    sd = tmp_path / "state"
    assert peer_path(sd / "recordings" / "s1.a1.mf4", sd) == "recordings/s1.a1.mf4"
    assert peer_path("/elsewhere/s1.a1.mf4", sd) == "s1.a1.mf4"  # outside: the file name only
    assert peer_path(None, sd) is None
    doc = {"message": f"campaign report: {sd}/report/index.html", "data": {"path": str(sd / "report"),
           "other": f"{sd}2/x", "n": 1, "list": [str(sd)]}}
    assert relative_to_state(doc, sd) == {"message": "campaign report: report/index.html",
                                          "data": {"path": "report", "other": f"{sd}2/x", "n": 1, "list": ["."]}}


class _Session:
    """Records puts and the one queryable (the publisher's zenoh side)."""

    def __init__(self):
        self.puts = []
        self.got = threading.Event()
        self.queryable = None

    def put(self, key, payload, attachment=None):
        self.puts.append((key, json.loads(payload)))
        if key.endswith("/stop"):
            self.got.set()

    def declare_queryable(self, key, handler):
        self.queryable = handler
        return SimpleNamespace(undeclare=lambda: None)


class _Query:
    def __init__(self):
        self.replies = []
        self.attachment = None
        self.parameters = None

    def reply(self, key, payload, attachment=None):
        self.replies.append(json.loads(payload))


def test_sweep_stop_and_current_carry_no_absolute_recording_path(tmp_path):
    from cellctl.auth import CellIdentity
    from cellctl.sweep_publisher import SweepPublisher

    sd = tmp_path / "state"
    rec = sd / "recordings" / "s7.a1.mf4"
    session, bus = _Session(), DocumentBus()
    pub = SweepPublisher(session, "c1", CellIdentity.generate(), bus, min_interval_s=0.05, state_dir=sd).start()
    try:
        bus.emit(SweepStart("s7", 1, 2000.0, 10.0, 10.0, 4.0, 45e3, 110e3, 20.0, "t"))
        stop = SweepStop("recorded", None, str(rec), False, "s7", 1, {})
        bus.emit(stop)
        assert session.got.wait(5)
        q = _Query()
        session.queryable(q)
    finally:
        pub.stop()
    sent = json.dumps(session.puts) + json.dumps(q.replies)
    assert str(tmp_path) not in sent, sent
    assert [d["recording_path"] for k, d in session.puts if k.endswith("/stop")] == ["recordings/s7.a1.mf4"]
    assert q.replies[0]["stop"]["recording_path"] == "recordings/s7.a1.mf4"
    assert stop.recording_path == str(rec)  # the local document keeps the absolute path


def test_a_daemon_event_goes_to_peers_with_relative_paths(tmp_path):
    """Daemon.publish: the journal, the log and the local progress keep the absolute path,
    the zenoh event says it relative to the state directory."""
    from cellctl.daemon import Daemon

    sd = tmp_path / "state"
    published, local = [], []
    fake = SimpleNamespace(journal=None, _lock=threading.Lock(), _changes=0, state_dir=sd,
                           status=SimpleNamespace(publish_event=lambda *a: published.append(a)),
                           on_update=lambda *a: local.append(a))
    Daemon.publish(fake, "report", f"campaign report: {sd / 'report' / 'index.html'}",
                   {"path": str(sd / "report" / "index.html")})
    assert published == [("report", "campaign report: report/index.html", {"path": "report/index.html"})]
    assert local[0][2] == {"path": str(sd / "report" / "index.html")}


def test_events_recent_carries_no_absolute_path(tmp_path):
    """The journal's events (sweep_recorded's recording_path, the report event) as the
    events/recent queryable answers them."""
    from cellctl.journal import Journal
    from cellctl.status_data import StatusData

    sd = tmp_path / "state"
    j = Journal.open(sd)
    try:
        j.add_event("sweep_recorded", "s1: recorded", "s1",
                    {"recording_path": str(sd / "recordings" / "s1.a1.mf4")})
        j.add_event("report", f"campaign report: {sd / 'report' / 'index.html'}", None,
                    {"path": str(sd / "report" / "index.html")})
    finally:
        j.close()
    data = StatusData(server=None, state_dir=sd)
    try:
        body = data.events_bytes().decode()
    finally:
        data.close()
    assert str(tmp_path) not in body, body
    events = json.loads(body)["events"]
    assert events[-2]["data"]["recording_path"] == "recordings/s1.a1.mf4"
    assert events[-1]["message"] == "campaign report: report/index.html"
