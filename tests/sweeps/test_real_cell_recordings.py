"""Recordings as a calibration engineer brings them from a real cell: other units, other
loggers, broken sensors, odd metadata. Each case was a traceback, a hang or a confident
absurd result before; each is now analysed correctly or refused in one line naming the
channel or field (docs/recordings.md)."""

import json

import numpy as np
import pytest
from asammdf import MDF, Signal

from cellctl.cli import main
from cellctl.recorder import write_recording
from sweeps import schema
from sweeps.analysis import AnalysisConfig, analyze_sweep
from sweeps.errors import RecordingError
from sweeps.observers.lumped_model import lumped_sweep_recording
from sweeps.recording_io import read_recording


@pytest.fixture(scope="module")
def real_df():
    """A lumped-model sweep without the simulator's truth channels: what a real cell records."""
    df = lumped_sweep_recording(t_ramp_s=6.0, t_low_s=2.0, t_high_s=2.0, sample_rate_hz=200.0,
                                noise={"p_im_pa": 50.0, "mdot_maf_kg_s": 1e-5})
    out = df[[c for c in df.columns if not c.startswith("true_")]].copy()
    out.attrs["metadata"] = dict(df.attrs["metadata"], producer="can")
    return out


def _with(df, **columns):
    out = df.copy()
    out.attrs["metadata"] = dict(df.attrs["metadata"])
    n = np.arange(len(out))
    for name, value in columns.items():
        out[name] = value(out[name].to_numpy().copy(), n) if callable(value) else value
    return out


def _with_meta(df, **meta):
    out = df.copy()
    out.attrs["metadata"] = {**df.attrs["metadata"], **meta}
    return out


def _mdf(df, path, units=None, comment=None):
    """An MDF4 file as another tool writes it: the units it states, any header comment."""
    units = units or {}
    t = df[schema.TIME].to_numpy(float)
    mdf = MDF(version="4.10")
    mdf.append([Signal(df[c].to_numpy(float), t, name=c, unit=units.get(c, schema.unit_of(c)))
                for c in df.columns if c != schema.TIME], common_timebase=True)
    mdf.header.comment = comment if comment is not None else json.dumps(df.attrs["metadata"])
    mdf.save(str(path), overwrite=True)
    mdf.close()
    return path


def test_a_real_cell_recording_without_truth_channels_is_analysed(real_df):
    res = analyze_sweep(real_df)
    dra = res.curves["observer"]["dra"]
    assert np.isfinite(dra).sum() >= 10 and 0.7 < np.nanmedian(dra) < 1.0


# --------------------------------------------------------------------------- sensors
@pytest.mark.parametrize("columns, needle", [
    # a p_im sample of 1e8 Pa (a corrupt CAN frame): a 20 000 point grid; 1e12 Pa hung
    ({"p_im_pa": lambda v, n: np.where(n == 1500, 1e8, v)}, r"'p_im_pa' has 1 sample.*corrupt"),
    # MAF frozen from the middle on (a stuck CAN signal): eta_v 1.25, hysteresis 78 % printed
    ({"mdot_maf_kg_s": lambda v, n: np.where(n > 1700, v[1700], v)}, r"'mdot_maf_kg_s' reads exactly.*frozen"),
    # p_im saturating at a 1.5 bar transducer's range: eta_v up to 1.3 printed
    ({"p_im_pa": lambda v, n: np.minimum(v, 1.5e5)}, r"'p_im_pa' reads exactly 150000 Pa.*saturating"),
    # a MAF offset of -10 g/s: eta_v from -0.6 printed
    ({"mdot_maf_kg_s": lambda v, n: v - 0.01}, r"'mdot_maf_kg_s' is below zero on"),
    # the speed halves mid-file (two sweeps in one, a dyno trip): eta_v 1.34 printed
    ({"speed_rpm": lambda v, n: np.where(n > 1800, v / 2, v)}, r"'speed_rpm' ranges.*one speed"),
    # the engine stalls in the down ramp: an eta_v of 548 blamed on the MAF unit
    ({"speed_rpm": lambda v, n: np.where(n > 2600, 0.0, v)}, r"'speed_rpm' ranges.*one speed"),
    # the cam moves 20 deg mid-sweep: analysed and reported at the mean IVO
    ({"ivo_deg": lambda v, n: np.where(n > 1800, v + 20, v)}, r"'ivo_deg' ranges.*one cam point"),
    # speed in rev/s: blamed on the MAF unit, displacement or volumes
    ({"speed_rpm": lambda v, n: v / 60}, r"'speed_rpm' reads 50 rpm.*rev/s"),
    # compressor-outlet temperature in degC (optional channel): hysteresis 27 %, no word
    ({"t_c_out_k": lambda v, n: np.full(v.size, 60.0)}, r"'t_c_out_k' reads 60 K"),
])
def test_broken_sensors_are_refused_naming_the_channel(real_df, columns, needle):
    df = real_df if "t_c_out_k" not in columns else _with(real_df, t_c_out_k=real_df["t2_k"] + 30)
    with pytest.raises(RecordingError, match=needle):
        analyze_sweep(_with(df, **columns))


