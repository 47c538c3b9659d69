"""The report as a calibration engineer reads it (issue 13, item 8): the map's numbers beside
its heat map, a sweeps table that fits a 1400 px window with units on every column,
figures that say what their shading is, show the tracking error on its own axis, a
readable speed panel, a resolution that zooms; and figures drawn as results arrive.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from cellctl.report import build_report
from cellctl.report import figures as F
from tests.results.conftest import build_state_dir, synthetic_sweep


class _Tables(HTMLParser):
    """Header texts of #sweeps, and the class + text of every cell of table.mapnum."""

    def __init__(self):
        super().__init__()
        self.sweep_heads, self.map_cells, self._in = [], [], None
        self._table, self._text = None, ""

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self._table = "sweeps" if a.get("id") == "sweeps" else ("map" if "mapnum" in (a.get("class") or "") else None)
        elif tag in ("th", "td"):
            self._in, self._text, self._cls = tag, "", a.get("class") or ""

    def handle_data(self, data):
        if self._in:
            self._text += data

    def handle_endtag(self, tag):
        if tag in ("th", "td") and self._in:
            if self._table == "sweeps" and tag == "th":
                self.sweep_heads.append(self._text.strip())
            elif self._table == "map" and tag == "td":
                self.map_cells.append((self._cls, self._text.strip()))
            self._in = None
        elif tag == "table":
            self._table = None


@pytest.fixture(scope="module")
def report_html(tmp_path_factory):
    sd = build_state_dir(tmp_path_factory.mktemp("s"))
    path = build_report(sd)
    parser = _Tables()
    parser.feed(path.read_text())
    return path, parser


def test_every_sweeps_column_has_a_unit_and_cams_say_btdc_atdc(report_html):
    from cellctl.report.html import UNITLESS_COLUMNS

    heads = report_html[1].sweep_heads
    assert "IVO [deg BTDC]" in heads and "EVC [deg ATDC]" in heads
    for h in heads:
        assert h in UNITLESS_COLUMNS or re.search(r"\[[^\]]+\]", h), h


def test_the_map_numbers_are_beside_the_heat_map_with_every_cell_marked(report_html):
    path, parser = report_html
    text = path.read_text()
    assert "class='maprow'" in text and text.index("class='maprow'") < text.index("table class='mapnum'")
    classes = {c for c, _ in parser.map_cells}
    assert {"c-measured", "c-empty"} <= classes  # the fixture's 3000 rpm sweep failed
    for cls, value in parser.map_cells:
        if cls == "c-empty":
            assert value == "-"
        else:
            assert 0.3 < float(value) < 1.3


def _chromium():
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(_chromium() is None, reason="no chromium to lay the page out")
def test_the_sweeps_table_fits_a_1400_px_window(report_html, tmp_path):
    path = report_html[0]
    probe = path.read_text().replace("</body>", """<script>
var t = document.getElementById('sweeps');
document.body.setAttribute('data-right', Math.ceil(t.getBoundingClientRect().right));
document.body.setAttribute('data-scroll', document.documentElement.scrollWidth);
</script></body>""")
    page = path.with_name("probe.html")
    page.write_text(probe)
    res = subprocess.run([_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--window-size=1400,900",
                          "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120)
    m = re.search(r'data-right="(\d+)"[^>]*data-scroll="(\d+)"', res.stdout)
    assert m, res.stderr[-500:]
    right, scroll = int(m.group(1)), int(m.group(2))
    assert right <= 1400 and scroll <= 1400, (right, scroll)


@pytest.fixture
def captured(monkeypatch):
    """The matplotlib figures instead of PNGs (``_save`` returns the figure)."""
    figs = []

    def keep(fig, path):
        figs.append(fig)
        return path
    monkeypatch.setattr(F, "_save", keep)
    return figs


def _recording():
    df, res = synthetic_sweep("s1", 3000.0, 0.01)
    return df, res


def test_tracking_figure_has_the_error_panel_and_labelled_shading(captured):
    df, res = _recording()
    F.fig_tracking(df, Path("x.png"), res)
    fig = captured[-1]
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels == ["manifold pressure p_im [kPa]", "tracking error [kPa]", "boost pressure p2 [kPa]"]
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    if (df.attrs.get("metadata") or {}).get("sweep", {}).get("breakpoints_s"):
        assert "up-ramp" in legend and "down-ramp" in legend
    err = [ln for ln in fig.axes[1].get_lines() if "mean" in ln.get_label()]
    assert err and np.nanmax(np.abs(err[0].get_ydata())) < 50.0  # kPa, not Pa


def test_speed_panel_is_scaled_to_the_demand_not_the_noise(captured):
    df, res = _recording()
    rng = np.random.default_rng(0)
    df = df.copy()
    df["speed_demand_rpm"] = 3000.0
    df["speed_rpm"] = 3000.0 + rng.normal(0.0, 1.0, len(df))
    F.fig_actuators(df, Path("x.png"), res)
    ax = captured[-1].axes[2]
    lo, hi = ax.get_ylim()
    assert lo < 3000.0 < hi and hi - lo <= 40.0  # a few rpm of noise is not the whole panel
    assert any("mean" in ln.get_label() for ln in ax.get_lines())


def test_figures_have_a_resolution_that_zooms(tmp_path):
    from PIL import Image

    df, res = _recording()
    path = F.fig_tracking(df, tmp_path / "t.png", res)
    assert Image.open(path).size[0] >= 1200  # 8 in at >= 150 dpi


def test_figures_are_drawn_as_results_arrive(tmp_path):
    from cellctl.report.figure_cache import BackgroundFigures

    sd = build_state_dir(tmp_path / "s")
    drawer = BackgroundFigures(sd)
    drawer.submit("s1000")
    assert drawer.finish(timeout_s=300) == 1
    png = sd / "report" / "figures" / "s1000_tracking.png"
    assert png.is_file()
    stamp = png.stat().st_mtime_ns
    build_report(sd)  # the report reuses what was drawn ahead
    assert png.stat().st_mtime_ns == stamp
