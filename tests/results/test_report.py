"""The campaign HTML report over a state directory built through the journal's write API."""

from __future__ import annotations

import re
from html.parser import HTMLParser
from pathlib import Path

import pytest

from cellctl.errors import UserError
from cellctl.report import build_report
from cellctl.report.accounting import accounting
from cellctl.report.state import load_state
from tests.results.conftest import is_png


class _Collect(HTMLParser):
    def __init__(self):
        super().__init__()
        self.imgs, self.links, self.rows, self._row = [], [], [], None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a.get("src", ""))
        elif tag == "a":
            self.links.append(a.get("href", ""))
        elif tag == "tr":
            self._row = a.get("class", "")
        elif tag == "span" and self._row is not None and "badge" in (a.get("class") or ""):
            self.rows.append((self._row, a["class"]))


@pytest.fixture(scope="module")
def report(state_dir):
    path = build_report(state_dir)
    parser = _Collect()
    parser.feed(path.read_text())
    return path, path.read_text(), parser


def test_report_embeds_or_links_every_figure_and_each_exists(report):
    path, text, p = report
    figs = sorted((path.parent / "figures").glob("*.png"))
    sweep_figs = [f for f in figs if not f.name.startswith("map_")]
    # 3 sweeps with recordings x 4 figures + 1 without recording x 2; the failed one has none
    assert len(sweep_figs) == 3 * 4 + 2
    for f in sweep_figs:
        assert f"figures/{f.name}" in p.imgs and f"figures/{f.name}" in p.links
        assert is_png(f)
    embedded = [s for s in p.imgs if s.startswith("data:image/png;base64,")]
    assert len(embedded) == 2  # the heatmap and the curve family of the one cam point


def test_table_and_badges_tell_good_from_bad_at_a_glance(report):
    _, text, p = report
    assert "<table class='sortable' id='sweeps'>" in text and "<script>" in text
    verdicts = {m.group(1): m.group(2) for m in re.finditer(
        r"<a href='#sw-(\w+)'>\1</a></td>.*?badge b-(\w+)", text)}
    assert verdicts == {"s1000": "good", "s2000": "superseded", "s2000r": "good", "s3000": "failed",
                        "s4000": "good"}
    for row_class, badge_class in p.rows:
        if row_class.startswith("v-"):
            assert badge_class.endswith(row_class[2:])
    assert "limit trip: p2_pa 262 kPa above 250 kPa" in text
    assert "http" not in text.replace("http://", "").split("<body>")[0]  # no external assets


def test_failed_sweep_is_an_explicit_gap_in_the_report(report):
    _, text, _ = report
    assert "Gaps: 3000 rpm: sweep failed" in text


def test_limit_trips_and_suspender_events_are_listed(report):
    _, text, _ = report
    assert "1 limit trip(s), 2 suspender transition(s)" in text
    assert "paused: p_im_pa stale for 0.5 s" in text and "resumed: p_im_pa fresh again" in text


def test_accounting_counts_recorded_attempts_and_map_curves(state_dir):
    st = load_state(state_dir)
    acc = accounting(st)
    # recorded attempts: s1000, s2000, s2000r (60 s ramps), s4000; (9.3) = 2 t_low + t_high + 2 t_ramp
    assert acc["cell_time_s"] == pytest.approx(3 * (20 + 60) + (20 + 120))
    assert acc["n_curves"] == 3 and acc["ss_equivalent_s"] == pytest.approx(3 * 60 * 120.0)
    assert acc["attempts_not_kept"] == 2  # s1000 discarded, s3000 failed
    assert acc["saving_pct"] == pytest.approx((21600 - 380) / 21600 * 100)


def test_embed_makes_one_portable_file(state_dir):
    out = build_report(state_dir, out=state_dir / "report" / "one.html", embed=True)  # figures cached
    text = out.read_text()
    assert "src='figures/" not in text
    assert text.count("data:image/png;base64,") == 2 + 3 * 4 + 2


