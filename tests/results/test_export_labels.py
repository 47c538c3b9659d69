"""DCM/CDFX as a calibrator uses them (issue 13, item 9): A2L labels by template, checked;
one speed as a curve; SW-FEATURE-REF; measured / interpolated / filled cells marked; the
README's ``cellctl export DIR --format dcm`` writes a file by default.
"""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from cellctl.errors import UserError
from cellctl.export import Labels, export_grid, resample_map
from tests.results.conftest import CAMS, P_GRID, make_map, smooth_eta
from tests.results.test_results_cli import run_in_process


def _cdfx(path):
    return ET.parse(path).getroot()


def test_name_template_gives_the_a2l_labels(full_map, tmp_path):
    grid = resample_map(full_map)
    labels = Labels(map_template="KF_ETAV_CAM{n}", function="EtaV_Map")
    dcm = export_grid(grid, "dcm", tmp_path / "m.dcm", labels=labels).read_text()
    assert "KENNFELD KF_ETAV_CAM1 " in dcm and "KENNFELD KF_ETAV_CAM2 " in dcm
    assert "FUNKTION EtaV_Map" in dcm
    root = _cdfx(export_grid(grid, "cdfx", tmp_path / "m.cdfx", labels=labels))
    insts = root.findall(".//SW-INSTANCE")
    assert [i.findtext("SHORT-NAME") for i in insts] == ["KF_ETAV_CAM1", "KF_ETAV_CAM2"]
    assert all(i.findtext("SW-FEATURE-REF") == "EtaV_Map" for i in insts)


@pytest.mark.parametrize("template, problem", [
    ("1ETAV_{n}", "not a valid A2L/DCM label"), ("ETAV-{ivo}", "not a valid A2L/DCM label"),
    ("ETAV_MAP", "twice"), ("ETAV_{cam}", "unknown field"),
])
def test_bad_templates_are_refused_in_one_line(full_map, tmp_path, template, problem):
    with pytest.raises(UserError, match=problem):
        export_grid(resample_map(full_map), "dcm", tmp_path / "m.dcm", labels=Labels(map_template=template))
    assert not (tmp_path / "m.dcm").exists()


def test_a_single_speed_is_a_curve(full_map, tmp_path):
    grid = resample_map(full_map, speeds_rpm=[3000.0])
    dcm = export_grid(grid, "dcm", tmp_path / "m.dcm").read_text()
    assert "KENNLINIE ETAV_IVO20_EVC10 18" in dcm and "KENNFELD" not in dcm
    root = _cdfx(export_grid(grid, "cdfx", tmp_path / "m.cdfx"))
    inst = root.find(".//SW-INSTANCE")
    assert inst.findtext("CATEGORY") == "CURVE"
    values = [float(v.text) for v in inst.find("SW-VALUE-CONT/SW-VALUES-PHYS")]
    np.testing.assert_allclose(values, grid.eta_v[0, 0, :])
    assert len(inst.findall("SW-AXIS-CONTS/SW-AXIS-CONT")) == 1


def test_shared_axes_by_label(full_map, tmp_path):
    grid = resample_map(full_map)
    labels = Labels(speed_axis="EtaV_nEng_Ax", p_axis="EtaV_pIm_Ax")
    dcm = export_grid(grid, "dcm", tmp_path / "m.dcm", labels=labels).read_text()
    assert "STUETZSTELLENVERTEILUNG EtaV_nEng_Ax 4" in dcm and "STUETZSTELLENVERTEILUNG EtaV_pIm_Ax 18" in dcm
    assert "GRUPPENKENNFELD ETAV_IVO20_EVC10 4 18" in dcm and "*SSTX EtaV_nEng_Ax" in dcm
    root = _cdfx(export_grid(grid, "cdfx", tmp_path / "m.cdfx", labels=labels))
    cats = [i.findtext("CATEGORY") for i in root.findall(".//SW-INSTANCE")]
    assert cats == ["COM_AXIS", "COM_AXIS", "MAP", "MAP"]
    refs = [a.findtext("SW-INSTANCE-REF") for a in root.findall(".//SW-AXIS-CONT")]
    assert refs == ["EtaV_nEng_Ax", "EtaV_pIm_Ax"] * 2


def test_interpolated_and_filled_cells_are_marked_in_both(tmp_path):
    eta_map = make_map([1000.0, 2000.0], P_GRID, CAMS[:1], smooth_eta, gaps=[(0, 0, slice(-4, None))])
    grid = resample_map(eta_map, p_im_pa=[35e3, 40e3, 200e3], fill="nearest-p")  # I, M, F at 1000 rpm
    dcm = export_grid(grid, "dcm", tmp_path / "m.dcm").read_text()
    assert "* 35: I I" in dcm and "* 40: M M" in dcm and "* 200: F M" in dcm
    remark = " | ".join(p.text for p in _cdfx(export_grid(grid, "cdfx", tmp_path / "m.cdfx")).iter("P"))
    assert "35: I I" in remark and "200: F M" in remark and "interpolated (2 cells)" in remark


def test_readme_export_command_writes_a_dcm_by_default(state_dir, tmp_path, capsys):
    # the README: `cellctl export DIR --format dcm`; gaps within measured curves are
    # filled and marked by default (the failed 3000 rpm sweep is left out: no data to hold)
    out = tmp_path / "m.dcm"
    res = run_in_process(capsys, "export", state_dir, "--format", "dcm", "--speeds", "1000,2000,4000",
                         "--out", out)
    assert res.returncode == 0, res.stderr
    assert out.is_file() and "KENNFELD" in out.read_text()
    res = run_in_process(capsys, "export", state_dir, "--format", "dcm", "--speeds", "1000,2000,4000",
                         "--p-im", "30:230:10", "--fill", "none", "--out", tmp_path / "strict.dcm")
    assert res.returncode == 2 and "cannot hold empty cells" in res.stderr
