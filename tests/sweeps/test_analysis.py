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
    assert "actual" not in res.curves and res.methods == ("observer", "observer_tlc", "observer_uie", "maf")


def test_dra_resamples_by_local_line_by_default(fast_noisy_sweep, result):
    """The default is the local fit (see test_dra's steep-curve test for the bias it removes)."""
    assert AnalysisConfig().dra_local_fit is True and result.config["dra_local_fit"] is True
    means = analyze_sweep(fast_noisy_sweep, AnalysisConfig(reference=lumped_reference(), dra_local_fit=False))
    assert means.config["dra_local_fit"] is False
    ok = np.isfinite(result.curves["observer"]["up"])
    assert not np.allclose(means.curves["observer"]["up"][ok], result.curves["observer"]["up"][ok], rtol=0, atol=1e-6)
    assert AnalysisConfig.from_dict(means.config).dra_local_fit is False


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
    flat["mdot_maf_kg_s"] *= 1.0 + 1e-3 * np.sin(np.arange(len(flat)))  # a live MAF (a dead one is refused)
    with pytest.raises(RecordingError, match="dual-ramp"):
        analyze_sweep(flat, AnalysisConfig(trim_edges_s=0.0))
    with pytest.raises(RecordingError, match="sample_rate_hz"):
        analyze_sweep(fast_noisy_sweep, AnalysisConfig(sample_rate_hz=500.0))


# --------------------------------------------------------------------------- part 2: the simulated engine
SIM_SPEED_RPM = 3000.0
SIM_P_MIN_PA, SIM_P_MAX_PA = 30e3, 200e3


@pytest.fixture(scope="module", params=[100.0, 1000.0], ids=["100Hz", "1kHz"])
def simulated_sweep(request):
    """3000 rpm, 30 s ramps, smoothing 0.2, 10 s holds, recorded at 100 Hz (the control
    loop's rate) and at 1 kHz (the thesis's); and the simulator's steady-state reference
    on the same 5 kPa grid the analysis uses."""
    simulator = pytest.importorskip("simulator")
    drive = pytest.importorskip("simulator.drive")
    eng = simulator.load_engine()
    drv, duration = drive.dual_ramp_driver(eng, SIM_SPEED_RPM, SIM_P_MIN_PA, SIM_P_MAX_PA, 30.0, smoothing=0.2)
    sim = simulator.EngineSimulator(eng, seed=0)
    sim.reset(speed_rpm=SIM_SPEED_RPM, p_im_pa=SIM_P_MIN_PA)
    df = simulator.run_schedule(sim, duration, drv, sample_rate_hz=request.param)
    grid = np.arange(SIM_P_MIN_PA, SIM_P_MAX_PA + 1.0, 5e3)
    sc = simulator.steady_curve(eng, SIM_SPEED_RPM, grid, drv.ivo, drv.evc, drv.dp_th)
    ok = sc["reached"].to_numpy()
    ref = ReferenceCurve(sc["p_im_pa"].to_numpy()[ok], sc["eta_v"].to_numpy()[ok], "steady state (simulator)")
    return df, ref, eng


@pytest.fixture(scope="module")
def simulated_result(simulated_sweep):
    df, ref, _ = simulated_sweep
    return analyze_sweep(df, AnalysisConfig(reference=ref))


def test_simulated_sweep_observer_tracks_the_true_eta_v(simulated_result):
    """The observer's own accuracy: against the simulator's (transient) truth."""
    r = simulated_result
    truth = ReferenceCurve(r.p_im_pa, r.curves["actual"]["dra"], "actual, DRA")
    from sweeps.analysis import errors_against

    e = errors_against(r.curves, r.p_im_pa, truth)
    assert e["observer"]["dra"]["rmse_pct"] < 0.5 and e["observer"]["dra"]["mae_pct"] < 1.0, e["observer"]
    for ramp in ("up", "down"):
        assert e["observer"][ramp]["mae_pct"] < e["maf"][ramp]["mae_pct"]


def test_simulated_sweep_dra_meets_the_measure_of_success(simulated_result):
    """Issue 3 acceptance: DRA observer eta_v RMSE < 1 %, MAE < 2 % against steady state."""
    e = simulated_result.errors["observer"]["dra"]
    assert simulated_result.quality.dra_coverage_fraction > 0.9
    assert e["rmse_pct"] < 1.0 and e["mae_pct"] < 2.0, e


