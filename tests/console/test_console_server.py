"""The console without a browser: its event stream, command endpoint, CSRF and bind checks,
and the daemon's map / results / figure queryables it reads."""

from __future__ import annotations

import http.client
import json
import subprocess
import sys
import time
from urllib.parse import urlparse

import pytest

from tests.console.conftest import CREDENTIAL, ROOT, sweep_documents, wait_for


# -- the daemon side: map, results, figure -----------------------------------------------
@pytest.fixture(scope="module")
def cell_client(fake_cell):
    from adapters.zenoh_session import open_session
    from cellctl.status import CellClient

    session = open_session(connect=[fake_cell.endpoint])
    client = CellClient(session, fake_cell.cell_id, timeout_s=5.0, cell_key=fake_cell.identity.public_b64)
    wait_for(lambda: client.status() is not None, 10, "the fake cell answering")
    yield client
    session.close()


def test_map_is_signed_and_names_where_each_number_came_from(cell_client, finished_state):
    from cellctl.journal import Journal

    ok, doc = cell_client._get(cell_client.key("map"))  # verified with the pinned key, or refused
    assert ok, doc
    analysed = {s.sweep_id: s.speed_rpm for s in Journal.open(finished_state, readonly=True).sweeps()}
    assert doc["speeds_rpm"] == sorted(analysed.values())
    assert doc["p_im_kpa"][0] >= 45 and doc["p_im_kpa"][-1] <= 110
    assert doc["cells"], "a finished campaign has a map"
    for c in doc["cells"]:
        assert c["sweep_id"] in analysed and analysed[c["sweep_id"]] == c["speed_rpm"]
        assert c["source"].startswith(f"{c['sweep_id']} observer DRA")
        assert 0.3 < c["eta_v"] < 1.3
    assert {c["speed_rpm"] for c in doc["cells"]} == set(analysed.values())


def test_results_are_signed_with_verdicts_and_figures(cell_client, finished_state):
    ok, doc = cell_client._get(cell_client.key("results"))
    assert ok, doc
    rows = doc["results"]
    assert len(rows) == 3 and all(r["status"] == "analysed" and r["figure"] for r in rows)
    assert all(r["rmse_pct"] is not None and r["verdict"] in ("good", "bad", "unrated") for r in rows)
    ok, png = cell_client.get_bytes(cell_client.key("results", rows[0]["sweep_id"], "figure"))
    assert ok and png.startswith(b"\x89PNG")
    ok, err = cell_client.get_bytes(cell_client.key("results", "no_such_sweep", "figure"))
    assert not ok and "no sweep" in err["error"]
    ok, err = cell_client.get_bytes(cell_client.key("results", rows[0]["sweep_id"], "figure") + "?kind=../x")
    assert not ok and "kind" in err["error"]


def test_a_client_pinned_to_another_key_refuses_the_map(fake_cell, cell_client):
    from cellctl.auth import CellIdentity
    from cellctl.status import CellClient

    other = CellClient(cell_client.session, fake_cell.cell_id, timeout_s=3.0,
                       cell_key=CellIdentity.generate().public_b64)
    ok, body = other._get(other.key("map"))
    assert not ok and body.get("not_the_cell")


# -- the page's event stream ------------------------------------------------------------------
class SSE:
    """A minimal server-sent-events reader over http.client."""

    def __init__(self, url: str):
        u = urlparse(url)
        self.conn = http.client.HTTPConnection(u.hostname, u.port, timeout=10)
        self.conn.request("GET", "/events")
        self.resp = self.conn.getresponse()
        assert self.resp.status == 200
        assert self.resp.getheader("content-type").startswith("text/event-stream")

    def messages(self):
        while True:
            line = self.resp.readline()
            if not line:
                return
            if line.startswith(b"data: "):
                yield json.loads(line[6:])

    def until(self, pred, limit: int = 500):
        for i, msg in enumerate(self.messages()):
            if pred(msg):
                return msg
            assert i < limit, "message not seen"
        raise AssertionError("stream ended")

    def close(self):
        self.conn.close()


