"""The daemon with the real pieces: simulator, SimAdapter, sweep runner, recorder, analyze_sweep.

Short ramps and few sweeps keep this module to well under a minute. The daemon runs
as a `cellctl run` subprocess; this test process is the second process that kills it,
reads its status and commands it over zenoh (loopback, a free port).
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from adapters.zenoh_session import open_session
from cellctl.campaign import parse_campaign
from cellctl.daemon import Daemon
from cellctl.journal import Journal
from cellctl.status import CellClient
from tests.adapters.conftest import stop_process
from tests.daemon.daemon_process import kill_leftovers, wait_journal

ROOT = Path(__file__).resolve().parents[2]


def campaign(tmp_path: Path, port: int, speeds=(2500, 3500), extra: str = "", ramp_s: float = 4.0) -> Path:
    f = tmp_path / "camp.toml"
    f.write_text(f'''name = "real"
cell_id = "real{port}"
state_dir = "state"
[sweeps]
speeds_rpm = [{", ".join(map(str, speeds))}]
cam_points = [[10, 10]]
p_min_pa = 45000
p_max_pa = 110000
ramp_s = {ramp_s}
t_low_s = 1
t_high_s = 1
[operator]
endpoints = ["tcp/127.0.0.1:{port}"]
status_period_s = 0.5
[bridge]
reoffer_s = 2
{extra}
''')
    return f


def start(camp: Path, pace: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "cellctl.cli", "run", str(camp), "--pace", pace,
                             "--no-report", "--quiet"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def test_kill_9_mid_sweep_real_campaign_completes_each_sweep_once(tmp_path, free_port):
    camp = campaign(tmp_path, free_port, speeds=(2500, 3500, 4500))
    sd = tmp_path / "state"
    procs = []
    try:
        for k in range(2):  # kill during the k-th sweep, in its ramp
            p = start(camp, "x8")
            procs.append(p)
            wait_journal(sd, lambda j: j.sweeps()[k].status == "running", p)
            time.sleep(1.0)
            os.kill(p.pid, signal.SIGKILL)
            p.wait(timeout=10)
        p = start(camp, "max")
        procs.append(p)
        out, _ = p.communicate(timeout=180)
        assert p.returncode == 0, out
    finally:
        kill_leftovers(procs)
    j = Journal.open(sd, readonly=True)
    sweeps = j.sweeps()
    assert [s.status for s in sweeps] == ["analysed"] * 3
    assert sorted(r.sweep_id for r in j.results()) == sorted(s.sweep_id for s in sweeps)
    assert sorted(e.sweep_id for e in j.events(kind="sweep_analysed")) == sorted(s.sweep_id for s in sweeps)
    interrupted = [a for a in j.attempts() if a.outcome == "interrupted"]
    assert {a.sweep_id for a in interrupted} == {sweeps[0].sweep_id, sweeps[1].sweep_id}
    for a in interrupted:  # a killed attempt never leaves a file that looks complete
        assert not Path(a.recording_path).exists()
    for s in sweeps:
        assert Path(s.recording_path).name == f"{s.sweep_id}.a{s.attempt}.mf4"
        res = json.loads(Path(s.result_path).read_text())
        assert res["attempt"] == s.attempt and res["recording_path"] == s.recording_path
        obs = res["result"]["errors"]["observer"]["dra"]
        assert obs["rmse_pct"] < 2.0  # a real analysis of a real recording, not a placeholder
    assert sorted(p.name for p in (sd / "recordings").glob("*.mf4")) == \
        sorted(Path(s.recording_path).name for s in sweeps)


def test_second_process_reads_status_pauses_resumes_aborts(tmp_path, free_port):
    camp = campaign(tmp_path, free_port, speeds=(2500, 3500, 4500), ramp_s=20.0)
    sd = tmp_path / "state"
    p = start(camp, "x4")  # ~12 s of wall time per sweep: the pause lands mid-ramp
    session = None
    try:
        wait_journal(sd, lambda j: j.sweeps()[0].status == "running", p)
        cred = (sd / "credential").read_text().strip()
        session = open_session(connect=[f"tcp/127.0.0.1:{free_port}"])
        c = CellClient(session, f"real{free_port}", timeout_s=5.0)
        assert c.alive()
        st = c.status()
        assert st["state"] == "running" and st["current"]["sweep_id"] == "n2500_ivo10_evc10"
        ok, body = c.command("pause", None)
        assert not ok and "refused" in body["error"]
        ok, body = c.command("pause", cred, reason="operator test")
        assert ok, body
        t0 = time.monotonic()
        while c.status()["state"] != "paused":
            assert time.monotonic() - t0 < 20
            time.sleep(0.1)
        j = Journal.open(sd, readonly=True)
        assert j.attempts("n2500_ivo10_evc10")[0].outcome == "discarded"
        # the CLI, a third process, reads the same status and resumes
        cli = subprocess.run([sys.executable, "-m", "cellctl.cli", "status", "--state-dir", str(sd),
                              "--json"], cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert cli.returncode == 0, cli.stderr
        doc = json.loads(cli.stdout)
        assert doc["cell_id"] == f"real{free_port}" and doc["state"] == "paused"
        assert doc["pause_reasons"] == ["operator: operator test"]
        cli = subprocess.run([sys.executable, "-m", "cellctl.cli", "resume", "--state-dir", str(sd)],
                             cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert cli.returncode == 0 and "resuming" in cli.stdout, cli.stdout + cli.stderr
        wait_journal(sd, lambda j: j.sweeps()[0].status == "running" and j.sweeps()[0].attempt == 2, p)
        ok, body = c.command("abort", cred)
        assert ok, body
        out, _ = p.communicate(timeout=60)
        assert p.returncode == 3  # aborted: not a success, and not a crash
        j = Journal.open(sd, readonly=True)
        assert j.campaign().state == "aborted"
        assert [e.data["command"] for e in j.events(kind="command")] == ["pause", "resume", "abort"]
        assert j.events(kind="command_refused")[0].data["why"] == "not signed"
        assert j.sweeps()[0].status == "pending"  # resumable later with `cellctl run`
    finally:
        if session is not None:
            session.close()
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)


def test_stale_sensor_suspends_then_resumes_on_the_simulator(tmp_path, free_port):
    extra = ('[adapter.options]\nfaults = [{kind = "dropout", channel = "p_im_pa", start_s = 0.0, '
             'end_s = 1.5}]\n[suspenders]\nsettle_s = 1.0\npoll_s = 0.01\n')
    f = campaign(tmp_path, free_port, speeds=(3000,), extra=extra)
    camp = parse_campaign(f.read_text(), "camp.toml", str(f))
    events = []
    d = Daemon(camp, on_update=lambda k, m, data: events.append((k, m, data)))
    d.prepare()
    assert d.run() == "completed"
    sus = [(data["transition"], data.get("time_s")) for k, m, data in events if k == "suspender"]
    assert [t for t, _ in sus] == ["tripped", "suspended", "cleared", "settling", "released"]
    tripped = next(m for k, m, data in events if k == "suspender" and data["transition"] == "tripped")
    assert "sensor stale: p_im_pa" in tripped
    cleared_t = dict(sus)["cleared"]
    assert cleared_t >= 1.5 - 1e-6 and dict(sus)["released"] - cleared_t >= 1.0 - 1e-6
    j = d.journal
    assert j.counts()["analysed"] == 1 and j.counts()["failed"] == 0
    states = [e.data["state"] for e in j.events(kind="campaign_state")]
    assert "paused" in states and states[-1] == "completed"  # a pause, reported as a pause


def test_separate_worker_down_for_part_of_the_campaign(tmp_path, free_port):
    """`cellctl run --no-worker` + `cellctl worker` processes: a worker killed mid-campaign only
    delays analysis; the sweeps wait in the outbox and are analysed once after it returns."""
    camp = campaign(tmp_path, free_port, speeds=(2500, 3500, 4500))
    sd = tmp_path / "state"
    cell = f"real{free_port}"
    d = subprocess.Popen([sys.executable, "-m", "cellctl.cli", "run", str(camp), "--pace", "x6",
                          "--no-worker", "--no-report", "--quiet"], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)

    def worker(name, *extra):
        return subprocess.Popen([sys.executable, "-m", "cellctl.cli", "worker", "--cell", cell,
                                 "--connect", f"tcp/127.0.0.1:{free_port}", "--name", name,
                                 "--duration", "120", "--state-dir", str(sd), *extra], cwd=ROOT,
                                stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
    procs = [d]
    try:
        wait_journal(sd, lambda j: j.sweeps()[0].status == "running", d)
        w1 = worker("w1")
        procs.append(w1)
        wait_journal(sd, lambda j: j.sweeps()[0].status == "analysed", d, timeout=90)
        os.kill(w1.pid, signal.SIGKILL)
        w1.wait(timeout=10)
        wait_journal(sd, lambda j: j.counts()["pending"] + j.counts()["running"] == 0
                     and len(j.outbox()) >= 1, d, timeout=90)
        time.sleep(2.5)  # at least one re-offer goes unanswered
        j = Journal.open(sd, readonly=True)
        waiting = len(j.outbox())
        assert waiting >= 1 and j.counts()["analysed"] == 3 - waiting
        assert all(e.offers >= 1 for e in j.outbox())
        w2 = worker("w2", "--fetch", "always")  # as if on a machine without the state dir
        procs.append(w2)
        out, _ = d.communicate(timeout=120)
        assert d.returncode == 0, out
        w2.send_signal(signal.SIGINT)
        w2_out, _ = w2.communicate(timeout=30)
        assert f"{waiting} sweeps analysed, {waiting} recordings fetched over zenoh" in w2_out, w2_out
    finally:
        kill_leftovers(procs)
    j = Journal.open(sd, readonly=True)
    assert [s.status for s in j.sweeps()] == ["analysed"] * 3
    workers = [r.worker for r in j.results()]
    assert workers[0] == "w1" and workers.count("w2") == waiting
    assert len(j.events(kind="sweep_analysed")) == 3
    assert len(list((sd / "results").glob("*.json"))) == 3


def test_campaign_through_the_zenoh_adapter_and_a_gateway_process(tmp_path, free_port):
    """`--adapter zenoh`: the simulated engine is served by `cellctl sim-gateway` in another process."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        gw_port = s.getsockname()[1]
    extra = f'[adapter]\nkind = "zenoh"\noptions = {{ cell_id = "gw{gw_port}", connect = ["tcp/127.0.0.1:{gw_port}"] }}\n'
    camp = campaign(tmp_path, free_port, speeds=(3000,), extra=extra)
    gw = subprocess.Popen([sys.executable, "-m", "cellctl.cli", "sim-gateway", "--listen",
                           f"tcp/127.0.0.1:{gw_port}", "--cell-id", f"gw{gw_port}"], cwd=ROOT,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        res = subprocess.run([sys.executable, "-m", "cellctl.cli", "run", str(camp), "--no-report",
                              "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stdout + res.stderr
    finally:
        stop_process(gw)
    j = Journal.open(tmp_path / "state", readonly=True)
    (s,) = j.sweeps()
    assert s.status == "analysed"
    res = json.loads(Path(s.result_path).read_text())["result"]
    assert res["metadata"]["adapter"] == "zenoh"
    assert res["quality"]["dra_coverage_fraction"] > 0.5


def test_demo_command_end_to_end(tmp_path):
    """The README's first command: every sweep analysed and within the measure of success."""
    res = subprocess.run([sys.executable, "-m", "cellctl.cli", "demo", "--state-dir",
                          str(tmp_path / "demo")], cwd=ROOT, capture_output=True, text=True,
                         timeout=290, env={**os.environ, "COLUMNS": "120"})
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "demo completed" in res.stdout and "eta_v curves" in res.stdout
    last = res.stdout.strip().splitlines()[-1]
    assert last.startswith("report: ") and last.endswith("index.html"), last
    assert Path(last.removeprefix("report: ")).stat().st_size > 0
    j = Journal.open(tmp_path / "demo", readonly=True)
    # the quality gate may re-run a sweep with a longer ramp: the result of record per
    # speed is the one nothing supersedes
    sweeps = [s for s in j.sweeps() if s.superseded_by is None]
    assert sorted(s.speed_rpm for s in sweeps) == [1500.0, 2000.0, 3000.0, 4500.0]
    assert all(s.status == "analysed" for s in j.sweeps())
    for s in sweeps:
        obs = json.loads(Path(s.result_path).read_text())["result"]["errors"]["observer"]["dra"]
        assert obs["rmse_pct"] < 1.0 and obs["mae_pct"] < 2.0, (s.sweep_id, obs)


def test_campaign_through_the_can_adapter_and_the_simulated_ecu_gateway(tmp_path, free_port):
    """`adapter.kind = "can"` on python-can's virtual bus, the simulated ECU gateway in this process."""
    import uuid

    from adapters.can.gateway import CanGateway
    from simulator import EngineSimulator, load_engine

    channel = f"daemon-{uuid.uuid4().hex[:8]}"
    extra = f'[adapter]\nkind = "can"\noptions = {{ interface = "virtual", channel = "{channel}" }}\npace = "max"\n'
    f = campaign(tmp_path, free_port, speeds=(3000,), extra=extra)
    camp = parse_campaign(f.read_text(), "camp.toml", str(f))
    sim = EngineSimulator(load_engine(None), seed=1)
    sim.reset(speed_rpm=3000.0, p_im_pa=50e3)
    with CanGateway(sim, interface="virtual", channel=channel):
        d = Daemon(camp)
        d.prepare()
        assert d.run() == "completed"
    (s,) = d.journal.sweeps()
    assert s.status == "analysed", s.reason
    res = json.loads(Path(s.result_path).read_text())["result"]
    assert res["metadata"]["adapter"] == "can"
    assert res["quality"]["dra_coverage_fraction"] > 0.5


@pytest.mark.parametrize("on_trip,outcome", [("next_sweep", "completed"), ("stop_campaign", "failed")])
def test_overboost_trip_fails_the_sweep_and_on_trip_decides_the_campaign(tmp_path, free_port, on_trip,
                                                                          outcome):
    extra = ('[adapter.options]\nfaults = [{kind = "wastegate_stuck_closed", start_s = 0.0}]\n'
             f'[limits]\non_trip = "{on_trip}"\n[suspenders]\nsettle_s = 0.5\n')
    f = campaign(tmp_path, free_port, speeds=(3000, 3500), extra=extra)
    f.write_text(f.read_text().replace("p_max_pa = 110000", "p_max_pa = 200000"))
    camp = parse_campaign(f.read_text(), "camp.toml", str(f))
    events = []
    d = Daemon(camp, on_update=lambda k, m, data: events.append((k, data)))
    d.prepare()
    assert d.run() == outcome
    first = d.journal.sweeps()[0]
    # the stuck wastegate is caught as an actuator fault (it does not follow its demand)
    # before it can overboost
    assert first.status == "failed" and first.reason.startswith(("limit trip: p_boost_max_pa abort_sweep",
                                                                 "limit trip: wastegate_follow abort_sweep"))
    assert [a.outcome for a in d.journal.attempts(first.sweep_id)] == ["failed"]  # not re-run
    assert any(k == "limit_trip" and data.get("reaction") == "abort_sweep" for k, data in events)
    second = d.journal.sweeps()[1].status
    assert second == ("failed" if on_trip == "next_sweep" else "pending")