# Issue 3 acceptance as worded, at the default analysis settings (two-zone boost volume, 2 Hz
# pre-filter, local-line bins, the boost filter's smoothed flow at g[k+1]). Measured on this
# fixture's drive-helper sweep (observer MAE vs MAF MAE against steady state, single 30 s ramps
# at 3000 rpm; analyze_sweep on the same recordings):
#   seed 0, 100 Hz: up 0.40 vs 1.81 % (4.5x), down 0.45 vs 1.48 % (3.3x)
#   seed 0, 1 kHz:  up 0.36 vs 1.78 % (5.0x), down 0.37 vs 1.54 % (4.2x)
# Other seeds of the same sweep are in the README ("Gaps and caveats"): the down-ramp is the
# tight one, because the simulator's own transient eta_v is 0.4-0.5 % off steady state at its
# low end and the MAF-based error there is only ~1.5 %.
@pytest.mark.parametrize("ramp", ["up", "down"])
def test_simulated_single_ramps_observer_beats_maf_threefold(simulated_result, ramp):
    """Issue 3 acceptance as worded: on the single ramps, MAE(observer) <= MAE(MAF) / 3 against steady state."""
    e = simulated_result.errors
    assert 3.0 * e["observer"][ramp]["mae_pct"] <= e["maf"][ramp]["mae_pct"], (e["observer"][ramp], e["maf"][ramp])


@pytest.mark.parametrize("ramp", ["up", "down"])
def test_simulated_single_ramps_observer_beats_maf_threefold_against_truth(simulated_result, ramp):
    """The same 3x criterion against the simulator's true eta_v on the same ramp: what the observer removes."""
    from sweeps.analysis import errors_against

    r = simulated_result
    truth = ReferenceCurve(r.p_im_pa, r.curves["actual"][ramp], f"actual, {ramp}")
    e = errors_against({m: {ramp: r.curves[m][ramp]} for m in ("observer", "observer_uie", "maf")}, r.p_im_pa, truth)
    assert 3.0 * e["observer"][ramp]["mae_pct"] <= e["maf"][ramp]["mae_pct"], e
    assert 3.0 * e["observer_uie"][ramp]["mae_pct"] <= e["maf"][ramp]["mae_pct"], e


def test_two_zone_boost_volume_removes_the_boosted_single_ramp_residual(simulated_sweep, simulated_result):
    """Counting V2 at one (cooled) temperature overstates its storage; on the boosted part
    of the single ramps that is most of what the observer leaves against the truth."""
    from sweeps.analysis import errors_against

    df, ref, _ = simulated_sweep
    one_zone = analyze_sweep(df, AnalysisConfig(reference=ref, boost_hot_volume_m3=0.0))
    assert one_zone.config["boost_hot_volume_m3"] == 0.0
    assert simulated_result.config["boost_hot_volume_m3"] == df.attrs["metadata"]["boost_hot_volume_m3"] > 0

    def boosted_error(r, ramp):
        keep = r.p_im_pa >= 110e3
        truth = ReferenceCurve(r.p_im_pa[keep], r.curves["actual"][ramp][keep], "actual")
        return errors_against({"o": {ramp: r.curves["observer"][ramp][keep]}}, r.p_im_pa[keep], truth)["o"][ramp]

    for ramp in ("up", "down"):
        two, one = boosted_error(simulated_result, ramp), boosted_error(one_zone, ramp)
        assert two["rmse_pct"] < 0.6 * one["rmse_pct"], (ramp, two, one)


def test_without_a_usable_compressor_outlet_temperature_the_boost_volume_is_one_zone(simulated_sweep):
    df, _, _ = simulated_sweep
    assert analyze_sweep(df.drop(columns=["t_c_out_k"])).config["boost_hot_volume_m3"] == 0.0
    broken = df.copy()
    broken.attrs = df.attrs
    broken.loc[broken.index[100:110], "t_c_out_k"] = np.nan  # a dropped-out optional sensor
    assert analyze_sweep(broken).config["boost_hot_volume_m3"] == 0.0
    bad = df.copy()
    bad.attrs = {"metadata": {**df.attrs["metadata"], "boost_hot_volume_m3": 1.0}}
    with pytest.raises(RecordingError, match="boost_hot_volume_m3"):
        analyze_sweep(bad)