def test_stream_starts_with_a_snapshot_then_pushes_verified_sweep_documents(console, fake_cell):
    sse = SSE(console.url)
    try:
        snap = next(sse.messages())
        assert snap["type"] == "snapshot" and snap["data"]["link"]["connected"]
        assert snap["data"]["map"]["cells"], "the snapshot carries the map"
        start, progress, eta = sweep_documents("s0042", n_eta=7)
        # an impostor's document (signed with another key) must never reach the page
        from cellctl.auth import CellIdentity

        dropped = console.link.dropped
        fake_cell.put("sweep/eta_v", {**eta, "eta_v": [9.9] * 7}, identity=CellIdentity.generate())
        for doc in (start, progress, eta):
            fake_cell.put_sweep(doc)
        got = sse.until(lambda m: m["type"] == "sweep" and m["data"]["kind"] == "eta_v")
        assert got["data"]["eta_v"] == [0.85] * 7  # the cell's, not the impostor's 9.9
        assert isinstance(got["put_ts"], float) and abs(got["put_ts"] - time.time()) < 30
        assert console.link.dropped == dropped + 1
        sweep = console.link.snapshot()["sweep"]
        assert sweep["start"]["sweep_id"] == "s0042" and sweep["trace"]["p_im_pa"] == [49e3, 50e3, 51e3]
        assert sweep["eta_v"]["up"]["eta_v"] == [0.85] * 7
        fake_cell.put("events", {"time": time.time(), "kind": "limit_trip", "message": "p_im over limit",
                                 "data": {}})
        ev = sse.until(lambda m: m["type"] == "event")
        assert ev["data"]["kind"] == "limit_trip"
    finally:
        sse.close()


# -- commands -----------------------------------------------------------------------------------
def post(console, name: str, body, *, origin: str | None = "own", token: str | None = "own",
         content_type: str = "application/json", host: str | None = None):
    u = urlparse(console.url)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=20)
    headers = {"Content-Type": content_type, "Host": host or u.netloc}
    if origin is not None:
        headers["Origin"] = f"http://{u.netloc}" if origin == "own" else origin
    if token is not None:
        headers["X-Cellctl-Token"] = console.token if token == "own" else token
    raw = body if isinstance(body, (bytes, str)) else json.dumps(body)
    conn.request("POST", f"/api/command/{name}", body=raw, headers=headers)
    r = conn.getresponse()
    out = r.status, json.loads(r.read() or b"{}")
    conn.close()
    return out


def test_command_goes_through_the_signed_path_and_shows_the_reply(console, fake_cell):
    n = len(fake_cell.commands)
    status, body = post(console, "pause", {"credential": CREDENTIAL, "reason": "coffee"})
    assert status == 200 and body["ok"], body
    assert body["message"] == "pause accepted" and body["state"] == "paused"
    assert fake_cell.commands[n:] == [("pause", "coffee")]
    status, body = post(console, "resume", {"credential": CREDENTIAL})
    assert body["ok"] and fake_cell.commands[-1] == ("resume", "operator console")


def test_wrong_credential_shows_the_daemons_refusal(console, fake_cell):
    n = len(fake_cell.commands)
    status, body = post(console, "abort", {"credential": "not-the-credential"})
    assert status == 200 and body["ok"] is False
    assert "refused" in body["error"] or "credential" in body["error"], body
    assert len(fake_cell.commands) == n


def test_credential_is_required(console, fake_cell):
    n = len(fake_cell.commands)
    for payload in ({}, {"credential": ""}, {"credential": 12}, "[1]", "not json"):
        status, body = post(console, "pause", payload)
        assert status == 400 and not body["ok"], payload
    assert len(fake_cell.commands) == n


@pytest.mark.parametrize("kw", [
    {"origin": "http://evil.example"},  # another site's page
    {"origin": "null"},  # a sandboxed frame or a file:// page
    {"origin": None},  # no Origin at all
    {"token": None},  # the page's token missing
    {"token": "guess"},
    {"content_type": "text/plain"},  # what a cross-origin form can send without pre-flight
    {"host": "rebound.evil.example"},  # DNS rebinding: the attacker's name resolving here
], ids=["cross-origin", "null-origin", "no-origin", "no-token", "wrong-token", "form-content-type",
        "dns-rebinding"])
def test_cross_origin_requests_send_nothing(console, fake_cell, kw):
    n = len(fake_cell.commands)
    status, body = post(console, "pause", {"credential": CREDENTIAL}, **kw)
    assert status in (403, 415, 421) and body["ok"] is False
    assert len(fake_cell.commands) == n, "the console sent a command it should have refused"


def test_page_carries_the_token_and_forbids_framing(console):
    u = urlparse(console.url)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=10)
    conn.request("GET", "/")
    r = conn.getresponse()
    page = r.read().decode()
    assert r.status == 200 and console.token in page
    assert "frame-ancestors 'none'" in r.getheader("content-security-policy")
    assert "http://" not in page.replace(console.url, "") or "https://" not in page  # no CDN
    conn.request("GET", "/static/console.js")
    js = conn.getresponse().read().decode()
    assert "EventSource" in js and "setInterval" not in js  # pushed, never polled
    conn.close()


def test_figure_is_served_through_the_console(console, finished_state, cell_client):
    ok, doc = cell_client._get(cell_client.key("results"))
    sid = doc["results"][0]["sweep_id"]
    u = urlparse(console.url)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=10)
    conn.request("GET", f"/figure/{sid}")
    r = conn.getresponse()
    assert r.status == 200 and r.getheader("content-type") == "image/png" and r.read().startswith(b"\x89PNG")
    conn.request("GET", "/figure/a*b")
    r = conn.getresponse()
    r.read()
    assert r.status == 400  # never a wildcard into the cell's key space
    conn.close()