def test_a_recording_of_the_up_ramp_only_is_refused(real_df):
    t = real_df[schema.TIME].to_numpy()
    cut = real_df[t <= 10.5].copy()  # up ramp and the high hold: one DRA point was "a curve"
    cut.attrs["metadata"] = real_df.attrs["metadata"]
    with pytest.raises(RecordingError, match="hardly overlap"):
        analyze_sweep(cut)


def test_a_grid_step_of_a_pascal_is_refused_not_ground_through(real_df):
    with pytest.raises(RecordingError, match="grid points"):
        analyze_sweep(real_df, AnalysisConfig(p_grid_step_pa=1.0))


# --------------------------------------------------------------------------- time base
def test_a_gap_in_the_time_base_is_named_as_a_gap(real_df):
    df = real_df.copy()
    df.attrs["metadata"] = real_df.attrs["metadata"]
    df[schema.TIME] = np.where(np.arange(len(df)) >= 1500, df[schema.TIME] + 5.0, df[schema.TIME])
    with pytest.raises(RecordingError, match=r"'time_s' jumps by 5.* samples are missing"):
        analyze_sweep(df)


def test_time_going_back_says_where(real_df):
    df = real_df.copy()
    df.attrs["metadata"] = real_df.attrs["metadata"]
    t = df[schema.TIME].to_numpy().copy()
    t[1000:1005] -= 0.2
    df[schema.TIME] = t
    with pytest.raises(RecordingError, match=r"goes back by 0.195 s at t = 4.995"):
        analyze_sweep(df)


# --------------------------------------------------------------------------- metadata
@pytest.mark.parametrize("meta, needle", [
    ({"displacement_m3": "one litre"}, r"displacement_m3='one litre' is not a number"),  # ValueError
    ({"displacement_m3": [1e-3]}, r"displacement_m3=\[0.001\] is not a number"),  # TypeError
    ({"displacement_m3": 998.0}, r"displacement_m3=998 is outside.*cm\^3"),  # cm^3 as m^3
    ({"volumes_m3": "0.004,0.006,0.00125"}, r"volumes_m3='0.004.*list of three"),  # ValueError
    ({"volumes_m3": {"v1": 1}}, r"volumes_m3=\{'v1': 1\} must be a list of three"),
    ({"volumes_m3": 0.006}, r"volumes_m3=0.006 must be a list of three"),  # TypeError
    ({"volumes_m3": [1e9, 1e9, 1e9]}, r"volumes_m3\[0\]=1e\+09 is outside"),
    ({"volumes_m3": [4.0, 6.0, 1.25]}, r"volumes_m3\[0\]=4 is outside.*litres"),
    ({"gas_constant_j_kg_k": 0}, r"gas_constant_j_kg_k=0 is outside"),  # ZeroDivisionError
    ({"gas_constant_j_kg_k": "air"}, r"gas_constant_j_kg_k='air' is not a number"),
    ({"sample_rate_hz": "200 Hz"}, r"sample_rate_hz='200 Hz' is not a number"),
    ({"sample_rate_hz": float("nan")}, r"sample_rate_hz=nan is outside"),  # ValueError deep inside
    ({"schema_version": 99}, r"schema_version=99 is newer"),  # silently read as version 1
])
def test_metadata_of_the_wrong_type_or_size_is_one_error(real_df, meta, needle):
    with pytest.raises(RecordingError, match=needle):
        analyze_sweep(_with_meta(real_df, **meta))


def test_calibrate_refuses_metadata_volumes_that_are_not_a_list(real_df, tmp_path, capsys):
    path = write_recording(_with_meta(real_df, volumes_m3="0.004,0.006,0.00125"), tmp_path / "cal.mf4")
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", str(path), "--out", str(tmp_path / "cal.json")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "Traceback" not in err and "volumes_m3" in err


