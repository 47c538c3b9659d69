// cellctl console page: one EventSource from the console server, no polling.
// Every message is {type, data, put_ts, seq}; "snapshot" replaces the whole state.
"use strict";

const TOKEN = document.querySelector('meta[name="cellctl-token"]').content;
const S = { link: {}, status: null, events: [], sweep: emptySweep(), map: null, results: null };
// arrival time minus the cell's signing time of each zenoh message [ms] (cellctl bench)
window.cellctlLatency = [];
window.cellctlState = S;
let dirty = new Set();
// the page's own arrays are capped like the console server's (cell_link.py): a long sweep
// must not grow them, nor the redraw, without bound
const MAX_TRACE_ROWS = 4000, MAX_ETA_POINTS = 4000, MAX_EVENTS = 200;

function emptySweep() {
  return { start: null, progress: null, stop: null,
    trace: { t_s: [], p_im_target_pa: [], p_im_pa: [], throttle_deg: [], wastegate: [] },
    eta_v: { up: { p_im_pa: [], eta_v: [] }, down: { p_im_pa: [], eta_v: [] } } };
}

const $ = (id) => document.getElementById(id);
function el(tag, attrs, ...kids) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "class") e.className = v; else if (k === "text") e.textContent = v; else e.setAttribute(k, v);
  }
  for (const k of kids) e.append(k);
  return e;
}
const num = (x, d = 1) => (typeof x === "number" && isFinite(x)) ? x.toFixed(d) : "-";

// ---------------------------------------------------------------- the stream
function connect() {
  const es = new EventSource("/events");
  es.onopen = () => setPill($("stream"), true, "page stream: live");
  es.onerror = () => {
    setPill($("stream"), false, "page stream: reconnecting");
    // a refused stream (503: the console's cap) is not retried by the browser: retry later
    if (es.readyState === EventSource.CLOSED) setTimeout(connect, 5000);
  };
  es.onmessage = (ev) => {
    const now = Date.now();
    let msg;
    try { msg = JSON.parse(ev.data); } catch (e) { return; }
    if (typeof msg.put_ts === "number") {
      const lat = window.cellctlLatency;
      lat.push(now - msg.put_ts * 1000);
      if (lat.length > 20000) lat.splice(0, lat.length - 20000);
    }
    handle(msg);
  };
}

function handle(msg) {
  const d = msg.data;
  switch (msg.type) {
    case "snapshot":
      S.link = d.link || {}; S.status = d.status; S.events = (d.events || []).slice(-MAX_EVENTS);
      S.sweep = normaliseSweep(d.sweep); S.map = d.map; S.results = d.results;
      ["link", "status", "events", "sweep", "map", "results"].forEach((k) => dirty.add(k));
      break;
    case "link": S.link = d; dirty.add("link"); break;
    case "events": S.events = (d || []).slice(-MAX_EVENTS); dirty.add("events"); break;  // history merged on the server
    case "status": S.status = d; dirty.add("status"); break;
    case "event":
      S.events.push(d); if (S.events.length > MAX_EVENTS) S.events.splice(0, S.events.length - MAX_EVENTS);
      addEvent(d, true); break;
    case "sweep": applySweep(d); dirty.add("sweep"); break;
    case "sweep_current": S.sweep = normaliseSweep(d); dirty.add("sweep"); break;
    case "map": S.map = d; dirty.add("map"); break;
    case "results": S.results = d; dirty.add("results"); break;
  }
  requestAnimationFrame(render);
}

function normaliseSweep(cur) {
  const s = emptySweep();
  if (!cur) return s;
  s.start = cur.start || null; s.progress = cur.progress || null; s.stop = cur.stop || null;
  extend(s.trace, cur.trace || {}, MAX_TRACE_ROWS);
  for (const r of ["up", "down"]) extend(s.eta_v[r], (cur.eta_v || {})[r] || {}, MAX_ETA_POINTS);
  return s;
}