def test_not_a_state_directory_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="no such state directory"):
        build_report(tmp_path / "nope")
    with pytest.raises(UserError, match="not a cellctl state directory"):
        build_report(tmp_path)
    (tmp_path / "journal.sqlite").write_text("garbage, not sqlite")
    with pytest.raises(UserError, match="cannot read the journal"):
        build_report(tmp_path)


def test_report_of_a_campaign_that_has_not_analysed_anything_yet(tmp_path):
    from cellctl.journal import Journal
    from tests.results.conftest import _definition

    with Journal.open(tmp_path) as j:
        j.init_campaign(name="fresh", cell_id="c", campaign_path="c.toml", campaign_sha256="2" * 64,
                        campaign_toml="", engine_name=None, engine_sha256=None, software_version="0.1.0",
                        sweeps=[{"sweep_id": "a", "seq": 0, "definition": _definition(2000.0)}])
    text = build_report(tmp_path).read_text()
    assert "No analysed sweep yet: no map." in text
    assert "badge b-pending'>pending" in text


def test_map_method_is_selectable(state_dir):
    text = build_report(state_dir, out=state_dir / "report" / "maf.html", method="maf").read_text()
    assert "eta_v map (maf, dual-ramp averaged)" in text
    with pytest.raises(UserError, match="method 'observer_uie'"):
        build_report(state_dir, out=state_dir / "report" / "x.html", method="observer_uie")


NODE_DOM = r"""
// A minimal DOM: just what the report's sort script touches.
function cell(v, text){ return {dataset: v === null ? {} : {v: v}, textContent: text}; }
var rows = ROWS.map(function(r){ return {cells: r.map(function(c){ return cell(c[0], c[1]); })}; });
var tbody = {get rows(){ return rows.slice(); }, appendChild: function(r){
  rows.splice(rows.indexOf(r), 1); rows.push(r); }};
var table = {tBodies: [tbody]};
var handlers = [];
var ths = ROWS[0].map(function(_, i){ return {dataset: {}, closest: function(){ return table; },
  addEventListener: function(ev, f){ handlers[i] = f; }}; });
var document = {querySelectorAll: function(){ return ths; }};
SCRIPT
handlers[COL](); var asc = rows.map(function(r){ return r.cells[0].textContent; });
handlers[COL](); var desc = rows.map(function(r){ return r.cells[0].textContent; });
console.log(JSON.stringify([asc, desc]));
"""


