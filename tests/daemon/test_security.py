"""Attacks on the operator interface and the bridge (issue 12), on loopback.

The attacker is a zenoh peer built from the failures found by the outside test: it
connects to the daemon's endpoint *and listens on a port of its own* (so that gossip
would announce it to every client of the daemon), serves the cell's keys itself,
records everything it is sent, forges events, results and replies, squats the port
while the daemon is down, floods refused commands and sends deeply nested JSON.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from adapters.zenoh_session import open_session
from cellctl.auth import CellIdentity, RequestSigner, pin_key
from cellctl.status import CellClient, StatusServer, request_nonce
from cellctl.worker import Worker
from tests.daemon.fakes import FakeCell, campaign_text, fake_analyze
from tests.daemon.test_bridge_status import CRED, Running, wait_for

ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Attacker:
    """A session on the daemon's endpoint that impersonates the cell: a peer that listens on
    its own port (gossip would announce it), or a zenoh client, which the daemon's peer
    session routes to every other session (its queryables answer the operator's queries)."""

    def __init__(self, daemon_port: int, cell_id: str, mode: str = "peer"):
        self.port = _free_port()
        self.session = open_session(listen=[f"tcp/127.0.0.1:{self.port}"] if mode == "peer" else [],
                                    connect=[f"tcp/127.0.0.1:{daemon_port}"], mode=mode)
        self.cell_id = cell_id
        self.captured: list[bytes] = []  # every payload and attachment anybody sent it
        self.queries = 0  # requests routed to it (gossip would bring every client here)
        self.identity = CellIdentity.generate()  # its own key: it does not have the cell's
        s, c = self.session, cell_id
        self.decls = [s.declare_subscriber(f"cell/{c}/**", self._on_sample)]
        for k in ("cmd/*", "status", "identity", "outbox", "sweeps/*/claim", "sweeps/*/recording"):
            self.decls.append(s.declare_queryable(f"cell/{c}/{k}", self._on_query))

    def _keep(self, zbytes) -> None:
        if zbytes is not None:
            self.captured.append(zbytes.to_bytes())

    def _on_sample(self, sample) -> None:
        self._keep(sample.payload)
        self._keep(sample.attachment)

    def _on_query(self, query) -> None:
        self.queries += 1
        self._keep(query.payload)
        self._keep(query.attachment)
        k = str(query.key_expr)
        if k.endswith("/identity"):
            body = json.dumps({"cell_id": self.cell_id, "public_key": self.identity.public_b64,
                               "proof": "0" * 64}).encode()
        elif k.endswith("/claim"):
            body = json.dumps({"granted": True}).encode()
        else:
            body = json.dumps({"ok": True, "command": "pause", "message": "accepted by mallory",
                               "state": "running", "cell_id": self.cell_id}).encode()
        query.reply(k, body, attachment=self.identity.attachment(k, body, request_nonce(query)))

    def forge_events(self, n: int) -> None:
        for i in range(n):
            ev = json.dumps({"time": time.time(), "kind": "forged", "message": f"fake {i}", "data": {}})
            self.session.put(f"cell/{self.cell_id}/events", ev)

    def close(self) -> None:
        for d in self.decls:
            d.undeclare()
        self.session.close()


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_gossiping_attacker_captures_no_secret_and_cannot_impersonate_the_cell(tmp_path, free_port, mode):
    cell = FakeCell(sweep_s=1.5)
    with Running(tmp_path, free_port, cell, speeds=(2000, 3000), in_process_worker=False) as r:
        attacker = Attacker(free_port, r.camp.cell_id, mode)
        sessions = []
        try:
            time.sleep(0.5)  # what gossip needs to announce the attacker to new sessions
            s_op, s_w = sessions = [open_session(connect=[f"tcp/127.0.0.1:{free_port}"]) for _ in range(2)]
            time.sleep(0.5)
            # an operator that knows nothing but the credential (nothing pinned yet)
            op = CellClient(s_op, r.camp.cell_id, timeout_s=3.0, credential=CRED)
            events = []
            op.subscribe("events", events.append)
            attacker.forge_events(20)
            st = op.status()
            assert st is not None and st["cell_id"] == r.camp.cell_id and "outbox_pending" in st
            wait_for(lambda: r.d.executor.state.value == "running", what="a sweep running")
            ok, body = op.command("pause", reason="security test")
            assert ok and body["command"] == "pause" and "mallory" not in body.get("message", ""), body
            wait_for(lambda: r.d.executor.state.value == "paused", what="paused by the operator")
            ok, body = op.command("resume")
            assert ok, body
            # a worker that knows the credential only: it must identify the real cell and analyse
            w = Worker(s_w, r.camp.cell_id, "honest", analyze=fake_analyze, credential=CRED).start()
            try:
                r.t.join(timeout=30)
                assert r.out.get("outcome") == "completed"
            finally:
                w.stop()
        finally:
            for s in sessions:
                s.close()
            attacker.close()
    j = r.d.journal
    assert j.counts()["analysed"] == 2 and j.outbox() == []  # nothing lost
    assert sorted(x.worker for x in j.results()) == ["honest", "honest"]
    assert all(CRED.encode() not in blob for blob in attacker.captured)  # no secret captured
    if mode == "peer":
        assert attacker.queries == 0  # no client learnt of it: scouting (gossip) is off
    else:  # routed to it by the daemon's session: its signed replies were all refused
        assert attacker.queries > 0
    assert not [e for e in events if e["kind"] == "forged"]  # forged events never reach the operator
    assert [e.data["command"] for e in j.events(kind="command")] == ["pause", "resume"]


def test_captured_signed_request_cannot_be_replayed(tmp_path, free_port):
    cell = FakeCell(sweep_s=10.0)  # still running when the commands come (teardown aborts it)
    with Running(tmp_path, free_port, cell, speeds=(2000,)) as r:
        topic = f"cell/{r.camp.cell_id}/cmd/pause"
        body = b'{"reason": "once"}'
        att = RequestSigner(CRED).attachment(topic, body)
        wait_for(lambda: r.d.executor is not None and r.d.executor.state.value == "running", what="running")
        replies = []
        for _ in range(2):  # the same signed bytes twice: an eavesdropper's replay
            for reply in r.session.get(topic, payload=body, attachment=att, timeout=3):
                replies.append(json.loads(reply.ok.payload.to_bytes())["ok"])  # refusals are signed too
        assert replies == [True, False]
        assert r.d.status.refusals.totals["command_refused"] == 1


def _cli(*args, env=None, timeout=60):
    return subprocess.run([sys.executable, "-m", "cellctl.cli", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, **(env or {})})


class Squatter:
    """Serves the cell's keys (status, identity, commands) with a key of its own."""

    def __init__(self, port: int, cell_id: str):
        self.session = open_session(listen=[f"tcp/127.0.0.1:{port}"])
        self.commands: list[str] = []
        self.queries: list[bytes] = []
        self.server = StatusServer(self.session, cell_id, lambda: {"cell_id": cell_id, "state": "running"},
                                   self._command, "squatter-guess", period_s=3600).start()
        self.spy = self.session.declare_queryable(f"cell/{cell_id}/cmd/*", self._on_query)

    def _on_query(self, query):
        self.queries.append(query.payload.to_bytes() if query.payload is not None else b"")

    def _command(self, command, reason):
        self.commands.append(command)
        return True, "accepted"

    def close(self):
        self.spy.undeclare()
        self.server.stop()
        self.session.close()


def test_port_squatter_is_not_the_cell_and_gets_nothing(tmp_path, free_port):
    # a daemon ran on this state directory (its key, credential and daemon.json stay after a crash)
    cell = FakeCell(sweep_s=5.0)
    with Running(tmp_path, free_port, cell, speeds=(2000,)) as r:  # leaving it aborts the daemon
        sd = r.d.state_dir
        daemon_json = (sd / "daemon.json").read_text()
        cell_id = r.camp.cell_id
    (sd / "daemon.json").write_text(daemon_json)  # as kill -9 leaves it
    cred_file = tmp_path / "cred"
    cred_file.write_text(CRED)
    cred_file.chmod(0o600)
    sq = Squatter(free_port, cell_id)
    try:
        st = _cli("status", "--state-dir", str(sd), "--timeout", "2")
        assert st.returncode == 2 and f"is not cell {cell_id}" in st.stderr, st.stderr
        assert "Traceback" not in st.stderr
        pause = _cli("pause", "--state-dir", str(sd), "--timeout", "2")
        assert pause.returncode == 2 and f"is not cell {cell_id}" in pause.stderr, pause.stderr
        # nothing pinned on this machine, only the credential: the squatter cannot prove it
        ep = f"tcp/127.0.0.1:{free_port}"
        pause = _cli("pause", "--cell", cell_id, "--connect", ep, "--credential-file", str(cred_file),
                     "--timeout", "2")
        assert pause.returncode == 2 and "cannot prove it knows the cell's credential" in pause.stderr
        worker = _cli("worker", "--cell", cell_id, "--connect", ep, "--credential-file", str(cred_file),
                      "--duration", "2")
        assert worker.returncode == 2 and f"is not cell {cell_id}" in worker.stderr, worker.stderr
        # a key pinned earlier (known-cells file) that the squatter does not hold
        pin_key(cell_id, (sd / "cell_key.pub").read_text().strip())
        st = _cli("status", "--cell", cell_id, "--connect", ep, "--timeout", "2")
        assert st.returncode == 2 and f"is not cell {cell_id}" in st.stderr, st.stderr
        assert sq.commands == [] and sq.queries == []  # handed nothing, not even a signed command
    finally:
        sq.close()


def test_daemon_waits_for_a_squatted_port_then_exits_for_a_restart(tmp_path):
    port = _free_port()
    camp = tmp_path / "c.toml"
    camp.write_text(campaign_text(tmp_path / "state", port, speeds=(2000,))
                    .replace("status_period_s = 0.2", "status_period_s = 0.2\nbind_wait_s = 1"))
    camp.chmod(0o600)
    squat = socket.socket()
    squat.bind(("127.0.0.1", port))
    squat.listen()
    try:
        run = _cli("run", str(camp), "--quiet", "--no-report")
    finally:
        squat.close()
    assert run.returncode == 75, run.stdout + run.stderr  # README's unit restarts on it
    assert "still taken by another process" in run.stderr and "Traceback" not in run.stderr
    log = (tmp_path / "state" / "daemon.log").read_text()
    assert "is taken by another process (address in use); retrying" in log


def test_daemon_binds_once_the_squatter_leaves():
    from cellctl.daemon import open_listening_session

    port = _free_port()
    squat = socket.socket()
    squat.bind(("127.0.0.1", port))
    squat.listen()
    threading.Timer(1.0, squat.close).start()
    session = open_listening_session([f"tcp/127.0.0.1:{port}"], wait_s=10)
    session.close()


def test_refusal_flood_is_counted_not_journaled_one_by_one(tmp_path, free_port):
    cell = FakeCell(sweep_s=0.05)
    with Running(tmp_path, free_port, cell, speeds=(2000,), in_process_worker=False) as r:
        wait_for(lambda: r.d.phase == "waiting for analysis", what="sweep recorded")
        c, j = r.camp.cell_id, r.d.journal
        sid = j.outbox()[0].sweep_id
        n_events = len(j.events())
        for i in range(300):
            list(r.session.get(f"cell/{c}/cmd/pause", payload=b"{}", timeout=2))
        forged = json.dumps({"sweep_id": sid, "ok": True, "result": {}, "summary": {}}).encode()
        for i in range(300):
            r.session.put(f"cell/{c}/sweeps/{sid}/analysed", forged)
        for i in range(50):
            list(r.session.get(f"cell/{c}/sweeps/{sid}/claim", payload=b'{"worker": "m"}', timeout=2))
        wait_for(lambda: r.d.status.refusals.totals["result_refused"] == 300, what="results counted")
        totals = r.d.status.refusals.totals
        assert totals["command_refused"] == 300 and totals["worker_refused"] == 50
        assert len(j.events()) - n_events <= 6  # the first of each kind, not 650 rows
        r.d.status.refusals.flush()  # what the periodic summary writes
        summary = j.events(kind="command_refused_summary")[-1]
        assert summary.data["count"] == 299 and summary.data["reasons"] == {"not signed": 299}
        assert j.result(sid) is None


def test_nested_json_gets_a_refusal_reply_and_is_counted(tmp_path, free_port, caplog):
    cell = FakeCell(sweep_s=0.05)
    with Running(tmp_path, free_port, cell, speeds=(2000,), in_process_worker=False) as r:
        wait_for(lambda: r.d.phase == "waiting for analysis", what="sweep recorded")
        c = r.camp.cell_id
        nested = b"[" * 2048 + b"]" * 2048  # 4 kB
        replies = list(r.session.get(f"cell/{c}/cmd/pause", payload=nested, timeout=3))
        assert len(replies) == 1 and replies[0].ok is not None  # a signed refusal: {"ok": false}
        refusal = json.loads(replies[0].ok.payload.to_bytes())
        assert refusal["ok"] is False and "nested deeper than" in refusal["error"]
        obj = b'{"a":' * 3000 + b"1" + b"}" * 3000
        sid = r.d.journal.outbox()[0].sweep_id
        topic = f"cell/{c}/sweeps/{sid}/analysed"
        r.session.put(topic, obj, attachment=RequestSigner(CRED).attachment(topic, obj))  # signed, still refused
        replies = list(r.session.get(f"cell/{c}/sweeps/{sid}/claim", payload=obj, timeout=3))
        assert len(replies) == 1 and json.loads(replies[0].ok.payload.to_bytes())["ok"] is False
        wait_for(lambda: r.d.status.refusals.totals["result_refused"] == 1, what="nested result counted")
        assert r.d.status.refusals.totals["command_refused"] == 1
        assert r.d.status.refusals.totals["worker_refused"] == 1
    assert not [rec for rec in caplog.records if rec.exc_info], "a traceback was logged"


def test_secrets_stay_in_private_files_and_out_of_the_state_copies(tmp_path, free_port):
    from cellctl.campaign import load_campaign
    from cellctl.daemon import Daemon
    from cellctl.errors import UserError

    secret = "inline-Secret-4711"
    path = tmp_path / "c.toml"
    path.write_text(campaign_text(tmp_path / "state", free_port, speeds=(2000,), credential=secret))
    path.chmod(0o644)
    with pytest.raises(UserError, match="other users can read"):
        load_campaign(path)
    path.chmod(0o600)
    d = Daemon(load_campaign(path), run_attempt=FakeCell().run_attempt, probe=FakeCell().probe)
    d.prepare()
    d.journal.add_event("x", "force a WAL write")
    sd = d.state_dir
    try:
        assert (sd.stat().st_mode & 0o777) == 0o700
        for f in sd.iterdir():
            if f.is_file():
                assert f.stat().st_mode & 0o077 == 0, f"{f.name} is {f.stat().st_mode & 0o777:o}"
                assert f.name == "credential" or secret.encode() not in f.read_bytes(), f.name
        assert "<redacted>" in (sd / "campaign.toml").read_text()
        assert secret not in d.journal.campaign().campaign_toml
        assert (sd / "credential").read_text().strip() == secret  # where `cellctl pause --state-dir` looks
    finally:
        d.release()


def test_sigterm_while_storing_a_result_is_quiet_and_keeps_the_result(tmp_path, free_port, caplog):
    """The session closes (SIGTERM) between storing a result and acknowledging it."""
    from cellctl.bridge import Outbox

    cell = FakeCell(sweep_s=0.05)
    with Running(tmp_path, free_port, cell, speeds=(2000,), in_process_worker=False) as r:
        wait_for(lambda: r.d.phase == "waiting for analysis", what="sweep recorded")
        j = r.d.journal
        sid = j.outbox()[0].sweep_id
        closed = open_session()
        closed.close()
        outbox = Outbox(closed, j, r.camp.cell_id, r.d.state_dir / "results", credential=CRED)
        topic = f"cell/{r.camp.cell_id}/sweeps/{sid}/analysed"
        body = json.dumps({"sweep_id": sid, "attempt": 1, "worker": "w", "ok": True, "result": {},
                           "summary": {"x": 1.0}}).encode()

        class Bytes:
            def __init__(self, b):
                self.b = b

            def to_bytes(self):
                return self.b
        sample = type("S", (), {"key_expr": topic, "payload": Bytes(body),
                                "attachment": Bytes(RequestSigner(CRED).attachment(topic, body))})()
        with caplog.at_level(logging.INFO):
            outbox._on_analysed(sample)
        assert j.result(sid) is not None  # stored: nothing lost
        assert not [rec for rec in caplog.records if rec.exc_info or rec.levelno >= logging.ERROR]


def test_mutual_tls_deployment_on_loopback(tmp_path, free_port):
    """The documented secure deployment: daemon the only listener, on tls/ with mutual TLS;
    a client without a certificate of the cell's CA gets nothing at all."""
    from adapters.zenoh_session import TlsFiles
    from cellctl.campaign import parse_campaign
    from cellctl.certs import make_certificates
    from cellctl.daemon import Daemon

    make_certificates(tmp_path / "tls", ["127.0.0.1"])
    make_certificates(tmp_path / "other", ["127.0.0.1"])  # a CA the cell does not trust
    text = campaign_text(tmp_path / "state", free_port, speeds=(2000, 3000)).replace(
        f'endpoints = ["tcp/127.0.0.1:{free_port}"]',
        f'endpoints = ["tls/127.0.0.1:{free_port}"]\ntls_dir = "{tmp_path / "tls"}"')
    cell = FakeCell(sweep_s=3.0)
    d = Daemon(parse_campaign(text, "tls.toml"), run_attempt=cell.run_attempt, probe=cell.probe,
               analyze=fake_analyze)
    d.prepare()
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("outcome", d.run()), daemon=True)
    t.start()
    ep = f"tls/127.0.0.1:{free_port}"
    sessions = []
    try:
        wait_for(lambda: d.status is not None, what="status server")
        good = open_session(connect=[ep], tls=TlsFiles.from_dir(tmp_path / "tls", "client"))
        stranger = open_session(connect=[ep], tls=TlsFiles.from_dir(tmp_path / "other", "client"))
        plain = open_session(connect=[f"tcp/127.0.0.1:{free_port}"])
        sessions = [good, stranger, plain]
        ok_client = CellClient(good, d.campaign.cell_id, timeout_s=3.0, cell_key=d.identity.public_b64)
        wait_for(lambda: (ok_client.status() or {}).get("current"), what="status over mutual TLS")
        for s in (stranger, plain):
            assert CellClient(s, d.campaign.cell_id, timeout_s=1.0, cell_key=d.identity.public_b64,
                              pin=False).status() is None
        ok, body = ok_client.command("skip", CRED, reason="over TLS")
        assert ok, body
        t.join(timeout=30)
        assert out.get("outcome") == "completed"  # the in-process worker analysed over TLS too
        assert d.journal.counts()["analysed"] + d.journal.counts()["skipped"] == 2
    finally:
        if d.executor is not None:
            d.executor.request_abort("test teardown")
        d._abort_drain = True
        t.join(timeout=20)
        for s in sessions:
            s.close()