# --------------------------------------------------------------------------- files
def test_units_stated_in_the_mdf_are_converted(real_df, tmp_path):
    kg_h = _with(real_df, mdot_maf_kg_s=lambda v, n: v * 3600.0, t_im_k=lambda v, n: v - 273.15,
                 p_im_pa=lambda v, n: v / 1e3)
    path = _mdf(kg_h, tmp_path / "inca.mf4", units={"mdot_maf_kg_s": "kg/h", "t_im_k": "°C", "p_im_pa": "kPa"})
    df, meta = read_recording(path)
    np.testing.assert_allclose(df["mdot_maf_kg_s"], real_df["mdot_maf_kg_s"], rtol=1e-12)
    np.testing.assert_allclose(df["p_im_pa"], real_df["p_im_pa"], rtol=1e-12)
    assert set(meta["units_converted"]) == {"mdot_maf_kg_s", "t_im_k", "p_im_pa"}
    base = analyze_sweep(real_df).curves["observer"]["dra"]
    np.testing.assert_allclose(analyze_sweep(path).curves["observer"]["dra"], base, rtol=1e-9)


def test_a_unit_with_no_certain_conversion_is_refused(real_df, tmp_path):
    path = _mdf(real_df, tmp_path / "volts.mf4", units={"p_im_pa": "V"})
    with pytest.raises(RecordingError, match=r"'p_im_pa' is recorded in 'V'; expected Pa"):
        read_recording(path)


def test_a_stated_unit_that_contradicts_the_values_is_refused(real_df, tmp_path):
    path = _mdf(real_df, tmp_path / "says_kpa.mf4", units={"p_im_pa": "kPa"})  # values are Pa
    with pytest.raises(RecordingError, match=r"'p_im_pa' reads .* after converting kPa -> Pa"):
        read_recording(path)


def test_channels_logged_at_a_slower_rate_are_put_on_the_p_im_raster(real_df, tmp_path):
    t = real_df[schema.TIME].to_numpy(float)
    slow = ("t1_k", "t2_k", "t_im_k", "t_amb_k")
    mdf = MDF(version="4.10")
    mdf.append([Signal(real_df[c].to_numpy(float), t, name=c, unit=schema.unit_of(c))
                for c in real_df.columns if c != schema.TIME and c not in slow], common_timebase=True)
    mdf.append([Signal(real_df[c].to_numpy(float)[::10], t[::10], name=c, unit=schema.unit_of(c))
                for c in slow], common_timebase=True)
    mdf.header.comment = json.dumps(real_df.attrs["metadata"])
    path = tmp_path / "two_rates.mf4"
    mdf.save(str(path), overwrite=True)
    mdf.close()
    df, meta = read_recording(path)
    assert len(df) == len(real_df) and set(meta["channels_resampled"]) == set(slow)
    assert np.isfinite(analyze_sweep(path).curves["observer"]["dra"]).sum() >= 10


@pytest.mark.parametrize("content, needle", [
    (b"time_s,p_im_pa\n0,1e5\n", "is a text file"),
    (b"", "is an empty file"),
])
def test_a_file_that_is_not_mdf_says_what_it_is(tmp_path, capsys, content, needle):
    path = tmp_path / "export.mf4"
    path.write_bytes(content)
    with pytest.raises(SystemExit) as exc:
        main(["analyze", str(path)])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and needle in err and len(err.strip().splitlines()) == 1


def test_two_sweeps_in_one_file_are_refused(real_df):
    second = real_df.copy()
    second[schema.TIME] = second[schema.TIME] + real_df[schema.TIME].iloc[-1] + 0.005
    import pandas as pd

    both = pd.concat([real_df, second], ignore_index=True)  # was averaged as one sweep
    both.attrs["metadata"] = real_df.attrs["metadata"]
    with pytest.raises(RecordingError, match=r"'p_im_pa' rises to its high level 2 times"):
        analyze_sweep(both)


@pytest.mark.parametrize("live", [
    {"up": {"p_im_pa": [1e5, 2e5], "eta_v": [0.9]}, "down": "x"},  # AttributeError in the table
    {"up": "x", "down": 5},
    [1, 2],
])
def test_a_malformed_live_eta_v_is_dropped_not_a_traceback(real_df, tmp_path, capsys, live):
    path = write_recording(_with_meta(real_df, live_eta_v=live), tmp_path / "live.mf4")
    try:
        main(["analyze", str(path)])  # the table, with no live rows
    except SystemExit as exc:
        assert exc.code in (0, None)
    out = capsys.readouterr().out
    assert "quality" in out and "live eta_v" not in out


