"""Fake cell and fake analysis for testing the daemon's machinery on its own.

These fakes stand in for the sweep runner (``run_attempt``), the cell probe and
``sweeps.analyze_sweep`` so that the state machine, the journal, the suspenders and
the bridge are tested deterministically and fast. That is legitimate only for those
parts: the tests that use the real simulator, sweep runner and analysis live in
``test_real_campaign.py``.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

from cellctl.campaign import parse_campaign
from cellctl.documents import SweepProgress
from cellctl.executor import AttemptOutcome
from cellctl.suspenders import Observation


def campaign_text(state_dir: Path, port: int, *, speeds=(2000, 3000, 4000), credential="s3cret-cred",
                  extra: str = "", in_process_worker: bool = True, reoffer_s: float = 0.5,
                  settle_s: float = 0.3) -> str:
    return f'''name = "fake"
cell_id = "t{port}"
state_dir = "{state_dir}"
[sweeps]
speeds_rpm = [{", ".join(str(s) for s in speeds)}]
cam_points = [[10, 10]]
ramp_s = 3
t_low_s = 1
t_high_s = 1
[operator]
endpoints = ["tcp/127.0.0.1:{port}"]
credential = "{credential}"
status_period_s = 0.2
[bridge]
reoffer_s = {reoffer_s}
in_process_worker = {"true" if in_process_worker else "false"}
[suspenders]
settle_s = {settle_s}
poll_s = 0.02
{extra}
'''


def fake_campaign(state_dir: Path, port: int, **kw):
    return parse_campaign(campaign_text(state_dir, port, **kw), "fake.toml")


class FakeCell:
    """A cell whose sweeps take ``sweep_s`` wall seconds and write a small file atomically.

    ``stale`` / ``link_ok`` can be flipped by a test to drive the suspenders; the probe
    advances a virtual clock by 0.1 s per call.
    """

    def __init__(self, sweep_s: float = 0.3, fail_ids=(), stop_campaign_ids=()):
        self.sweep_s = sweep_s
        self.fail_ids = set(fail_ids)
        self.stop_campaign_ids = set(stop_campaign_ids)
        self.stale = False
        self.link_ok = True
        self.t = 0.0
        self.attempts: list[tuple[str, int]] = []
        self.started = threading.Event()
        self._lock = threading.Lock()

    def probe(self) -> Observation:
        with self._lock:
            self.t += 0.1
            q = {"p_im_pa": "stale" if self.stale else "ok"}
            return Observation(self.t, {"p_im_pa": 50e3}, q, self.link_ok)

    def run_attempt(self, task, should_abort, emit) -> AttemptOutcome:
        self.attempts.append((task.sweep_id, task.attempt))
        self.started.set()
        end = time.monotonic() + self.sweep_s
        while time.monotonic() < end:
            why = should_abort()
            if why:
                return AttemptOutcome("aborted", why)
            emit(SweepProgress(sweep_id=task.sweep_id, attempt=task.attempt, phase="sweep",
                               fraction=1.0 - (end - time.monotonic()) / self.sweep_s, cell_time_s=0.0))
            time.sleep(0.01)
        if task.sweep_id in self.stop_campaign_ids:
            return AttemptOutcome("failed", "limit trip: p_im 290 kPa > stop 280 kPa", None, True)
        if task.sweep_id in self.fail_ids:
            return AttemptOutcome("failed", "limit trip: overboost")
        write_atomic(Path(task.recording_path), f"{task.sweep_id} attempt {task.attempt}\n")
        return AttemptOutcome("recorded", None, task.recording_path)


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def fake_analyze(request: dict) -> dict:
    """A SweepResult-shaped dict whose figures come from the offered recording's content."""
    text = Path(request["recording_path"]).read_text()
    d = request["definition"]
    return {"sweep_id": request["sweep_id"], "speed_rpm": d["speed_rpm"], "ivo_deg": d["ivo_deg"],
            "evc_deg": d["evc_deg"], "recording_text": text,
            "quality": {"hysteresis_rms_pct": 0.4 * d["t_ramp_s"] / d["t_ramp_s"],
                        "dra_coverage_fraction": 0.9}}