@pytest.mark.skipif(__import__("shutil").which("node") is None, reason="node not installed")
def test_sort_script_sorts_numbers_numerically_and_blanks_last():
    import json
    import subprocess

    from cellctl.report.html import _JS

    # column 1: numbers as data-v (10 must sort after 9), blanks ("-", no number) last
    rows = [[[None, "a"], ["10", "10.00"]], [[None, "b"], ["9", "9.00"]], [[None, "c"], ["", "-"]],
            [[None, "d"], ["-2.5", "-2.50"]]]
    js = NODE_DOM.replace("ROWS", json.dumps(rows)).replace("SCRIPT", _JS).replace("COL", "1")
    out = subprocess.run(["node", "-e", js], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    asc, desc = json.loads(out.stdout)
    assert asc == ["d", "b", "a", "c"]
    assert desc == ["a", "b", "d", "c"]


def test_figures_drawn_per_sweep_ahead_are_reused_by_the_report(tmp_path):
    from cellctl.report import update_sweep_figures
    from tests.results.conftest import build_state_dir

    sd = build_state_dir(tmp_path / "s", with_recordings=False)
    figs = update_sweep_figures(sd, "s1000")
    assert set(figs) == {"hysteresis", "residuals"} and all(is_png(p) for p in figs.values())
    assert update_sweep_figures(sd, "s3000") == {}  # failed: no result, no figures
    stamp = figs["hysteresis"].stat().st_mtime_ns
    assert update_sweep_figures(sd, "s1000") == figs  # the report's cache: not redrawn
    assert figs["hysteresis"].stat().st_mtime_ns == stamp


def test_a_map_that_cannot_be_assembled_is_explained_not_fatal(state_dir, monkeypatch):
    from cellctl.report import html

    def broken(state, method):
        raise ValueError("sweep id 'x' appears at two operating points")

    monkeypatch.setattr(html, "campaign_map", broken)
    text = html.build_report(state_dir, out=state_dir / "report" / "broken.html").read_text()
    assert "The map could not be assembled: sweep id &#x27;x&#x27; appears at two operating points" in text
    assert "<table class='sortable' id='sweeps'>" in text


def test_accounting_against_every_reference_method(state_dir, report):
    acc = accounting(load_state(state_dir))
    rows = {r["reference"]: r for r in acc["per_reference"]}
    assert set(rows) == {"steady_state", "dual_slow_ramp", "single_slow_ramp"}
    # map sweeps: s1000, s4000 (30 s ramps: 80 s each) and s2000r (60 s ramps: 140 s)
    assert rows["steady_state"]["t_sweep_s"] == pytest.approx(80 + 80 + 140)
    assert rows["steady_state"]["t_ref_s"] == pytest.approx(3 * 7200)
    assert rows["dual_slow_ramp"]["t_ref_s"] == pytest.approx(3 * (2 * 10 + 0 + 2 * 1200))
    assert rows["single_slow_ramp"]["t_ref_s"] == pytest.approx(3 * (10 + 1200 + 0))
    assert "<table id='accounting'>" in report[1] and "dual slow ramp" in report[1]


def test_report_links_the_map_csv_with_the_gap_flagged(report):
    import pandas as pd

    path, text, p = report
    assert "eta_v_observer.csv" in p.links
    csv = pd.read_csv(path.parent / "eta_v_observer.csv", comment="#")
    assert set(csv[csv.flag == "empty"].speed_rpm) >= {3000.0}
    assert (csv[csv.speed_rpm == 3000].flag == "empty").all()


def test_a_state_directory_copied_elsewhere_still_finds_its_recordings(tmp_path):
    import shutil

    from tests.results.conftest import build_state_dir

    original = build_state_dir(tmp_path / "cell-pc")
    copy = tmp_path / "laptop" / "campaign"
    shutil.copytree(original, copy)
    shutil.rmtree(original)  # the journal still names the old absolute paths
    st = load_state(copy)
    found = [e.sweep_id for e in st.entries if e.recording is not None and e.recording.is_file()]
    assert sorted(found) == ["s1000", "s2000", "s2000r"]  # s3000 failed, s4000 has no file
    assert all(e.recording.parent == copy / "recordings" for e in st.entries if e.sweep_id in found)
    assert len(st.map_results()) == 3  # the results were found too


def test_every_in_page_link_has_its_target(report):
    _, text, p = report
    ids = set(re.findall(r"id='([^']+)'", text)) | set(re.findall(r'id="([^"]+)"', text))
    anchors = [h[1:] for h in p.links if h.startswith("#")]
    assert anchors and all(a in ids for a in anchors)


def test_sweep_ids_are_made_safe_as_file_names():
    from cellctl.report.figure_cache import file_stem

    assert file_stem("n3000_ivo10_evc10") == "n3000_ivo10_evc10"
    assert file_stem("../etc/passwd") == "_etc_passwd"
    assert file_stem("a b/c") == "a_b_c"


def test_planned_cam_points_and_speeds_without_results_are_gaps_in_order():
    import numpy as np

    from cellctl.report.state import with_planned_axes
    from tests.results.conftest import P_GRID, make_map, smooth_eta

    m = make_map([2000.0, 4000.0], P_GRID, [(20.0, 10.0)], smooth_eta)
    w = with_planned_axes(m, [1000.0, 2000.0, 3000.0, 4000.0], [(30.0, 0.0), (0.0, 5.0), (20.0, 10.0)])
    assert w.speeds_rpm.tolist() == [1000.0, 2000.0, 3000.0, 4000.0]
    assert w.cam_points == [(0.0, 5.0), (20.0, 10.0), (30.0, 0.0)]
    assert np.isnan(w.eta_v[[0, 2]]).all() and np.isnan(w.eta_v[1, [0, 2]]).all()
    np.testing.assert_array_equal(w.eta_v[1, [1, 3]], m.eta_v[0])
    assert (w.provenance[1, 1] == "c0-2000").all() and (w.coverage[0] == 0).all()