def test_credential_files_readable_by_others_are_refused(tmp_path):
    from cellctl.campaign import parse_campaign
    from cellctl.errors import UserError

    secret = tmp_path / "cell.secret"
    secret.write_text("a-long-enough-secret\n")
    secret.chmod(0o644)
    out = _cli("pause", "--cell", "c1", "--connect", "tcp/127.0.0.1:9", "--credential-file", str(secret))
    assert out.returncode == 2 and "can be read by other users" in out.stderr, out.stderr
    camp = parse_campaign(campaign_text(tmp_path / "s", 9).replace('credential = "s3cret-cred"',
                                                                   f'credential_file = "{secret}"'), "c.toml")
    with pytest.raises(UserError, match="can be read by other users"):
        camp.configured_credential()
    secret.chmod(0o600)
    assert camp.configured_credential() == "a-long-enough-secret"


def test_an_older_journal_holding_the_inline_credential_is_scrubbed_on_resume(tmp_path, free_port):
    import sqlite3

    from cellctl.campaign import load_campaign
    from cellctl.daemon import Daemon

    secret = "inline-Secret-0815"
    path = tmp_path / "c.toml"
    path.write_text(campaign_text(tmp_path / "state", free_port, speeds=(2000,), credential=secret))
    path.chmod(0o600)
    d = Daemon(load_campaign(path), run_attempt=FakeCell().run_attempt, probe=FakeCell().probe)
    d.prepare()
    d.release()
    sd = d.state_dir
    with sqlite3.connect(sd / "journal.sqlite") as db:  # as the previous release stored it
        db.execute("UPDATE campaign SET campaign_toml = ?", (path.read_text(),))
    (sd / "campaign.toml").write_text(path.read_text())
    d = Daemon(load_campaign(path), run_attempt=FakeCell().run_attempt, probe=FakeCell().probe)
    d.prepare()
    try:
        for f in sd.glob("journal.sqlite*"):
            assert secret.encode() not in f.read_bytes(), f.name
        assert secret not in (sd / "campaign.toml").read_text()
    finally:
        d.release()


