"""MDF4 header: the run's facts as standard common properties (issue 13, item 10).

MDF viewers show the header's author / project / subject and <common_properties>, and
the channel group's comment; before, all of it was a JSON blob in the header text.
"""

from asammdf import MDF

from cellctl.recorder import read_metadata, write_recording
from sweeps.observers.lumped_model import lumped_sweep_recording


def test_header_properties_and_channel_group_comment(tmp_path):
    df = lumped_sweep_recording(t_ramp_s=3.0, t_low_s=1.0, t_high_s=1.0, sample_rate_hz=100.0)
    meta = {**df.attrs["metadata"], "engine_name": "gtdi_1l0", "campaign": "night_map",
            "sweep_id": "s0042", "software_version": "9.9.9",
            "sweep": {"speed_rpm": 2500.0, "ivo_deg": 35.0, "evc_deg": -5.0,
                      "p_min_pa": 30e3, "p_max_pa": 180e3, "t_ramp_s": 30.0}}
    path = write_recording(df, tmp_path / "r.mf4", meta)
    mdf = MDF(str(path))
    try:
        hd = mdf.header
        assert (hd.author, hd.project, hd.subject) == ("cellctl", "night_map", "gtdi_1l0")
        props = hd._common_properties  # asammdf's parse of <common_properties>
        assert props["engine"] == "gtdi_1l0" and props["speed"] == "2500 rpm"
        assert props["ivo"] == "35 deg BTDC" and props["evc"] == "-5 deg ATDC"
        assert props["sweep_id"] == "s0042" and props["campaign"] == "night_map"
        assert props["software_version"] == "9.9.9" and props["p_im_range"] == "30-180 kPa"
        group = mdf.groups[0].channel_group.comment
        assert "dual-ramp MAP sweep at 2500 rpm" in group and "s0042" in group
    finally:
        mdf.close()
    assert read_metadata(path)["sweep_id"] == "s0042"  # the JSON metadata is still whole
