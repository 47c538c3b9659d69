"""The console's and the daemon's data queryables' limits against a hostile local client or
zenoh peer (security review F5-F8, docs/security-review.md; ported from branch ``attack``).

The attacker holds neither the credential nor the cell's key: a client-mode zenoh session
on the cell's endpoint (routed by the cell to every other session), or an HTTP client of
the console on this machine.
"""

from __future__ import annotations

import http.client
import json
import shutil
import socket
import time
from urllib.parse import urlparse

import pytest

from tests.console.expect import expect


@pytest.fixture(scope="module", autouse=True)
def _let_closed_sessions_wind_down():
    """zenoh finishes closing this module's sessions in the background (see test_attacks)."""
    yield
    time.sleep(3.0)


@pytest.fixture
def cell(victim):
    return victim


@pytest.fixture
def console(victim_console):
    return victim_console


def _count_journal_reads(monkeypatch) -> dict:
    from cellctl.journal import Journal

    reads = {"n": 0}
    for name in ("sweeps", "results", "events"):
        orig = getattr(Journal, name)

        def counted(self, *a, _orig=orig, **kw):
            reads["n"] += 1
            return _orig(self, *a, **kw)
        monkeypatch.setattr(Journal, name, counted)
    return reads


def _data_keys(cell) -> list[str]:
    from cellctl.journal import Journal

    j = Journal.open(cell.state_dir, readonly=True)
    sid = j.sweeps()[0].sweep_id
    j.close()
    return [f"cell/{cell.cell_id}/map", f"cell/{cell.cell_id}/results", f"cell/{cell.cell_id}/events/recent",
            f"cell/{cell.cell_id}/results/{sid}/figure"]


# -- F5: unauthenticated queries must not read the journal per query ---------------------------
def test_an_unauthenticated_query_flood_does_not_read_the_journal_per_query(cell, attacker, monkeypatch):
    """map, results, figure and events/recent answer anyone, in the daemon's process: with
    nothing changed in the journal, 90 queries must not mean 90+ journal reads."""
    reads = _count_journal_reads(monkeypatch)
    keys = _data_keys(cell)
    time.sleep(0.5)
    reads["n"] = 0
    answered = 0
    for i in range(90):
        answered += sum(1 for r in attacker.get(keys[i % len(keys)], timeout=5) if r.ok is not None)
    expect(answered > 0, "the attacker's queries reached the cell")
    expect(reads["n"] <= 20, f"{answered} unauthenticated answers cost {reads['n']} journal reads")


def test_a_query_burst_beyond_the_bucket_is_told_busy_without_reading(cell, attacker, monkeypatch):
    """Beyond the token bucket a query gets "busy, retry" (an error reply), not an answer
    built from the journal; the bucket refills, so the cell answers again afterwards."""
    from cellctl import status_data

    burst = getattr(status_data, "QUERY_BURST", 60)  # (getattr: the test also runs against the bug)
    reads = _count_journal_reads(monkeypatch)
    keys = _data_keys(cell)
    time.sleep(0.5)
    reads["n"] = 0
    ok = busy = 0
    for i in range(3 * burst):  # 4 threads of replies per call: far faster than the rate
        for r in attacker.get(keys[i % 3], timeout=5):
            # "busy" is the cell's refusal, signed like its answers: {"ok": false, "error": ...}
            body = (r.ok if r.ok is not None else r.err).payload.to_bytes()
            if b'"ok": false' in body[:20] and b"busy" in body:
                busy += 1
            elif r.ok is not None:
                ok += 1
    expect(busy > 0, f"{ok} answers, none refused as busy")
    expect(reads["n"] <= 10, f"{ok} answers and {busy} busy replies cost {reads['n']} journal reads")
    time.sleep(1.0)
    again = list(attacker.get(keys[0], timeout=5))
    expect(any(r.ok is not None and b"busy" not in r.ok.payload.to_bytes()[:200] for r in again),
           "the cell does not answer after the burst")


def test_the_cached_documents_follow_every_journal_change(finished_state, tmp_path):
    """The cache is keyed on the journal's data_version: a change by another connection (the
    daemon's) is in the very next document, nothing stale."""
    from cellctl.journal import Journal
    from cellctl.status_data import StatusData

    state = tmp_path / "state"
    shutil.copytree(finished_state, state)
    data = StatusData(server=None, state_dir=state)
    try:
        first = json.loads(data.events_bytes())
        assert data.events_bytes() == data.events_bytes() and data.builds == 1  # unchanged: cached
        results = json.loads(data.results_bytes())
        sid = next(r["sweep_id"] for r in results["results"] if r["status"] == "analysed")
        w = Journal.open(state)
        try:
            w.add_event("note", "operator note after the cache was filled")
            w.set_quality(sid, False, "marked bad by the test")
        finally:
            w.close()
        after = json.loads(data.events_bytes())
        messages = [e["message"] for e in after["events"]]
        assert "operator note after the cache was filled" in messages[-2:], messages[-3:]
        assert messages[-1] == f"{sid}: marked bad by the test" and messages != [e["message"] for e in first["events"]]
        row = next(r for r in json.loads(data.results_bytes())["results"] if r["sweep_id"] == sid)
        assert row["verdict"] == "bad" and row["reason"] == "marked bad by the test"
    finally:
        data.close()