// Append equal-length columns; beyond `cap` rows keep every other (old) row, as the server
// does. A loop, not push(...): spreading a very long array overflows the call stack.
function extend(into, cols, cap) {
  const keys = Object.keys(into);
  const lengths = new Set(keys.map((k) => (Array.isArray(cols[k]) ? cols[k].length : 0)));
  if (lengths.size !== 1) return;  // a malformed document: columns of unequal length are not drawn
  for (const k of keys) {
    const a = into[k], add = Array.isArray(cols[k]) ? cols[k] : [];
    for (let i = 0; i < add.length; i++) a.push(add[i]);
  }
  while (into[keys[0]].length > cap) {
    for (const k of keys) into[k] = into[k].filter((_, i) => i % 2 === 0);
  }
}

function applySweep(doc) {
  const cur = S.sweep, st = cur.start || {};
  const same = st.sweep_id === doc.sweep_id && st.attempt === doc.attempt;
  if (doc.kind === "start" || !same) {
    S.sweep = emptySweep();
    S.sweep.start = doc.kind === "start" ? doc : { sweep_id: doc.sweep_id, attempt: doc.attempt };
    if (doc.kind === "start") return;
  }
  const s = S.sweep;
  if (doc.kind === "progress") { s.progress = doc; extend(s.trace, doc.trace || {}, MAX_TRACE_ROWS); }
  else if (doc.kind === "eta_v" && s.eta_v[doc.ramp]) extend(s.eta_v[doc.ramp], doc.points || doc, MAX_ETA_POINTS);
  else if (doc.kind === "stop") s.stop = doc;
}

// ---------------------------------------------------------------- rendering
function render() {
  if (!dirty.size) return;
  const d = dirty; dirty = new Set();
  if (d.has("link")) setPill($("link"), !!S.link.connected, S.link.message || "connecting");
  if (d.has("status")) renderStatus();
  if (d.has("events")) { $("events").textContent = ""; S.events.forEach((e) => addEvent(e, false)); }
  if (d.has("sweep")) renderSweep();
  if (d.has("map")) renderMap();
  if (d.has("results")) renderResults();
}

function setPill(node, on, text) {
  node.textContent = text; node.classList.toggle("on", on); node.classList.toggle("off", !on);
}

function duration(s) {
  if (typeof s !== "number" || !isFinite(s)) return "-";
  s = Math.max(0, Math.round(s));
  const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), sec = s % 60;
  return (h ? `${h} h ` : "") + (h || m ? `${m} min ` : "") + `${sec} s`;
}

function localTime(iso) {
  if (!iso) return "-";
  const t = new Date(iso);
  if (isNaN(t)) return "-";
  const sameDay = t.toDateString() === new Date().toDateString();
  return (sameDay ? "" : t.toLocaleDateString() + " ") + t.toLocaleTimeString();
}

function renderStatus() {
  const st = S.status;
  if (!st) return;
  $("campaign-name").textContent = st.campaign ? `${st.campaign} (${st.campaign_state || "-"})` : "";
  const state = $("state");
  state.textContent = st.state || "-";
  state.className = "pill state-" + (st.state || "none");
  $("phase").textContent = st.phase || "";
  const c = st.counts || {};
  const total = Object.values(c).reduce((a, b) => a + b, 0);
  const finished = (c.recorded || 0) + (c.analysed || 0) + (c.failed || 0) + (c.skipped || 0);
  const n = Math.min(total, finished + ((c.running || 0) ? 1 : 0));
  $("sweep-n").textContent = total ? `${n} of ${total}` : "-";
  const cur = st.current || {};
  $("current").textContent = cur.sweep_id
    ? `${cur.sweep_id}, attempt ${cur.attempt}, phase ${cur.phase || "-"} (${num(cur.progress_pct, 0)} %)` : "none";
  $("progress").value = st.progress_pct || 0;
  $("progress-pct").textContent = `${num(st.progress_pct, 1)} %`;
  const running = !["done", "failed", "idle"].includes(st.state);
  $("eta").textContent = running ? `${duration(st.eta_s)} remaining` : "-";
  $("finish").textContent = running && st.eta_utc ? `${localTime(st.eta_utc)} (local time)` : "-";
  $("counts").textContent = Object.entries(c).filter(([, v]) => v).map(([k, v]) => `${v} ${k}`).join(", ") || "-";
  const pr = $("pause-reasons");
  const reasons = st.pause_reasons || [];
  pr.hidden = !reasons.length;
  pr.textContent = reasons.length ? "paused: " + reasons.join("; ") : "";
}

