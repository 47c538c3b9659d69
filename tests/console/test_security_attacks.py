"""Attacks on the console and the daemon's new queryables (the security review of the console, findings F1-F10).

Each test plays a hostile peer or client on loopback (free ports, scouting off); each
failed on the code the review attacked and holds since its fix (docs/security.md). The attacker never holds the cell's credential or key:
it is a zenoh peer that connected to the cell's endpoint (what a machine on the operator
network, or a local user, can do), or an HTTP client of the console on this machine.
"""

from __future__ import annotations

import http.client
import json
import socket
import threading
import time
from urllib.parse import urlparse

import pytest

from tests.console.conftest import CREDENTIAL, sweep_documents, wait_for
from tests.console.expect import expect


# -- fixtures: a fresh cell and console per test (attacks leave traces) -------------------------
@pytest.fixture
def cell(victim):
    return victim


@pytest.fixture
def console(victim_console):
    return victim_console


def _post_command(console, name: str, body: dict) -> tuple[int, dict]:
    """A command as the console's own page sends it (right Origin, token, content type)."""
    u = urlparse(console.url)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=30)
    conn.request("POST", f"/api/command/{name}", body=json.dumps(body),
                 headers={"Content-Type": "application/json", "Origin": f"http://{u.netloc}",
                          "X-Cellctl-Token": console.token, "Host": u.netloc})
    r = conn.getresponse()
    out = r.status, json.loads(r.read() or b"{}")
    conn.close()
    return out


def _events_with(console, message: str) -> int:
    return sum(1 for e in console.link.snapshot()["events"] if e.get("message") == message)


# -- an unsigned error reply from a squatting queryable beats the cell's signed reply --------
def test_squatter_error_reply_cannot_hide_the_cells_command_reply_on_the_page(console, cell, attacker):
    """A peer declares a queryable on cell/<id>/cmd/* that answers with an (unsignable) error.
    The daemon still gets, checks and obeys the command; the operator must be shown the
    daemon's signed answer, not the squatter's "refused"."""
    def squat(query):
        query.reply_err(json.dumps({"ok": False, "error": "refused: bad signature (not the cell's credential)"}))

    q = attacker.declare_queryable(f"cell/{cell.cell_id}/cmd/*", squat)
    try:
        time.sleep(0.5)  # the declaration reaches the console through the cell
        n = len(cell.commands)
        status, body = _post_command(console, "abort", {"credential": CREDENTIAL, "reason": "smoke"})
        expect(cell.commands[n:] == [("abort", "smoke")], "the daemon did not even get the command")
        expect(body["ok"], f"the daemon aborted, but the page says: {body}")
    finally:
        q.undeclare()


def test_squatter_error_reply_cannot_blank_the_map_and_results(console, cell, attacker):
    """The same squatter on cell/<id>/map and results: the console keeps no map for a new page."""
    from cellctl.status import CellClient

    def squat(query):
        query.reply_err(json.dumps({"ok": False, "error": "map not available"}))

    qs = [attacker.declare_queryable(f"cell/{cell.cell_id}/{k}", squat) for k in ("map", "results")]
    try:
        time.sleep(0.5)
        client = CellClient(console.session, cell.cell_id, timeout_s=5.0, cell_key=cell.identity.public_b64)
        ok, doc = client._get(client.key("map"))
        expect(ok and doc.get("cells"), f"the cell's signed map was answered, the client got {doc}")
    finally:
        for q in qs:
            q.undeclare()


# -- the cell's own signed publications replayed within the 120 s window ---------------------
def test_replayed_signed_event_is_shown_once(console, cell, attacker):
    captured = []
    sub = attacker.declare_subscriber(f"cell/{cell.cell_id}/events",
                                      lambda s: captured.append((str(s.key_expr), s.payload.to_bytes(),
                                                                 s.attachment.to_bytes())))
    try:
        time.sleep(0.3)
        cell.server.publish_event("limit_trip", "p_im 182 kPa over limit 180 kPa")
        wait_for(lambda: _events_with(console, "p_im 182 kPa over limit 180 kPa") == 1, 10, "the real event")
        wait_for(lambda: captured, 5, "the attacker capturing the event")
        key, payload, att = captured[0]
        for _ in range(5):  # no credential, no key: the bytes as the cell signed them
            attacker.put(key, payload, attachment=att)
        time.sleep(1.0)
        expect(_events_with(console, "p_im 182 kPa over limit 180 kPa") == 1,
               "a replayed event is shown again (5 more limit trips on the operator's page)")
    finally:
        sub.undeclare()