def test_request_macs_are_bound_to_key_time_and_credential(monkeypatch):
    from cellctl import auth

    signer, verifier = RequestSigner(CRED), auth.RequestVerifier(CRED)
    body = b'{"worker": "w"}'
    att = signer.attachment("cell/c/sweeps/s/claim", body)
    assert verifier.check("cell/c/cmd/abort", body, att) == "bad signature (not the cell's credential)"
    assert verifier.check("cell/c/sweeps/s/claim", body + b" ", att).startswith("bad signature")
    assert auth.RequestVerifier("another-cred").check("cell/c/sweeps/s/claim", body, att).startswith("bad")
    assert verifier.check("cell/c/sweeps/s/claim", body, att) is None
    real_time = time.time
    monkeypatch.setattr(auth.time, "time", lambda: real_time() - 120)  # a request made 2 min ago
    old = signer.attachment("cell/c/sweeps/s/claim", body)
    monkeypatch.setattr(auth.time, "time", real_time)
    assert verifier.check("cell/c/sweeps/s/claim", body, old).startswith("stale timestamp")
    ident = CellIdentity.generate()
    cell_att = ident.attachment("cell/c/status", b"{}", "nonce1")
    v = auth.CellVerifier(ident.public_b64)
    assert v.check("cell/c/status", b"{}", cell_att, "nonce1") is None
    assert v.check("cell/c/status", b"{}", cell_att, "nonce2") == "not signed with the cell's key"
    assert auth.CellVerifier(CellIdentity.generate().public_b64).check(
        "cell/c/status", b"{}", cell_att, "nonce1") == "not signed with the cell's key"
