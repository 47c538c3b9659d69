"""Cell calibration from the cell's own data (sweeps.calibration, `cellctl calibrate`), and
the strip-the-truth check: the analysis figures do not depend on anything a real cell lacks."""

import json

import numpy as np
import pytest

from cellctl.cli import main
from cellctl.recorder import write_recording
from sweeps import schema
from sweeps.analysis import AnalysisConfig, analyze_sweep
from sweeps.calibration import CellCalibration, apply_calibration, identify_calibration
from sweeps.errors import RecordingError
from sweeps.observers.lumped_model import DEFAULT_VOLUMES, lumped_sweep_recording

#: metadata a real cell's recording has: the user's geometry and the sweep (schema METADATA_KEYS)
CELL_KEYS = ("schema_version", "displacement_m3", "volumes_m3", "gas_constant_j_kg_k", "sample_rate_hz",
             "sweep", "start_time_utc", "end_time_utc", "software_version")


def run(capsys, *args):
    with pytest.raises(SystemExit) as exc:
        main(list(args))
    out, err = capsys.readouterr()
    return exc.value.code or 0, out, err


@pytest.fixture(scope="module")
def lagged():
    """A fast lumped-model sweep whose only up/down hysteresis is storage and a 0.5 s
    thermocouple lag: what the identification must undo."""
    return lumped_sweep_recording(t_ramp_s=5.0, sample_rate_hz=200.0, t_corner_s=1.0,
                                  thermocouple_tau_s=(0.5, 0.5, 0.5))


@pytest.mark.parametrize("volume_error", [0.8, 1.2])
def test_tuning_recovers_the_volumes_and_the_lag_from_a_wrong_start(lagged, volume_error):
    v_true = np.asarray(DEFAULT_VOLUMES)
    untuned = identify_calibration(lagged, v_true * volume_error, tune_volumes=False)
    tuned = identify_calibration(lagged, v_true * volume_error, tune_volumes=True)
    assert tuned.volumes_tuned and not untuned.volumes_tuned
    assert untuned.volumes_m3 == pytest.approx(tuple(v_true * volume_error))
    # V2 and V3 carry the storage the hysteresis sees; V1's pressure hardly moves
    assert tuned.volumes_m3[1] == pytest.approx(v_true[1], rel=0.02)
    assert tuned.volumes_m3[2] == pytest.approx(v_true[2], rel=0.02)
    assert tuned.thermocouple_tau_s[2] == pytest.approx(0.5)
    assert tuned.hysteresis_after_pct < 0.1 * untuned.hysteresis_after_pct


def test_right_volumes_identify_the_lag_alone(lagged):
    cal = identify_calibration(lagged, DEFAULT_VOLUMES, tune_volumes=False)
    assert cal.thermocouple_tau_s == pytest.approx((0.5, 0.5, 0.5))
    assert cal.hysteresis_after_pct < 0.05 < cal.hysteresis_before_pct


def test_calibration_file_round_trip_and_bad_files(tmp_path, lagged):
    cal = identify_calibration(lagged, DEFAULT_VOLUMES, tune_volumes=True)
    back = CellCalibration.load(cal.save(tmp_path / "cal.json"))
    assert back.to_dict() == cal.to_dict()
    cfg = apply_calibration(AnalysisConfig(), back)
    assert cfg.volumes_m3 == tuple(cal.volumes_m3) and cfg.thermocouple_tau_s == tuple(cal.thermocouple_tau_s)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**cal.to_dict(), "volumes_m3": [1, -2, 3]}))
    with pytest.raises(RecordingError, match="volumes_m3"):
        CellCalibration.load(bad)
    bad.write_text("[1, 2]")
    with pytest.raises(RecordingError, match="not a JSON object"):
        CellCalibration.load(bad)


def _strip(df):
    """The recording as a real cell would have it: no truth channel, no simulator metadata."""
    out = df.drop(columns=[c for c in schema.TRUTH if c in df.columns])
    out.attrs = {"metadata": {k: v for k, v in df.attrs["metadata"].items() if k in CELL_KEYS}}
    return out


@pytest.fixture(scope="module")
def sim_recording():
    from simulator import EngineSimulator, load_engine, run_schedule
    from simulator.drive import dual_ramp_driver

    eng = load_engine()
    driver, duration_s = dual_ramp_driver(eng, 3000.0, 30e3, 200e3, 8.0, t_low_s=3.0, t_high_s=3.0)
    sim = EngineSimulator(eng, seed=1)
    sim.reset(speed_rpm=3000.0, p_im_pa=30e3)
    df = run_schedule(sim, duration_s, driver)
    return eng, df


