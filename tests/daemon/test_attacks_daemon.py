"""Attacks on the shared client/daemon code (security review, docs/security-review.md F1-F3,
F6, F9), ported from the ``attack`` branch without their xfail markers: each FAILS while
its hole is open.

The attacker never holds the credential or the cell's key. It runs in zenoh *client*
mode: the cell's peer session then routes its puts, queryables and replies to every
other session (a peer-mode attacker reaches only the cell, which hid these holes).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import time

import pytest

from adapters.zenoh_session import open_session
from cellctl.auth import CellIdentity, RequestSigner
from cellctl.status import CellClient, NotTheCell, StatusServer, request_nonce

CREDENTIAL = "calib2026"  # human-chosen: accepted by the campaign check (>= 8 characters)
CELL = "rig7"


def wait_for(cond, timeout_s: float = 10.0, what: str = "condition"):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"{what} not reached within {timeout_s} s")


class Cell:
    """A StatusServer on a listening session that records the commands it obeys."""

    def __init__(self, port: int, snapshot=None):
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.session = open_session(listen=[self.endpoint])
        self.commands: list[tuple[str, str]] = []
        self.state = {"state": "running", "cell_id": CELL}

        def handle(command, reason):
            self.commands.append((command, reason))
            return True, f"{command} accepted"
        self.server = StatusServer(self.session, CELL, snapshot or (lambda: dict(self.state)), handle,
                                   CREDENTIAL, period_s=3600.0).start()
        self.identity = self.server.identity

    def close(self):
        self.server.stop()
        self.session.close()


@pytest.fixture
def cell(free_port):
    c = Cell(free_port)
    yield c
    c.close()


@pytest.fixture
def attacker(cell):
    s = open_session(connect=[cell.endpoint], mode="client")
    yield s
    s.close()


@pytest.fixture
def operator(cell):
    """The session of `cellctl status|pause`, `cellctl worker` or the console: a peer."""
    s = open_session(connect=[cell.endpoint])
    yield s
    s.close()


def _squat_identity(attacker, cell_id: str):
    """A client-mode peer answering identity with its own key, correctly signed over the nonce."""
    me = CellIdentity.generate()
    key = f"cell/{cell_id}/identity"

    def ident(query):
        body = json.dumps({"cell_id": cell_id, "public_key": me.public_b64, "proof": None}).encode()
        query.reply(key, body, attachment=me.attachment(key, body, request_nonce(query)))
    return me, attacker.declare_queryable(key, ident)


# -- F1: trust on first use ------------------------------------------------------------------
def test_first_use_with_the_daemon_up_does_not_trust_a_squatting_identity_queryable(cell, attacker):
    """Nothing pinned, no credential (`cellctl status` on a new machine): the squatter's reply
    won the race 19 of 20 times. Two keys answering one identity query must be refused,
    naming both fingerprints."""
    from cellctl.auth import fingerprint

    me, q = _squat_identity(attacker, CELL)
    picked = []
    try:
        time.sleep(0.5)  # the declaration reaches the other sessions through the cell
        for _ in range(3):
            s = open_session(connect=[cell.endpoint])
            try:
                try:
                    pub = CellClient(s, CELL, timeout_s=2.0, pin=False).identify()
                    picked.append("cell" if pub == cell.identity.public_b64 else "squatter")
                except NotTheCell as exc:
                    picked.append(str(exc))
            finally:
                s.close()
    finally:
        q.undeclare()
    assert "squatter" not in picked, picked
    assert all(fingerprint(me.public_b64) in p and fingerprint(cell.identity.public_b64) in p
               and "two different keys" in p for p in picked), picked


def test_first_use_with_the_credential_picks_the_cell_over_a_squatter(cell, attacker, operator):
    """With the credential the cell's proof decides: the squatter's key never counts."""
    me, q = _squat_identity(attacker, CELL)
    try:
        time.sleep(0.5)
        client = CellClient(operator, CELL, timeout_s=2.0, credential=CREDENTIAL, pin=False)
        assert client.identify() == cell.identity.public_b64
    finally:
        q.undeclare()


class Squatter:
    """A process on the cell's port while the daemon is down: its own key, a signed
    "accepted" to every command, but no credential proof."""

    def __init__(self, endpoint: str):
        self.session = open_session(listen=[endpoint])
        self.identity = CellIdentity.generate()
        self.got: list[str] = []
        base = f"cell/{CELL}"

        def identity(query):
            body = json.dumps({"cell_id": CELL, "public_key": self.identity.public_b64, "proof": "0" * 64})
            k = f"{base}/identity"
            query.reply(k, body.encode(), attachment=self.identity.attachment(k, body.encode(), request_nonce(query)))

        def command(query):
            name = str(query.key_expr).rsplit("/", 1)[-1]
            self.got.append(name)
            body = json.dumps({"ok": True, "command": name, "message": f"{name} accepted", "state": "aborting"})
            k = str(query.key_expr)
            query.reply(k, body.encode(), attachment=self.identity.attachment(k, body.encode(), request_nonce(query)))
        self.decls = [self.session.declare_queryable(f"{base}/identity", identity),
                      self.session.declare_queryable(f"{base}/cmd/*", command)]

    def close(self):
        for d in self.decls:
            d.undeclare()
        self.session.close()


def test_a_pinned_squatter_key_gets_no_command_and_first_use_pins_nothing(free_port, tmp_path, monkeypatch):
    """Daemon down, squatter on the port. `cellctl status` (no credential) must not pin the
    squatter's key for everyone; a client whose known-cells file already holds the squatter's
    key (poisoned earlier) and that has the credential must demand the proof, not send the
    abort the operator typed the credential for."""
    known = tmp_path / "known_cells.json"
    monkeypatch.setenv("CELLCTL_KNOWN_CELLS", str(known))
    endpoint = f"tcp/127.0.0.1:{free_port}"
    sq = Squatter(endpoint)
    s = open_session(connect=[endpoint])
    try:
        viewer = CellClient(s, CELL, timeout_s=2.0)  # pin=True, the default
        assert viewer.identify() == sq.identity.public_b64  # no credential: trusted for this client only
        assert not known.exists() or sq.identity.public_b64 not in known.read_text()
        assert any("not pinned" in n for n in viewer.notes), viewer.notes
        poisoned = CellClient(s, CELL, timeout_s=2.0, cell_key=sq.identity.public_b64, credential=CREDENTIAL)
        ok, body = poisoned.command("abort", reason="fire")
        assert not ok and body.get("not_the_cell"), body
        assert sq.got == [], f"the squatter got {sq.got}"
    finally:
        s.close()
        sq.close()


# -- F2: an unsigned error reply must not beat the cell's signed reply -------------------------
def test_squatter_error_reply_cannot_hide_the_cells_command_reply(cell, attacker, operator):
    """The daemon gets, checks and obeys the abort; the operator must see the daemon's
    signed answer, not the squatter's unsigned "refused"."""
    def squat(query):
        query.reply_err(json.dumps({"ok": False, "error": "refused: bad signature (not the cell's credential)"}))

    q = attacker.declare_queryable(f"cell/{CELL}/cmd/*", squat)
    try:
        time.sleep(0.5)
        client = CellClient(operator, CELL, timeout_s=3.0, credential=CREDENTIAL, pin=False)
        ok, body = client.command("abort", reason="smoke")
        assert cell.commands == [("abort", "smoke")], "the daemon did not get the command"
        assert ok and body["message"] == "abort accepted", f"the daemon aborted, the client says: {body}"
    finally:
        q.undeclare()


