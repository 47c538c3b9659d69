"""Fixtures of the results tests: small eta_v maps with known values and gaps."""

from __future__ import annotations

import types

import numpy as np
import pytest


def make_map(speeds_rpm, p_im_pa, cam_points, eta_fn, gaps=(), method="observer"):
    """An eta_v map with the attributes of sweeps.maps.EtaVMap (docs/architecture.md).

    ``eta_fn(cam_index, speed_rpm, p_im_pa) -> eta_v``; ``gaps``: (cam, speed index,
    p index or slice) cells set to NaN (no data).
    """
    speeds_rpm = np.asarray(speeds_rpm, float)
    p_im_pa = np.asarray(p_im_pa, float)
    n_cam = len(cam_points)
    eta = np.array([[[eta_fn(c, n, p) for p in p_im_pa] for n in speeds_rpm] for c in range(n_cam)])
    for c, s, j in gaps:
        eta[c, s, j] = np.nan
    coverage = np.where(np.isnan(eta), 0.0, 40.0)
    provenance = np.empty(eta.shape, dtype=object)
    for c in range(n_cam):
        for s in range(speeds_rpm.size):
            provenance[c, s, :] = f"c{c}-{int(speeds_rpm[s])}"
    provenance[np.isnan(eta)] = ""
    try:
        from sweeps.maps import EtaVMap  # the real class once it has landed
    except ImportError:
        EtaVMap = None
    fields = dict(speeds_rpm=speeds_rpm, p_im_pa=p_im_pa, cam_points=list(cam_points), eta_v=eta,
                  coverage=coverage, provenance=provenance, method=method)
    if EtaVMap is not None:
        try:
            return EtaVMap(**fields)
        except TypeError:
            pass
    return types.SimpleNamespace(**fields)


def smooth_eta(c, n, p):
    """A plausible, non-linear eta_v surface (values 0.6 .. 1.0)."""
    return 0.78 + 0.04 * c + 0.08 * np.sin(n / 2500.0) + 0.06 * np.tanh((p - 1.0e5) / 6e4) \
        + 1e-7 * n * p / 1e3 / 1e3


SPEEDS = [1000.0, 2000.0, 3000.0, 4000.0]
P_GRID = np.arange(30e3, 200e3 + 1, 10e3)
CAMS = [(20.0, 10.0), (-10.5, 5.0)]


@pytest.fixture
def full_map():
    return make_map(SPEEDS, P_GRID, CAMS, smooth_eta)


@pytest.fixture
def gappy_map():
    """Cam 0: 1000 rpm cannot reach the top 4 pressures; cam 1: the 3000 rpm sweep failed."""
    return make_map(SPEEDS, P_GRID, CAMS, smooth_eta,
                    gaps=[(0, 0, slice(-4, None)), (1, 2, slice(None))])


def synthetic_sweep(sweep_id="s001", speed_rpm=3000.0, hysteresis=0.02, seed=0):
    """A recording DataFrame and a SweepResult shaped like analyze_sweep's output.

    Built from closed-form curves (no simulation): the up-ramp reads ``hysteresis``
    low, the down-ramp as much high, the MAF-based loop three times wider.
    """
    import pandas as pd

    from sweeps.analysis import InnovationStats, ReferenceCurve, SweepQuality, SweepResult

    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 80.0, 0.05)
    bp = [0.0, 10.0, 0.0, 40.0, 40.0, 0.0, 70.0, 80.0]
    p_lo, p_hi = 40e3, 180e3
    target = np.interp(t, [0, 10, 40, 40.0001, 70, 80], [p_lo, p_lo, p_hi, p_hi, p_lo, p_lo])
    p_im = target + rng.normal(0, 500, t.size)
    rec = pd.DataFrame({
        "time_s": t, "p_im_pa": p_im, "p_im_target_pa": target,
        "p_boost_target_pa": np.maximum(target + 20e3, 101e3), "p2_pa": np.maximum(target + 20e3, 101e3) + 800,
        "p_amb_pa": np.full(t.size, 101e3), "throttle_deg": np.clip((target - 30e3) / 1e3, 0, 90),
        "wastegate": np.clip(1 - (target - 101e3) / 80e3, 0, 1), "speed_rpm": speed_rpm + rng.normal(0, 3, t.size),
        "speed_demand_rpm": np.full(t.size, speed_rpm)})
    rec.attrs["metadata"] = {"sweep_id": sweep_id, "sweep": {"speed_rpm": speed_rpm, "ivo_deg": 20.0,
                                                             "evc_deg": 10.0, "breakpoints_s": bp}}
    grid = np.arange(p_lo, p_hi + 1, 2e3)
    ss = 0.8 + 0.08 * np.tanh((grid - 1e5) / 6e4)
    curves = {
        "observer": {"up": ss * (1 - hysteresis), "down": ss * (1 + hysteresis), "dra": ss * (1 + 0.001)},
        "maf": {"up": ss * (1 - 3 * hysteresis), "down": ss * (1 + 3 * hysteresis), "dra": ss * 1.004},
        "actual": {"up": ss, "down": ss, "dra": ss},
    }
    ramp = np.where(t <= 40.0, 1.0, -1.0)
    ss_t = 0.8 + 0.08 * np.tanh((p_im - 1e5) / 6e4)
    traces = pd.DataFrame({"time_s": t, "p_im_pa": p_im, "ramp": ramp,
                           "eta_v_observer": ss_t * (1 - ramp * hysteresis),
                           "eta_v_maf": ss_t * (1 - 3 * ramp * hysteresis), "eta_v_actual": ss_t})
    quality = SweepQuality(hysteresis_rms_pct=200 * hysteresis, hysteresis_max_pct=210 * hysteresis,
                           hysteresis_uie_rms_pct=250 * hysteresis, hysteresis_maf_rms_pct=600 * hysteresis,
                           dra_coverage_fraction=0.97,
                           innovations={f: InnovationStats(0.05, 1.1, 0.2, 300.0)
                                        for f in ("intake_pipe", "boost_volume", "manifold")},
                           n_samples=t.size, duration_s=80.0, t_split_s=40.0, p_im_min_pa=p_lo,
                           p_im_max_pa=p_hi)
    errors = {m: {r: {"rmse_pct": 100 * float(np.sqrt(np.mean((c / ss - 1) ** 2))),
                      "mae_pct": 100 * float(np.max(np.abs(c / ss - 1)))} for r, c in by.items()}
              for m, by in curves.items()}
    res = SweepResult(sweep_id=sweep_id, speed_rpm=speed_rpm, ivo_deg=20.0, evc_deg=10.0, p_im_pa=grid,
                      curves=curves, coverage={"up": np.full(grid.size, 20.0), "down": np.full(grid.size, 20.0),
                                               "dra": np.full(grid.size, 20.0)},
                      quality=quality, errors=errors,
                      reference=ReferenceCurve(grid[::5], ss[::5], "steady state (simulator)"),
                      metadata=rec.attrs["metadata"], traces=traces)
    return rec, res


