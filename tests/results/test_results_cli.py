"""``cellctl report`` and ``cellctl export`` on a state directory, as a user runs them."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from tests.results.test_exports import read_cdfx_maps, read_dcm_maps


def cli(*args):
    return subprocess.run([sys.executable, "-m", "cellctl.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=120)


def test_report_command_prints_the_html_path(state_dir):
    out = state_dir / "report" / "cli.html"
    res = cli("report", state_dir, "--out", out)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == str(out) and out.stat().st_size > 10000


def run_in_process(capsys, *args):
    """The CLI entry point in this process (saves an interpreter start per case)."""
    from cellctl.cli import main

    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in args])
    out = capsys.readouterr()
    return subprocess.CompletedProcess(args, exc.value.code, out.out, out.err)


def test_user_mistakes_are_one_line_exit_2(tmp_path, state_dir, capsys):
    for args in (("report", tmp_path / "missing"), ("export", tmp_path, "--format", "dcm"),
                 ("export", state_dir, "--format", "xls"), ("export", state_dir, "--p-im", "30000:230000:10000"),
                 ("export", state_dir, "--speeds", "fast"), ("export", state_dir, "--fill", "linear"),
                 ("export", state_dir, "--format", "dcm")):
        res = run_in_process(capsys, *args)
        assert res.returncode == 2, (args, res.stdout, res.stderr)
        assert "Traceback" not in res.stderr and res.stderr.strip().startswith("cellctl: error:")
        assert len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_export_shows_the_failed_sweep_as_a_gap_and_formats_agree(state_dir, tmp_path, capsys):
    def cli(*args):  # in process: saves an interpreter start per call
        return run_in_process(capsys, *args)

    res = cli("export", state_dir, "--format", "csv", "--out", tmp_path / "m.csv", "--p-im", "40:180:20")
    assert res.returncode == 0, res.stderr
    assert "3000 rpm" in res.stderr  # the gap is told, not only written
    csv = pd.read_csv(tmp_path / "m.csv", comment="#")
    gap = csv[csv.speed_rpm == 3000]
    assert len(gap) == 8 and (gap.flag == "empty").all() and gap.eta_v.isna().all()
    assert (csv[csv.speed_rpm != 3000].flag == "measured").all()
    assert set(csv.sweep_id.dropna()) == {"s1000", "s2000r", "s4000"}  # superseded s2000 not in the map

    res = cli("export", state_dir, "--format", "dcm", "--out", tmp_path / "m.dcm")
    assert res.returncode == 2 and "3000 rpm" in res.stderr and not (tmp_path / "m.dcm").exists()

    ok = csv[csv.speed_rpm != 3000]
    for fmt in ("dcm", "cdfx"):
        res = cli("export", state_dir, "--format", fmt, "--out", tmp_path / f"m.{fmt}", "--speeds",
                  "1000,2000,4000", "--p-im", "40:180:20")
        assert res.returncode == 0, res.stderr
    dcm = read_dcm_maps(tmp_path / "m.dcm")["ETAV_IVO20_EVC10"]
    xs, ys, vals, *_ = read_cdfx_maps(tmp_path / "m.cdfx")["ETAV_IVO20_EVC10"]
    for r in ok.itertuples():
        assert dcm.values[r.p_im_pa / 1e3][r.speed_rpm] == r.eta_v
        assert vals[xs.index(r.speed_rpm), ys.index(r.p_im_pa / 1e3)] == r.eta_v
    assert np.isfinite(vals).all()
