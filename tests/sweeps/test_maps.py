"""eta_v map assembly: axes, provenance, coverage, the replacement rule, JSON round trip."""

import json

import numpy as np
import pytest

from sweeps.dra import p_im_grid
from sweeps.maps import EtaVMap, MapCurve, assemble_map, curve_from_result

GRID = p_im_grid(30e3, 200e3, 10e3)


def eta(speed, ivo, p):
    return 0.7 + 1e-5 * speed + 1e-3 * ivo + 0.1 * p / 2e5


def curve(sid, speed, ivo=10.0, evc=5.0, grid=GRID, offset=0.0, method="observer", **kw):
    return MapCurve(sweep_id=sid, speed_rpm=speed, ivo_deg=ivo, evc_deg=evc, method=method,
                    p_im_pa=grid, eta_v=eta(speed, ivo, grid) + offset,
                    coverage=np.full(grid.size, 40.0), **kw)


def test_axes_values_and_provenance():
    short = GRID[:10]  # 1000 rpm cannot reach high boost
    m = assemble_map([curve("b", 3000), curve("a", 1000, grid=short), curve("c", 2000, ivo=30.0)])
    assert m.speeds_rpm.tolist() == [1000, 2000, 3000]
    assert m.cam_points == [(10.0, 5.0), (30.0, 5.0)]
    assert m.eta_v.shape == (2, 3, GRID.size)
    assert np.allclose(m.eta_v[0, 2], eta(3000, 10, GRID))
    assert np.allclose(m.eta_v[1, 1], eta(2000, 30, GRID))
    # cells without data stay NaN, coverage 0, provenance "", flagged missing
    assert np.all(np.isnan(m.eta_v[0, 0, 10:])) and np.all(m.coverage[0, 0, 10:] == 0)
    assert np.all(m.provenance[0, 0, 10:] == "") and np.all(m.provenance[0, 0, :10] == "a")
    assert m.missing[0, 1].all() and m.missing[1, 0].all() and not m.missing[0, 2].any()
    assert np.all(m.cell_method[0, 2] == "observer") and np.all(m.cell_method[0, 0, 10:] == "")
    assert m.method == "observer" and m.ignored == []


def test_rerun_of_same_sweep_id_counts_once_latest_wins():
    first = curve("s1", 2000)
    again = curve("s1", 2000, offset=0.01)  # same sweep, re-analysed
    m = assemble_map([first, again, curve("s1", 2000, offset=0.01)])
    assert np.allclose(m.eta_v[0, 0], eta(2000, 10, GRID) + 0.01)
    assert m.coverage[0, 0, 0] == 40.0  # not 80: counted once
    assert m.ignored == []


def test_other_sweep_replaces_only_when_superseding():
    a, b = curve("a", 2000), curve("b", 2000, offset=0.02)
    m = assemble_map([a, b])
    assert np.allclose(m.eta_v[0, 0], eta(2000, 10, GRID))  # a stays
    assert m.ignored[0]["sweep_id"] == "b" and "supersedes='a'" in m.ignored[0]["reason"]
    c = curve("c", 2000, offset=0.03, supersedes="a")
    m2 = assemble_map([a, b, c])
    assert np.allclose(m2.eta_v[0, 0], eta(2000, 10, GRID) + 0.03)
    assert set(m2.provenance[0, 0]) == {"c"}
    assert {d["sweep_id"] for d in m2.ignored} == {"a", "b"}
    # superseding someone who does not hold the cell does nothing
    m3 = assemble_map([a, curve("d", 2000, supersedes="zzz")])
    assert set(m3.provenance[0, 0]) == {"a"}


def test_same_id_at_two_points_is_an_error():
    with pytest.raises(ValueError, match="two operating points"):
        assemble_map([curve("x", 2000), curve("x", 3000)])


def test_methods_are_not_mixed():
    with pytest.raises(ValueError, match="several methods"):
        assemble_map([curve("a", 2000), curve("a", 2000, method="maf")])
    m = assemble_map([curve("a", 2000), curve("a", 2000, method="maf", offset=0.05)], method="maf")
    assert m.method == "maf" and np.allclose(m.eta_v[0, 0], eta(2000, 10, GRID) + 0.05)