def test_squatter_error_reply_cannot_blank_the_status(cell, attacker, operator):
    def squat(query):
        query.reply_err(json.dumps({"ok": False, "error": "status not available"}))

    q = attacker.declare_queryable(f"cell/{CELL}/status", squat)
    try:
        time.sleep(0.5)
        client = CellClient(operator, CELL, timeout_s=3.0, cell_key=cell.identity.public_b64)
        assert client.status() == cell.state
    finally:
        q.undeclare()


def test_the_cells_refusals_are_signed_and_unsigned_errors_alone_are_marked_unverified(cell, attacker, operator):
    """A refusal by the cell is a signed {"ok": false} (so it is shown as the cell's); an
    unsigned error reply, when the cell says nothing, is only quoted as unverified."""
    client = CellClient(operator, CELL, timeout_s=3.0, cell_key=cell.identity.public_b64)
    ok, body = client.command("pause", raw_payload="[1, 2]")  # malformed: refused by the cell
    assert not ok and body["command"] == "pause" and body["error"].startswith("refused: malformed payload")
    assert "unverified" not in body
    q = attacker.declare_queryable(f"cell/{CELL}/ghost", lambda query: query.reply_err(b"gone"))
    try:
        time.sleep(0.5)
        ok, body = client._get(client.key("ghost"))
        assert not ok and body["unverified"] and "unsigned error reply" in body["error"], body
    finally:
        q.undeclare()