@pytest.mark.parametrize("p_im_pa", [50e3, 150e3])
def test_aekf_chain_on_simulated_steady_state_returns_true_eta_v(simulated_sweep, p_im_pa):
    simulator = pytest.importorskip("simulator")
    from sweeps.filters import zero_phase_lowpass
    from sweeps.observers.aekf import AekfTuning, aekf_chain

    _, _, eng = simulated_sweep
    sp = simulator.steady_state(eng, SIM_SPEED_RPM, p_im_pa)
    assert sp.reached
    sim = simulator.EngineSimulator(eng, seed=1)
    sim.reset(speed_rpm=SIM_SPEED_RPM, p_im_pa=p_im_pa)
    hold = simulator.Actuators(throttle_deg=sp.throttle_deg, wastegate=sp.wastegate, speed_demand_rpm=SIM_SPEED_RPM,
                               ivo_deg=sp.ivo_deg, evc_deg=sp.evc_deg)
    df = simulator.run_schedule(sim, 6.0, lambda t, s: hold, sample_rate_hz=100.0)
    m = df.attrs["metadata"]
    ts = 1.0 / m["sample_rate_hz"]
    f = {k: zero_phase_lowpass(df[k].to_numpy(), ts, 5.0) for k in
         ("mdot_maf_kg_s", "p1_pa", "t1_k", "p2_pa", "t2_k", "p_im_pa", "t_im_k", "speed_rpm")}
    cfg = AnalysisConfig()
    tuning = tuple(AekfTuning(0.0, q, 100.0) for q in cfg.aekf_q_theta)
    res = aekf_chain(f["mdot_maf_kg_s"], f["p1_pa"], f["t1_k"], f["p2_pa"], f["t2_k"], f["p_im_pa"], f["t_im_k"],
                     f["speed_rpm"], m["volumes_m3"], m["displacement_m3"], m["gas_constant_j_kg_k"], ts, tuning)
    settled = slice(200, -50)
    eta_obs = float(np.mean(res.eta_v[settled]))
    eta_true = float(np.mean(df["true_eta_v"].to_numpy()[settled]))
    assert eta_obs == pytest.approx(eta_true, rel=1e-3)  # measured: within 0.005 %
    assert eta_obs == pytest.approx(sp.eta_v, rel=1e-3)


@pytest.mark.parametrize("kw, name", [({"filter_cutoff_hz": -1.0}, "filter_cutoff_hz"),
                                      ({"p_grid_step_pa": 0.0}, "p_grid_step_pa"),
                                      ({"volumes_m3": (1e-3, 2e-3)}, "volumes_m3"),
                                      ({"volumes_m3": (1e-3, 0.0, 1e-3)}, "volumes_m3"),
                                      ({"aekf_q_theta": (1e-8, -1.0, 1e-6)}, "aekf_q_theta"),
                                      ({"min_bin_samples": 0}, "min_bin_samples"),
                                      ({"sample_rate_hz": float("nan")}, "sample_rate_hz")])
def test_bad_analysis_options_name_the_option(kw, name):
    from sweeps.errors import SweepDefinitionError

    with pytest.raises(SweepDefinitionError, match=name):
        AnalysisConfig(**kw)


def test_strict_from_dict_rejects_unknown_options():
    from sweeps.errors import SweepDefinitionError

    assert AnalysisConfig.from_dict({"filter_cutof_hz": 3.0}).filter_cutoff_hz == AnalysisConfig().filter_cutoff_hz  # lenient: ignored
    with pytest.raises(SweepDefinitionError, match="filter_cutof_hz"):
        AnalysisConfig.from_dict({"filter_cutof_hz": 3.0}, strict=True)
    assert AnalysisConfig.from_dict({"filter_cutoff_hz": 0}, strict=True).filter_cutoff_hz == 0  # 0: no filter


def test_time_base_with_alternating_steps_is_accepted(fast_noisy_sweep):
    """A producer whose clock is quantised finer than the sample period (the simulator's
    0.4 ms step under a 1 ms period) records 0.8/1.2 ms steps: the mean rate is what counts."""
    df = fast_noisy_sweep.copy()
    df.attrs = fast_noisy_sweep.attrs
    ts = 1.0 / df.attrs["metadata"]["sample_rate_hz"]
    df["time_s"] = df["time_s"] + np.where(np.arange(len(df)) % 2 == 1, 0.2 * ts, 0.0)
    res = analyze_sweep(df, AnalysisConfig(reference=lumped_reference()))
    assert res.errors["observer_uie"]["dra"]["rmse_pct"] < 0.5
