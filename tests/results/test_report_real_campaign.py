"""The report and the exports on a real (simulated) campaign: `cellctl run` with the
report at the end, then checks that every sweep's figures come from real recordings
and results, with time-domain residuals recomputed from the recording."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from tests.results.conftest import is_png
from tests.results.test_exports import read_dcm_maps

ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def real_state(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("real")
    camp = tmp / "camp.toml"
    camp.write_text(f'''name = "results-real"
cell_id = "results{_free_port()}"
[sweeps]
speeds_rpm = [2500, 3500]
cam_points = [[10, 10]]
p_min_pa = 45000
p_max_pa = 110000
ramp_s = 8.0
t_low_s = 1
t_high_s = 1
[operator]
endpoints = ["tcp/127.0.0.1:{_free_port()}"]
''')
    state = tmp / "state"
    res = subprocess.run([sys.executable, "-m", "cellctl.cli", "run", str(camp), "--state-dir", str(state),
                          "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    return state, res.stdout + res.stderr


def test_run_ends_with_the_report_path_and_every_figure(real_state):
    state, output = real_state
    html = state / "report" / "index.html"
    assert str(html) in output
    text = html.read_text()
    figs = sorted((state / "report" / "figures").glob("n*_*.png"))
    assert len(figs) == 2 * 4  # tracking, actuators, hysteresis, residuals per sweep
    for f in figs:
        assert is_png(f) and f"figures/{f.name}" in text
    assert text.count("badge b-good'>good") + text.count("badge b-bad'>bad") >= 2


def test_residuals_use_time_traces_recomputed_from_the_recording(real_state):
    from cellctl.report.figure_cache import _recompute_traces
    from cellctl.report.state import load_state
    from sweeps.recording_io import read_recording

    state, _ = real_state
    entries = [e for e in load_state(state).entries if e.result is not None]
    assert len(entries) == 2
    for e in entries:
        e.result.traces = None  # as in a result file without traces ...
        df, _ = read_recording(e.recording)
        stored = {m: dict(r) for m, r in e.result.curves.items()}
        _recompute_traces(e, df)  # ... the report recomputes them from the recording
        assert {"time_s", "eta_v_observer", "eta_v_maf"} <= set(e.result.traces.columns)
        assert len(e.result.traces) > 500
        assert e.result.curves.keys() == stored.keys()  # the stored numbers are kept


def test_real_map_exports_agree(real_state, tmp_path):
    state, _ = real_state
    for fmt in ("csv", "dcm"):
        res = subprocess.run([sys.executable, "-m", "cellctl.cli", "export", str(state), "--format", fmt,
                              "--out", str(tmp_path / f"m.{fmt}"), "--p-im", "50:100:10"],
                             cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
    csv = pd.read_csv(tmp_path / "m.csv", comment="#")
    assert len(csv) == 2 * 6 and (csv.flag == "measured").all()
    assert csv.eta_v.between(0.5, 1.2).all()
    m = read_dcm_maps(tmp_path / "m.dcm")["ETAV_IVO10_EVC10"]
    for r in csv.itertuples():
        assert m.values[r.p_im_pa / 1e3][r.speed_rpm] == r.eta_v
