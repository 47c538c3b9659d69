"""CSV, DCM and CDFX exports: same numbers everywhere, gaps flagged, never silently filled."""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest

from cellctl.export import EmptyCellsError, export_grid, map_name, parse_axis, resample_map
from tests.results.conftest import CAMS, P_GRID, SPEEDS, make_map


def read_dcm_maps(path):
    from dcmReader.dcm_reader import DcmReader

    logging.getLogger().setLevel(logging.WARNING)  # dcmReader configures DEBUG on import
    reader = DcmReader()
    reader.read(str(path))
    return {m.name: m for m in reader.get_characteristic_maps()}


def read_cdfx_maps(path):
    """name -> (speeds, pressures, values[speed, p], unit_x, unit_y, remarks) via xml.etree."""
    root = ET.parse(path).getroot()
    out = {}
    for inst in root.iter("SW-INSTANCE"):
        assert inst.findtext("CATEGORY") == "MAP"
        axes = inst.findall("SW-AXIS-CONTS/SW-AXIS-CONT")
        xs = [float(v.text) for v in axes[0].findall("SW-VALUES-PHYS/V")]
        ys = [float(v.text) for v in axes[1].findall("SW-VALUES-PHYS/V")]
        vgs = inst.findall("SW-VALUE-CONT/SW-VALUES-PHYS/VG")
        vals = np.array([[float(v.text) for v in vg.findall("V")] for vg in vgs])
        labels = [float(vg.findtext("LABEL")) for vg in vgs]
        assert labels == xs
        size = [int(v.text) for v in inst.findall("SW-VALUE-CONT/SW-ARRAYSIZE/V")]
        assert size == [len(xs), len(ys)]
        remarks = [p.text for p in inst.iter("P")]
        out[inst.findtext("SHORT-NAME")] = (xs, ys, vals, axes[0].findtext("UNIT-DISPLAY-NAME"),
                                            axes[1].findtext("UNIT-DISPLAY-NAME"), remarks)
    return out


def read_csv(path):
    return pd.read_csv(path, comment="#")


def test_dcm_and_cdfx_hold_the_csv_values_for_every_cell(full_map, tmp_path):
    grid = resample_map(full_map, speeds_rpm=[1000, 1500, 2500, 4000],
                        p_im_pa=np.arange(30e3, 200e3 + 1, 20e3))
    csv = read_csv(export_grid(grid, "csv", tmp_path / "m.csv"))
    dcm = read_dcm_maps(export_grid(grid, "dcm", tmp_path / "m.dcm"))
    cdfx = read_cdfx_maps(export_grid(grid, "cdfx", tmp_path / "m.cdfx"))
    assert len(csv) == len(CAMS) * 4 * 9
    assert set(dcm) == set(cdfx) == {"ETAV_IVO20_EVC10", "ETAV_IVOm10p5_EVC5"}
    for (ivo, evc), rows in csv.groupby(["ivo_deg", "evc_deg"], sort=False):
        name = map_name("ETAV", ivo, evc)
        m = dcm[name]
        assert (m.unit_x, m.unit_y, m.unit_values) == ("rpm", "kPa", "-")
        xs, ys, vals, ux, uy, _ = cdfx[name]
        assert (ux, uy) == ("rpm", "kPa")
        for r in rows.itertuples():
            p_kpa = r.p_im_pa / 1e3
            assert m.values[p_kpa][r.speed_rpm] == r.eta_v  # exact: one rounding, same text
            assert vals[xs.index(r.speed_rpm), ys.index(p_kpa)] == r.eta_v
    assert csv.flag.isin(["measured", "interpolated"]).all()
    assert (csv.flag == "interpolated").any() and (csv.flag == "measured").any()


def test_csv_flags_every_empty_cell_and_leaves_it_blank(gappy_map, tmp_path):
    csv = read_csv(export_grid(resample_map(gappy_map), "csv", tmp_path / "m.csv"))
    empty = csv[csv.flag == "empty"]
    assert len(empty) == 4 + len(P_GRID)
    assert empty.eta_v.isna().all() and (empty.coverage == 0).all() and empty.sweep_id.isna().all()
    assert csv[csv.flag != "empty"].eta_v.notna().all()
    failed = empty[(empty.ivo_deg == -10.5)]
    assert set(failed.speed_rpm) == {3000.0}


