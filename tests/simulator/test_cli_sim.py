"""`cellctl sim steady` and `cellctl bench sim` from the shell."""

import json
import subprocess
import sys

import pytest

from simulator.engine_file import ENGINES_DIR


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "cellctl.cli", *args], capture_output=True,
                          text=True, timeout=600)


def test_sim_steady_json_has_the_documented_fields():
    res = run_cli("sim", "steady", "--speed", "3000", "--p-im", "30:200:10", "--json")
    assert res.returncode == 0, res.stderr
    pts = json.loads(res.stdout)
    assert len(pts) == 18
    for key in ("p_im_pa", "eta_v", "mdot_cyl_kg_s", "mdot_maf_kg_s", "throttle_deg", "wastegate"):
        assert all(isinstance(p[key], float) for p in pts)
    assert pts[0]["p_im_pa"] == pytest.approx(0.3e5, rel=1e-3)
    assert pts[-1]["p_im_pa"] == pytest.approx(2.0e5, rel=1e-3)


def test_sim_steady_table_on_the_other_engine():
    other = [p for p in sorted(ENGINES_DIR.glob("*.toml")) if p.name != "gtdi_1l0.toml"][0]
    res = run_cli("sim", "steady", "--engine", str(other), "--speed", "2000", "--p-im", "0.5:1.5:0.5bar")
    assert res.returncode == 0, res.stderr
    assert "gtdi_2l0_i4" in res.stdout and "150.0" in res.stdout and "[kPa]" in res.stdout


@pytest.mark.parametrize("args,message", [
    (["--p-im", "0.3-2.0"], "--p-im"),
    (["--p-im", "200:30:10"], "stop must be >= start"),
    (["--p-im", "30:200:0"], "step must be > 0"),
    (["--p-im", "9bar"], "not an absolute manifold pressure"),
    (["--p-im", "30:200:10psi"], "unknown pressure unit"),
    (["--speed", "20000"], "--speed"),
    (["--ivo", "200"], "--ivo"),
])
def test_sim_steady_bad_arguments_are_one_line_exit_2(args, message):
    res = run_cli("sim", "steady", *args)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    assert res.stderr.count("\n") == 1 and message in res.stderr


def test_bench_sim_reports_its_figures():
    res = run_cli("bench", "sim", "--t-ramp", "3", "--json")
    assert res.returncode == 0, res.stderr
    fig = json.loads(res.stdout)
    assert fig["sweep_sim_s"] == pytest.approx(2 * 10 + 10 + 2 * 3, abs=0.02)
    # Wall-clock figures are reported, not judged (a loaded CI machine may slow either
    # measurement); what must hold is that each figure is the ratio it claims to be.
    assert fig["realtime_factor"] == pytest.approx(fig["sweep_sim_s"] / fig["loop_wall_s"])
    assert fig["kernel_realtime_factor"] > 0 and fig["kernel_realtime_factor_cpu"] > 0
    assert fig["us_per_period"] == pytest.approx(1e6 * fig["loop_wall_s"] / 3600, rel=0.01)