def test_stripping_truth_and_simulator_metadata_leaves_the_observer_figures_unchanged(sim_recording):
    from cellctl.calibration import measured_geometry

    eng, full = sim_recording
    stripped = _strip(full)
    meta = full.attrs["metadata"]
    assert set(schema.TRUTH) & set(full.columns) and "boost_hot_volume_m3" in meta and "producer" in meta
    assert not set(schema.TRUTH) & set(stripped.columns)
    assert set(meta) - set(stripped.attrs["metadata"]) >= {"producer", "boost_hot_volume_m3", "seed"}
    vols, hot = measured_geometry(eng)
    results = []
    for df in (full, stripped):
        cal = identify_calibration(df, vols, hot, tune_volumes=True)
        results.append((cal, analyze_sweep(df, apply_calibration(AnalysisConfig(), cal))))
    (cal_f, res_f), (cal_s, res_s) = results
    assert {k: v for k, v in cal_f.to_dict().items() if k != "source"} == \
        {k: v for k, v in cal_s.to_dict().items() if k != "source"}
    assert "actual" in res_f.curves and "actual" not in res_s.curves
    np.testing.assert_array_equal(res_f.p_im_pa, res_s.p_im_pa)
    for method in ("observer", "observer_uie", "maf"):
        for ramp in ("up", "down", "dra"):
            np.testing.assert_array_equal(res_f.curves[method][ramp], res_s.curves[method][ramp])
    assert res_f.quality.hysteresis_rms_pct == res_s.quality.hysteresis_rms_pct
    assert res_f.config["boost_hot_volume_m3"] == res_s.config["boost_hot_volume_m3"]
    assert res_f.config["boost_hot_volume_m3"] == pytest.approx(cal_f.boost_hot_volume_m3)


def test_measured_geometry_takes_the_hot_part_from_the_pipe_lengths_not_the_simulator_split():
    from cellctl.calibration import measured_geometry
    from simulator import load_engine

    eng = load_engine()
    vols, hot = measured_geometry(eng)
    gd = eng.gas_dynamics
    share = gd.boost_pipe1_length_m / (gd.boost_pipe1_length_m + gd.cooler_length_m + gd.boost_pipe2_length_m)
    assert vols == tuple(eng.volumes_m3)
    assert hot == pytest.approx(eng.volumes_m3[1] * share)
    assert hot != pytest.approx(eng.boost_hot_volume_m3)  # the simulator's own cell split


def test_calibrate_cli_writes_a_file_analyze_uses(capsys, tmp_path, lagged):
    rec = write_recording(lagged, tmp_path / "cal.mf4")
    out = tmp_path / "cell.json"
    code, stdout, err = run(capsys, "calibrate", str(rec), "--out", str(out))
    assert code == 0, err
    assert "thermocouple tau" in stdout and out.is_file()
    cal = CellCalibration.load(out)
    assert cal.thermocouple_tau_s[2] == pytest.approx(0.5)
    code, stdout, err = run(capsys, "analyze", str(rec), "--calibration", str(out), "--json")
    assert code == 0, err
    d = json.loads(stdout)
    assert d["config"]["thermocouple_tau_s"] == list(cal.thermocouple_tau_s)
    assert d["config"]["volumes_m3"] == pytest.approx(list(cal.volumes_m3))


def test_calibrate_and_analyze_user_mistakes_are_one_line_exit_2(capsys, tmp_path, lagged):
    rec = write_recording(lagged, tmp_path / "cal.mf4")
    for args, needle in ((("calibrate", str(tmp_path / "nope.mf4")), "no such file"),
                         (("calibrate", str(rec), "--volumes-m3", "1,x,3"), "--volumes-m3"),
                         (("calibrate", str(rec), "--volumes-m3", "0.001,0.002"), "volumes_m3"),
                         (("analyze", str(rec), "--calibration", str(tmp_path / "none.json")), "--calibration"),
                         (("analyze", str(rec), "--volume-error", "10"), "simulated recording"),
                         (("analyze", str(rec), "--volume-error", "abc"), "--volume-error"),
                         (("analyze", str(rec), "--calibration-sweep", str(rec)), "needs --volume-error")):
        code, _, err = run(capsys, *args)
        assert code == 2, (args, err)
        assert err.startswith("cellctl: error:") and needle in err and "Traceback" not in err
        assert len(err.strip().splitlines()) == 1


def test_calibrate_a_simulated_recording_starts_from_the_users_geometry(capsys, tmp_path, sim_recording):
    from cellctl.calibration import measured_geometry

    eng, df = sim_recording
    rec = write_recording(df, tmp_path / "sim.mf4")
    code, stdout, err = run(capsys, "calibrate", str(rec), "--out", str(tmp_path / "c.json"), "--json")
    assert code == 0, err
    d = json.loads(stdout)
    vols, hot = measured_geometry(eng)
    assert d["measured_boost_hot_volume_m3"] == pytest.approx(hot)
    assert d["measured_boost_hot_volume_m3"] != pytest.approx(df.attrs["metadata"]["boost_hot_volume_m3"])
    assert d["measured_volumes_m3"] == pytest.approx(list(vols))