const BAD_EVENTS = new Set(["limit_trip", "sweep_failed", "analysis_failed", "command_refused", "worker_lost",
  "probe_error", "analysis_error"]);
const WARN_EVENTS = new Set(["suspender", "sweep_discarded", "quality_rerun", "sweep_skipped", "command"]);

function addEvent(ev, fresh) {
  const when = new Date((ev.time || 0) * 1000);
  const li = el("li", {}, el("time", { text: when.toLocaleTimeString() }), el("span", { class: "kind", text: ev.kind || "" }),
    document.createTextNode(ev.message || ""));
  if (BAD_EVENTS.has(ev.kind)) li.classList.add("bad");
  else if (WARN_EVENTS.has(ev.kind)) li.classList.add("warn");
  if (fresh) li.classList.add("fresh");
  const list = $("events");
  list.prepend(li);
  while (list.children.length > 200) list.lastChild.remove();
}

function renderSweep() {
  const s = S.sweep, st = s.start || {}, pr = s.progress || {};
  let title = st.sweep_id ? `${st.sweep_id} attempt ${st.attempt}` : "none yet";
  if (st.speed_rpm != null) title += `: ${num(st.speed_rpm, 0)} rpm, IVO ${num(st.ivo_deg, 0)} / EVC ${num(st.evc_deg, 0)} degCA, ` +
    `ramp ${num(st.t_ramp_s, 0)} s, ${num(st.p_min_pa / 1e3, 0)}-${num(st.p_max_pa / 1e3, 0)} kPa`;
  if (pr.phase) title += `; phase ${pr.phase} ${num(100 * (pr.fraction || 0), 0)} %`;
  if (s.stop) title += `; ${s.stop.status}${s.stop.reason ? " (" + s.stop.reason + ")" : ""}`;
  $("sweep-title").textContent = title;
  const t = s.trace.t_s, kpa = (a) => a.map((v) => v == null ? null : v / 1e3);
  plot($("plot-pim"), { xlabel: "t [s]", ylabel: "p_im [kPa]", series: [
    { x: t, y: kpa(s.trace.p_im_pa), color: "#1f6feb" },
    { x: t, y: kpa(s.trace.p_im_target_pa), color: "#1d2330", dash: [6, 4], width: 2 }] });
  plot($("plot-act"), { xlabel: "t [s]", ylabel: "throttle [deg]", y2label: "wastegate [%]", series: [
    { x: t, y: s.trace.throttle_deg, color: "#1f6feb" },
    { x: t, y: s.trace.wastegate.map((v) => v == null ? null : 100 * v), color: "#d9480f", axis: 2 }],
    y2range: [0, 100] });
  const ref = st.reference;
  const series = [];
  if (ref && Array.isArray(ref.p_im_pa)) series.push({ x: kpa(ref.p_im_pa), y: ref.eta_v, color: "#9aa4b2", width: 3 });
  series.push({ x: kpa(s.eta_v.up.p_im_pa), y: s.eta_v.up.eta_v, color: "#1f6feb", points: true });
  series.push({ x: kpa(s.eta_v.down.p_im_pa), y: s.eta_v.down.eta_v, color: "#d9480f", points: true });
  plot($("plot-eta"), { xlabel: "p_im [kPa]", ylabel: "eta_v [-]", series });
  const n = s.eta_v.up.eta_v.length + s.eta_v.down.eta_v.length;
  const cnt = $("eta-count");
  cnt.dataset.points = String(n);
  cnt.textContent = `${n} points` + (ref ? "" : "; no reference for this cell");
}