def test_a_squatters_error_reply_cannot_stop_a_worker_claiming(tmp_path, free_port):
    """The worker's claim, outbox and recording queries: a client-mode peer answering them
    with unsigned errors must not make the worker give up on the cell's signed grant."""
    from tests.daemon.fakes import FakeCell, fake_analyze
    from tests.daemon.test_bridge_status import CRED, Running
    from cellctl.worker import Worker

    cell = FakeCell(sweep_s=0.05)
    with Running(tmp_path, free_port, cell, speeds=(2000,), in_process_worker=False) as r:
        ep = f"tcp/127.0.0.1:{free_port}"
        attacker = open_session(connect=[ep], mode="client")
        squat = lambda query: query.reply_err(json.dumps({"error": "refused: not signed"}))  # noqa: E731
        qs = [attacker.declare_queryable(f"cell/{r.camp.cell_id}/{k}", squat)
              for k in ("outbox", "sweeps/*/claim")]
        s = open_session(connect=[ep])
        try:
            time.sleep(0.5)
            w = Worker(s, r.camp.cell_id, "honest", analyze=fake_analyze, credential=CRED).start()
            try:
                r.t.join(timeout=30)
                assert r.out.get("outcome") == "completed"
                assert w.analysed_count == 1 and w.refused_count == 0
            finally:
                w.stop()
        finally:
            for q in qs:
                q.undeclare()
            s.close()
            attacker.close()


# -- F3: the cell's own signed publications replayed within the age window -------------------
def _capture(attacker, key: str) -> list:
    got = []
    sub = attacker.declare_subscriber(key, lambda s: got.append((str(s.key_expr), s.payload.to_bytes(),
                                                                 s.attachment.to_bytes())))
    return got, sub


def test_replayed_signed_event_is_delivered_once(cell, attacker, operator):
    captured, sub = _capture(attacker, f"cell/{CELL}/events")
    client = CellClient(operator, CELL, timeout_s=3.0, cell_key=cell.identity.public_b64)
    events = []
    client.subscribe("events", events.append)
    try:
        time.sleep(0.5)
        cell.server.publish_event("limit_trip", "p_im 182 kPa over limit 180 kPa")
        wait_for(lambda: events and captured, what="the event at the client and the attacker")
        key, payload, att = captured[0]
        for _ in range(5):  # no credential, no key: the bytes as the cell signed them
            attacker.put(key, payload, attachment=att)
        time.sleep(1.0)
        assert [e["kind"] for e in events] == ["limit_trip"], f"{len(events)} limit trips delivered"
        assert client.dropped == 5 and client.guard.replayed == 5
        cell.server.publish_event("limit_trip", "p_im 182 kPa over limit 180 kPa")  # a real second one
        wait_for(lambda: len(events) == 2, what="a new event with the same text")
    finally:
        sub.undeclare()


