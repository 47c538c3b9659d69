"""The campaign's analysis applies the cell calibration file; options the campaign sets win."""

import pytest

from cellctl.recorder import write_recording
from cellctl.worker import default_analyze
from sweeps.calibration import identify_calibration
from sweeps.observers.lumped_model import DEFAULT_VOLUMES, lumped_sweep_recording


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cal")
    df = lumped_sweep_recording(t_ramp_s=5.0, sample_rate_hz=200.0, t_corner_s=1.0,
                                thermocouple_tau_s=(0.5, 0.5, 0.5))
    cal = identify_calibration(df, [1.2 * v for v in DEFAULT_VOLUMES], tune_volumes=True)
    return write_recording(df, d / "rec.mf4"), cal.save(d / "cal.json"), cal


def test_calibration_file_reaches_the_analysis(files):
    rec, cal_path, cal = files
    res = default_analyze({"recording_path": str(rec), "sweep_id": "s1", "analysis": {},
                           "reference": None, "calibration": str(cal_path)})
    assert res["config"]["thermocouple_tau_s"] == pytest.approx(list(cal.thermocouple_tau_s))
    assert res["config"]["volumes_m3"] == pytest.approx(list(cal.volumes_m3))


def test_campaign_options_override_the_calibration(files):
    rec, cal_path, cal = files
    res = default_analyze({"recording_path": str(rec), "sweep_id": "s1",
                           "analysis": {"thermocouple_tau_s": [0.2, 0.2, 0.2]},
                           "reference": None, "calibration": str(cal_path)})
    assert res["config"]["thermocouple_tau_s"] == [0.2, 0.2, 0.2]
    assert res["config"]["volumes_m3"] == pytest.approx(list(cal.volumes_m3))
