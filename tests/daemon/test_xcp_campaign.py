"""A campaign on `--adapter xcp`: the ECU (`cellctl sim-xcp-ecu`, another process) killed
mid-sweep fails that attempt, the campaign waits, and goes on when the ECU is back,
losing nothing: every sweep analysed once, the killed attempt discarded with its reason."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cellctl.journal import Journal
from tests.adapters.conftest import start_gateway_process, stop_process
from tests.daemon.daemon_process import kill_leftovers, wait_journal
from tests.daemon.test_real_campaign import campaign

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cell_file(path: Path, a2l: Path, port: int) -> Path:
    from adapters.xcp.cellfile import simulated_ecu_cell

    cfg = simulated_ecu_cell(a2l, f"udp/127.0.0.1:{port}")
    lines = []
    for section, table in cfg.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {v!r}".replace("'", '"') for k, v in table.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def _ecu(port: int, a2l: Path | None = None):
    argv = ["-m", "cellctl.cli", "sim-xcp-ecu", "--listen", f"udp/127.0.0.1:{port}", "--speed", "2500",
            "--p-im-kpa", "45"]
    return start_gateway_process(argv + (["--a2l-out", str(a2l)] if a2l else []), f"udp/127.0.0.1:{port}", "xcp")


def test_a_campaign_on_xcp_survives_the_ecu_being_killed_mid_sweep(tmp_path, free_port):
    port = _udp_port()
    a2l = tmp_path / "ecu.a2l"
    ecu = _ecu(port, a2l)
    cell = _cell_file(tmp_path / "cell.toml", a2l, port)
    camp = campaign(tmp_path, free_port, speeds=(2500, 3000),
                    extra=f'[adapter]\nkind = "xcp"\npace = "max"\noptions = {{ cell = "{cell}" }}\n'
                          '[suspenders]\nsettle_s = 0.5\n')
    sd = tmp_path / "state"
    d = subprocess.Popen([sys.executable, "-m", "cellctl.cli", "run", str(camp), "--pace", "max", "--no-report",
                          "--quiet"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    procs = [d]
    try:
        wait_journal(sd, lambda j: j.sweeps()[0].status == "running", d, timeout=90)
        time.sleep(0.5)
        os.kill(ecu.proc.pid, signal.SIGKILL)
        ecu.proc.wait(timeout=10)
        wait_journal(sd, lambda j: any(a.outcome == "discarded" for a in j.attempts(j.sweeps()[0].sweep_id)), d,
                     timeout=60)
        time.sleep(1.0)  # the campaign waits for the cell
        ecu = _ecu(port)
        out, _ = d.communicate(timeout=180)
        assert d.returncode == 0, out
    finally:
        kill_leftovers(procs)
        stop_process(ecu.proc)
    j = Journal.open(sd, readonly=True)
    sweeps = j.sweeps()
    history = [(s.sweep_id, a.outcome, a.reason) for s in sweeps for a in j.attempts(s.sweep_id)]
    assert [s.status for s in sweeps] == ["analysed"] * 2, history
    first = j.attempts(sweeps[0].sweep_id)
    discarded = [a for a in first if a.outcome == "discarded"]
    assert len(discarded) == 1 and "XCP" in discarded[0].reason, [(a.outcome, a.reason) for a in first]
    assert sorted(r.sweep_id for r in j.results()) == sorted(s.sweep_id for s in sweeps)
