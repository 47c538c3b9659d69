"""run_sweep over CAN (python-can virtual bus + the simulated-ECU gateway) and over zenoh
(a gateway process) records the same channels as over the in-process SimAdapter, and
the controller tracks as well."""

from __future__ import annotations

import numpy as np
import pytest

from cellctl.commands.sweep import open_can_cell
from cellctl.control.limits import LimitConfig
from cellctl.sweep_runner import run_sweep
from sweeps.recording_io import read_recording
from sweeps.schedule import DualRampSweep

pytestmark = pytest.mark.slow


def test_can_and_sim_recordings_have_the_same_channels_and_tracking(tmp_path):
    from adapters.base import make_adapter
    from simulator import load_engine

    eng = load_engine()
    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=200e3, t_ramp_s=3.0, speed_rpm=3000.0, t_low_s=2.0,
                          t_high_s=2.0, dp_th_pa=10e3, p_ambient_pa=eng.ambient.p_amb_pa)
    limits = LimitConfig.for_engine(eng)
    with make_adapter("sim", engine=eng, pace="max", seed=0, speed_rpm=3000.0, p_im_pa=30e3) as cell:
        sim_out = run_sweep(cell, sweep, limits=limits, out_path=tmp_path / "sim.mf4", metadata={}, engine=eng)
    cell, stop = open_can_cell(None, 0, 3000.0, 30e3, "max", channel=f"test-can-{id(tmp_path)}",
                               profile=eng.profile)
    try:
        with cell:
            can_out = run_sweep(cell, sweep, limits=limits, out_path=tmp_path / "can.mf4", metadata={},
                                engine=eng)
    finally:
        stop()
    assert sim_out.status == can_out.status == "recorded", (sim_out.reason, can_out.reason)
    a, ma = read_recording(sim_out.recording_path)
    b, mb = read_recording(can_out.recording_path)
    assert list(a.columns) == list(b.columns) and len(a) == len(b)
    assert mb["adapter"] == "can" and ma["displacement_m3"] == mb["displacement_m3"]
    assert can_out.tracking["rms_error_pct"] < 2.0
    assert can_out.tracking["rms_error_pct"] == pytest.approx(sim_out.tracking["rms_error_pct"], abs=0.3)
    rng = sweep.p_max_pa - sweep.p_min_pa
    assert np.nanmax(np.abs(a["p_im_pa"] - b["p_im_pa"])) < 0.05 * rng
    assert_same_eta_v_curves(sim_out.recording_path, can_out.recording_path)


def assert_same_eta_v_curves(path_a, path_b, tol_pct=1.0):
    """The analysis of two recordings of the same sweep gives the same eta_v curves within
    noise: observer and MAF-based, every ramp, where both cover the grid point."""
    from sweeps.analysis import analyze_sweep

    ra, rb = analyze_sweep(path_a), analyze_sweep(path_b)
    assert np.array_equal(ra.p_im_pa, rb.p_im_pa)
    for method in ("observer", "maf"):
        for ramp in ("up", "down", "dra"):
            x, y = ra.curves[method][ramp], rb.curves[method][ramp]
            both = np.isfinite(x) & np.isfinite(y)
            assert both.sum() >= 0.6 * len(x), (method, ramp, both.sum())
            dev = np.max(np.abs(x[both] - y[both]) / x[both]) * 100
            assert dev < tol_pct, (method, ramp, dev)


def test_zenoh_two_processes_records_the_same_channels(tmp_path):
    """The gateway in another process (cellctl sim-gateway), the sweep here over zenoh."""
    import uuid

    from adapters.base import make_adapter
    from simulator import load_engine
    from tests.adapters.conftest import free_port, start_gateway_process, stop_process

    eng = load_engine()
    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=200e3, t_ramp_s=3.0, speed_rpm=3000.0, t_low_s=2.0,
                          t_high_s=2.0, dp_th_pa=10e3, p_ambient_pa=eng.ambient.p_amb_pa)
    endpoint, cell_id = f"tcp/127.0.0.1:{free_port()}", f"ctl-{uuid.uuid4().hex[:8]}"
    gw = start_gateway_process(["-m", "cellctl.cli", "sim-gateway", "--listen", endpoint, "--cell-id", cell_id,
                                "--pace", "max", "--seed", "0", "--profile", eng.profile], endpoint, cell_id)
    try:
        with make_adapter("zenoh", cell_id=cell_id, endpoint=endpoint, pace="max",
                          reset={"speed_rpm": 3000.0, "p_im_pa": 30e3}) as cell:
            out = run_sweep(cell, sweep, limits=LimitConfig.for_engine(eng), out_path=tmp_path / "z.mf4",
                            metadata={}, engine=eng)
    finally:
        stop_process(gw.proc)
    assert out.status == "recorded", out.reason
    assert out.tracking["rms_error_pct"] < 2.0
    df, md = read_recording(out.recording_path)
    with make_adapter("sim", engine=eng, pace="max", speed_rpm=3000.0, p_im_pa=30e3) as cell:
        ref = run_sweep(cell, sweep, limits=LimitConfig.for_engine(eng), out_path=tmp_path / "s.mf4",
                        metadata={}, engine=eng)
    ref_df, _ = read_recording(ref.recording_path)
    assert list(df.columns) == list(ref_df.columns) and len(df) == len(ref_df)
    assert_same_eta_v_curves(ref.recording_path, out.recording_path)
