"""Reading recordings: DataFrame or MDF4 (written by cellctl's recorder), and clear errors."""

import numpy as np
import pandas as pd
import pytest

from cellctl.recorder import write_recording
from sweeps.errors import RecordingError
from sweeps.observers.lumped_model import lumped_sweep_recording
from sweeps.recording_io import parse_metadata_comment, read_recording


@pytest.fixture(scope="module")
def recording():
    return lumped_sweep_recording(t_ramp_s=2.0, t_low_s=0.5, t_high_s=0.5, sample_rate_hz=200.0)


def test_dataframe_passes_through_with_its_metadata(recording):
    df, meta = read_recording(recording)
    assert df is recording
    assert meta["displacement_m3"] == recording.attrs["metadata"]["displacement_m3"]


def test_mdf4_round_trip_keeps_channels_and_metadata(recording, tmp_path):
    path = write_recording(recording, tmp_path / "sweep.mf4")
    df, meta = read_recording(path)
    assert meta == recording.attrs["metadata"]
    assert df.attrs["metadata"] == meta
    assert set(recording.columns) <= set(df.columns)
    for name in ("time_s", "p_im_pa", "mdot_maf_kg_s", "true_eta_v"):
        np.testing.assert_allclose(df[name].to_numpy(), recording[name].to_numpy())
    read_recording(str(path))  # a str path works too


@pytest.mark.parametrize("channel", ["p_im_pa", "t2_k", "mdot_maf_kg_s"])
def test_missing_required_channel_is_named(recording, channel):
    with pytest.raises(RecordingError, match=channel):
        read_recording(recording.drop(columns=[channel]))


def test_non_finite_sample_is_named_with_its_time(recording, tmp_path):
    bad = recording.copy()
    bad.attrs = recording.attrs
    bad.loc[100, "p2_pa"] = np.nan
    with pytest.raises(RecordingError, match=r"'p2_pa'.*t = 0\.500"):
        read_recording(bad)
    bad.loc[100, "p2_pa"] = np.inf
    path = write_recording(bad, tmp_path / "bad.mf4")
    with pytest.raises(RecordingError, match="p2_pa"):
        read_recording(path)


def test_missing_file_and_not_an_mdf(tmp_path):
    with pytest.raises(RecordingError, match="not found"):
        read_recording(tmp_path / "nope.mf4")
    junk = tmp_path / "junk.mf4"
    junk.write_text("this is not an MDF file\n" * 20)
    with pytest.raises(RecordingError, match="not a readable MDF4"):
        read_recording(junk)
    with pytest.raises(RecordingError, match="directory"):
        read_recording(tmp_path)
    with pytest.raises(RecordingError):
        read_recording(42)


def test_time_base_must_increase(recording):
    bad = recording.copy()
    bad.loc[5, "time_s"] = bad.loc[4, "time_s"]
    with pytest.raises(RecordingError, match="time_s"):
        read_recording(bad)


def test_metadata_comment_forms():
    assert parse_metadata_comment('{"a": 1}') == {"a": 1}
    xml = "<HDcomment>\n<TX>{&quot;b&quot;: &quot;&lt;x&amp;y&gt;&quot;}</TX>\n<common_properties/>\n</HDcomment>"
    assert parse_metadata_comment(xml) == {"b": "<x&y>"}
    assert parse_metadata_comment("<HDcomment><TX>free text</TX></HDcomment>") == {"comment": "free text"}
    assert parse_metadata_comment(None) == {}
    with pytest.raises(RecordingError):
        parse_metadata_comment("<HDcomment><TX>unclosed")


def test_empty_or_tiny_dataframe_is_refused():
    with pytest.raises(RecordingError, match="time_s"):
        read_recording(pd.DataFrame({"p_im_pa": [1.0]}))
