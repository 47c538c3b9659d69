"""analyze_sweep end to end, and the SweepResult contract.

Part 1 runs on synthetic recordings from the observers' own lumped model (exact mass
balances: the observers must give back the true eta_v). Part 2 (bottom) runs on the
simulated engine, against its steady-state reference.
"""

import json

import numpy as np
import pytest

from sweeps.analysis import FILTERS, METHODS, RAMPS, AnalysisConfig, ReferenceCurve, SweepResult, analyze_sweep
from sweeps.errors import RecordingError
from sweeps.observers.lumped_model import lumped_sweep_recording, reference_eta_v

NOISE = {"p_im_pa": 100.0, "p2_pa": 200.0, "p1_pa": 20.0, "mdot_maf_kg_s": 5e-5, "t_im_k": 0.1,
         "t1_k": 0.1, "t2_k": 0.1, "speed_rpm": 1.0}


def lumped_reference():
    p = np.linspace(20e3, 250e3, 200)
    return ReferenceCurve(p, reference_eta_v(p), "lumped model eta_v(p_im)")


@pytest.fixture(scope="module")
def fast_noisy_sweep():
    # 8 s ramps: the MAF flow is far from the cylinder flow; thermocouples lag 0.1 s
    return lumped_sweep_recording(t_ramp_s=8.0, t_low_s=2.0, t_high_s=2.0, t_corner_s=1.0,
                                  thermocouple_tau_s=(0.1, 0.1, 0.1), noise=NOISE, seed=2)


@pytest.fixture(scope="module")
def result(fast_noisy_sweep):
    return analyze_sweep(fast_noisy_sweep, AnalysisConfig(reference=lumped_reference()))


def test_result_has_every_method_and_ramp_on_one_grid(result):
    assert result.methods == METHODS  # the lumped recording carries truth: "actual" too
    for m in METHODS:
        for r in RAMPS:
            assert result.curves[m][r].shape == result.p_im_pa.shape
            assert set(result.errors[m][r]) == {"rmse_pct", "mae_pct"}
    assert np.all(np.diff(result.p_im_pa) > 0)
    assert result.quality.dra_coverage_fraction > 0.9
    assert set(result.quality.innovations) == set(FILTERS)
    assert result.speed_rpm == pytest.approx(3000.0, abs=1.0)
    assert result.ivo_deg == pytest.approx(10.0) and result.evc_deg == pytest.approx(5.0)


def test_observers_recover_the_model_eta_v_and_beat_the_maf(result):
    e = result.errors
    for m in ("observer", "observer_uie"):
        for r in RAMPS:
            assert e[m][r]["rmse_pct"] < 0.5 and e[m][r]["mae_pct"] < 1.0, (m, r, e[m][r])
    for r in ("up", "down"):
        assert e["maf"][r]["mae_pct"] > 3 * e["observer"][r]["mae_pct"]
        assert e["maf"][r]["mae_pct"] > 3 * e["observer_uie"][r]["mae_pct"]
    # what the observer leaves for DRA is far less than the MAF's hysteresis
    q = result.quality
    assert q.hysteresis_rms_pct < 0.2 * q.hysteresis_maf_rms_pct
    assert q.hysteresis_max_pct >= q.hysteresis_rms_pct


def test_thermocouple_reconstruction_is_what_removes_the_lag_error(fast_noisy_sweep):
    ref = lumped_reference()
    on = analyze_sweep(fast_noisy_sweep, AnalysisConfig(reference=ref))
    off = analyze_sweep(fast_noisy_sweep, AnalysisConfig(reference=ref, reconstruct_temperatures=False))
    assert on.errors["observer_uie"]["up"]["mae_pct"] < off.errors["observer_uie"]["up"]["mae_pct"]


def test_json_round_trip_is_lossless(result):
    d = json.loads(json.dumps(result.to_dict()))  # plain JSON, NaN -> null
    back = SweepResult.from_dict(d)
    np.testing.assert_array_equal(back.p_im_pa, result.p_im_pa)
    for m in result.curves:
        for r in RAMPS:
            np.testing.assert_array_equal(back.curves[m][r], result.curves[m][r])  # NaN in the same places
    assert back.errors == result.errors
    assert back.quality == result.quality
    np.testing.assert_array_equal(back.reference.eta_v, result.reference.eta_v)
    assert back.metadata == result.metadata
    cfg = AnalysisConfig.from_dict(json.loads(json.dumps(back.config)))
    assert cfg.volumes_m3 == tuple(result.metadata["volumes_m3"])
    assert "traces" not in d
    with_traces = SweepResult.from_dict(json.loads(json.dumps(result.to_dict(include_traces=True))))
    np.testing.assert_allclose(with_traces.traces["eta_v_observer"], result.traces["eta_v_observer"])


def test_tidy_frame(result):
    f = result.to_frame()
    assert set(f["method"]) == set(METHODS) and set(f["ramp"]) == set(RAMPS)
    assert len(f) == len(METHODS) * len(RAMPS) * result.p_im_pa.size


def test_no_reference_no_errors_and_no_truth_no_actual(fast_noisy_sweep):
    df = fast_noisy_sweep.drop(columns=[c for c in fast_noisy_sweep.columns if c.startswith("true_")])
    df.attrs = fast_noisy_sweep.attrs
    res = analyze_sweep(df)
    assert res.errors == {} and res.reference is None
    assert "actual" not in res.curves and res.methods == ("observer", "observer_uie", "maf")


def test_geometry_from_config_overrides_metadata(fast_noisy_sweep):
    df = fast_noisy_sweep.copy()
    df.attrs = {"metadata": {k: v for k, v in fast_noisy_sweep.attrs["metadata"].items() if k != "volumes_m3"}}
    with pytest.raises(RecordingError, match="volumes_m3"):
        analyze_sweep(df)
    vols = tuple(fast_noisy_sweep.attrs["metadata"]["volumes_m3"])
    res = analyze_sweep(df, AnalysisConfig(volumes_m3=vols, reference=lumped_reference()))
    assert res.errors["observer_uie"]["dra"]["rmse_pct"] < 0.5
    # a wrong manifold volume (x3) shows up as hysteresis on the single ramps
    wrong = analyze_sweep(df, AnalysisConfig(volumes_m3=(vols[0], vols[1], 3 * vols[2]), reference=lumped_reference()))
    assert wrong.errors["observer_uie"]["up"]["mae_pct"] > 2 * res.errors["observer_uie"]["up"]["mae_pct"]


def test_bad_recordings_raise_recording_error(fast_noisy_sweep):
    with pytest.raises(RecordingError, match="t_im_k"):
        analyze_sweep(fast_noisy_sweep.drop(columns=["t_im_k"]))
    flat = lumped_sweep_recording(steady_p_im_pa=80e3, duration_s=2.0)
    flat["p_im_pa"] += np.linspace(0, 1e3, len(flat))  # peak at the very end: not a dual ramp
    with pytest.raises(RecordingError, match="dual-ramp"):
        analyze_sweep(flat, AnalysisConfig(trim_edges_s=0.0))
    with pytest.raises(RecordingError, match="sample_rate_hz"):
        analyze_sweep(fast_noisy_sweep, AnalysisConfig(sample_rate_hz=500.0))