# -- bind -------------------------------------------------------------------------------------------
def test_bind_beyond_loopback_needs_the_opt_in():
    from cellctl.console.server import check_bind
    from cellctl.errors import UserError

    for host in ("127.0.0.1", "::1", "localhost"):
        check_bind(host, allow_remote=False)
    with pytest.raises(UserError, match="--allow-remote"):
        check_bind("0.0.0.0", allow_remote=False)
    check_bind("0.0.0.0", allow_remote=True)
    p = subprocess.run([sys.executable, "-m", "cellctl.cli", "console", "--cell", "x", "--bind", "0.0.0.0:0"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    assert p.stderr.startswith("cellctl: error: --bind:") and "--allow-remote" in p.stderr
    assert "Traceback" not in p.stderr


def test_a_console_joining_late_gets_the_journals_recent_events(cell_client, console):
    ok, doc = cell_client._get(cell_client.key("events", "recent"))
    assert ok, doc
    kinds = [e["kind"] for e in doc["events"]]
    assert kinds.count("sweep_analysed") == 3 and all(isinstance(e["time"], float) for e in doc["events"])
    # the console started after the campaign: its page still lists what happened
    page_kinds = [e["kind"] for e in console.link.snapshot()["events"]]
    assert page_kinds.count("sweep_analysed") == 3


def test_latency_bench_without_a_browser_says_why(monkeypatch):
    from cellctl.benchmarks import bench_console_latency
    from cellctl.validation.tables import bench_rows

    monkeypatch.setenv("CELLCTL_CHROMIUM", "/nonexistent/chromium")
    res = bench_console_latency()
    assert res == {"skipped": "no Chromium at /nonexistent/chromium (apt-get install chromium, or set CELLCTL_CHROMIUM)"}
    assert bench_rows({"console_latency": res}) == [("console_latency", f"skipped: {res['skipped']}")]


def test_console_map_has_the_reports_numbers(finished_state):
    """The daemon's map (read sweep by sweep, cached) is the report's map at the breakpoints."""
    import numpy as np

    from cellctl.export.grid import resample_map
    from cellctl.report.state import load_state
    from cellctl.status_data import map_document

    cache: dict = {}
    doc = map_document(finished_state, cache)
    assert len(cache) == 3
    grid = resample_map(load_state(finished_state).eta_map("observer"), p_im_pa=np.asarray(doc["p_im_kpa"]) * 1e3,
                        decimals=4)
    for c in doc["cells"]:
        s = list(grid.speeds_rpm).index(c["speed_rpm"])
        p = list(grid.p_im_pa / 1e3).index(c["p_im_kpa"])
        assert c["eta_v"] == grid.eta_v[0, s, p]
    assert map_document(finished_state, cache) == doc  # from the cache, the same


def test_cellctl_console_command_serves_the_cell(fake_cell, tmp_path):
    import os
    import urllib.request

    from tests.console.conftest import free_port

    port = free_port()
    env = {**os.environ, "CELLCTL_KNOWN_CELLS": str(tmp_path / "known.json")}
    p = subprocess.Popen([sys.executable, "-m", "cellctl.cli", "console", "--cell", fake_cell.cell_id,
                          "--connect", fake_cell.endpoint, "--bind", f"127.0.0.1:{port}", "--duration", "30"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = p.stdout.readline()
        assert f"http://127.0.0.1:{port}/" in line and "until Ctrl-C" in line, line + p.stderr.read()

        def connected():
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/state", timeout=5) as r:
                return json.load(r)["link"]["connected"]
        wait_for(connected, 20, "the console's link to the cell")
    finally:
        p.terminate()
        p.wait(timeout=20)


def test_an_impostor_on_the_cells_port_is_not_shown_as_the_cell(finished_state):
    """The liveliness token is unsigned: when something reappears on the cell's endpoint
    it must prove the pinned key again before the page says "verified"."""
    from cellctl.console import ConsoleServer
    from tests.console.conftest import FakeCell

    cell = FakeCell(finished_state, cell_id="squatted")
    web = ConsoleServer(cell.cell_id, cell.endpoint, "127.0.0.1:0").start()
    impostor = None
    try:
        assert web.link.wait_connected(15)
        cell.close()
        wait_for(lambda: not web.link.state["link"]["connected"], 15, "the cell seen gone")
        impostor = FakeCell(finished_state, cell_id="squatted", endpoint=cell.endpoint)  # another key
        wait_for(lambda: "not the pinned key" in web.link.state["link"]["message"], 20,
                 "the impostor refused")
        assert not web.link.state["link"]["connected"]
    finally:
        web.stop()
        if impostor is not None:
            impostor.close()