// ---------------------------------------------------------------- plots (canvas)
function extent(arrays, pad) {
  let lo = Infinity, hi = -Infinity;
  for (const a of arrays) for (const v of a || []) if (v != null && isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  if (!isFinite(lo)) return [0, 1];
  if (hi - lo < 1e-9) { lo -= 0.5; hi += 0.5; }
  const p = (hi - lo) * (pad || 0.05);
  return [lo - p, hi + p];
}

function ticks(lo, hi, n) {
  const step0 = (hi - lo) / n, mag = Math.pow(10, Math.floor(Math.log10(step0)));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= step0) || step0;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9; v += step) out.push(+v.toFixed(10));
  return out;
}

function sizeCanvas(c) {
  if (!c.dataset.h) { c.dataset.h = c.getAttribute("height"); c.style.height = c.dataset.h + "px"; }
  const dpr = window.devicePixelRatio || 1, w = c.clientWidth || 300, h = +c.dataset.h;
  if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
    c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
  }
  const g = c.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  return [g, w, h];
}

function plot(c, o) {
  const [g, w, h] = sizeCanvas(c);
  g.clearRect(0, 0, w, h);
  const L = 48, R = o.y2label ? 48 : 10, T = 8, B = 32;
  const main = o.series.filter((s) => s.axis !== 2), sec = o.series.filter((s) => s.axis === 2);
  const [x0, x1] = extent(o.series.map((s) => s.x), 0.02);
  const [y0, y1] = extent(main.map((s) => s.y));
  const [z0, z1] = o.y2range || (sec.length ? extent(sec.map((s) => s.y)) : [0, 1]);
  const X = (v) => L + (v - x0) / (x1 - x0) * (w - L - R);
  const Y = (v, lo = y0, hi = y1) => h - B - (v - lo) / (hi - lo) * (h - T - B);
  g.font = "11px system-ui, sans-serif"; g.strokeStyle = "#e3e7ec"; g.fillStyle = "#6b7280"; g.lineWidth = 1;
  g.textAlign = "center";
  for (const v of ticks(x0, x1, Math.max(2, Math.floor(w / 80)))) {
    g.beginPath(); g.moveTo(X(v), T); g.lineTo(X(v), h - B); g.stroke(); g.fillText(String(v), X(v), h - B + 13);
  }
  g.textAlign = "right";
  for (const v of ticks(y0, y1, 5)) {
    g.beginPath(); g.moveTo(L, Y(v)); g.lineTo(w - R, Y(v)); g.stroke(); g.fillText(String(v), L - 4, Y(v) + 4);
  }
  if (sec.length) {
    g.textAlign = "left";
    for (const v of ticks(z0, z1, 5)) g.fillText(String(v), w - R + 4, Y(v, z0, z1) + 4);
  }
  g.textAlign = "center"; g.fillText(o.xlabel, (L + w - R) / 2, h - 4);
  g.save(); g.translate(11, (T + h - B) / 2); g.rotate(-Math.PI / 2); g.fillText(o.ylabel, 0, 0); g.restore();
  if (o.y2label) { g.save(); g.translate(w - 8, (T + h - B) / 2); g.rotate(Math.PI / 2); g.fillText(o.y2label, 0, 0); g.restore(); }
  for (const s of o.series) {
    const [lo, hi] = s.axis === 2 ? [z0, z1] : [y0, y1];
    g.strokeStyle = g.fillStyle = s.color; g.lineWidth = s.width || 1.5; g.setLineDash(s.dash || []);
    const n = Math.min((s.x || []).length, (s.y || []).length);
    if (s.points) {
      for (let i = 0; i < n; i++) if (s.x[i] != null && s.y[i] != null) g.fillRect(X(s.x[i]) - 1.5, Y(s.y[i], lo, hi) - 1.5, 3, 3);
    } else {
      g.beginPath(); let pen = false;
      for (let i = 0; i < n; i++) {
        if (s.x[i] == null || s.y[i] == null) { pen = false; continue; }
        const px = X(s.x[i]), py = Y(s.y[i], lo, hi);
        if (pen) g.lineTo(px, py); else g.moveTo(px, py);
        pen = true;
      }
      g.stroke();
    }
    g.setLineDash([]);
  }
}

