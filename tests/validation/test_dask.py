"""``cellctl validate --scheduler``: the study on a Dask distributed cluster. A two-worker
LocalCluster on loopback (processes, dashboard off) stands in for the cluster."""

import json
import os
import signal

import pytest

from cellctl.validation import study as st
from tests.validation.fakes import slow_logged_case

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    # dashboard off; the scheduler's bare HTTP endpoint (health, metrics) would still try the
    # fixed port 8787 unless it is given a free loopback one
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, scheduler_port=0,
                      scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"}) as c:
        yield c


def _tables(d):
    """The study's Markdown tables without the wall-time line."""
    from cellctl.validation.tables import markdown_report

    return [ln for ln in markdown_report(d).splitlines() if "wall time" not in ln]


def test_dask_path_gives_the_same_tables_as_the_local_path(cluster):
    cfg = dict(speeds_rpm=(6000.0,), ramps_s=(3.0, 10.0), smoothing_study=False, asymmetric=False,
               extend_max_s=0, profile="ideal")
    local = st.run_study(st.StudyConfig(workers=1, **cfg))
    on_dask = st.run_study(st.StudyConfig(scheduler=cluster.scheduler_address, **cfg))
    assert not local.failures and not on_dask.failures
    assert on_dask.workers == 2
    a, b = (json.loads(json.dumps(r.to_dict())) for r in (local, on_dask))
    assert a["rows"] == b["rows"] and a["recommended"] == b["recommended"]
    assert _tables(a) == _tables(b)


def test_a_worker_killed_mid_study_loses_no_case(cluster, tmp_path):
    import functools
    import time

    log = tmp_path / "starts.txt"
    killed = []

    def kill_the_worker_that_just_started_a_case(res):
        if not killed:
            time.sleep(0.3)  # the worker that finished has picked up its next 1 s case
            pid = int(log.read_text().splitlines()[-1].split()[1])
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    cfg = st.StudyConfig(speeds_rpm=(3000.0,), ramps_s=(3, 10, 20, 30, 60, 120), extend_max_s=0,
                         smoothing_study=False, asymmetric=False, scheduler=cluster.scheduler_address)
    rep = st.run_study(cfg, case_fn=functools.partial(slow_logged_case, str(log)),
                       on_done=kill_the_worker_that_just_started_a_case)
    assert killed
    assert not rep.failures, [r.failure for r in rep.failures]
    assert sorted(r.case.ramp_s for r in rep.results) == [3, 10, 20, 30, 60, 120]
    starts = [ln.split() for ln in log.read_text().splitlines()]
    # the case the killed worker held was started again, on another worker
    on_killed = {ramp for ramp, pid in starts if pid == str(killed[0])}
    rerun = {ramp for ramp in on_killed if sum(s[0] == ramp for s in starts) > 1}
    assert rerun, starts


def test_an_unreachable_scheduler_is_one_line_exit_2(capsys, monkeypatch):
    from cellctl.cli import main
    from cellctl.validation import distributed as dist

    monkeypatch.setattr(dist, "CONNECT_TIMEOUT_S", 1.0)

    with pytest.raises(SystemExit) as exc:
        main(["validate", "--speeds", "3000", "--ramps", "10", "--no-extras",
              "--scheduler", "tcp://127.0.0.1:1"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "Traceback" not in err
    (line,) = [ln for ln in err.splitlines() if "error" in ln]
    assert line.startswith("cellctl: error: --scheduler: cannot reach a Dask scheduler at 'tcp://127.0.0.1:1'")


@pytest.mark.parametrize("address", ["nonsense", "tcp://host", "http://127.0.0.1:8786"])
def test_a_malformed_scheduler_address_is_refused_before_any_work(capsys, address):
    from cellctl.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["validate", "--speeds", "3000", "--scheduler", address])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.startswith("cellctl: error: --scheduler:")