def is_png(path) -> bool:
    from pathlib import Path

    data = Path(path).read_bytes()
    return data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def _definition(speed_rpm, t_ramp_s=30.0, ivo=20.0, evc=10.0):
    return {"speed_rpm": speed_rpm, "ivo_deg": ivo, "evc_deg": evc, "p_min_pa": 40e3, "p_max_pa": 180e3,
            "t_low_s": 10.0, "t_high_s": 0.0, "t_ramp_s": t_ramp_s, "smoothing": 0.2, "dp_th_pa": 20e3}


def build_state_dir(root, with_recordings=True):
    """A small finished campaign, written through the journal's own write API.

    Sweeps at 20/10 degCA: s1000 good (its first attempt discarded by a suspender),
    s2000 bad quality and re-run by the quality gate as s2000r (good), s3000 failed on
    a limit trip, s4000 good without a recording file (figures from the result only).
    """
    import json
    from pathlib import Path

    from cellctl.journal import Journal

    root = Path(root)
    plan = [("s1000", 1000.0), ("s2000", 2000.0), ("s3000", 3000.0), ("s4000", 4000.0)]
    j = Journal.open(root)
    j.init_campaign(name="night shift", cell_id="cell-t", campaign_path="campaign.toml",
                    campaign_sha256="0" * 64, campaign_toml="name = 'night shift'\n",
                    engine_name="gtdi_1l0", engine_sha256="1" * 64, software_version="0.1.0",
                    sweeps=[{"sweep_id": sid, "seq": i, "definition": _definition(n), "est_duration_s": 80.0}
                            for i, (sid, n) in enumerate(plan)])
    j.set_campaign_state("running")

    def rec_path(sid):
        return lambda n: root / "recordings" / f"{sid}.a{n}.mf4"

    def record_and_analyse(sid, speed, hysteresis, quality_ok, reason, write_rec=True, seed=0):
        from cellctl.recorder import write_recording

        n, rec = j.start_attempt(sid, rec_path(sid))
        df, res = synthetic_sweep(sid, speed, hysteresis, seed)
        if write_rec:
            write_recording(df, rec)
        j.finish_recorded(sid, n, rec)
        out = root / "results" / f"{sid}.json"
        out.parent.mkdir(exist_ok=True)
        # the daemon's documented result file: the bridge message around SweepResult.to_dict()
        out.write_text(json.dumps({"sweep_id": sid, "attempt": n, "worker": "w1", "recording_path": str(rec),
                                   "summary": {}, "quality_ok": quality_ok, "quality_reason": reason,
                                   "result": res.to_dict()}))
        j.store_result(sid, n, {"hysteresis_rms_pct": res.quality.hysteresis_rms_pct}, str(out), "w1",
                       quality_ok, reason)

    n, _ = j.start_attempt("s1000", rec_path("s1000"))
    j.add_event("suspender", "paused: p_im_pa stale for 0.5 s", "s1000", {"state": "tripped"})
    j.discard_attempt("s1000", n, "suspender tripped mid-ramp")
    j.add_event("suspender", "resumed: p_im_pa fresh again for 5 s", "s1000", {"state": "cleared"})
    record_and_analyse("s1000", 1000.0, 0.002, True, None, with_recordings)
    record_and_analyse("s2000", 2000.0, 0.05, False, "observer hysteresis 10.0 % > 3 %", with_recordings)
    j.add_rerun("s2000", "s2000r", _definition(2000.0, t_ramp_s=60.0), 140.0, "hysteresis too large")
    record_and_analyse("s2000r", 2000.0, 0.003, True, None, with_recordings, seed=1)
    n, _ = j.start_attempt("s3000", rec_path("s3000"))
    j.add_event("limit_trip", "p2_pa 262 kPa above limit 250 kPa", "s3000", {"channel": "p2_pa"})
    j.fail_sweep("s3000", n, "limit trip: p2_pa 262 kPa above 250 kPa")
    record_and_analyse("s4000", 4000.0, 0.004, True, None, write_rec=False)
    j.set_campaign_state("done")
    j.close()
    return root


@pytest.fixture(scope="session")
def state_dir(tmp_path_factory):
    """Shared by the results tests, read-only: figures drawn once are reused from the cache."""
    return build_state_dir(tmp_path_factory.mktemp("state"))