# -- F6: a non-finite number must not break the page's stream ----------------------------------
def test_a_nan_in_a_signed_event_does_not_break_every_new_page(console, cell):
    """A NaN (or Infinity, or 1e999) in a signed event: read as null, shown, and every page
    opened afterwards still gets its snapshot."""
    cell.put("events", {"time": time.time(), "kind": "suspender", "message": "coolant sensor dropout",
                        "data": {"value": float("nan")}})
    key = f"cell/{cell.cell_id}/events"
    body = b'{"time": %f, "kind": "note", "message": "overflow", "data": {"v": 1e999, "w": -Infinity}}' % time.time()
    cell.session.put(key, body, attachment=cell.identity.attachment(key, body))
    time.sleep(1.0)
    u = urlparse(console.url)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=10)
    try:
        conn.request("GET", "/events")
        r = conn.getresponse()
        expect(r.status == 200, f"a page opened after the NaN event gets HTTP {r.status} from /events")
        first = b""
        while not first.startswith(b"data: "):
            first = r.readline()
            expect(first, "the stream ended before its snapshot")
        snap = json.loads(first[6:])
        expect(snap["type"] == "snapshot", f"the stream starts with {first[:80]!r}")
        events = {e["message"]: e for e in snap["data"]["events"]}
        expect(events.get("coolant sensor dropout", {}).get("data") == {"value": None},
               f"the NaN event is not shown with null: {events.get('coolant sensor dropout')}")
        expect(events.get("overflow", {}).get("data") == {"v": None, "w": None}, f"{events.get('overflow')}")
    finally:
        conn.close()


def test_a_message_that_cannot_be_encoded_is_dropped_alone():
    """The hub encodes before it stores: a bad message changes nothing, the next one passes."""
    from cellctl.console.hub import Hub

    state = {"events": []}
    hub = Hub(lambda: dict(state))
    hub.publish("event", {"v": float("nan")}, mutate=lambda: state["events"].append("bad"))
    hub.publish("event", {"v": 1.0}, mutate=lambda: state["events"].append("good"))
    assert state["events"] == ["good"] and hub.dropped == 1


# -- F7: the command body is never buffered beyond 4 kB ------------------------------------------
def _raw_post(console, length_header: str, first: bytes) -> bytes:
    u = urlparse(console.url)
    sock = socket.create_connection((u.hostname, u.port), timeout=5)
    try:
        head = (f"POST /api/command/pause HTTP/1.1\r\nHost: {u.netloc}\r\nOrigin: http://{u.netloc}\r\n"
                f"Content-Type: application/json\r\nX-Cellctl-Token: {console.token}\r\n{length_header}\r\n")
        sock.sendall(head.encode() + first)
        try:
            return sock.recv(4096)
        except socket.timeout:
            return b""
    finally:
        sock.close()
        time.sleep(0.5)  # let the server log a ClientDisconnect before pytest formats a failure


def test_oversized_command_body_is_refused_before_it_is_read(console):
    """Content-Length 512 MB, 1 kB sent: 413 from the header, the body never buffered."""
    answer = _raw_post(console, f"Content-Length: {512 * 2**20}\r\n", b"{" + b" " * 1024)
    expect(answer.startswith(b"HTTP/1.1 413"), "the console waits to buffer a 512 MB body before its 4 kB check")


@pytest.mark.parametrize("length_header", ["Transfer-Encoding: chunked\r\n", ""],
                         ids=["chunked", "no-length"])
def test_a_command_body_of_unannounced_length_is_refused(console, cell, length_header):
    body = b"400\r\n" + b" " * 1024 + b"\r\n" if length_header else b"{}"
    answer = _raw_post(console, length_header, body)
    expect(answer.startswith(b"HTTP/1.1 413") or answer.startswith(b"HTTP/1.1 400"),
           f"answered {answer[:40]!r}")
    assert cell.commands == []


# -- F8: a cap on open event streams ---------------------------------------------------------------
def test_event_streams_are_capped(console):
    """Hundreds of /events streams from one local process: the ones beyond the cap get 503 with
    Retry-After; closing streams makes room again."""
    from cellctl.console import hub

    cap = getattr(hub, "MAX_STREAMS", 32)  # (getattr: the test also runs against the bug)
    u = urlparse(console.url)
    socks, heads = [], []
    try:
        for _ in range(cap + 20):
            s = socket.create_connection((u.hostname, u.port), timeout=5)
            s.sendall(f"GET /events HTTP/1.1\r\nHost: {u.netloc}\r\n\r\n".encode())
            socks.append(s)
        for s in socks:
            heads.append(s.recv(4096))
        served = sum(1 for h in heads if h.startswith(b"HTTP/1.1 200"))
        refused = [h for h in heads if h.startswith(b"HTTP/1.1 503")]
        expect(served == cap and len(refused) == 20,
               f"{served} streams served, {len(refused)} refused ({console.link.hub.n_clients} clients)")
        expect(all(b"retry-after: " in h.lower() for h in refused), f"{refused[0][:200]!r}")
    finally:
        for s in socks:
            s.close()
    deadline = time.monotonic() + 10
    while console.link.hub.n_clients and time.monotonic() < deadline:
        time.sleep(0.1)
    expect(console.link.hub.n_clients == 0, f"{console.link.hub.n_clients} streams still counted after closing")
