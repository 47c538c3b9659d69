"""Bridge and operator interface over real zenoh (loopback), daemon in a thread on the fake cell.

The cell and the analysis are fakes (fakes.py), injected so that these tests exercise
the zenoh protocol, the outbox and the journal deterministically; the real simulator,
sweep runner and analyze_sweep are exercised in test_real_campaign.py.
"""

import json
import threading
import time


from adapters.zenoh_session import open_session
from cellctl.auth import RequestSigner
from cellctl.worker import Worker
from cellctl.daemon import Daemon
from cellctl.status import CellClient
from tests.daemon.fakes import FakeCell, fake_analyze, fake_campaign


CRED = "s3cret-cred"  # fakes.campaign_text's credential


def sign(credential, topic, body):
    """The attachment a worker with ``credential`` puts on a result."""
    return RequestSigner(credential).attachment(topic, body)


def wait_for(cond, timeout=15.0, what="condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    raise AssertionError(f"{what} not reached within {timeout} s")


class Running:
    def __init__(self, tmp_path, port, cell, **kw):
        self.camp = fake_campaign(tmp_path / "state", port, **kw)
        self.cell = cell
        self.d = Daemon(self.camp, run_attempt=cell.run_attempt, probe=cell.probe, analyze=fake_analyze)
        self.d.prepare()
        self.out = {}
        self.t = threading.Thread(target=lambda: self.out.setdefault("outcome", self.d.run()), daemon=True)

    def __enter__(self):
        self.t.start()
        wait_for(lambda: self.d.status is not None, what="status server")
        self.session = open_session(connect=[f"tcp/127.0.0.1:{self.port}"])
        self.client = CellClient(self.session, self.camp.cell_id, timeout_s=5.0,
                                 cell_key=self.d.identity.public_b64)
        return self

    @property
    def port(self):
        return int(self.camp.operator.endpoints[0].rsplit(":", 1)[1])

    def __exit__(self, *exc):
        if self.d.executor is not None:
            self.d.executor.request_abort("test teardown")
        self.d._abort_drain = True
        self.t.join(timeout=20)
        self.session.close()


def test_status_commands_credential_and_malformed(tmp_path, free_port):
    cell = FakeCell(sweep_s=1.0)
    with Running(tmp_path, free_port, cell) as r:
        c = r.client
        events = []
        sub = c.subscribe("events", events.append)
        wait_for(c.alive, what="liveliness token")
        wait_for(lambda: (c.status() or {}).get("current"), what="a sweep running")
        st = c.status()
        assert st["state"] == "running" and st["cell_id"] == r.camp.cell_id
        assert st["current"]["sweep_id"] == "n2000_ivo10_evc10" and st["pending"] == 3
        assert set(st) >= {"progress_pct", "eta_utc", "counts", "last_result", "change", "phase"}

        # refused unsigned / signed with a wrong credential; nothing changes
        ok, body = c.command("pause", None)
        assert not ok and body["error"] == "refused: not signed"
        ok, body = c.command("pause", "guess-guess")  # the cell does not confirm it: nothing is sent
        assert not ok and "does not confirm this credential: the credential is wrong" in body["error"], body
        c.credential = c._signer = None  # the garbage below goes out unsigned
        for garbage in (b"\xff\xfe not json", "[1, 2]", json.dumps({"credential": 5}),
                        json.dumps({"reason": "x", "sudo": True})):
            ok, body = c.command("abort", None, raw_payload=garbage)
            assert not ok and body["error"].startswith("refused: malformed payload"), body
        assert r.d.executor._req.pause is None and r.d.executor._req.abort is None
        assert c.status()["state"] == "running"
        # counted, but only the first is journaled at once (the rest in a periodic summary)
        assert r.d.status.refusals.totals["command_refused"] == 5
        assert r.d.status.refusals.totals["identity_refused"] == 1  # the wrong credential's identity query
        refused = r.d.journal.events(kind="command_refused")
        assert [e.data["why"] for e in refused] == ["not signed"]
        c.credential = c._signer = None  # the valid commands below bring their own credential

        change = c.status()["change"]
        ok, body = c.command("pause", "s3cret-cred", reason="test pause")
        assert ok and body["command"] == "pause"
        wait_for(lambda: c.status()["state"] == "paused", what="paused")
        st = c.status()
        assert st["change"] > change and st["pause_reasons"] == ["operator: test pause"]
        assert r.d.journal.attempts("n2000_ivo10_evc10")[0].outcome == "discarded"
        ok, body = c.command("resume", "s3cret-cred")
        assert ok
        wait_for(lambda: c.status()["state"] == "running", what="resumed")
        ok, body = c.command("abort", "s3cret-cred")
        assert ok
        r.t.join(timeout=15)
        assert r.out["outcome"] == "aborted"
        kinds = {e["kind"] for e in events}
        assert {"sweep_started", "state", "command", "command_refused"} <= kinds
        sub.undeclare()
    # the token disappears with the daemon
    s = open_session(connect=[f"tcp/127.0.0.1:{free_port}"])
    try:
        assert CellClient(s, r.camp.cell_id, timeout_s=1.0).alive() is False
    finally:
        s.close()


def test_worker_down_sweeps_wait_in_outbox_then_analysed_once(tmp_path, free_port):
    cell = FakeCell(sweep_s=0.05)
    with Running(tmp_path, free_port, cell, in_process_worker=False, reoffer_s=0.3) as r:
        wait_for(lambda: r.d.phase == "waiting for analysis", what="all sweeps recorded")
        time.sleep(0.8)  # several re-offers go unanswered
        j = r.d.journal
        assert j.counts()["recorded"] == 3 and len(j.outbox()) == 3
        assert all(e.offers >= 2 for e in j.outbox())  # re-offered while nobody listened
        # two workers come up: they share the backlog by claims, each sweep analysed once
        sessions = [open_session(connect=[f"tcp/127.0.0.1:{free_port}"]) for _ in range(2)]
        workers = [Worker(s, r.camp.cell_id, f"w{i}", analyze=fake_analyze, credential=CRED).start()
                   for i, s in enumerate(sessions)]
        try:
            r.t.join(timeout=20)
            assert r.out["outcome"] == "completed"
        finally:
            for w in workers:
                w.stop()
            for s in sessions:
                s.close()
        assert j.counts()["analysed"] == 3 and j.outbox() == []
        assert len(j.results()) == 3
        assert sum(w.analysed_count for w in workers) == 3  # no sweep analysed twice
        assert len(j.events(kind="sweep_analysed")) == 3
        files = sorted(p.name for p in (r.d.state_dir / "results").glob("*.json"))
        assert files == sorted(f"{s.sweep_id}.json" for s in j.sweeps())
        res = json.loads((r.d.state_dir / "results" / files[0]).read_text())
        assert res["result"]["recording_text"].endswith("attempt 1\n")  # the offered file was read


def test_duplicate_results_do_not_count_twice(tmp_path, free_port):
    """At-least-once: the same analysed message delivered twice is stored once."""
    cell = FakeCell(sweep_s=0.05)
    with Running(tmp_path, free_port, cell, in_process_worker=False, reoffer_s=0.3) as r:
        wait_for(lambda: r.d.phase == "waiting for analysis", what="all sweeps recorded")
        sid = r.d.journal.outbox()[0].sweep_id
        msg = {"sweep_id": sid, "attempt": 1, "worker": "dup", "ok": True,
               "result": {"quality": {"hysteresis_rms_pct": 0.1}}, "summary": {"x": 1}}
        body = json.dumps(msg).encode()
        for _ in range(3):
            topic = f"cell/{r.camp.cell_id}/sweeps/{sid}/analysed"
            r.session.put(topic, body, attachment=sign(CRED, topic, body))
        wait_for(lambda: r.d.journal.result(sid) is not None, what="result stored")
        time.sleep(0.3)
        assert len(r.d.journal.events(kind="sweep_analysed")) == 1
        assert r.d.journal.result(sid).worker == "dup"


def test_dead_workers_claim_is_released_by_its_liveliness_token(tmp_path, free_port):
    """A worker that dies mid-analysis holds a claim; its vanished token frees the sweep at once."""
    cell = FakeCell(sweep_s=0.05)
    with Running(tmp_path, free_port, cell, speeds=(2000,), in_process_worker=False,
                 reoffer_s=60.0) as r:
        wait_for(lambda: r.d.phase == "waiting for analysis", what="sweep recorded")
        started = threading.Event()

        def hang(request):
            started.set()
            time.sleep(30)
            return fake_analyze(request)
        s1 = open_session(connect=[f"tcp/127.0.0.1:{free_port}"])
        w1 = Worker(s1, r.camp.cell_id, "doomed", analyze=hang, credential=CRED).start()
        assert started.wait(10)  # w1 holds the claim now
        s1.close()  # the process "dies": its liveliness token disappears
        s2 = open_session(connect=[f"tcp/127.0.0.1:{free_port}"])
        w2 = Worker(s2, r.camp.cell_id, "rescuer", analyze=fake_analyze, credential=CRED).start()
        try:
            # far sooner than the 60 s re-offer period and the claim lease
            r.t.join(timeout=15)
            assert r.out.get("outcome") == "completed"
        finally:
            w2.stop()
            s2.close()
        j = r.d.journal
        assert [x.worker for x in j.results()] == ["rescuer"]
        assert j.events(kind="worker_lost")[0].data["worker"] == "doomed"
        del w1


def test_forged_results_and_workers_without_credential_are_refused(tmp_path, free_port):
    cell = FakeCell(sweep_s=0.05)
    with Running(tmp_path, free_port, cell, speeds=(2000,), in_process_worker=False,
                 reoffer_s=0.3) as r:
        wait_for(lambda: r.d.phase == "waiting for analysis", what="sweep recorded")
        sid = r.d.journal.outbox()[0].sweep_id
        topic = f"cell/{r.camp.cell_id}/sweeps/{sid}/analysed"
        forged = json.dumps({"sweep_id": sid, "attempt": 1, "worker": "mallory", "ok": True,
                             "result": {}, "summary": {"eta_v_dra_mean": 9.9}}).encode()
        r.session.put(topic, forged)  # unsigned
        r.session.put(topic, forged, attachment=sign("guess-guess", topic, forged))  # wrong key
        s1 = open_session(connect=[f"tcp/127.0.0.1:{free_port}"])
        w = Worker(s1, r.camp.cell_id, "nokey", analyze=fake_analyze).start()
        try:
            wait_for(lambda: w.refused_count >= 2, what="worker refused")  # backlog + claim
        finally:
            w.stop()
            s1.close()
        assert w.analysed_count == 0
        j = r.d.journal
        assert j.result(sid) is None and j.sweep(sid).status == "recorded"
        wait_for(lambda: r.d.status.refusals.totals["result_refused"] == 2, what="both forged results refused")
        assert [e.data["why"] for e in j.events(kind="result_refused")] == ["not signed"]
        assert j.events(kind="worker_refused")
