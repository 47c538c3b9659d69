"""`cellctl validate` and bare `cellctl bench`: user mistakes are one line and exit code 2."""

import pytest

from cellctl.cli import main


def run(capsys, *args):
    with pytest.raises(SystemExit) as exc:
        main(list(args))
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


@pytest.mark.parametrize("args, needle", [
    (("--speeds", "3000,abc"), "--speeds: 'abc'"),
    (("--ramps", "-3"), "--ramps: -3 s"),
    (("--smoothing", "1.5"), "--smoothing: 1.5"),
    (("--workers", "0"), "--workers"),
    (("--extend-max", "-1"), "--extend-max"),
    (("--engine", "/nonexistent/engine.toml"), "no such file"),
    (("--speeds", "9000"), "outside the engine's sweep range"),
    (("--feedforward", "perfect"), "--feedforward: 'perfect'"),
])
def test_bad_validate_arguments_are_one_line_exit_2(capsys, args, needle):
    code, out, err = run(capsys, "validate", *args)
    assert code == 2
    assert needle in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_bare_bench_rejects_an_unknown_benchmark(capsys):
    code, _, err = run(capsys, "bench", "--only", "nope")
    assert code == 2 and "unknown benchmark 'nope'" in err


def test_bench_help_shows_the_aggregate_options(capsys):
    code, out, _ = run(capsys, "bench", "--help")
    assert code == 0 and "--json" in out and "--only" in out


def test_bare_bench_runs_the_zenoh_benchmark_as_json(capsys):
    import json

    code, out, err = run(capsys, "bench", "--only", "zenoh_status", "--json")
    assert code in (0, None), err
    d = json.loads(out)
    z = d["zenoh_status"]
    assert "error" not in z, z
    assert 0 < z["latency_ms_p50"] <= z["latency_ms_p99"] <= z["latency_ms_max"]
    assert d["machine"]["cpus"] >= 1


def test_control_loop_benchmark_measures_every_period():
    from cellctl.benchmarks import bench_control_loop

    r = bench_control_loop(duration_s=0.5, rate_hz=100.0)
    assert r["periods"] == 50
    assert 0 < r["period_ms_p50"] <= r["period_ms_p99"] <= r["period_ms_max"]
    assert r["jitter_ms_p50"] <= r["jitter_ms_p99"]
    # paced at real time: 50 periods of 10 ms cannot take much less than 0.5 s of wall time
    assert r["duration_s"] >= 0.45


def test_control_loop_benchmark_runs_the_online_observer_beside_the_loop():
    from cellctl.benchmarks import BENCHMARKS, bench_control_loop
    from cellctl.validation.tables import bench_rows

    r = bench_control_loop(duration_s=2.5, rate_hz=100.0, observer=True)
    assert r["periods"] == 250 and r["observer_error"] is None
    assert r["observer_runs"] >= 1 and r["observer_dropped_chunks"] == 0
    assert "control_loop_observer" in BENCHMARKS
    rows = dict(bench_rows({"control_loop": r, "control_loop_observer": r}))
    assert rows["with observer: period jitter p99 [ms]"] == f"{r['jitter_ms_p99']:.2f}"
    assert rows["observer: chain runs / eta_v points / dropped chunks"].endswith("/ 0")


def test_observer_runs_benchmark_times_runs_late_in_a_long_sweep():
    from cellctl.benchmarks import BENCHMARKS, bench_observer_runs
    from cellctl.validation.tables import bench_rows

    r = bench_observer_runs(sweep_s=(30.0, 600.0), runs=2)
    assert r["observer_error"] is None and "observer_runs" in BENCHMARKS
    assert 0 < r["run_ms_p50_at_600s"] <= r["run_ms_max_at_600s"]
    rows = dict(bench_rows({"observer_runs": r}))
    assert rows["observer run on 10 new samples, 600 s in: p50 [ms]"] == f"{r['run_ms_p50_at_600s']:.2f}"


def test_validate_on_one_real_sweep_writes_json_figures_and_a_campaign_snippet(capsys, tmp_path):
    import json
    import tomllib

    code, out, err = run(capsys, "validate", "--speeds", "3000", "--ramps", "30", "--no-extras",
                         "--extend-max", "0", "--workers", "1", "--json", "--out", str(tmp_path))
    assert code in (0, None), err
    d = json.loads(out)
    assert d["engine"] and d["command"].startswith("cellctl validate")
    keys = {"speed_rpm", "ramp_s", "smoothing", "method", "ramp", "rmse_pct", "mae_pct"}
    assert len(d["rows"]) == 15 and all(keys <= set(r) for r in d["rows"])  # 5 methods x 3 ramps
    assert {r["method"] for r in d["rows"]} == {"actual", "observer", "observer_tlc", "observer_uie", "maf"}
    (rec,) = d["recommended"]
    assert rec["speed_rpm"] == 3000.0 and {"observer", "maf"} <= set(rec)
    assert json.loads((tmp_path / "validation.json").read_text())["rows"] == d["rows"]
    # a real cell's controller and calibration: learned feed-forward, identified lag, measured volumes
    (case,) = d["cases"]
    assert case["case"]["feedforward"] == "learned" and case["extra"]["feedforward"] == "learned"
    assert case["extra"]["tracking_rms_pct"] > 0 and case["extra"]["rate_asymmetry_pct"] is not None
    assert case["extra"]["tc_tau_im_s"] is not None and case["extra"]["volume_factors"] == [1.0, 1.0, 1.0]
    snippet = tomllib.loads((tmp_path / "ramp_times.toml").read_text())
    table = snippet.get("sweeps", {}).get("ramp_per_speed", {})
    assert table == ({"3000": 30.0} if rec["observer"]["ramp_s"] == 30.0 else {})
    assert (tmp_path / "errors_3000rpm.png").stat().st_size > 10_000
    # the case log lets an interrupted run continue: nothing is simulated again
    lines = (tmp_path / "cases.jsonl").read_text().splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["engine_sha256"]
    code, out2, err2 = run(capsys, "validate", "--speeds", "3000", "--ramps", "30", "--no-extras",
                           "--extend-max", "0", "--workers", "1", "--json", "--out", str(tmp_path),
                           "--resume")
    assert code in (0, None), err2
    assert "resuming: 1 finished case" in err2
    assert json.loads(out2)["rows"] == d["rows"]
    # another feed-forward is another study: the logged case is not reused
    code, out3, err3 = run(capsys, "validate", "--speeds", "3000", "--ramps", "30", "--no-extras",
                           "--extend-max", "0", "--workers", "1", "--json", "--out", str(tmp_path),
                           "--resume", "--feedforward", "exact")
    assert code in (0, None), err3
    (case,) = json.loads(out3)["cases"]
    assert case["extra"]["feedforward"] == "exact"


def test_resume_needs_an_output_directory(capsys):
    code, _, err = run(capsys, "validate", "--speeds", "3000", "--resume")
    assert code == 2 and "--resume needs --out" in err
