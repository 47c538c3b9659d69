"""Bad input found by fuzzing (issue 12 items 10 and 11): each one line and exit 2 (or a
refusal with the reason), never a traceback, never a silently absurd result."""

from __future__ import annotations

import subprocess
import sys
import tomllib

import pytest

from cellctl.campaign import parse_campaign
from cellctl.errors import UserError
from simulator.engine_file import default_engine_path, load_engine
from simulator.errors import EngineFileError

BASE = 'name = "fuzz"\n[sweeps]\nspeeds_rpm = [3000]\nramp_s = 5.0\n'


def cli(*args, cwd=None, timeout=120):
    return subprocess.run([sys.executable, "-m", "cellctl.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def one_line_exit_2(res, needle=""):
    assert res.returncode == 2, (res.returncode, res.stderr[-2000:])
    assert "Traceback" not in res.stderr
    lines = [x for x in res.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("cellctl: error:"), res.stderr[-2000:]
    assert len(lines[0]) < 2000 and needle in lines[0]


@pytest.mark.parametrize("line, where", [
    ("t_low_s = 1e308", "t_low_s"),            # was ZeroDivisionError
    ("t_high_s = 1e308", "t_high_s"),          # was OverflowError
    ("sample_rate_hz = 1e308", "sample_rate_hz"),
    ("ramp_s = true", "ramp_s"),               # was planned as 1 s ramps
    ("ramp_s = nan", "ramp_s"),
    ("t_low_s = inf", "t_low_s"),
    ('dp_th_pa = "10000"', "dp_th_pa"),
    ("speeds_rpm = [3000, true]", "speeds_rpm"),
])
def test_bad_sweeps_numbers_are_refused(line, where):
    key = line.split("=")[0].strip()
    text = "\n".join(x for x in BASE.splitlines() if not x.startswith(key)) + "\n" + line + "\n"
    with pytest.raises(UserError, match=where):
        parse_campaign(text, "c.toml")


@pytest.mark.parametrize("table, line", [("bridge", "reoffer_s = 1e308"), ("bridge", "reoffer_s = true"),
                                         ("operator", "status_period_s = 1e308"),
                                         ("suspenders", "settle_s = 1e308"),
                                         ("quality", "rerun_budget = true")])
def test_bad_numbers_in_other_tables_are_refused(table, line):
    with pytest.raises(UserError, match=line.split("=")[0].strip()):
        parse_campaign(BASE + f"[{table}]\n{line}\n", "c.toml")


def test_deeply_nested_campaign_is_one_line(tmp_path):
    f = tmp_path / "deep.toml"
    f.write_text(BASE + "x = " + "[" * 5000 + "]" * 5000 + "\n")
    one_line_exit_2(cli("plan", str(f)), "nested too deeply")


def test_a_100_kB_engine_path_is_one_line(tmp_path):
    f = tmp_path / "long.toml"
    f.write_text(BASE + '[engine]\nfile = "' + "a" * 100_000 + '"\n')
    one_line_exit_2(cli("plan", str(f)), "engine")
    f.write_text(BASE + '[engine]\nfile = "' + "a" * 3000 + '"\n')  # short enough for the file, not the OS
    one_line_exit_2(cli("plan", str(f)), "too long")
    one_line_exit_2(cli("sweep", "--engine", "b" * 100_000, "--out", str(tmp_path)), "too long")


def _engine_text(mutate) -> str:
    data = tomllib.loads(default_engine_path().read_text())
    mutate(data)
    return _dump_toml(data)


def _dump_toml(data: dict, prefix: str = "") -> str:
    """Enough TOML for an engine file: scalars, lists of scalars, nested tables."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, float):
            return repr(v) if v == v and abs(v) != float("inf") else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"\n[{prefix}{k}]")
            lines.append(_dump_toml(v, f"{prefix}{k}."))
    return "\n".join(lines)


@pytest.mark.parametrize("section, key, value, needle", [
    ("gas_dynamics", "intake_pipe_cells", True, "intake_pipe_cells"),
    ("exhaust", "ref_flow_kg_s", 1e-300, "ref_flow_kg_s"),            # printed an all-NaN table
    ("heat_transfer", "ref_flow_kg_s", 1e-300, "ref_flow_kg_s"),
    ("geometry", "bore_m", float("nan"), "bore_m"),
    ("geometry", "cylinders", 3.0, "cylinders"),
    ("exhaust", "wall_lag_enabled", 1, "wall_lag_enabled"),
])
def test_bad_engine_values_are_refused(tmp_path, section, key, value, needle):
    f = tmp_path / "e.toml"
    f.write_text(_engine_text(lambda d: d[section].__setitem__(key, value)))
    with pytest.raises(EngineFileError, match=needle):
        load_engine(f)


def test_the_dumped_default_engine_still_loads(tmp_path):
    f = tmp_path / "e.toml"
    f.write_text(_engine_text(lambda d: None))
    assert load_engine(f).name == load_engine().name


def test_deeply_nested_engine_file_is_one_line(tmp_path):
    f = tmp_path / "deep.toml"
    f.write_text(default_engine_path().read_text() + "\nx = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(EngineFileError, match="nested too deeply"):
        load_engine(f)
    one_line_exit_2(cli("sim", "steady", "--engine", str(f)), "nested too deeply")


@pytest.mark.parametrize("args, needle", [
    (["--hold", "1e308"], "--hold"),        # was ZeroDivisionError
    (["--ramp", "1e308"], "--ramp"),        # was OverflowError
    (["--ramp", "1e6"], "--ramp"),          # was an allocation of ~10^8 rows per channel
    (["--dp-th", "1e308"], "--dp-th"),
    (["--p-max", "1e308"], "--p-max"),
])
def test_absurd_sweep_options_are_one_line(tmp_path, args, needle):
    one_line_exit_2(cli("sweep", *args, "--out", str(tmp_path)), needle)


def test_sweep_definition_refuses_times_that_overflow():
    from sweeps.errors import SweepDefinitionError
    from sweeps.schedule import DualRampSweep

    for kw in ({"t_low_s": 1e308}, {"t_high_s": 1e308}, {"t_ramp_down_s": 1e300}, {"sample_time_s": 1e-300}):
        with pytest.raises(SweepDefinitionError):
            DualRampSweep(p_min_pa=30e3, p_max_pa=200e3, t_ramp_s=10.0, speed_rpm=3000.0, **kw)


def test_an_all_nan_steady_table_is_refused_not_printed(monkeypatch, capsys):
    """An engine that loads but settles nowhere (e.g. a reference flow of 1e-300 before it
    was bounded) printed a table of NaN; it is refused with the reason."""
    import numpy as np
    import pandas as pd

    import simulator
    from cellctl.cli import main

    def nothing_settles(eng, speed, targets, *a, **kw):
        return pd.DataFrame({"p_im_pa": targets, "eta_v": np.nan, "ivo_deg": 10.0, "evc_deg": 10.0,
                             "dp_th_pa": 1e4})

    monkeypatch.setattr(simulator, "steady_curve", nothing_settles)
    with pytest.raises(SystemExit) as exc:
        main(["sim", "steady", "--p-im", "40:100:20"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "no steady state found" in err and "Traceback" not in err


@pytest.mark.parametrize("line, needle", [("filter_cutoff_hz = true", "filter_cutoff_hz"),
                                          ("trim_edges_s = nan", "trim_edges_s"),
                                          ("filter_cutof_hz = 2.0", "unknown analysis option")])
def test_bad_analysis_options_are_refused_at_plan_time(line, needle):
    with pytest.raises(UserError, match=needle):
        parse_campaign(BASE + f"[analysis.options]\n{line}\n", "c.toml")