def test_an_older_status_and_an_earlier_sweep_start_cannot_be_played_back(cell, attacker, operator):
    """Per stream, a publication signed before the newest accepted one is dropped: an old
    status (paused) after a newer one (running); an earlier sweep's stop after a new start."""
    captured, sub = _capture(attacker, f"cell/{CELL}/**")
    client = CellClient(operator, CELL, timeout_s=3.0, cell_key=cell.identity.public_b64)
    statuses, docs = [], []
    client.subscribe("status", statuses.append)
    client.subscribe("sweep/*", docs.append)

    def put(key, doc):
        body = json.dumps(doc).encode()
        cell.session.put(key, body, attachment=cell.identity.attachment(key, body))
    try:
        time.sleep(0.5)
        cell.state["state"] = "paused"
        cell.server.put_status()
        put(f"cell/{CELL}/sweep/stop", {"sweep_id": "s1", "seq": 9})
        time.sleep(0.05)
        cell.state["state"] = "running"
        cell.server.put_status()
        put(f"cell/{CELL}/sweep/start", {"sweep_id": "s2", "seq": 0})
        wait_for(lambda: len(statuses) == 2 and len(docs) == 2 and len(captured) == 4, what="all delivered")
        old_status = next(c for c in captured if c[0].endswith("/status"))
        old_stop = next(c for c in captured if c[0].endswith("/stop"))
        for k, payload, att in (old_status, old_stop):
            attacker.put(k, payload, attachment=att)
        time.sleep(1.0)
        assert [s["state"] for s in statuses] == ["paused", "running"]
        assert [d["sweep_id"] for d in docs] == ["s1", "s2"]
    finally:
        sub.undeclare()


def test_a_worker_takes_a_replayed_offer_once(tmp_path):
    """The worker's offer and ack subscribers use the same guard."""
    from cellctl.auth import PublicationGuard

    ident = CellIdentity.generate()
    guard = PublicationGuard()
    key = "cell/c/sweeps/s1/recorded"
    att = ident.attachment(key, b"{}")
    assert guard.admit(att, key) is None
    assert guard.admit(att, key) == "a replayed message (seen before)"
    time.sleep(0.01)
    newer = ident.attachment(key, b"{}")
    older_unseen = json.dumps({"v": 1, "ts": f"{time.time() - 5:.3f}", "sig": "x" * 88}).encode()
    assert guard.admit(newer, key) is None
    assert guard.admit(older_unseen, key).startswith("a replayed message (older")
    assert guard.admit(older_unseen, None) is None  # unordered stream (events): only exact replays


# -- F6: the daemon encodes strict JSON ----------------------------------------------------------
def test_a_non_finite_number_goes_out_as_null(free_port):
    def nan_constant(name):
        raise ValueError(f"{name} in a message of the cell")

    c = Cell(free_port, snapshot=lambda: {"state": "running", "coolant_k": float("nan"), "eta": math.inf})
    s = open_session(connect=[c.endpoint])
    try:
        raw = []
        s.declare_subscriber(f"cell/{CELL}/**", lambda smp: raw.append(smp.payload.to_bytes()))
        time.sleep(0.5)
        c.server.publish_event("suspender", "coolant sensor dropout", {"value": float("nan")})
        c.server.put_status()
        wait_for(lambda: len(raw) == 2, what="event and status")
        replies = [r.ok.payload.to_bytes() for r in s.get(f"cell/{CELL}/status", timeout=3)]
        docs = [json.loads(b, parse_constant=nan_constant) for b in raw + replies]
        assert docs[0]["data"]["value"] is None and docs[1]["coolant_k"] is None and docs[2]["eta"] is None
    finally:
        s.close()
        c.close()


# -- F9: no offline credential oracle ---------------------------------------------------------------
def _fast_guess(guess: str, public_b64: str, nonce: str) -> str:
    """The proof as the reviewer computed it offline: two HMACs per guess."""
    k = hmac.new(guess.encode(), b"cellctl/1 identity", hashlib.sha256).digest()
    return hmac.new(k, f"{CELL}\n{public_b64}\n{nonce}".encode(), hashlib.sha256).hexdigest()


