"""A truncated MDF4 file (a copy cut short, a disk that filled up) is rejected in one line:
no "Exception ignored in MDF4.__del__" traceback from asammdf's half-built object."""

from __future__ import annotations

import gc
import subprocess
import sys

import numpy as np
import pytest

from sweeps.errors import RecordingError
from sweeps.recording_io import read_recording


@pytest.fixture(scope="module")
def truncated(tmp_path_factory):
    from asammdf import MDF, Signal

    root = tmp_path_factory.mktemp("trunc")
    whole = root / "whole.mf4"
    t = np.arange(0.0, 20.0, 0.01)
    mdf = MDF(version="4.10")
    mdf.append([Signal(np.sin(t) + k, t, name=f"ch{k}") for k in range(8)])
    mdf.save(whole, overwrite=True)
    mdf.close()
    data = whole.read_bytes()
    cut = root / "cut.mf4"
    cut.write_bytes(data[: len(data) // 4])
    return cut


def test_truncated_file_is_a_recording_error_without_unraisable_noise(truncated, monkeypatch):
    seen = []
    monkeypatch.setattr(sys, "unraisablehook", seen.append)
    with pytest.raises(RecordingError, match="cut.mf4"):
        read_recording(truncated)
    gc.collect()
    assert seen == []
    assert sys.unraisablehook == seen.append  # the caller's hook is back


def test_analyze_of_a_truncated_file_is_one_line(truncated):
    res = subprocess.run([sys.executable, "-m", "cellctl.cli", "analyze", str(truncated)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cellctl: error:") and "cut.mf4" in lines[0], res.stderr
