"""Analysis that fails (issue 12 item 15): the failing worker's claim is released at once
(another worker gets the sweep without waiting for the 600 s lease), a failed try is retried,
and after ``max_analysis_tries`` the sweep is failed with the reason. Real zenoh on loopback,
the fake cell and analysis of fakes.py (the harness of test_bridge_status.py)."""

import threading
import time

from adapters.zenoh_session import open_session
from cellctl.worker import Worker
from tests.daemon.fakes import FakeCell, fake_analyze
from tests.daemon.test_bridge_status import CRED, Running, wait_for


class OneShotWorker(Worker):
    """Claims (and analyses) at most ``claims`` sweeps, then stays alive without claiming:
    its liveliness token stays, so only the result itself can release its claim."""

    def __init__(self, *a, claims: int = 1, **kw):
        super().__init__(*a, **kw)
        self.claims_left = claims

    def _claim(self, sid: str) -> bool:
        if self.claims_left <= 0:
            return False
        granted = super()._claim(sid)
        self.claims_left -= int(granted)
        return granted


def _broken(request):
    raise ValueError("recording unreadable on this worker")


def test_a_failed_analysis_releases_the_claim_to_another_worker_at_once(tmp_path, free_port):
    cell = FakeCell(sweep_s=0.05)
    # re-offers every 0.3 s; the claim lease stays at its 600 s default
    with Running(tmp_path, free_port, cell, speeds=(2000,), in_process_worker=False, reoffer_s=0.3) as r:
        wait_for(lambda: r.d.phase == "waiting for analysis", what="sweep recorded")
        s1 = open_session(connect=[f"tcp/127.0.0.1:{free_port}"])
        flaky = OneShotWorker(s1, r.camp.cell_id, "flaky", analyze=_broken, credential=CRED).start()
        wait_for(lambda: len(r.d.journal.events(kind="analysis_error")) == 1, what="the failed try")
        assert flaky.analysed_count == 1
        s2 = open_session(connect=[f"tcp/127.0.0.1:{free_port}"])
        good = Worker(s2, r.camp.cell_id, "good", analyze=fake_analyze, credential=CRED).start()
        try:
            r.t.join(timeout=15)  # far sooner than the 600 s lease the failed claim held
            assert r.out.get("outcome") == "completed"
        finally:
            for w, s in ((good, s2), (flaky, s1)):
                w.stop()
                s.close()
        j = r.d.journal
        (sweep,) = j.sweeps()
        assert sweep.status == "analysed" and [x.worker for x in j.results()] == ["good"]
        (err,) = j.events(kind="analysis_error")
        assert "flaky" in err.message and "recording unreadable" in err.data["reason"]


def test_analysis_is_retried_then_the_sweep_fails_after_max_analysis_tries(tmp_path, free_port):
    cell = FakeCell(sweep_s=0.05)
    calls = []

    def always_broken(request):
        calls.append(request["sweep_id"])
        raise ValueError("not a dual-ramp sweep")

    with Running(tmp_path, free_port, cell, speeds=(2000,), in_process_worker=False, reoffer_s=0.2) as r:
        tries = 3  # the Outbox default max_analysis_tries
        wait_for(lambda: r.d.phase == "waiting for analysis", what="sweep recorded")
        s = open_session(connect=[f"tcp/127.0.0.1:{free_port}"])
        w = Worker(s, r.camp.cell_id, "w", analyze=always_broken, credential=CRED).start()
        try:
            r.t.join(timeout=20)
            assert r.out.get("outcome") is not None
        finally:
            w.stop()
            s.close()
        j = r.d.journal
        (sweep,) = j.sweeps()
        assert sweep.status == "failed" and sweep.reason.startswith("analysis failed:")
        assert "not a dual-ramp sweep" in sweep.reason
        assert len(calls) == tries  # tried exactly max_analysis_tries times, then given up
        assert len(j.events(kind="analysis_error")) == tries - 1
        assert len(j.events(kind="analysis_failed")) == 1
        assert j.outbox() == []  # acknowledged: no longer offered
        time.sleep(0.5)
        assert len(calls) == tries  # and not tried again


def test_a_try_that_fails_once_is_retried_and_analysed(tmp_path, free_port):
    cell = FakeCell(sweep_s=0.05)
    calls = []
    lock = threading.Lock()

    def fails_first(request):
        with lock:
            calls.append(request["sweep_id"])
            first = len(calls) == 1
        if first:
            raise RuntimeError("worker out of memory")
        return fake_analyze(request)

    with Running(tmp_path, free_port, cell, speeds=(2000,), in_process_worker=False, reoffer_s=0.2) as r:
        wait_for(lambda: r.d.phase == "waiting for analysis", what="sweep recorded")
        s = open_session(connect=[f"tcp/127.0.0.1:{free_port}"])
        w = Worker(s, r.camp.cell_id, "w", analyze=fails_first, credential=CRED).start()
        try:
            r.t.join(timeout=15)
            assert r.out.get("outcome") == "completed"
        finally:
            w.stop()
            s.close()
        j = r.d.journal
        assert j.sweeps()[0].status == "analysed" and len(calls) == 2
        assert len(j.events(kind="analysis_error")) == 1 and not j.events(kind="analysis_failed")