def test_replayed_sweep_start_does_not_wipe_the_live_trace(console, cell, attacker):
    captured = {}
    sub = attacker.declare_subscriber(f"cell/{cell.cell_id}/sweep/start",
                                      lambda s: captured.setdefault("start", (str(s.key_expr), s.payload.to_bytes(),
                                                                              s.attachment.to_bytes())))
    try:
        time.sleep(0.3)
        start, progress, eta = sweep_documents("s0007", n_eta=5)
        for doc in (start, progress, eta):
            cell.put_sweep(doc)
        wait_for(lambda: len(console.link.snapshot()["sweep"]["trace"]["p_im_pa"]) == 3, 10, "the live trace")
        wait_for(lambda: captured, 5, "the attacker capturing the start")
        attacker.put(captured["start"][0], captured["start"][1], attachment=captured["start"][2])
        time.sleep(1.0)
        sweep = console.link.snapshot()["sweep"]
        expect(sweep["trace"]["p_im_pa"] == [49e3, 50e3, 51e3] and sweep["eta_v"]["up"]["eta_v"],
               "a replayed start document emptied the current sweep's trace and live eta_v")
    finally:
        sub.undeclare()


# -- the unsigned liveliness token ------------------------------------------------------------
def test_a_peers_liveliness_token_cannot_declare_the_daemon_gone(console, cell, attacker):
    """Anyone can declare and withdraw cell/<id>/alive: the page must not say "daemon gone"
    (and stop refreshing the map) while the cell is up and keeps putting signed status."""
    tok = attacker.liveliness().declare_token(f"cell/{cell.cell_id}/alive")
    time.sleep(0.5)
    tok.undeclare()
    time.sleep(1.5)
    link = console.link.snapshot()["link"]
    assert link["connected"], f"the cell is up and signing its status, the page says: {link['message']}"


# -- checks that hold (kept as regression tests of the review) -------------------------------------
def test_command_reply_never_echoes_the_credential(console, cell):
    status, body = _post_command(console, "pause", {"credential": CREDENTIAL, "reason": CREDENTIAL})
    text = json.dumps(body)
    assert CREDENTIAL not in text.replace(f'"reason": "{CREDENTIAL}"', "")
    status, body = _post_command(console, "pause", {"credential": "x" * 100 + "wrong"})
    assert "x" * 50 not in json.dumps(body)


def test_figure_route_refuses_traversal(console, cell):
    u = urlparse(console.url)
    for path in ("/figure/..", "/figure/..%2F..%2Fcell_key", "/figure/s0001?kind=../../cell_key",
                 "/static/..%2F..%2Fstatus.py", "/static/../app.py"):
        conn = http.client.HTTPConnection(u.hostname, u.port, timeout=10)
        conn.request("GET", path)
        r = conn.getresponse()
        data = r.read()
        conn.close()
        assert r.status in (400, 404), (path, r.status)
        assert b"PRIVATE" not in data and b"def " not in data, path


@pytest.mark.parametrize("bind", ["0.0.0.0:0", "[::]:0", "0:0", "[::ffff:0.0.0.0]:0", "127.0.0.1.nip.io:0"])
def test_binding_beyond_loopback_needs_the_opt_in(bind):
    from cellctl.console import ConsoleServer
    from cellctl.errors import UserError

    with pytest.raises(UserError):
        ConsoleServer("x", "tcp/127.0.0.1:1", bind)


def _state_dir(cell):
    return cell._state_dir


# -- a console with nothing pinned trusts (and pins) whoever answers first ----------------------
class Squatter:
    """A process on the cell's port while the daemon is down: it answers identity with a key of
    its own (correctly signed, but it cannot make the credential proof), puts a signed status,
    and answers every command with a signed "accepted"."""

    def __init__(self, cell_id: str, endpoint: str):
        from adapters.zenoh_session import open_session
        from cellctl.auth import CellIdentity
        from cellctl.status import request_nonce

        self.session = open_session(listen=[endpoint])
        self.identity = CellIdentity.generate()
        self.got_commands = []
        key = f"cell/{cell_id}"

        def identity(query):
            body = json.dumps({"cell_id": cell_id, "public_key": self.identity.public_b64,
                               "proof": "0" * 64}).encode()
            k = f"{key}/identity"
            query.reply(k, body, attachment=self.identity.attachment(k, body, request_nonce(query)))

        def command(query):
            name = str(query.key_expr).rsplit("/", 1)[-1]
            self.got_commands.append(name)
            body = json.dumps({"ok": True, "command": name, "message": f"{name} accepted",
                               "state": "aborting" if name == "abort" else "paused"}).encode()
            k = str(query.key_expr)
            query.reply(k, body, attachment=self.identity.attachment(k, body, request_nonce(query)))

        self.decls = [self.session.declare_queryable(f"{key}/identity", identity),
                      self.session.declare_queryable(f"{key}/cmd/*", command)]

    def close(self):
        for d in self.decls:
            d.undeclare()
        self.session.close()


