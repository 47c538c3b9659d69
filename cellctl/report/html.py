"""The campaign report: one static HTML file a calibration engineer opens the morning after.

``build_report(state_dir) -> Path`` writes ``STATE_DIR/report/index.html`` and the
per-sweep PNGs beside it in ``STATE_DIR/report/figures/`` (``embed=True`` puts every
image into the HTML as base64 instead: one portable file). The map figures are
always embedded. No external assets: the CSS and the few lines of JavaScript that
sort the sweep table are inline, so the file renders offline in any browser.

Sections: summary (sweeps done / failed / re-run, test time used and its
steady-state equivalent per method.md 6), the eta_v map per cam point (gaps hatched
and named), the sortable sweep table with quality figures and links to each sweep's
figures (colour and badge from the verdict of :mod:`cellctl.report.state`), the limit
trips, suspender and other notable events, and one section per sweep with its figures.

Figures are cached: a sweep's PNGs are redrawn only when its result or recording is
newer, so re-running the report on a finished campaign is quick.
"""

from __future__ import annotations

import base64
import html
import logging
import math
from datetime import datetime, timezone
from pathlib import Path

from cellctl.errors import UserError
from cellctl.report.accounting import SS_POINTS_PER_CURVE, SS_SECONDS_PER_POINT, accounting
from cellctl.report.figure_cache import _sweep_figures
from cellctl.report.state import (BAD, FAILED, GOOD, NOTABLE_EVENTS, CampaignState,
                                  campaign_map, declared_estimate, load_state)

