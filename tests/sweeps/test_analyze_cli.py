"""`cellctl analyze` and `cellctl bench analysis` on recordings written by cellctl's recorder."""

import json

import pytest

from cellctl.cli import main
from cellctl.recorder import write_recording
from sweeps.observers.lumped_model import lumped_sweep_recording


def run(capsys, *args):
    with pytest.raises(SystemExit) as exc:
        main(list(args))
    out, err = capsys.readouterr()
    return exc.value.code or 0, out, err


@pytest.fixture(scope="module")
def mf4(tmp_path_factory):
    df = lumped_sweep_recording(t_ramp_s=6.0, t_low_s=2.0, t_high_s=2.0, sample_rate_hz=500.0,
                                noise={"p_im_pa": 50.0})
    return write_recording(df, tmp_path_factory.mktemp("rec") / "sweep.mf4"), df


def test_analyze_json_has_curves_for_every_method(capsys, mf4):
    path, df = mf4
    code, out, err = run(capsys, "analyze", str(path), "--json")
    assert code == 0, err
    d = json.loads(out)
    assert set(d["curves"]) == {"p_im_pa", "observer", "observer_tlc", "observer_uie", "maf", "actual"}
    assert set(d["curves"]["observer"]) == {"up", "down", "dra"}
    assert len(d["curves"]["observer"]["dra"]) == len(d["curves"]["p_im_pa"])
    assert d["errors"] == {}  # not a simulator recording: no steady-state reference
    assert d["sweep"]["speed_rpm"] == pytest.approx(3000.0, abs=1)
    assert d["quality"]["dra_coverage_fraction"] > 0.9


def test_analyze_human_output_is_a_table(capsys, mf4):
    code, out, err = run(capsys, "analyze", str(mf4[0]))
    assert code == 0, err
    assert "quality" in out and "hysteresis" in out and "no reference" in out


def test_bad_files_are_one_line_exit_2(capsys, tmp_path, mf4):
    code, out, err = run(capsys, "analyze", str(tmp_path / "missing.mf4"))
    assert code == 2 and err.startswith("cellctl: error:") and "not found" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    junk = tmp_path / "junk.mf4"
    junk.write_bytes(b"\x00garbage" * 100)
    code, _, err = run(capsys, "analyze", str(junk))
    assert code == 2 and "MDF4" in err and len(err.strip().splitlines()) == 1
    df = mf4[1].drop(columns=["p2_pa"])
    df.attrs = mf4[1].attrs
    code, _, err = run(capsys, "analyze", str(write_recording(df, tmp_path / "no_p2.mf4")))
    assert code == 2 and "p2_pa" in err
    code, _, err = run(capsys, "analyze", str(mf4[0]), "--cutoff-hz", "0")
    assert code == 2 and "--cutoff-hz" in err


def test_bench_analysis_reports_throughput_and_filterpy_agreement(capsys):
    code, out, err = run(capsys, "bench", "analysis", "--json", "--repeats", "1", "--ramp-s", "5", "--source", "lumped")
    assert code == 0, err
    d = json.loads(out)
    assert d["n_samples"] == (2 * 10 + 10 + 2 * 5) * 1000 and d["n_channels"] >= 12
    assert d["realtime_factor"] == pytest.approx(d["duration_s"] / d["analyze_s_median"])
    assert d["filterpy_max_abs_diff"] < 1e-9  # the numba filter is the textbook filter
    # the speed-up is reported, not judged: it is wall clock on a possibly loaded machine
    assert d["filterpy_ratio"] == pytest.approx(
        d["manifold_filterpy_us_per_sample"] / d["manifold_numba_us_per_sample"])


@pytest.fixture(scope="module")
def simulated_mf4(tmp_path_factory):
    simulator = pytest.importorskip("simulator")
    drive = pytest.importorskip("simulator.drive")
    eng = simulator.load_engine()
    drv, duration = drive.dual_ramp_driver(eng, 2000.0, 40e3, 150e3, 15.0, t_low_s=5.0, t_high_s=5.0)
    sim = simulator.EngineSimulator(eng, seed=3)
    sim.reset(speed_rpm=2000.0, p_im_pa=40e3)
    df = simulator.run_schedule(sim, duration, drv, sample_rate_hz=100.0)
    return write_recording(df, tmp_path_factory.mktemp("sim") / "sim_sweep.mf4")


def test_analyze_simulator_recording_reports_errors_against_its_steady_state(capsys, simulated_mf4):
    code, out, err = run(capsys, "analyze", str(simulated_mf4), "--json")
    assert code == 0, err
    d = json.loads(out)
    assert set(d["errors"]) == {"observer", "observer_tlc", "observer_uie", "maf", "actual"}
    for method, by_ramp in d["errors"].items():
        assert set(by_ramp) == {"up", "down", "dra"}
        for e in by_ramp.values():
            assert e["rmse_pct"] is not None and 0 <= e["rmse_pct"] <= e["mae_pct"]
    assert d["errors"]["observer"]["dra"]["rmse_pct"] < d["errors"]["maf"]["up"]["rmse_pct"]
    assert d["reference"]["label"].startswith("steady state")
    assert d["sweep"]["speed_rpm"] == pytest.approx(2000.0, abs=2.0)
    # the settings as used: the recording's two-zone boost volume, the default cut-off
    from sweeps.analysis import AnalysisConfig

    assert d["config"]["filter_cutoff_hz"] == AnalysisConfig().filter_cutoff_hz
    assert d["config"]["boost_hot_volume_m3"] > 0 and "reference" not in d["config"]
    code, out, err = run(capsys, "analyze", str(simulated_mf4))
    assert code == 0 and "RMSE" in out and "observer (AEKF)" in out and "dual-ramp average" in out
    assert "two zones" in out
    code, out, err = run(capsys, "analyze", str(simulated_mf4), "--json", "--boost-hot-volume-m3", "0")
    assert code == 0 and json.loads(out)["config"]["boost_hot_volume_m3"] == 0.0
    code, out, err = run(capsys, "analyze", str(simulated_mf4), "--boost-hot-volume-m3", "-1")
    assert code == 2 and "--boost-hot-volume-m3" in err and len(err.strip().splitlines()) == 1
    code, out, err = run(capsys, "analyze", str(simulated_mf4), "--boost-hot-volume-m3", "1")
    assert code == 2 and "boost_hot_volume_m3" in err and len(err.strip().splitlines()) == 1


def test_foreign_recording_without_geometry_is_analysed_with_options(capsys, tmp_path, mf4):
    df = mf4[1].copy()
    meta = dict(mf4[1].attrs["metadata"])
    vols, vd = meta.pop("volumes_m3"), meta.pop("displacement_m3")
    df.attrs = {"metadata": meta}
    path = write_recording(df, tmp_path / "foreign.mf4")
    code, _, err = run(capsys, "analyze", str(path))
    assert code == 2 and "--displacement-m3" in err and len(err.strip().splitlines()) == 1
    code, out, err = run(capsys, "analyze", str(path), "--json", "--volumes-m3", ",".join(map(str, vols)),
                         "--displacement-m3", str(vd))
    assert code == 0, err
    assert json.loads(out)["quality"]["dra_coverage_fraction"] > 0.9
    code, _, err = run(capsys, "analyze", str(path), "--volumes-m3", "1,2")
    assert code == 2 and "--volumes-m3" in err