// ---------------------------------------------------------------- map
function colour(v, lo, hi) {  // viridis-like ramp, 0..1
  const t = Math.max(0, Math.min(1, (v - lo) / ((hi - lo) || 1)));
  const stops = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const f = t * (stops.length - 1), i = Math.min(stops.length - 2, Math.floor(f)), u = f - i;
  const c = stops[i].map((a, k) => Math.round(a + (stops[i + 1][k] - a) * u));
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}

function currentCam() {
  const sel = $("cam-select");
  return sel.value ? sel.value.split(",").map(Number) : ((S.map && S.map.cam_points[0]) || [0, 0]);
}

function renderMap() {
  const m = S.map;
  if (!m) return;
  $("map-method").textContent = `(${m.method} estimate, dual-ramp averaged; ${m.cells.length} cells)`;
  const sel = $("cam-select");
  const cams = m.cam_points.map((c) => c.join(","));
  if ([...sel.options].map((o) => o.value).join("|") !== cams.join("|")) {
    sel.textContent = "";
    for (const c of m.cam_points) sel.append(el("option", { value: c.join(","), text: `IVO ${c[0]} / EVC ${c[1]} degCA` }));
  }
  $("cam-select-label").hidden = m.cam_points.length < 2;
  const [ivo, evc] = currentCam();
  const cells = m.cells.filter((c) => c.ivo_deg === ivo && c.evc_deg === evc);
  const at = new Map(cells.map((c) => [`${c.speed_rpm}|${c.p_im_kpa}`, c]));
  const vals = cells.map((c) => c.eta_v).filter((v) => v != null);
  const lo = vals.length ? Math.min(...vals) : 0, hi = vals.length ? Math.max(...vals) : 1;
  // the table: rows p_im (high at the top), columns speed
  const table = $("map-table");
  table.textContent = "";
  const head = el("tr", {}, el("th", { text: "p_im [kPa] \\ speed [rpm]" }));
  m.speeds_rpm.forEach((n) => head.append(el("th", { text: String(n) })));
  table.append(el("thead", {}, head));
  const body = el("tbody");
  for (const p of [...m.p_im_kpa].reverse()) {
    const tr = el("tr", {}, el("th", { text: String(p) }));
    for (const n of m.speeds_rpm) {
      const c = at.get(`${n}|${p}`);
      if (!c || c.eta_v == null) { tr.append(el("td", { class: "empty", text: "-" })); continue; }
      const td = el("td", { class: "value " + c.flag, text: c.eta_v.toFixed(3), title: `${n} rpm, ${p} kPa: ${c.source}` });
      td.dataset.source = c.source;
      td.addEventListener("click", () => { $("map-source").textContent = `${n} rpm, ${p} kPa: eta_v ${c.eta_v.toFixed(4)} from ${c.source}`; });
      tr.append(td);
    }
    body.append(tr);
  }
  table.append(body);
  drawHeat($("plot-map"), m, at, lo, hi);
}

function drawHeat(c, m, at, lo, hi) {
  const [g, w, h] = sizeCanvas(c);
  g.clearRect(0, 0, w, h);
  const L = 48, R = 64, T = 8, B = 32, ns = m.speeds_rpm.length, np = m.p_im_kpa.length;
  if (!ns || !np) return;
  const cw = (w - L - R) / ns, ch = (h - T - B) / np;
  g.font = "11px system-ui, sans-serif"; g.fillStyle = "#6b7280"; g.textAlign = "center";
  m.speeds_rpm.forEach((n, i) => {
    g.fillStyle = "#6b7280"; g.fillText(String(n), L + (i + 0.5) * cw, h - B + 13);
    m.p_im_kpa.forEach((p, j) => {
      const cell = at.get(`${n}|${p}`);
      g.fillStyle = cell && cell.eta_v != null ? colour(cell.eta_v, lo, hi) : "#eef0f3";
      g.fillRect(L + i * cw + 0.5, h - B - (j + 1) * ch + 0.5, cw - 1, ch - 1);
    });
  });
  g.fillStyle = "#6b7280"; g.textAlign = "right";
  const every = Math.max(1, Math.ceil(np / ((h - T - B) / 14)));
  m.p_im_kpa.forEach((p, j) => { if (j % every === 0) g.fillText(String(p), L - 4, h - B - (j + 0.5) * ch + 4); });
  g.textAlign = "center"; g.fillText("speed [rpm]", (L + w - R) / 2, h - 4);
  g.save(); g.translate(11, (T + h - B) / 2); g.rotate(-Math.PI / 2); g.fillText("p_im [kPa]", 0, 0); g.restore();
  for (let k = 0; k < 50; k++) { g.fillStyle = colour(lo + (hi - lo) * k / 49, lo, hi); g.fillRect(w - R + 12, h - B - (k + 1) * (h - T - B) / 50, 12, (h - T - B) / 50 + 1); }
  g.fillStyle = "#6b7280"; g.textAlign = "left";
  g.fillText(hi.toFixed(3), w - R + 27, T + 10); g.fillText(lo.toFixed(3), w - R + 27, h - B); g.fillText("eta_v", w - R + 27, (T + h - B) / 2);
}