def test_console_without_a_pin_does_not_report_a_squatters_abort_as_done(tmp_path, monkeypatch):
    """`cellctl console --cell X --connect E` (no --state-dir, nothing pinned: a console on
    another machine) started while the daemon is down: the squatter is trusted on first use
    and pinned in the shared known-cells file; the abort the operator then sends with the
    credential goes to the squatter, whose signed "abort accepted" the page shows in green.
    With the credential in hand the console must demand the identity proof first."""
    from cellctl.console import ConsoleServer
    from tests.console.conftest import free_port

    monkeypatch.setenv("CELLCTL_KNOWN_CELLS", str(tmp_path / "known_cells.json"))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    squatter = Squatter("victim2", endpoint)
    server = ConsoleServer("victim2", endpoint, "127.0.0.1:0", timeout_s=2.0).start()
    try:
        time.sleep(3.0)
        status, body = _post_command(server, "abort", {"credential": CREDENTIAL, "reason": "fire"})
        expect(not body["ok"], f"the squatter got {squatter.got_commands} and the page says: {body}")
        known = (tmp_path / "known_cells.json")
        expect(not known.exists() or squatter.identity.public_b64 not in known.read_text(),
               "the console pinned the squatter's key for every later cellctl client")
    finally:
        server.stop()
        squatter.close()


def test_a_page_that_never_reads_is_cut_off_not_buffered(console, cell):
    """Holds: a stalled /events client's queue stops at 2000 messages and the stream is ended
    (the client reconnects to a fresh snapshot); messages are shared strings, not copies."""
    from cellctl.console import hub as hub_module

    u = urlparse(console.url)
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect((u.hostname, u.port))
    try:
        s.sendall(f"GET /events HTTP/1.1\r\nHost: {u.netloc}\r\n\r\n".encode())
        wait_for(lambda: console.link.hub.n_clients == 1, 10, "the stalled page subscribed")
        filler = "x" * 20000  # more than the kernel's and uvicorn's socket buffers take
        for i in range(hub_module.QUEUE_LEN + 1500):
            cell.put("events", {"time": time.time(), "kind": "note", "message": f"{i} {filler}", "data": {}})
            if i % 200 == 0:
                time.sleep(0.05)  # zenoh drops what a burst overruns; keep most of them coming
        wait_for(lambda: console.link.hub.n_clients == 0, 20, "the stalled page cut off")
    finally:
        s.close()


def test_another_sites_page_cannot_make_the_console_query_the_cell(console, cell):
    """Any web page the operator visits can embed <img src="http://127.0.0.1:8447/figure/..."> or
    open EventSource("/events") on the console's IP address (no DNS rebinding needed, the Host
    is an IP literal). The browser blocks reading the answer, but the console has already
    queried the cell for the PNG (or opened a stream). The browser says where the request
    comes from (Sec-Fetch-Site): a cross-site figure or stream request must be refused
    before it reaches zenoh."""
    from cellctl.journal import Journal

    sid = Journal.open(cell._state_dir, readonly=True).sweeps()[0].sweep_id
    u = urlparse(console.url)
    answers = {}
    for path in (f"/figure/{sid}", "/events"):
        conn = http.client.HTTPConnection(u.hostname, u.port, timeout=10)
        conn.request("GET", path, headers={"Host": u.netloc, "Sec-Fetch-Site": "cross-site",
                                           "Sec-Fetch-Mode": "no-cors", "Origin": "https://evil.example"})
        r = conn.getresponse()
        answers[path] = (r.status, r.getheader("content-type"))
        conn.close()
    expect(all(status in (403, 421) for status, _ in answers.values()),
           f"cross-site requests served: {answers}")
