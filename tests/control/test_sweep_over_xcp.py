"""run_sweep over XCP (pyxcp master, simulated XCP ECU in this process, on loopback UDP
and on the virtual CAN bus) and over CAN with a foreign DBC and its mapping file records
what the SimAdapter records, and the analysis gives the same observer DRA figures
against the simulator's reference."""

from __future__ import annotations

from pathlib import Path

import pytest

from cellctl.commands.sweep import _open_adapter
from cellctl.control.limits import LimitConfig
from cellctl.sweep_runner import run_sweep
from sweeps.recording_io import read_recording
from sweeps.schedule import DualRampSweep

pytestmark = pytest.mark.slow


def _dra_errors(paths):
    """``cellctl analyze``'s errors of each recording against one simulator reference."""
    from cellctl.sim_reference import simulator_reference
    from sweeps.analysis import AnalysisConfig, analyze_sweep, with_reference

    out, ref = [], None
    for path in paths:
        df, meta = read_recording(path)
        result = analyze_sweep(df, AnalysisConfig())  # the same analysis for every back end
        if ref is None:
            ref, note = simulator_reference(result.metadata, result.speed_rpm, result.ivo_deg, result.evc_deg,
                                            result.p_im_pa, None)
            assert ref is not None, note
        out.append(with_reference(result, ref).errors)
    return out


FOREIGN_MAPPING = str(Path(__file__).resolve().parents[1] / "adapters" / "data" / "foreign_cell_map.toml")


def test_xcp_and_a_foreign_dbc_record_what_sim_records(tmp_path):
    from simulator import load_engine

    eng = load_engine()
    sweep = DualRampSweep(p_min_pa=30e3, p_max_pa=200e3, t_ramp_s=3.0, speed_rpm=3000.0, t_low_s=2.0,
                          t_high_s=2.0, dp_th_pa=10e3, p_ambient_pa=eng.ambient.p_amb_pa)
    limits = LimitConfig.for_engine(eng)
    outcomes = {}
    for name, kind, options in (("sim", "sim", {}), ("udp", "xcp", {"transport": "udp"}),
                                ("can", "xcp", {"transport": "can"}),
                                ("dbc", "can-dbc", {"mapping": FOREIGN_MAPPING})):
        cell, stop = _open_adapter(kind, None, "max", 0, 3000.0, 30e3, (), options)
        try:
            with cell:
                outcomes[name] = run_sweep(cell, sweep, limits=limits, out_path=tmp_path / f"{name}.mf4",
                                           metadata={}, engine=eng)
        finally:
            if stop is not None:
                stop()
    assert all(o.status == "recorded" for o in outcomes.values()), {k: o.reason for k, o in outcomes.items()}
    a, ma = read_recording(outcomes["sim"].recording_path)
    for name, adapter in (("udp", "xcp"), ("can", "xcp"), ("dbc", "can-dbc")):
        b, mb = read_recording(outcomes[name].recording_path)
        assert list(a.columns) == list(b.columns) and len(a) == len(b)
        assert mb["adapter"] == adapter and mb["displacement_m3"] == ma["displacement_m3"]
    errors = _dra_errors([outcomes[n].recording_path for n in ("sim", "udp", "can", "dbc")])
    for e in errors[1:]:
        for method in ("observer", "observer_uie", "maf"):
            for figure in ("rmse_pct", "mae_pct"):
                assert e[method]["dra"][figure] == pytest.approx(errors[0][method]["dra"][figure], abs=0.05)
