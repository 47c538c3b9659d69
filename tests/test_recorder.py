"""The recorder: streaming buffer and the crash-safe MDF4 writer, read back."""

import os

import numpy as np
import pytest

from cellctl.recorder import RecordingBuffer, read_metadata, write_recording
from sweeps import schema


def make_buffer(n=250):
    chans = ["p_im_pa", "speed_rpm", "p_im_target_pa", "true_eta_v"]
    buf = RecordingBuffer(chans, capacity=16)  # forces several doublings
    for k in range(n):
        buf.append(k * 0.01, {"p_im_pa": 1e5 + k, "speed_rpm": 3000.0 + 0.5 * k,
                              "p_im_target_pa": 1e5 + 2 * k})  # true_eta_v missing -> NaN
    return buf


def test_buffer_appends_and_grows():
    buf = make_buffer()
    assert len(buf) == 250
    df = buf.to_frame({"sample_rate_hz": 100.0})
    assert list(df.columns) == ["time_s", "p_im_pa", "speed_rpm", "p_im_target_pa", "true_eta_v"]
    assert df["p_im_pa"].iloc[-1] == 1e5 + 249 and df["time_s"].iloc[-1] == pytest.approx(2.49)
    assert df["true_eta_v"].isna().all()
    assert df.attrs["metadata"]["sample_rate_hz"] == 100.0


def test_mdf4_round_trip_names_units_comments_metadata(tmp_path):
    from asammdf import MDF

    df = make_buffer().to_frame()
    meta = {"schema_version": 1, "sample_rate_hz": 100.0, "sweep": {"p_min_pa": 3e4},
            "note": "<xml & \"quotes\">", "arr": np.arange(3)}
    out = write_recording(df, tmp_path / "sub" / "s1.mf4", meta)
    assert out == tmp_path / "sub" / "s1.mf4" and out.exists()
    assert not (tmp_path / "sub" / "s1.mf4.part").exists()
    mdf = MDF(str(out))
    try:
        assert mdf.version == "4.10"
        sig = mdf.get("p_im_pa")
        assert sig.unit == "Pa" and sig.comment == schema.CHANNELS["p_im_pa"].description
        np.testing.assert_array_equal(sig.samples, df["p_im_pa"].to_numpy())
        np.testing.assert_allclose(sig.timestamps, df["time_s"].to_numpy())
        assert mdf.get("speed_rpm").unit == "rpm"
        assert len(mdf.groups) == 1
    finally:
        mdf.close()
    back = read_metadata(out)
    assert back["sweep"] == {"p_min_pa": 3e4} and back["note"] == "<xml & \"quotes\">"
    assert back["arr"] == [0, 1, 2]


def test_metadata_defaults_to_frame_attrs(tmp_path):
    df = make_buffer(20).to_frame({"sweep_id": "abc"})
    assert read_metadata(write_recording(df, tmp_path / "a.mf4"))["sweep_id"] == "abc"


def test_failed_write_leaves_no_file(tmp_path, monkeypatch):
    df = make_buffer(20).to_frame()

    def boom(fd):
        raise OSError("disk gone")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError):
        write_recording(df, tmp_path / "b.mf4", {})
    assert list(tmp_path.iterdir()) == []  # neither the .part nor a final file


def test_overwrite_replaces_atomically(tmp_path):
    p = tmp_path / "c.mf4"
    write_recording(make_buffer(10).to_frame({"v": 1}), p)
    write_recording(make_buffer(30).to_frame({"v": 2}), p)
    assert read_metadata(p)["v"] == 2


def test_bad_inputs(tmp_path):
    df = make_buffer(10).to_frame()
    with pytest.raises(ValueError, match=".mf4"):
        write_recording(df, tmp_path / "x.mdf", {})
    with pytest.raises(ValueError, match="time_s"):
        write_recording(df.drop(columns="time_s"), tmp_path / "x.mf4", {})
    with pytest.raises(TypeError, match="JSON"):
        write_recording(df, tmp_path / "x.mf4", {"bad": object()})


def test_checkpoint_writes_a_part_file_that_the_final_write_replaces(tmp_path):
    from asammdf import MDF

    p = tmp_path / "d.mf4"
    cp = write_recording(make_buffer(50).to_frame({"status": "partial"}), p, checkpoint=True)
    assert cp == tmp_path / "d.mf4.part" and not p.exists()
    assert not (tmp_path / "d.mf4.part.tmp").exists()
    mdf = MDF(str(cp))
    try:
        assert len(mdf.get("p_im_pa").samples) == 50  # a readable MDF4 with the rows so far
    finally:
        mdf.close()
    write_recording(make_buffer(80).to_frame({"status": "recorded"}), p)
    assert p.exists() and not cp.exists()
    assert read_metadata(p)["status"] == "recorded"