def test_off_grid_curve_interpolated_without_bridging_gaps():
    fine = np.arange(30e3, 200e3 + 1, 2.5e3) + 1.25e3  # points between the map's points
    e = eta(2000, 10, fine)
    e[(fine > 100e3) & (fine < 130e3)] = np.nan
    c = MapCurve("f", 2000, 10, 5, "observer", fine, e)
    m = assemble_map([c], p_grid_pa=GRID)
    row = m.eta_v[0, 0]
    ok = np.isfinite(row)
    assert np.allclose(row[ok], eta(2000, 10, GRID[ok]), atol=1e-12)  # linear eta: exact
    assert np.all(~ok[(GRID > 100e3) & (GRID < 130e3)])  # the gap stays a gap
    assert not ok[0]  # 30 kPa is below the curve's first point: not extrapolated
    assert m.coverage[0, 0][ok].min() == 1.0


def test_frame_and_json_round_trip():
    m = assemble_map([curve("a", 1000, grid=GRID[:5]), curve("b", 2000)])
    df = m.to_frame()
    assert len(df) == m.eta_v.size
    assert list(df.columns[:8]) == ["ivo_deg", "evc_deg", "speed_rpm", "p_im_pa", "eta_v",
                                    "coverage", "sweep_id", "method"]
    assert df["has_data"].sum() == 5 + GRID.size
    row = df[(df.speed_rpm == 2000) & (df.p_im_pa == 100e3)].iloc[0]
    assert row.eta_v == pytest.approx(eta(2000, 10, 100e3)) and row.sweep_id == "b"
    text = json.dumps(m.to_dict())  # strict JSON: no NaN tokens
    assert "NaN" not in text
    back = EtaVMap.from_dict(json.loads(text))
    assert np.array_equal(back.eta_v, m.eta_v, equal_nan=True)
    assert np.array_equal(back.provenance, m.provenance)
    assert back.cam_points == m.cam_points and back.method == m.method


def test_constructor_validates_shapes():
    with pytest.raises(ValueError, match="shape"):
        EtaVMap(speeds_rpm=[1000.0], p_im_pa=GRID, cam_points=[(0, 0)], eta_v=np.zeros((1, 2, 3)),
                coverage=np.zeros((1, 2, 3)), provenance="")


def test_curve_from_result_duck_typed():
    class R:
        sweep_id, speed_rpm, ivo_deg, evc_deg = "s7", 3000.0, 0.0, 0.0
        p_im_pa = GRID
        curves = {"observer": {"dra": eta(3000, 0, GRID)}}
        coverage = {"dra": np.full(GRID.size, 12.0)}

    c = curve_from_result(R())
    assert c.sweep_id == "s7" and c.coverage[0] == 12.0
    m = assemble_map([c])
    assert m.provenance[0, 0, 3] == "s7"


def test_measured_operating_points_share_axes():
    # measured means scatter around the nominal point; the map must not split the axes
    m = assemble_map([curve("a", 3000.0, ivo=10.0), curve("b", 2999.2, ivo=30.1),
                      curve("c", 2000.4, ivo=10.2), curve("d", 3000.9, ivo=10.1, supersedes="a")])
    assert m.speeds_rpm.tolist() == [2000.4, 3000.0]
    assert m.cam_points == [(10.0, 5.0), (30.1, 5.0)]
    assert set(m.provenance[0, 1]) == {"d"}  # same point as "a", explicitly superseding it
    m2 = assemble_map([curve("a", 3000.0), curve("b", 3010.0)], speed_tol_rpm=5.0)
    assert m2.speeds_rpm.tolist() == [3000.0, 3010.0]


def test_curve_from_result_prefers_nominal_operating_point():
    class R:
        sweep_id, speed_rpm, ivo_deg, evc_deg = "s8", 2999.7, 19.96, 10.02
        p_im_pa = GRID
        curves = {"observer": {"dra": eta(3000, 20, GRID)}}
        coverage = {"dra": np.full(GRID.size, 12.0)}
        metadata = {"sweep": {"speed_rpm": 3000.0, "ivo_deg": 20.0, "evc_deg": None}}

    c = curve_from_result(R())
    assert (c.speed_rpm, c.ivo_deg, c.evc_deg) == (3000.0, 20.0, 10.02)


def test_redelivery_is_idempotent():
    a, b = curve("a", 2000), curve("b", 3000, ivo=20.0)
    once = assemble_map([a, b]).to_dict()
    twice = assemble_map([a, b, a, b, a]).to_dict()
    assert once == twice