def test_an_unused_channel_in_a_foreign_unit_is_left_out_with_a_note(real_df, tmp_path, capsys):
    df = _with(real_df, throttle_deg=40.0)
    path = _mdf(df, tmp_path / "throttle_pct.mf4", units={"throttle_deg": "%"})
    _, meta = read_recording(path)
    assert "throttle_deg" in meta["channels_dropped"]
    with pytest.raises(SystemExit) as exc:
        main(["analyze", str(path), "--json"])
    assert exc.value.code in (0, None)
    assert "throttle_deg recorded in '%'" in json.loads(capsys.readouterr().out)["note"]


def test_a_named_pipe_is_refused_not_waited_on(tmp_path):
    import os
    import subprocess
    import sys

    fifo = tmp_path / "live.mf4"
    os.mkfifo(fifo)
    res = subprocess.run([sys.executable, "-m", "cellctl.cli", "analyze", str(fifo)], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2 and "not a regular file" in res.stderr


def test_a_text_channel_of_another_logger_is_ignored(real_df, tmp_path):
    t = real_df[schema.TIME].to_numpy(float)
    mdf = MDF(version="4.10")
    signals = [Signal(real_df[c].to_numpy(float), t, name=c, unit=schema.unit_of(c))
               for c in real_df.columns if c != schema.TIME]
    signals.append(Signal(np.array([b"cell 4"] * t.size), t, name="operator_note", encoding="utf-8"))
    mdf.append(signals, common_timebase=True)  # a float() of the bytes was a ValueError traceback
    mdf.header.comment = json.dumps(real_df.attrs["metadata"])
    path = tmp_path / "with_note.mf4"
    mdf.save(str(path), overwrite=True)
    mdf.close()
    df, _ = read_recording(path)
    assert "operator_note" not in df.columns and "p_im_pa" in df.columns


def test_a_nan_time_stamp_in_an_mdf_is_named_as_such(real_df, tmp_path):
    df = real_df.copy()
    df.attrs["metadata"] = real_df.attrs["metadata"]
    t = df[schema.TIME].to_numpy().copy()
    t[1200] = np.nan
    df[schema.TIME] = t
    with pytest.raises(RecordingError, match=r"channel 'time_s' has 1 non-finite sample"):
        read_recording(_mdf(df, tmp_path / "nan_time.mf4"))


def test_a_calibration_file_missing_a_field_names_it(tmp_path):
    from sweeps.calibration import CellCalibration

    path = tmp_path / "cal.json"
    path.write_text('{"x": 1}')
    with pytest.raises(RecordingError, match=r"missing field 'thermocouple_tau_s'"):  # was "calibration: 'thermo..'"
        CellCalibration.load(path)


def test_a_few_lost_frames_are_not_a_gap(real_df):
    df = real_df.drop(index=range(1500, 1508)).reset_index(drop=True)  # 45 ms step at 200 Hz
    df.attrs["metadata"] = {k: v for k, v in real_df.attrs["metadata"].items() if k != "sample_rate_hz"}
    assert np.isfinite(analyze_sweep(df).curves["observer"]["dra"]).sum() >= 10


def test_a_dataframe_with_text_in_a_channel_names_the_channel(real_df):
    df = real_df.copy()
    df.attrs["metadata"] = real_df.attrs["metadata"]
    df["p_im_pa"] = df["p_im_pa"].astype(object)
    df.loc[5, "p_im_pa"] = "n/a"  # an export that wrote a placeholder: float() ValueError before
    with pytest.raises(RecordingError, match=r"channel 'p_im_pa' is not numeric"):
        analyze_sweep(df)


def test_a_time_base_in_milliseconds_is_refused(real_df):
    df = real_df.copy()
    df.attrs["metadata"] = {k: v for k, v in real_df.attrs["metadata"].items() if k != "sample_rate_hz"}
    df[schema.TIME] = df[schema.TIME] * 1000.0  # was analysed as a 5 h sweep at 0.2 Hz
    with pytest.raises(RecordingError, match=r"'time_s' steps by 5 s.*ms or us"):
        analyze_sweep(df)


def test_one_grid_point_outside_any_engine_is_refused_though_the_median_is_fine():
    from types import SimpleNamespace

    from sweeps.analysis import _check_result

    grid = np.arange(30e3, 200e3, 5e3)
    dra = np.full(grid.size, 0.85)
    _check_result(SimpleNamespace(p_im_pa=grid, dra=dra))  # a plausible curve passes
    dra[0] = -0.6  # the low-load end of a MAF offset: the median alone let it through
    with pytest.raises(RecordingError, match=r"eta_v -0.6 at p_im = 30 kPa .* outside the plausible"):
        _check_result(SimpleNamespace(p_im_pa=grid, dra=dra))