@pytest.mark.parametrize("fmt", ["dcm", "cdfx"])
def test_dcm_and_cdfx_refuse_gaps_naming_the_cells(gappy_map, tmp_path, fmt):
    out = tmp_path / f"m.{fmt}"
    with pytest.raises(EmptyCellsError) as exc:
        export_grid(resample_map(gappy_map), fmt, out)
    msg = str(exc.value)
    assert "\n" not in msg
    assert "IVO 20/EVC 10 @ 1000 rpm: 170-200 kPa (4 cells)" in msg
    assert "IVO -10.5/EVC 5 @ 3000 rpm: 30-200 kPa" in msg
    assert not out.exists() and not list(tmp_path.iterdir())


def test_fill_holds_nearest_pressure_within_a_curve_and_names_it(gappy_map, tmp_path):
    # The failed 3000 rpm curve of cam 1 cannot be filled ...
    with pytest.raises(EmptyCellsError, match="whole speed curve"):
        export_grid(resample_map(gappy_map, fill="nearest-p"), "dcm", tmp_path / "x.dcm")
    # ... leaving that speed out, the unreachable corner of cam 0 is filled and named.
    grid = resample_map(gappy_map, speeds_rpm=[1000, 2000, 4000], fill="nearest-p")
    csv = read_csv(export_grid(grid, "csv", tmp_path / "m.csv"))
    dcm = read_dcm_maps(export_grid(grid, "dcm", tmp_path / "m.dcm"))
    cdfx = read_cdfx_maps(export_grid(grid, "cdfx", tmp_path / "m.cdfx"))
    filled = csv[csv.flag == "filled"]
    assert set(filled.p_im_pa) == {170e3, 180e3, 190e3, 200e3} and set(filled.speed_rpm) == {1000.0}
    last = csv[(csv.ivo_deg == 20) & (csv.speed_rpm == 1000) & (csv.p_im_pa == 160e3)].eta_v.item()
    assert (filled.eta_v == last).all()
    m = dcm["ETAV_IVO20_EVC10"]
    assert "NOT MEASURED" in m.comment and "1000 rpm: 170-200 kPa (4 cells)" in m.comment
    assert m.values[200][1000] == last
    assert "NOT MEASURED" not in (dcm["ETAV_IVOm10p5_EVC5"].comment or "")
    assert any("NOT MEASURED" in p and "170-200 kPa" in p for p in cdfx["ETAV_IVO20_EVC10"][5])


def test_resampling_is_exact_for_a_bilinear_surface_and_never_extrapolates(tmp_path):
    m = make_map(SPEEDS, P_GRID, CAMS, lambda c, n, p: 0.5 + 1e-5 * n + 2e-6 * p / 1e3 + 1e-12 * n * p)
    speeds = np.array([500.0, 1250.0, 3999.0, 4500.0])
    ps = np.array([25e3, 33e3, 155e3, 210e3])
    g = resample_map(m, speeds_rpm=speeds, p_im_pa=ps)
    inside = np.outer((speeds >= 1000) & (speeds <= 4000), (ps >= 30e3) & (ps <= 200e3))
    expected = 0.5 + 1e-5 * speeds[:, None] + 2e-6 * ps[None, :] / 1e3 + 1e-12 * speeds[:, None] * ps[None, :]
    for c in range(2):
        np.testing.assert_allclose(g.eta_v[c][inside], expected[inside], atol=1e-6)
        assert np.isnan(g.eta_v[c][~inside]).all()
        assert (g.flag[c][~inside] == "empty").all()
    # an empty native cell poisons only the breakpoints that use it
    m.eta_v[0, 1, 5] = np.nan  # 2000 rpm, 80 kPa
    g = resample_map(m, speeds_rpm=[1500, 2000, 3000], p_im_pa=[75e3, 80e3, 85e3, 90e3])
    assert g.flag[0].tolist() == [["empty", "empty", "empty", "interpolated"],
                                  ["empty", "empty", "empty", "measured"],
                                  ["interpolated", "measured", "interpolated", "measured"]]
    assert g.sweep_id[0, 2, 0] == "c0-3000"
    assert g.sweep_id[0, 0, 3] == "c0-1000+c0-2000"