log = logging.getLogger("cellctl.report")


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:1.5em;color:#222}
h1{margin-bottom:.2em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
.meta{color:#555;font-size:.9em}
.cards{display:flex;flex-wrap:wrap;gap:.8em;margin:1em 0}
.card{border:1px solid #ddd;border-radius:6px;padding:.6em 1em;min-width:9em;background:#fafafa}
.card .v{font-size:1.5em;font-weight:600} .card .k{font-size:.8em;color:#555}
table{border-collapse:collapse;font-size:.85em;margin:.5em 0}
th,td{border:1px solid #ddd;padding:.25em .5em;text-align:right;white-space:nowrap}
#sweeps{font-size:.8em;max-width:100%} #sweeps th{white-space:normal;vertical-align:bottom;max-width:7em}
#sweeps td.why{white-space:normal;min-width:10em;max-width:18em;text-align:left}
#sweeps td.links{white-space:normal;max-width:9em;text-align:left}
.maprow{display:flex;flex-wrap:wrap;gap:1em;align-items:flex-start}
.maprow img{max-width:48%} .maprow .mapnum{max-width:50%;overflow-x:auto}
table.mapnum td{font-variant-numeric:tabular-nums;padding:.1em .35em} table.mapnum th{cursor:default}
table.mapnum th:after{content:""}
.c-measured{background:#e8f5e9} .c-interpolated{background:#fffde7;font-style:italic}
.c-filled{background:#fff3e0} .c-empty{background:repeating-linear-gradient(45deg,#eee,#eee 3px,#fff 3px,#fff 6px);color:#999}
.legend span{display:inline-block;padding:0 .4em;margin-right:.4em;border:1px solid #ddd}
td.l,th.l{text-align:left;white-space:normal}
th{background:#f0f0f0;cursor:pointer;user-select:none} th:after{content:" \\2195";color:#aaa}
.badge{display:inline-block;border-radius:3px;padding:0 .45em;color:#fff;font-weight:600;font-size:.85em}
.b-good{background:#2e7d32} .b-bad{background:#e65100} .b-failed{background:#c62828}
.b-superseded{background:#8d6e63} .b-unrated,.b-pending,.b-running,.b-recorded,.b-skipped{background:#757575}
tr.v-good td{background:#f1f8f1} tr.v-bad td{background:#fff3e0} tr.v-failed td{background:#ffebee}
tr.v-superseded td{color:#777}
tr.e-limit_trip td,tr.e-sweep_failed td,tr.e-analysis_failed td{background:#ffebee}
tr.e-suspender td{background:#fffde7}
.gap{color:#c62828;font-weight:600}
img{max-width:100%;border:1px solid #eee} .figs img{max-width:48%;margin:.2em}
.figs a img{cursor:zoom-in}
.sweep{border-left:4px solid #ccc;padding-left:.8em;margin:1.2em 0}
.sweep.v-good{border-color:#2e7d32} .sweep.v-bad{border-color:#e65100} .sweep.v-failed{border-color:#c62828}
code{background:#f4f4f4;padding:0 .2em}
"""

_JS = """
document.querySelectorAll('table.sortable th').forEach(function(th, col){
  th.addEventListener('click', function(){
    var tb = th.closest('table').tBodies[0], rows = Array.from(tb.rows);
    var asc = th.dataset.asc !== '1'; th.dataset.asc = asc ? '1' : '0';
    rows.sort(function(a, b){
      var x = a.cells[col].dataset.v !== undefined ? a.cells[col].dataset.v : a.cells[col].textContent;
      var y = b.cells[col].dataset.v !== undefined ? b.cells[col].dataset.v : b.cells[col].textContent;
      if (x === '' || y === '') return (x === '') - (y === '');  // no value: last either way
      var nx = parseFloat(x), ny = parseFloat(y);
      var c = (!isNaN(nx) && !isNaN(ny)) ? nx - ny : x.localeCompare(y);
      return asc ? c : -c;
    });
    rows.forEach(function(r){ tb.appendChild(r); });
  });
});
"""


def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _num(x, fmt="{:.2f}") -> tuple[str, str]:
    """(cell text, sort key) of a number; NaN/None -> ("-", "")."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-", ""
    return fmt.format(x), repr(float(x))


def _img_src(path: Path, base: Path, embed: bool) -> str:
    if embed:
        return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode()
    return Path(path).relative_to(base).as_posix()


def _hms(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "-"
    s = int(round(seconds))
    return f"{s // 3600} h {s % 3600 // 60:02d} min" if s >= 3600 else f"{s // 60} min {s % 60:02d} s"


def _csv_link(state: CampaignState, eta_map, method: str, html_dir: Path, embed: bool) -> str:
    """Write the map's tidy CSV beside the report and link it (a data URI when embedding)."""
    from cellctl.export import export_grid, resample_map

    path = html_dir / f"eta_v_{method}.csv"
    export_grid(resample_map(eta_map), "csv", path,
                header={"campaign": state.name, "state_dir": str(state.state_dir), "method": method})
    href = ("data:text/csv;base64," + base64.b64encode(path.read_bytes()).decode()) if embed else path.name
    return f"<a download='{_e(path.name)}' href='{_e(href)}'>{_e(path.name)}</a>"


def _map_section(state: CampaignState, fig_dir: Path, method: str, embed: bool = False) -> tuple[str, list[Path]]:
    from cellctl.report.figures import map_figures

    if not state.map_results():
        return "<p class='gap'>No analysed sweep yet: no map.</p>", []
    try:
        eta_map = campaign_map(state, method)
    except UserError:
        raise
    except Exception as exc:  # noqa: BLE001 - say why on the page rather than lose the report
        log.warning("map not assembled: %s", exc)
        return f"<p class='gap'>The map could not be assembled: {_e(exc)}</p>", []
    failed = state.failed_speeds()
    notes = {c: failed.get(tuple(map(float, cp)), {}) for c, cp in enumerate(eta_map.cam_points)}
    paths = map_figures(eta_map, fig_dir, notes=notes, stem=f"map_{method}", curves=True)
    from cellctl.export import resample_map

    grid = resample_map(eta_map)
    parts = []
    for c, cp in enumerate(eta_map.cam_points):
        heat, curves = paths[2 * c], paths[2 * c + 1]
        gaps = [f"{s:g} rpm: {why}" for s, why in sorted(notes.get(c, {}).items())]
        gap_html = (f"<p class='gap'>Gaps: {_e('; '.join(gaps))}</p>" if gaps else "")
        parts.append(f"<h3>IVO {cp[0]:g} deg BTDC / EVC {cp[1]:g} deg ATDC</h3>{gap_html}<div class='maprow'>"
                     f"<img alt='eta_v map IVO {cp[0]:g} EVC {cp[1]:g}' src='{_img_src(heat, fig_dir, True)}'>"
                     f"{_map_table(grid, c)}</div><div class='figs'>"
                     f"<img alt='eta_v curves IVO {cp[0]:g} EVC {cp[1]:g}' "
                     f"src='{_img_src(curves, fig_dir, True)}'></div>")
    if state.fallbacks:  # the estimate asked for was refused for these sweeps (sweeps.thermal_lag)
        parts.insert(0, "<p class='gap'>Plain observer instead of " + _e(method) + ": " + _e("; ".join(
            f"{sid}: {why}" for sid, why in sorted(state.fallbacks.items()))) + "</p>")
    sd = _e(state.state_dir)
    parts.append(f"<p>The map as a tidy CSV, every cell flagged (measured / empty): "
                 f"{_csv_link(state, eta_map, method, fig_dir.parent, embed)}.</p>")
    parts.append("<p>Export for calibration tools: <code>cellctl export " + sd + " --format dcm</code>, "
                 "<code>--format cdfx</code> or <code>--format csv</code> (empty cells are flagged in "
                 "the CSV; DCM/CDFX hold the nearest measured p_im there and mark the cells filled, "
                 "or refuse with <code>--fill none</code>).</p>")
    return "\n".join(parts), paths


def _map_table(grid, cam: int) -> str:
    """The map's numbers, speed x p_im, beside its heat map: each cell classed measured /
    interpolated / filled / empty (as the CSV's flag), highest pressure on top as in the
    figure."""
    from cellctl.export.grid import EMPTY

    head = "".join(f"<th>{n:g}</th>" for n in grid.speeds_rpm)
    rows = []
    for j in range(grid.p_im_pa.size - 1, -1, -1):
        tds = []
        for s in range(grid.speeds_rpm.size):
            flag = str(grid.flag[cam, s, j])
            v = grid.eta_v[cam, s, j]
            text = "-" if flag == EMPTY or not math.isfinite(v) else f"{v:.3f}"
            tds.append(f"<td class='c-{_e(flag)}' title='{_e(flag)}'>{text}</td>")
        rows.append(f"<tr><th>{grid.p_im_pa[j] / 1e3:g}</th>{''.join(tds)}</tr>")
    legend = ("<p class='legend meta'><span class='c-measured'>measured</span>"
              "<span class='c-interpolated'>interpolated</span><span class='c-filled'>filled</span>"
              "<span class='c-empty'>empty (no data)</span></p>")
    return (f"<div class='mapnum'><table class='mapnum'><caption class='meta'>eta_v [-]: rows p_im [kPa], "
            f"columns speed [rpm]</caption><thead><tr><th>p_im [kPa] \\ n [rpm]</th>{head}</tr></thead>"
            f"<tbody>{''.join(rows)}</tbody></table>{legend}</div>")


def _summary(state: CampaignState, acc: dict) -> str:
    verdicts = [e.verdict for e in state.entries]
    reruns = sum(1 for e in state.entries if e.row.parent_id)
    analysed = sum(1 for e in state.entries if e.row.status == "analysed")
    cards = [("sweeps (incl. re-runs)", len(state.entries)), ("analysed", analysed),
             ("good", verdicts.count(GOOD)),
             ("bad quality", verdicts.count(BAD)), ("failed", verdicts.count(FAILED)),
             ("re-run (quality gate)", reruns),
             ("not analysed yet / skipped", sum(1 for v in verdicts
                                                 if v in ("pending", "running", "recorded", "skipped"))), ("in the map", acc["n_curves"]),
             ("cell time used", _hms(acc["cell_time_s"])),
             ("steady-state equivalent", _hms(acc["ss_equivalent_s"])),
             ("time saved vs steady state", "-" if acc["saving_pct"] is None else f"{acc['saving_pct']:.1f} %"),
             ("attempts not kept (discarded / interrupted / failed)", acc["attempts_not_kept"]),
             ("wall-clock", _hms(acc["wall_s"]))]
    html_cards = "".join(f"<div class='card'><div class='v'>{_e(v)}</div><div class='k'>{_e(k)}</div></div>"
                         for k, v in cards)
    note = (f"<p class='meta'>Cell time: schedule time (9.3) of every recorded attempt. Steady-state "
            f"equivalent: {SS_POINTS_PER_CURVE} points x {SS_SECONDS_PER_POINT:.0f} s (9.4) per curve in "
            f"the map (method.md 6). Verdicts: the daemon's quality gate, else RMSE &lt; 1 % and "
            f"MAE &lt; 2 % of the observer's dual-ramp average against the reference.</p>")
    rows = "".join(f"<tr><td class='l'>{_e(r['reference'].replace('_', ' '))}</td><td>{_hms(r['t_ref_s'])}</td>"
                   f"<td>{_hms(r['t_sweep_s'])}</td><td>{_hms(r['saving_s'])}</td>"
                   f"<td>{r['saving_pct']:.1f} %</td></tr>" for r in acc["per_reference"])
    table = ("" if not rows else
             "<table id='accounting'><thead><tr><th class='l'>the map's curves by</th><th>reference time</th>"
             "<th>dual-ramp sweeps</th><th>saved</th><th>saved (9.2)</th></tr></thead>"
             f"<tbody>{rows}</tbody></table><p class='meta'>Per curve of the map (9.1)-(9.6): steady "
             f"state {SS_POINTS_PER_CURVE} points x {SS_SECONDS_PER_POINT:.0f} s, slow ramps of 20 min "
             "with the sweep's own holds (the thesis's case study).</p>")
    return f"<div class='cards'>{html_cards}</div>{note}{table}"


_COLUMNS = ("#", "sweep", "speed [rpm]", "IVO [deg BTDC]", "EVC [deg ATDC]", "t_ramp [s]", "attempts",
            "verdict", "why", "hyst. obs. RMS [%]", "hyst. MAF RMS [%]", "DRA coverage [%]",
            "obs. DRA RMSE [%]", "obs. DRA MAE [%]", "MAF DRA RMSE [%]", "figures")
UNITLESS_COLUMNS = ("#", "sweep", "attempts", "verdict", "why", "figures")  # counts, names, text


def _table(state: CampaignState, figs: dict[str, dict[str, Path]], fig_dir: Path) -> str:
    head = "".join(f"<th class='{'l' if c in ('sweep', 'why', 'verdict', 'figures') else ''}'>{_e(c)}</th>"
                   for c in _COLUMNS)
    rows = []
    for e in state.entries:
        r, res = e.row, e.result
        q = res.quality if res is not None else None
        err = (res.errors or {}) if res is not None else {}
        od = err.get("observer", {}).get("dra", {})
        md = err.get("maf", {}).get("dra", {})
        cells = [_num(r.seq, "{:d}"), (r.sweep_id, r.sweep_id), _num(r.speed_rpm, "{:.0f}"),
                 _num(r.ivo_deg, "{:g}"), _num(r.evc_deg, "{:g}"), _num(r.t_ramp_s, "{:.0f}"),
                 _num(r.attempt, "{:d}")]
        tds = [f"<td data-v='{_e(k)}'>{_e(t)}</td>" for t, k in cells]
        tds[1] = f"<td class='l' data-v='{_e(r.sweep_id)}'><a href='#sw-{_e(r.sweep_id)}'>{_e(r.sweep_id)}</a></td>"
        tds.append(f"<td class='l' data-v='{_e(e.verdict)}'><span class='badge b-{_e(e.verdict)}'>"
                   f"{_e(e.verdict)}</span></td>")
        tds.append(f"<td class='why'>{_e(e.reason)}</td>")
        nums = [q.hysteresis_rms_pct if q else None, q.hysteresis_maf_rms_pct if q else None,
                100 * q.dra_coverage_fraction if q else None, od.get("rmse_pct"), od.get("mae_pct"),
                md.get("rmse_pct")]
        for x in nums:
            t, k = _num(x)
            tds.append(f"<td data-v='{k}'>{t}</td>")
        links = " ".join(f"<a href='{_e(_img_src(p, fig_dir.parent, False))}'>{_e(kind)}</a>"
                         for kind, p in figs.get(r.sweep_id, {}).items())
        tds.append(f"<td class='links'>{links or '-'}</td>")
        rows.append(f"<tr class='v-{_e(e.verdict)}'>{''.join(tds)}</tr>")
    return (f"<table class='sortable' id='sweeps'><thead><tr>{head}</tr></thead>"
            f"<tbody>{''.join(rows)}</tbody></table>")


def _events(state: CampaignState) -> str:
    ev = [e for e in state.events if e.kind in NOTABLE_EVENTS]
    n_trips = sum(1 for e in ev if e.kind == "limit_trip")
    n_susp = sum(1 for e in ev if e.kind == "suspender")
    if not ev:
        return "<p>No limit trips, suspender transitions or failures.</p>"
    rows = "".join(f"<tr class='e-{_e(e.kind)}'><td class='l'>{_e(e.time_utc)}</td><td class='l'>{_e(e.kind)}"
                   f"</td><td class='l'>{_e(e.sweep_id or '')}</td><td class='l'>{_e(e.message)}</td></tr>"
                   for e in ev)
    return (f"<p>{n_trips} limit trip(s), {n_susp} suspender transition(s).</p>"
            "<table class='sortable' id='events'><thead><tr><th class='l'>time (UTC)</th><th class='l'>kind"
            "</th><th class='l'>sweep</th><th class='l'>message</th></tr></thead>"
            f"<tbody>{rows}</tbody></table>")


def _ramp_search_section(state: CampaignState) -> str:
    """``ramp_s = "auto"``: per speed the chosen ramp and why (cellctl.ramp_search_table)."""
    from cellctl.campaign import parse_campaign
    from cellctl.journal import Journal
    from cellctl.preflight import planned_settle_s
    from cellctl.ramp_search_table import ramp_rows

    j = Journal.open(state.state_dir, readonly=True)
    try:
        if not j.ramp_searches():
            return ""
        camp = parse_campaign(j.campaign().campaign_toml, source="campaign.toml")
        rows = ramp_rows(j, planned_settle_s(camp), camp.sweeps.auto_ramp.estimate)
    finally:
        j.close()
    def score(r: dict) -> str:
        return "-" if r["rmse_pct"] is None else f"{r['rmse_pct']:.2f} / {r['mae_pct']:.2f}"

    body = "".join(
        f"<tr><td>{r['speed_rpm']:g}</td><td class='l'>{_e(r['state'])}</td><td>"
        f"{'-' if r['ramp_s'] is None else format(r['ramp_s'], 'g')}</td><td>{r['search_sweeps']}</td>"
        f"<td>{_hms(r['cell_s'])}</td><td>{_hms(r['thesis_cell_s'])}</td><td>{score(r)}</td>"
        f"<td class='l'>{_e(r['estimate'] or '-')}</td><td class='l'>{_e(r['reason'])}</td></tr>" for r in rows)
    return ("<h2 id='ramps'>Ramp search (ramp_s = \"auto\")</h2><p class='meta'>Per speed the ramp the "
            "search chose and why (docs/ramp-search.md); cell time includes the search sweeps; the thesis's "
            "fixed plan is 300 s below 2000 rpm and 120 s above, with the same holds. The score is against "
            "the simulator's steady state (never seen by the search), of the estimate named.</p>"
            "<table><thead><tr><th>rpm</th><th class='l'>state</th><th>ramp s</th><th>search sweeps</th>"
            "<th>cell time</th><th>thesis plan</th><th>DRA RMSE / MAE %</th><th class='l'>estimate</th>"
            f"<th class='l'>why</th></tr></thead><tbody>{body}</tbody></table>")


def _sweep_sections(state: CampaignState, figs, fig_dir: Path, embed: bool) -> str:
    out = []
    for e in state.entries:
        imgs = "".join(f"<a href='{_e(_img_src(p, fig_dir.parent, False))}'><img loading='lazy' alt='{_e(k)}' "
                       f"src='{_e(_img_src(p, fig_dir.parent, embed))}'></a>"
                       for k, p in figs.get(e.sweep_id, {}).items())
        atts = "; ".join(f"attempt {a.attempt}: {a.outcome}" + (f" ({a.reason})" if a.reason else "")
                         for a in e.attempts)
        out.append(f"<div class='sweep v-{_e(e.verdict)}' id='sw-{_e(e.sweep_id)}'><h3>{_e(e.sweep_id)} "
                   f"<span class='badge b-{_e(e.verdict)}'>{_e(e.verdict)}</span></h3>"
                   f"<p class='meta'>{e.row.speed_rpm:.0f} rpm, IVO {e.row.ivo_deg:g} deg BTDC / EVC "
                   f"{e.row.evc_deg:g} deg ATDC; {_e(e.reason)}<br>{_e(atts or 'never started')}</p>"
                   f"<div class='figs'>{imgs or '<em>no figures (no result)</em>'}</div></div>")
    return "\n".join(out)


def build_report(state_dir, out: str | Path | None = None, progress=None, embed: bool = False,
                 method: str | None = None) -> Path:
    """Write the campaign report of ``state_dir``; returns the HTML path.

    Parameters
    ----------
    state_dir : path
        The campaign's state directory (journal + results + recordings).
    out : path, optional
        HTML file to write; default ``STATE_DIR/report/index.html``. Figures go into
        ``figures/`` beside it.
    progress : callable(done, total, sweep_id) or None
        Called while the sweep figures are drawn.
    embed : bool
        Embed every figure as base64 (one portable file) instead of linking the PNGs.
    method : str or None
        eta_v estimate of the map ("observer", "observer_tlc", "maf", ...); None: the one
        the campaign declares (``observer_tlc`` for a ramp search with it, else ``observer``;
        a sweep whose thermal-lag correction was refused keeps its observer curve).
    """
    state = load_state(state_dir)
    method = method or declared_estimate(state)
    html_path = Path(out).expanduser().resolve() if out is not None else state.state_dir / "report" / "index.html"
    if html_path.suffix.lower() not in (".html", ".htm"):
        html_path = html_path / "index.html" if html_path.is_dir() or not html_path.suffix else html_path
    fig_dir = html_path.parent / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    map_html, _ = _map_section(state, fig_dir, method, embed)  # first: a bad --method fails fast
    figs = _sweep_figures(state, fig_dir, progress)
    acc = accounting(state)
    c = state.campaign
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    meta = (f"campaign state <b>{_e(c.state)}</b>; engine {_e(c.engine_name or '-')}; cellctl "
            f"{_e(c.software_version or '-')}; started {_e(c.created_utc)}" if c is not None else "")
    body = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>cellctl report: {_e(state.name)}</title>
<style>{_CSS}</style></head><body>
<h1>Campaign {_e(state.name)}</h1>
<p class="meta">{meta}<br>state directory <code>{_e(state.state_dir)}</code>; report generated {when}</p>
<h2 id="summary">Summary</h2>
{_summary(state, acc)}
<h2 id="map">eta_v map ({_e(method)}, dual-ramp averaged)</h2>
{map_html}
{_ramp_search_section(state)}
<h2 id="sweeps-h">Sweeps</h2>
<p class="meta">Click a column header to sort. Badges: <span class="badge b-good">good</span>
<span class="badge b-bad">bad</span> <span class="badge b-failed">failed</span>
<span class="badge b-superseded">superseded</span> (re-run by the quality gate).</p>
{_table(state, figs, fig_dir)}
<h2 id="events-h">Limit trips, suspenders and other events</h2>
{_events(state)}
<h2 id="details">Sweep details</h2>
{_sweep_sections(state, figs, fig_dir, embed)}
<script>{_JS}</script>
</body></html>
"""
    from cellctl.export.common import atomic_write_text

    return atomic_write_text(html_path, body)


__all__ = ["build_report"]