// ---------------------------------------------------------------- results
function renderResults() {
  const tb = document.querySelector("#results tbody");
  tb.textContent = "";
  for (const r of (S.results && S.results.results) || []) {
    const fig = r.figure ? el("a", { href: `/figure/${encodeURIComponent(r.sweep_id)}`, target: "_blank", rel: "noopener", text: "eta_v up/down" }) : "-";
    const extra = r.figure ? [" ", el("a", { href: `/figure/${encodeURIComponent(r.sweep_id)}?kind=tracking`, target: "_blank", rel: "noopener", text: "tracking" })] : [];
    const verdict = el("td", { class: "verdict-" + r.verdict, text: r.verdict, title: r.reason || "" });
    tb.append(el("tr", {}, el("td", { text: r.sweep_id }), el("td", { text: num(r.speed_rpm, 0) }),
      el("td", { text: `${num(r.ivo_deg, 0)}/${num(r.evc_deg, 0)}` }), el("td", { text: num(r.t_ramp_s, 0) }), verdict,
      el("td", { text: num(r.rmse_pct, 2) }), el("td", { text: num(r.mae_pct, 2) }), el("td", { text: num(r.hysteresis_rms_pct, 2) }),
      el("td", {}, fig, ...extra)));
  }
}

// ---------------------------------------------------------------- commands
let pending = null;
function askCommand(name) {
  pending = name;
  $("cmd-name").textContent = name;
  $("cmd-form").hidden = false;
  $("cmd-credential").focus();
}

async function sendCommand(ev) {
  ev.preventDefault();
  const name = pending, cred = $("cmd-credential"), reply = $("cmd-reply");
  if (!name) return;
  $("cmd-send").disabled = true;
  reply.className = ""; reply.textContent = `${name}: sending ...`;
  try {
    const r = await fetch(`/api/command/${name}`, { method: "POST", credentials: "same-origin",
      headers: { "Content-Type": "application/json", "X-Cellctl-Token": TOKEN },
      body: JSON.stringify({ credential: cred.value, reason: $("cmd-reason").value }) });
    const body = await r.json();
    if (body.ok) { reply.className = "ok"; reply.textContent = `${name}: ${body.message} (state ${body.state})`; }
    else { reply.className = "refused"; reply.textContent = `${name} refused: ${body.error || JSON.stringify(body)}`; }
    if (body.ok) { $("cmd-form").hidden = true; pending = null; }
  } catch (e) {
    reply.className = "refused"; reply.textContent = `${name}: the console did not answer (${e})`;
  } finally {
    $("cmd-send").disabled = false;
    cred.value = "";  // asked for again next time: never kept by the page
  }
}

document.addEventListener("DOMContentLoaded", () => {
  document.querySelectorAll("#commands button").forEach((b) => b.addEventListener("click", () => askCommand(b.dataset.cmd)));
  $("cmd-form").addEventListener("submit", sendCommand);
  $("cmd-cancel").addEventListener("click", () => { $("cmd-form").hidden = true; pending = null; $("cmd-credential").value = ""; });
  $("cam-select").addEventListener("change", () => { dirty.add("map"); render(); });
  window.addEventListener("resize", () => { ["sweep", "map"].forEach((k) => dirty.add(k)); requestAnimationFrame(render); });
  connect();
});