def test_pressure_unit_and_prefix_are_configurable(full_map, tmp_path):
    grid = resample_map(full_map, p_im_pa=[50e3, 100e3])
    dcm = read_dcm_maps(export_grid(grid, "dcm", tmp_path / "m.dcm", prefix="VE_MAP",
                                    pressure_unit="hPa"))
    m = dcm["VE_MAP_IVO20_EVC10"]
    assert m.unit_y == "hPa" and sorted(m.values) == [500, 1000]
    from cellctl.errors import UserError

    with pytest.raises(UserError, match="prefix"):
        export_grid(grid, "dcm", tmp_path / "n.dcm", prefix="1 bad")
    with pytest.raises(UserError, match="pressure unit"):
        export_grid(grid, "cdfx", tmp_path / "n.cdfx", pressure_unit="psi")


def test_parse_axis_lists_and_ranges():
    assert parse_axis("1000,3000,2000", "speeds").tolist() == [1000, 2000, 3000]
    assert parse_axis("30:60:10", "p", scale=1e3).tolist() == [30e3, 40e3, 50e3, 60e3]
    assert parse_axis(None, "p") is None
    for bad in ("a,b", "30:10:5", "1:2", "30:60:0"):
        with pytest.raises(ValueError, match="p-im"):
            parse_axis(bad, "--p-im")


def test_map_names_are_identifiers():
    assert map_name("ETAV", 20, 10) == "ETAV_IVO20_EVC10"
    assert map_name("ETAV", -10.5, 0.25) == "ETAV_IVOm10p5_EVC0p25"


def test_fill_holds_the_curves_own_last_measured_value_not_a_coarse_breakpoint(tmp_path):
    m = make_map([2000.0, 3000.0], P_GRID, CAMS[:1], lambda c, n, p: 0.7 + p / 1e6,
                 gaps=[(0, 0, slice(14, None))])  # 2000 rpm measured up to 160 kPa
    edge = m.eta_v[0, 0, 13]
    g = resample_map(m, p_im_pa=[150e3, 175e3, 220e3], fill="nearest-p")
    assert g.eta_v[0, 0].tolist() == [round(0.7 + 0.15, 6), round(edge, 6), round(edge, 6)]
    assert g.flag[0].tolist() == [["measured", "filled", "filled"], ["measured", "interpolated", "filled"]]
    assert g.eta_v[0, 1, 2] == round(0.7 + 0.2, 6)  # beyond the map's axis: the edge held, flagged
    # without --fill the same breakpoints are empty, nothing extrapolated
    g = resample_map(m, p_im_pa=[150e3, 175e3, 220e3])
    assert g.flag[0].tolist() == [["measured", "empty", "empty"], ["measured", "interpolated", "empty"]]
    # a speed between a filled and a measured curve is filled, never "interpolated"
    g = resample_map(m, speeds_rpm=[2500.0], p_im_pa=[190e3], fill="nearest-p")
    assert g.flag[0, 0, 0] == "filled"
    assert g.eta_v[0, 0, 0] == round(0.5 * (edge + 0.7 + 0.19), 6)


def test_odd_campaign_names_cannot_break_the_files(full_map, tmp_path):
    grid = resample_map(full_map, p_im_pa=[50e3, 100e3])
    header = {"campaign": "Prüfstand 3 & <night>\nsecond line"}
    dcm = read_dcm_maps(export_grid(grid, "dcm", tmp_path / "m.dcm", header=header))
    assert set(dcm) == {"ETAV_IVO20_EVC10", "ETAV_IVOm10p5_EVC5"}
    text = (tmp_path / "m.dcm").read_text(encoding="ascii")  # plain ASCII throughout
    assert "* campaign: Pr?fstand 3 & <night> second line" in text
    root = ET.parse(export_grid(grid, "cdfx", tmp_path / "m.cdfx", header=header)).getroot()
    assert root.findtext("SHORT-NAME") == "Pr_fstand_3____night__second_line"
    assert any("Prüfstand 3 & <night>" in (p.text or "") for p in root.iter("P"))
    csv = read_csv(export_grid(grid, "csv", tmp_path / "m.csv", header=header))
    assert len(csv) == 2 * 4 * 2
