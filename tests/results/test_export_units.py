"""``cellctl export --p-im`` in kPa, or with a unit; a grid outside the data is an error (issue 13, item 6).

Before: ``--p-im 0.4:1.6:0.1`` (bar where kPa is expected) exited 0 with a CSV whose
cells were all empty.
"""

import pandas as pd

from tests.results.test_results_cli import run_in_process


def test_bar_given_as_kpa_is_an_error_naming_the_measured_range(state_dir, tmp_path, capsys):
    out = tmp_path / "m.csv"
    res = run_in_process(capsys, "export", state_dir, "--p-im", "0.4:1.6:0.1", "--out", out)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert "outside the measured range" in res.stderr and "without a unit is kPa" in res.stderr
    assert not out.exists()
    res = run_in_process(capsys, "export", state_dir, "--speeds", "100,200", "--out", out)
    assert res.returncode == 2 and "--speeds" in res.stderr and not out.exists()


def test_the_same_grid_in_kpa_bar_and_pa(state_dir, tmp_path, capsys):
    frames = []
    for i, axis in enumerate(("40:180:20", "0.4:1.8:0.2bar", "40000Pa:180000Pa:20000Pa")):
        out = tmp_path / f"m{i}.csv"
        res = run_in_process(capsys, "export", state_dir, "--p-im", axis, "--out", out)
        assert res.returncode == 0, res.stderr
        frames.append(pd.read_csv(out, comment="#"))
    pd.testing.assert_frame_equal(frames[0], frames[1])
    pd.testing.assert_frame_equal(frames[0], frames[2])
