"""Recordings stay readable by standard tools: an MDF4 file opens in plain asammdf
with every channel, its unit and its comment, and the metadata in the header."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from sweeps import schema
from tests.results.conftest import synthetic_sweep

recorder = pytest.importorskip("cellctl.recorder")


def test_mdf4_recording_reads_back_in_asammdf_with_units_and_comments(tmp_path):
    from asammdf import MDF

    rec, _ = synthetic_sweep()
    rec.attrs["metadata"]["campaign"] = "readback"
    path = recorder.write_recording(rec, tmp_path / "s001.a1.mf4")
    assert path.is_file() and not list(tmp_path.glob("*.part"))

    mdf = MDF(str(path))
    try:
        assert mdf.version.startswith("4.1")
        names = {ch.name for group in mdf.groups for ch in group.channels}
        channels = [c for c in rec.columns if c != "time_s"]
        assert set(channels) <= names
        for name in channels:
            sig = mdf.get(name)
            assert sig.unit == schema.unit_of(name), name
            assert sig.comment == schema.CHANNELS[name].description, name
            np.testing.assert_allclose(sig.samples, rec[name].to_numpy(), rtol=0, atol=1e-9)
            np.testing.assert_allclose(sig.timestamps, rec["time_s"].to_numpy(), atol=1e-9)
        comment = mdf.header.comment
    finally:
        mdf.close()
    text = ET.fromstring(comment).findtext("TX") if comment.lstrip().startswith("<") else comment
    meta = json.loads(text)
    assert meta["campaign"] == "readback" and meta["sweep"]["speed_rpm"] == 3000.0
