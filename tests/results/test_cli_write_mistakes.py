"""``cellctl report/export`` with an unwritable --out or nonsense breakpoints: one line, exit 2."""

from __future__ import annotations

import pytest

from tests.results.test_results_cli import run_in_process


def _assert_user_mistake(res, culprit):
    assert res.returncode == 2, (res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cellctl: error:"), res.stderr
    assert culprit in lines[0], lines[0]


def test_export_to_a_directory_names_it_and_leaves_nothing(state_dir, tmp_path, capsys):
    res = run_in_process(capsys, "export", state_dir, "--out", tmp_path)
    _assert_user_mistake(res, str(tmp_path))
    assert list(tmp_path.parent.glob(tmp_path.name + "*.part")) == []


def test_export_into_a_missing_unwritable_place(state_dir, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    res = run_in_process(capsys, "export", state_dir, "--out", blocker / "map.csv")
    _assert_user_mistake(res, "a_file")


def test_report_into_an_unwritable_place(state_dir, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    res = run_in_process(capsys, "report", state_dir, "--out", blocker / "r.html")
    _assert_user_mistake(res, "a_file")


@pytest.mark.parametrize("option, value, culprit", [
    ("--p-im", "-5,40", "-5 kPa"), ("--p-im", "0:100:10", "0 kPa"), ("--speeds", "-3000,3000", "-3000 rpm"),
])
def test_non_positive_breakpoints_are_refused(state_dir, tmp_path, capsys, option, value, culprit):
    out = tmp_path / "map.dcm"
    res = run_in_process(capsys, "export", state_dir, "--format", "dcm", "--fill", "nearest-p",
                         option, value, "--out", out)
    _assert_user_mistake(res, culprit)
    assert not out.exists()
