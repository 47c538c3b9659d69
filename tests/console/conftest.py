"""Fixtures of the console tests: a finished real campaign, a fake cell serving it, a console.

The fake cell is the daemon's own StatusServer and StatusData (the real signing code)
on the state directory of a short real campaign, with a recorded command handler and
a publisher that puts sweep documents of the shape of docs/daemon.md on
``cell/<id>/sweep/<kind>``: the console is tested against it without running a
campaign per test. The browser tests run the real daemon instead.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CREDENTIAL = "console-test-credential"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def short_campaign(path: Path, port: int, *, cell_id: str = "short", ramp_s: float = 8.0,
                   speeds=(2500, 3500, 4500), extra: str = "") -> Path:
    """A real campaign of a few short sweeps on the simulated engine (seconds at pace max)."""
    path.write_text(f'''name = "short"
cell_id = "{cell_id}"
state_dir = "state"
[engine]
profile = "ideal"
[sweeps]
speeds_rpm = [{", ".join(str(s) for s in speeds)}]
cam_points = [[10, 10]]
p_min_kpa = 45
p_max_kpa = 110
ramp_s = {ramp_s}
t_low_s = 1
t_high_s = 1
[operator]
endpoints = ["tcp/127.0.0.1:{port}"]
credential = "{CREDENTIAL}"
status_period_s = 0.5
[bridge]
reoffer_s = 2
{extra}
''')
    path.chmod(0o600)  # it holds the credential inline
    return path


@pytest.fixture(scope="session", autouse=True)
def _known_cells_for_wide_fixtures(tmp_path_factory):
    """The root conftest's private known-cells file is per test; module fixtures pin keys
    too (the console's link), so they get one of their own, never ~/.config."""
    old = os.environ.get("CELLCTL_KNOWN_CELLS")
    os.environ["CELLCTL_KNOWN_CELLS"] = str(tmp_path_factory.mktemp("known-wide") / "known_cells.json")
    yield
    if old is None:
        os.environ.pop("CELLCTL_KNOWN_CELLS", None)
    else:
        os.environ["CELLCTL_KNOWN_CELLS"] = old


@pytest.fixture(scope="session")
def finished_state(tmp_path_factory) -> Path:
    """The state directory of a finished short campaign, with its report figures."""
    d = tmp_path_factory.mktemp("finished")
    camp = short_campaign(d / "camp.toml", free_port())
    p = subprocess.run([sys.executable, "-m", "cellctl.cli", "run", str(camp), "--pace", "max", "--quiet"],
                       cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    return d / "state"


class FakeCell:
    """StatusServer + StatusData of a finished campaign, listening on a free loopback port."""

    def __init__(self, state_dir: Path, cell_id: str = "fake", endpoint: str | None = None):
        from adapters.zenoh_session import open_session
        from cellctl.auth import CellIdentity
        from cellctl.status import StatusServer
        from cellctl.status_data import StatusData

        self.cell_id = cell_id
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
        self.session = open_session(listen=[self.endpoint])
        self.identity = CellIdentity.generate()
        self.commands: list[tuple[str, str]] = []
        self.state = "running"
        self.server = StatusServer(self.session, cell_id, self.snapshot, self.handle, CREDENTIAL,
                                   identity=self.identity, period_s=0.5).start()
        StatusData(self.server, state_dir).start()
        self.seq = 0

    def snapshot(self) -> dict:
        return {"cell_id": self.cell_id, "campaign": "fake", "state": self.state, "phase": "sweeping",
                "campaign_state": "running", "current": {"sweep_id": "s0001", "attempt": 1, "phase": "sweep",
                                                         "progress_pct": 40.0},
                "progress_pct": 12.5, "eta_s": 600.0, "eta_utc": "2026-12-17T08:00:00+00:00",
                "counts": {"pending": 2, "running": 1, "analysed": 1}, "pause_reasons": [],
                "change": len(self.commands)}

    def handle(self, command: str, reason: str):
        self.commands.append((command, reason))
        self.state = "paused" if command == "pause" else "running"
        return True, f"{command} accepted"

    def put(self, key_suffix: str, doc: dict, identity=None) -> None:
        """Put a document signed by the cell (or by ``identity``: an impostor)."""
        key = f"cell/{self.cell_id}/{key_suffix}"
        body = json.dumps(doc).encode()
        self.session.put(key, body, attachment=(identity or self.identity).attachment(key, body))

    def put_sweep(self, doc: dict) -> None:
        self.put(f"sweep/{doc['kind']}", {**doc, "seq": self.seq})
        self.seq += 1

    def close(self) -> None:
        self.server.stop()
        self.session.close()


def sweep_documents(sweep_id: str = "s0001", n_eta: int = 5) -> list[dict]:
    """start, progress, eta_v (up) and stop documents of the contract's shape."""
    base = {"sweep_id": sweep_id, "attempt": 1}
    t = [0.0, 0.1, 0.2]
    return [
        {**base, "kind": "start", "speed_rpm": 3000.0, "ivo_deg": 10.0, "evc_deg": 10.0, "t_ramp_s": 60.0,
         "p_min_pa": 30e3, "p_max_pa": 150e3, "est_duration_s": 150.0, "time_utc": "2026-12-17T06:00:00Z",
         "reference": {"p_im_pa": [30e3, 90e3, 150e3], "eta_v": [0.8, 0.9, None]}},
        {**base, "kind": "progress", "phase": "sweep", "fraction": 0.3, "cell_time_s": 0.2,
         "trace": {"t_s": t, "p_im_target_pa": [50e3] * 3, "p_im_pa": [49e3, 50e3, 51e3],
                   "throttle_deg": [10.0, 11.0, 12.0], "wastegate": [0.2, 0.2, 0.3]}},
        {**base, "kind": "eta_v", "preliminary": True, "ramp": "up",
         "p_im_pa": [40e3 + 1e3 * i for i in range(n_eta)], "eta_v": [0.85] * n_eta, "n_total": n_eta},
    ]


@pytest.fixture(scope="module")
def fake_cell(finished_state):
    cell = FakeCell(finished_state)
    yield cell
    cell.close()


@pytest.fixture(scope="module")
def console(fake_cell):
    from cellctl.console import ConsoleServer

    server = ConsoleServer(fake_cell.cell_id, fake_cell.endpoint, "127.0.0.1:0").start()
    assert server.link.wait_connected(15), server.link.state["link"]
    yield server
    server.stop()


def wait_for(cond, timeout_s: float = 10.0, what: str = "condition"):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"{what} not reached within {timeout_s:g} s")


# -- a fresh victim cell, its console and an attacker per test (the security tests: attacks
#    leave traces, so nothing is shared between tests)
@pytest.fixture
def victim(finished_state):
    c = FakeCell(finished_state, cell_id="victim")
    c.state_dir = c._state_dir = finished_state
    yield c
    c.close()


@pytest.fixture
def victim_console(victim):
    from cellctl.console import ConsoleServer

    server = ConsoleServer(victim.cell_id, victim.endpoint, "127.0.0.1:0", pin=False).start()
    assert server.link.wait_connected(15), server.link.state["link"]
    yield server
    server.stop()


@pytest.fixture
def attacker(victim):
    """A zenoh session on the cell's endpoint: no credential, no key, scouting off. In client
    mode, so the cell's peer session routes its puts, queryables and tokens to the console
    (the console and the other clients are peers too; a peer-mode attacker reaches only the
    cell)."""
    from adapters.zenoh_session import open_session

    s = open_session(connect=[victim.endpoint], mode="client")
    yield s
    s.close()
