"""Recordings no analysis can make sense of are refused with the reason (issue 12 item 11):
a MAF that reads zero throughout was "analysed" with a hysteresis of 9590 %."""

import numpy as np
import pytest

from cellctl.cli import main
from cellctl.recorder import write_recording
from sweeps.analysis import analyze_sweep
from sweeps.errors import RecordingError
from sweeps.observers.lumped_model import lumped_sweep_recording


@pytest.fixture(scope="module")
def sweep_df():
    return lumped_sweep_recording(t_ramp_s=6.0, t_low_s=2.0, t_high_s=2.0, sample_rate_hz=500.0,
                                  noise={"p_im_pa": 50.0, "mdot_maf_kg_s": 1e-5})


def _broken(df, **columns):
    out = df.copy()
    for name, value in columns.items():
        out[name] = value(out[name]) if callable(value) else value
    return out


@pytest.mark.parametrize("columns, needle", [
    ({"mdot_maf_kg_s": 0.0}, "MAF meter is dead"),
    ({"mdot_maf_kg_s": lambda c: -c}, "mdot_maf_kg_s.*physical range"),
    ({"mdot_maf_kg_s": 0.02}, "constant"),
    ({"p_im_pa": 1.0e5}, "constant"),
    ({"p_im_pa": lambda c: c / 1e3}, "physical range"),  # kPa recorded as Pa
    ({"t_im_k": lambda c: c - 273.15}, "physical range"),  # deg C recorded as K
])
def test_implausible_recording_is_refused(sweep_df, columns, needle):
    with pytest.raises(RecordingError, match=needle):
        analyze_sweep(_broken(sweep_df, **columns))


def test_the_intact_recording_is_analysed(sweep_df):
    res = analyze_sweep(sweep_df)
    assert np.isfinite(res.curves["observer"]["dra"]).any()


def test_analyze_cli_refuses_a_flat_zero_maf_in_one_line(tmp_path, capsys, sweep_df):
    path = write_recording(_broken(sweep_df, mdot_maf_kg_s=0.0), tmp_path / "dead_maf.mf4")
    with pytest.raises(SystemExit) as exc:
        main(["analyze", str(path)])
    _, err = capsys.readouterr()
    assert exc.value.code == 2 and "Traceback" not in err
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and "mdot_maf_kg_s" in lines[0]