def test_an_unauthenticated_identity_query_gives_no_offline_credential_oracle(cell, attacker):
    """Anyone's identity query with a nonce of its choice got the proof: 239 000 guesses/s
    offline against a human-chosen credential. Now a query without a MAC of the credential
    gets no proof at all, and a client with the credential still gets one."""
    nonce = "ab" * 16
    replies = list(attacker.get(f"cell/{CELL}/identity", attachment=json.dumps({"v": 1, "nonce": nonce}),
                                timeout=5))
    info = json.loads(replies[0].ok.payload.to_bytes())
    words = [f"calib{y}" for y in range(1990, 2100)] + ["password", "letmein123", "testcell1"]
    found = [w for w in words if info.get("proof") and hmac.compare_digest(_fast_guess(w, info["public_key"],
                                                                                       nonce), info["proof"])]
    assert not found, f"the credential {found[0]!r} recovered offline from one unauthenticated reply"
    assert info["proof"] is None
    signed = RequestSigner(CREDENTIAL).attachment(f"cell/{CELL}/identity", b"", nonce="cd" * 16)
    with_mac = json.loads(next(iter(attacker.get(f"cell/{CELL}/identity", attachment=signed,
                                                 timeout=5))).ok.payload.to_bytes())
    assert isinstance(with_mac["proof"], str)
    wrong = RequestSigner("not-the-credential").attachment(f"cell/{CELL}/identity", b"", nonce="ef" * 16)
    guessed = json.loads(next(iter(attacker.get(f"cell/{CELL}/identity", attachment=wrong,
                                                timeout=5))).ok.payload.to_bytes())
    assert guessed["proof"] is None and cell.server.refusals.totals["identity_refused"] == 1


def test_a_captured_mac_is_not_checkable_with_a_fast_derivation(cell, attacker, operator):
    """A squatting queryable receives every signed command (F2): its MAC must not be testable
    with two HMACs per guess. The key behind it is scrypt-derived and salted by the cell id."""
    from cellctl import auth

    got = []

    def squat(query):
        got.append((query.payload.to_bytes(), json.loads(query.attachment.to_bytes())))
    q = attacker.declare_queryable(f"cell/{CELL}/cmd/pause", squat)
    try:
        time.sleep(0.5)
        CellClient(operator, CELL, timeout_s=2.0, credential=CREDENTIAL, pin=False).command("pause")
    finally:
        q.undeclare()
    payload, att = got[0]
    signed = auth._signed_bytes("request", f"cell/{CELL}/cmd/pause", att["ts"], att["nonce"], payload)
    fast_key = hmac.new(CREDENTIAL.encode(), b"cellctl/1 request", hashlib.sha256).digest()
    assert hmac.new(fast_key, signed, hashlib.sha256).hexdigest() != att["mac"]
    assert auth._base_key(CREDENTIAL, CELL) != auth._base_key(CREDENTIAL, "another-cell")  # salted per cell
    assert auth.RequestVerifier(CREDENTIAL).check(f"cell/{CELL}/cmd/pause", payload,
                                                  json.dumps(att).encode()) is None


def test_an_old_clients_request_is_refused_with_an_upgrade_message():
    from cellctl import auth

    old = json.dumps({"v": 1, "ts": f"{time.time():.3f}", "nonce": "ab" * 16, "mac": "0" * 64}).encode()
    assert "upgrade that client" in auth.RequestVerifier(CREDENTIAL).check("cell/c/cmd/pause", b"{}", old)


def test_a_short_configured_credential_is_warned_about_naming_the_field(tmp_path, caplog):
    from cellctl.campaign import parse_campaign
    from cellctl.daemon import warn_short_credential
    from tests.daemon.fakes import campaign_text

    camp = parse_campaign(campaign_text(tmp_path / "s", 9, credential=CREDENTIAL))
    msg = warn_short_credential(camp, CREDENTIAL)
    assert msg.startswith("operator.credential: the credential has 9 characters") and "\n" not in msg
    assert warn_short_credential(camp, "x" * 32) is None
