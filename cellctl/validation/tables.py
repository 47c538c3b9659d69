"""Terminal tables of the validation study and the benchmarks (rich)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path


def _f(x, fmt: str = "{:.2f}") -> str:
    return "-" if x is None else fmt.format(x)


def index_rows(rows) -> dict[tuple, dict]:
    """``{(speed, ramp_s, smoothing, ramp_down_s, method, ramp): row}``."""
    return {(float(r["speed_rpm"]), float(r["ramp_s"]), float(r["smoothing"]), r.get("ramp_down_s"),
             r["method"], r["ramp"]): r for r in rows}


def seed_count(d: Mapping) -> int:
    """Noise seeds per grid case of a study's JSON (1 before ``--seeds`` existed)."""
    return max(1, int((d.get("config") or {}).get("seeds") or 1))


def grid_rows(d: Mapping) -> list:
    """The rows the grid tables show: medians over the seeds (``summary``), else the rows."""
    return d.get("summary") or d["rows"]


def first_seed_rows(d: Mapping) -> list:
    """The rows of the first seed: the smoothing study and the asymmetric case run on it alone."""
    first = int((d.get("config") or {}).get("seed") or 0)
    return [r for r in d["rows"] if int(r.get("seed", first)) == first]


def pass_count(row: Mapping | None) -> str:
    """``k/N`` seeds meeting the measure of success, from a summary row."""
    if not row or row.get("seeds") is None:
        return "-"
    return f"{row['passes']}/{row['seeds']}"


def confidence_verdict(row: Mapping | None, confidence: float) -> str:
    from cellctl.validation.spread import meets_with_confidence

    if not row or row.get("seeds") is None:
        return "fail"
    return "pass" if meets_with_confidence(row["passes"], row["seeds"], confidence) else "fail"


def single_ramp_mae(idx, speed, ramp_s, f, method, down=None):
    """Worse of the up- and down-ramp MAE [%] (``None`` if either is missing)."""
    v = [idx.get((speed, ramp_s, f, down, method, r), {}).get("mae_pct") for r in ("up", "down")]
    return None if any(x is None for x in v) else max(v)


def _ramp_or_more(rec: Mapping | None) -> str:
    """A recommendation's ramp [s], "> longest tested" when none passed, "-" when absent."""
    if not rec:
        return "-"
    if rec.get("ramp_s") is not None:
        return _f(rec["ramp_s"], "{:g}")
    return f"> {max(rec.get('tested_ramps_s') or [0]):g}"


def print_report(d: Mapping, out: Path | None = None, console=None) -> None:
    from rich import box
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from cellctl.validation.recommend import passes
    from sweeps.metrics import covers_sweep

    console = console or Console()
    notes_partial = []
    f = 0.2 if 0.2 in d["config"]["smoothings"] else float(d["config"]["smoothings"][0])
    n_seeds, conf = seed_count(d), float(d["config"].get("confidence", 0.95))
    idx = index_rows(grid_rows(d))
    grid = sorted({(float(r["speed_rpm"]), float(r["ramp_s"])) for r in d["rows"]
                   if r.get("ramp_down_s") is None and r.get("kind") in ("grid", "extension")
                   and float(r["smoothing"]) == f})
    prof = (d.get("config") or {}).get("profile", "ideal")
    t = Table(title=f"Validation, {d['engine']} ({prof} profile), smoothing {f:g}: dual-ramp-averaged eta_v "
                    "error vs steady state [%]", box=box.SIMPLE_HEAD, padding=(0, 1))
    t.add_column("rpm", justify="right")
    t.add_column("ramp s", justify="right")
    for m in ("act", "obs", "TLC", "UIE", "MAF"):
        t.add_column(f"{m}\nRMSE", justify="right")
        t.add_column(f"{m}\nMAE", justify="right")
    t.add_column("obs\nDRA", justify="right")
    t.add_column("TLC\nDRA", justify="right")
    t.add_column("ref.\ncovers", justify="right")
    if n_seeds > 1:
        t.title += f" (median of {n_seeds} seeds)"
        t.add_column("obs worst\nRMSE", justify="right")
        t.add_column("obs worst\nMAE", justify="right")
        t.add_column("obs\nk/N", justify="right")
    s1 = Table(title="Single ramps: MAE [%] of observer and MAF-based eta_v, and MAF / observer",
               box=box.SIMPLE_HEAD, padding=(0, 1))
    for col in ("rpm", "ramp s", "obs\nup", "obs\ndown", "MAF\nup", "MAF\ndown", "MAF/obs\nup",
                "MAF/obs\ndown"):
        s1.add_column(col, justify="right")
    failed_at = {(float(c["case"]["speed_rpm"]), float(c["case"]["ramp_s"])): c["failure"]
                 for c in d["cases"] if c["failure"] and c["case"]["ramp_down_s"] is None
                 and float(c["case"]["smoothing"]) == f}
    for speed, ramp in sorted(set(grid) | set(failed_at)):
        if (speed, ramp) in failed_at and (speed, ramp) not in grid:
            t.add_row(f"{speed:g}", f"{ramp:g}", "[red]failed[/]", *[""] * 12)
            continue
        g = lambda m, meas, rr="dra": idx.get((speed, ramp, f, None, m, rr), {}).get(meas)  # noqa: E731
        cells = [_f(g(m, meas)) for m in ("actual", "observer", "observer_tlc", "observer_uie", "maf")
                 for meas in ("rmse_pct", "mae_pct")]
        cov = g("observer", "reference_coverage")
        ok = passes(g("observer", "rmse_pct"), g("observer", "mae_pct"), cov)
        ok_tlc = passes(g("observer_tlc", "rmse_pct"), g("observer_tlc", "mae_pct"), cov)
        more = []
        if n_seeds > 1:  # the confidence criterion decides; medians shown, the worst beside
            row = idx.get((speed, ramp, f, None, "observer", "dra"))
            ok = confidence_verdict(row, conf) == "pass"
            ok_tlc = confidence_verdict(idx.get((speed, ramp, f, None, "observer_tlc", "dra")), conf) == "pass"
            more = [_f(g("observer", "rmse_pct_worst")), _f(g("observer", "mae_pct_worst")), pass_count(row)]
        partial = not covers_sweep(cov)
        fail = "[red]fail: partial ref.[/]" if partial else "[red]fail[/]"
        t.add_row(f"{speed:g}", f"{ramp:g}", *cells, "[green]pass[/]" if ok else fail,
                  ("[green]pass[/]" if ok_tlc else fail) if g("observer_tlc", "mae_pct") is not None else "-",
                  _coverage_cell(cov), *more)
        if partial:
            notes_partial.append((speed, ramp, cov))
        o_up, o_dn = g("observer", "mae_pct", "up"), g("observer", "mae_pct", "down")
        m_up, m_dn = g("maf", "mae_pct", "up"), g("maf", "mae_pct", "down")
        ratio = lambda a, b: "-" if not a or b is None else f"{b / a:.1f}x"  # noqa: E731
        s1.add_row(f"{speed:g}", f"{ramp:g}", _f(o_up), _f(o_dn), _f(m_up), _f(m_dn),
                   ratio(o_up, m_up), ratio(o_dn, m_dn))
    console.print(t)
    for speed, ramp, cov in notes_partial:
        console.print(f"  [red]{speed:g} rpm, {ramp:g} s: the steady-state reference covers only "
                      f"{100 * cov:.0f} % of the swept p_im grid (the engine does not settle on the rest): "
                      "not a pass[/]")
    console.print(s1)
    print_controller_table(d, console)
    for (speed, ramp), why in sorted(failed_at.items()):
        if (speed, ramp) not in grid:
            console.print(f"  [red]{speed:g} rpm, {ramp:g} s failed[/]: {escape(why)}")

    in_seeds = f" in >= {conf * 100:g} % of {n_seeds} seeds" if n_seeds > 1 else ""
    t = Table(title=f"Recommended ramp time (DRA meets RMSE < 1 %, MAE < 2 %{in_seeds}) and what one sweep saves",
              box=box.SIMPLE_HEAD, padding=(0, 1))
    for col in ("rpm", "observer\nramp s", "sweep s", "saved vs\nsteady", "saved vs\nslow dual",
                "saved vs\nslow single", "MAF-only\nramp s", "obs + TLC\nramp s") + (
                    ("obs\nk/N", "obs worst\nRMSE / MAE", "MAF\nk/N") if n_seeds > 1 else ()):
        t.add_column(col, justify="right")
    notes = []
    for rec in d["recommended"]:
        o, m = rec.get("observer") or {}, rec.get("maf") or {}
        s = o.get("savings") or {}
        pct = lambda k: (f"{s[k]['saving_pct']:.1f} %" if k in s else "-")  # noqa: E731
        t.add_row(f"{rec['speed_rpm']:g}", _f(o.get("ramp_s"), "{:g}"), _f(o.get("sweep_s"), "{:g}"),
                  pct("steady_state"), pct("slow_dual"), pct("slow_single"),
                  _ramp_or_more(m), _ramp_or_more(rec.get("observer_tlc")),
                  *((_kn(o), f"{_f(o.get('rmse_pct_worst'))} / {_f(o.get('mae_pct_worst'))}", _kn(m))
                    if n_seeds > 1 else ()))
        for who, r in (("observer", o), ("MAF-only", m)):
            if r.get("note"):
                notes.append(f"{rec['speed_rpm']:g} rpm, {who}: {r['note']}")
    console.print(t)
    for speed, why in (d.get("extension_stopped") or {}).items():
        notes.append(f"{float(speed):g} rpm: longer ramps not tried: {why}")
    for n in notes:
        console.print(f"  {escape(n)}")

    idx = index_rows(first_seed_rows(d))  # the smoothing study runs on the first seed
    smooth = [r for r in d["rows"] if r.get("kind") == "smoothing" or
              (r.get("ramp_down_s") is None and r["ramp"] == "dra")]
    study = {(float(r["speed_rpm"]), float(r["ramp_s"])) for r in d["rows"] if r.get("kind") == "smoothing"}
    if study:
        fs = sorted({float(r["smoothing"]) for r in smooth
                     if (float(r["speed_rpm"]), float(r["ramp_s"])) in study})
        t = Table(title="Smoothing study: DRA MAE [%] (observer / MAF)", box=box.SIMPLE_HEAD)
        t.add_column("speed rpm", justify="right")
        t.add_column("ramp s", justify="right")
        for fv in fs:
            t.add_column(f"f = {fv:g}", justify="right")
        for speed, ramp in sorted(study):
            cells = []
            for fv in fs:
                o = idx.get((speed, ramp, fv, None, "observer", "dra"), {}).get("mae_pct")
                m = idx.get((speed, ramp, fv, None, "maf", "dra"), {}).get("mae_pct")
                cells.append(f"{_f(o)} / {_f(m)}")
            t.add_row(f"{speed:g}", f"{ramp:g}", *cells)
        console.print(t)

    if d.get("asymmetric"):
        t = Table(title="Asymmetric ramps: DRA error [%], asymmetric vs symmetric twin", box=box.SIMPLE_HEAD)
        for col in ("rpm", "up/down\ns", "obs\nRMSE", "obs\nMAE", "obs sym\nMAE",
                    "MAF\nRMSE", "MAF\nMAE", "MAF sym\nMAE"):
            t.add_column(col, justify="right")
        for a in d["asymmetric"]:
            o, m = a["observer"], a["maf"]
            t.add_row(f"{a['speed_rpm']:g}", f"{a['ramp_up_s']:g}/{a['ramp_down_s']:g}",
                      _f(o["asymmetric"]["rmse_pct"]), _f(o["asymmetric"]["mae_pct"]),
                      _f((o["symmetric"] or {}).get("mae_pct")),
                      _f(m["asymmetric"]["rmse_pct"]), _f(m["asymmetric"]["mae_pct"]),
                      _f((m["symmetric"] or {}).get("mae_pct")))
        console.print(t)

    comp, title = comparison_for(d)
    if comp:
        t = Table(title=title, box=box.SIMPLE_HEAD)
        for col in ("finding", "thesis", "this run"):
            t.add_column(col)
        for row in comp:
            t.add_row(*map(escape, row))
        console.print(t)
    failed = [c for c in d["cases"] if c["failure"]]
    for c in failed:
        if (float(c["case"]["speed_rpm"]), float(c["case"]["ramp_s"])) in failed_at \
                and c["case"]["ramp_down_s"] is None and float(c["case"]["smoothing"]) == f:
            continue
        cs = c["case"]
        console.print(f"[red]case failed[/]: {cs['speed_rpm']:g} rpm, {cs['ramp_s']:g} s, "
                      f"f={cs['smoothing']:g}: {escape(c['failure'])}")
    sim = sum(c["simulated_s"] for c in d["cases"] if c["simulated_s"] is not None)
    console.print(f"{len(d['cases'])} sweeps ({sim / 60:.0f} min simulated) in {d['wall_s']:.0f} s "
                  f"wall on {d['workers']} worker(s); {len(failed)} failed.")
    if out is not None:
        console.print(f"figures, validation.json and ramp_times.toml (campaign snippet) in {out}")


#: the figures ``cellctl bench`` prints, per benchmark: (key, label, format)
BENCH_FIGURES = {
    "simulator": [("realtime_factor", "simulator, 100 Hz Python control loop [x real time]", "{:.0f}"),
                  ("kernel_realtime_factor", "simulator kernel alone [x real time]", "{:.0f}"),
                  ("us_per_period", "wall time per 10 ms control period [us]", "{:.0f}")],
    "analysis": [("realtime_factor", "analyze_sweep, 1 kHz, 270 s sweep [x real time]", "{:.0f}"),
                 ("analyze_s_median", "analyze_sweep wall time per sweep [s]", "{:.3f}"),
                 ("filterpy_ratio", "manifold AEKF speed-up over plain filterpy [x]", "{:.0f}")],
    "demo_campaign": [("wall_s", "cellctl demo campaign, end to end [s]", "{:.1f}"),
                      ("sweeps", "sweeps recorded and analysed", "{}"),
                      ("simulated_s", "simulated cell time [s]", "{:.0f}")],
    "control_loop": [("period_ms_p50", "100 Hz loop at real time: period p50 [ms]", "{:.2f}"),
                     ("period_ms_p99", "100 Hz loop: period p99 [ms]", "{:.2f}"),
                     ("jitter_ms_p50", "period jitter abs(period - 10 ms) p50 [ms]", "{:.3f}"),
                     ("jitter_ms_p99", "100 Hz loop: period jitter p99 [ms]", "{:.2f}"),
                     ("compute_ms_p99", "read + control step + apply p99 [ms]", "{:.2f}"),
                     ("late_periods", "periods longer than 20 ms (of 6000)", "{}")],
    "control_loop_observer": [
        ("period_ms_p99", "same loop, online observer running: period p99 [ms]", "{:.2f}"),
        ("jitter_ms_p50", "with observer: period jitter p50 [ms]", "{:.3f}"),
        ("jitter_ms_p99", "with observer: period jitter p99 [ms]", "{:.2f}"),
        ("compute_ms_p99", "with observer: read + step + apply + hand-over p99 [ms]", "{:.2f}"),
        ("late_periods", "with observer: periods longer than 20 ms (of 6000)", "{}"),
        ("observer_runs", "observer: chain runs / eta_v points / dropped chunks", "{}")],
    "observer_runs": [
        ("run_ms_p50_at_30s", "observer run on 10 new samples, 30 s into a sweep: p50 [ms]", "{:.2f}"),
        ("run_ms_p50_at_600s", "observer run on 10 new samples, 600 s in: p50 [ms]", "{:.2f}"),
        ("run_ms_max_at_600s", "observer run on 10 new samples, 600 s in: max of 20 [ms]", "{:.2f}")],
    "zenoh_status": [("latency_ms_p50", "zenoh status query, 2 processes, loopback: p50 [ms]", "{:.3f}"),
                     ("latency_ms_p99", "zenoh status query: p99 [ms]", "{:.3f}")],
    "console_latency": [("latency_ms_p50", "console: zenoh put to browser page, 2 processes: p50 [ms]", "{:.1f}"),
                        ("latency_ms_p99", "console: zenoh put to browser page: p99 [ms]", "{:.1f}"),
                        ("latency_ms_n", "console: messages timed in the page", "{}")],
}


def print_controller_table(d: Mapping, console) -> None:
    """Per case: the feed-forward, how well the PIDs tracked the target, the up/down rate
    asymmetry that DRA with MAF alone cannot cancel, and the calibration the analysis used."""
    from rich import box
    from rich.table import Table

    cases = [c for c in d["cases"] if not c["failure"] and c.get("extra")]
    if not cases:
        return
    t = Table(title="Controller and calibration per sweep (what a real cell has: learned feed-forward, "
                    "identified thermocouple lag)", box=box.SIMPLE_HEAD, padding=(0, 1))
    for col in ("rpm", "ramp s", "ff", "tracking\nRMS %", "rate\nasym. %", "tau air/im\ns", "V1/V2/V3\nx meas."):
        t.add_column(col, justify="right")
    for c in sorted(cases, key=lambda c: (c["case"]["speed_rpm"], c["case"]["ramp_s"],
                                          c["case"]["ramp_down_s"] or 0.0)):
        cs, x = c["case"], c["extra"]
        down = "" if cs["ramp_down_s"] is None else f"/{cs['ramp_down_s']:g}"
        vf = x.get("volume_factors") or []
        t.add_row(f"{cs['speed_rpm']:g}", f"{cs['ramp_s']:g}{down}", str(x.get("feedforward", cs.get("feedforward", "-"))),
                  _f(x.get("tracking_rms_pct")), _f(x.get("rate_asymmetry_pct")),
                  f"{_f(x.get('tc_tau_air_s'))}/{_f(x.get('tc_tau_im_s'))}",
                  "/".join(f"{v:.2f}" for v in vf) or "-")
    console.print(t)


def bench_rows(res: Mapping) -> list[tuple[str, str]]:
    """(label, value) of every figure of a ``cellctl bench`` result."""
    rows = []
    for name, figs in BENCH_FIGURES.items():
        if name not in res:
            continue
        if "error" in res[name]:
            rows.append((name, f"error: {res[name]['error']}"))
            continue
        if "skipped" in res[name]:
            rows.append((name, f"skipped: {res[name]['skipped']}"))
            continue
        for key, label, fmt in figs:
            v = res[name].get(key)
            if key == "observer_runs" and v is not None:
                v = f"{v} / {res[name].get('observer_points')} / {res[name].get('observer_dropped_chunks')}"
            rows.append((label, "-" if v is None else fmt.format(v)))
    return rows


def print_bench(res: Mapping, console=None) -> None:
    from rich import box
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    m = res.get("machine", {})
    t = Table(title=f"cellctl bench: {m.get('cpus')} CPU(s), {m.get('cpu', '')}, Python {m.get('python')}, "
                    f"load average {m.get('loadavg_1m', float('nan')):.1f} -> "
                    f"{m.get('loadavg_1m_end', float('nan')):.1f}", box=box.SIMPLE_HEAD)
    t.add_column("figure")
    t.add_column("value", justify="right")
    from rich.markup import escape

    for label, value in bench_rows(res):
        t.add_row(escape(label), escape(value))
    console.print(t)


def _coverage_cell(coverage: float | None) -> str:
    """The reference's share of the swept grid [%] ("-": not recorded)."""
    return "-" if coverage is None else f"{100 * coverage:.0f} %"


def markdown_report(d: Mapping) -> str:
    """The study as Markdown tables (what ``--out`` writes to ``validation.md``)."""
    from cellctl.validation.recommend import passes
    from sweeps.metrics import covers_sweep

    f = 0.2 if 0.2 in d["config"]["smoothings"] else float(d["config"]["smoothings"][0])
    n_seeds, conf = seed_count(d), float(d["config"].get("confidence", 0.95))
    idx = index_rows(grid_rows(d))
    g = lambda n, r, m, meas, rr="dra", ff=f, dn=None: idx.get((n, r, ff, dn, m, rr), {}).get(meas)  # noqa: E731
    grid = sorted({(float(r["speed_rpm"]), float(r["ramp_s"])) for r in d["rows"]
                   if r.get("ramp_down_s") is None and r.get("kind") in ("grid", "extension")
                   and float(r["smoothing"]) == f})
    spread = n_seeds > 1
    pert = float(d["config"].get("perturb") or 0.0)
    over = (f" Median over {n_seeds} noise seeds{f' (engine parameters perturbed by +/-{pert * 100:g} % per seed)' if pert else ''}; "
            f"worst = the worst seed; k/N = seeds meeting RMSE < 1 % and MAE < 2 %, pass = in at least "
            f"{conf * 100:g} % of them." if spread else "")
    out = [f"Engine `{d['engine']}`, {(d.get('config') or {}).get('profile', 'ideal')} profile, smoothing {f:g}. Errors of eta_v against the simulator's "
           f"steady state [%], RMSE / MAE (MAE = max |e|, (8.7)).{over}", "",
           "| rpm | ramp s | actual DRA | observer DRA | observer + TLC DRA | UIE DRA | MAF DRA "
           "| observer up / down MAE | MAF up / down MAE | observer DRA | observer + TLC DRA | reference covers |"
           + (" observer DRA worst | observer k/N | observer + TLC k/N | MAF k/N |" if spread else ""),
           "|---:|---:|---:|---:|---:|---:|---:|---:|---:|:---:|:---:|---:|" + ("---:|---:|---:|---:|" if spread else "")]
    for n, r in grid:
        pair = lambda m, sfx="": f"{_f(g(n, r, m, 'rmse_pct' + sfx))} / {_f(g(n, r, m, 'mae_pct' + sfx))}"  # noqa: E731
        ud = lambda m: f"{_f(g(n, r, m, 'mae_pct', 'up'))} / {_f(g(n, r, m, 'mae_pct', 'down'))}"  # noqa: E731
        cov = g(n, r, "observer", "reference_coverage")
        ok = passes(g(n, r, "observer", "rmse_pct"), g(n, r, "observer", "mae_pct"), cov)
        ok_tlc = passes(g(n, r, "observer_tlc", "rmse_pct"), g(n, r, "observer_tlc", "mae_pct"), cov)
        row, row_tlc = (idx.get((n, r, f, None, m, "dra")) for m in ("observer", "observer_tlc"))
        if spread:  # the confidence criterion decides; the medians are shown
            ok = confidence_verdict(row, conf) == "pass"
            ok_tlc = confidence_verdict(row_tlc, conf) == "pass"
        fail = "fail (partial reference)" if not covers_sweep(cov) else "fail"
        tlc_verdict = "-" if g(n, r, "observer_tlc", "mae_pct") is None else ("pass" if ok_tlc else fail)
        line = (f"| {n:g} | {r:g} | {pair('actual')} | {pair('observer')} | {pair('observer_tlc')} "
                f"| {pair('observer_uie')} | {pair('maf')} | {ud('observer')} | {ud('maf')} "
                f"| {'pass' if ok else fail} | {tlc_verdict} | {_coverage_cell(cov)} |")
        if spread:
            line += (f" {pair('observer', '_worst')} | {pass_count(row)} | {pass_count(row_tlc)} "
                     f"| {pass_count(idx.get((n, r, f, None, 'maf', 'dra')))} |")
        out.append(line)
    failed = [c for c in d["cases"] if c["failure"]]
    if failed:
        out += ["", "Failed sweeps (no figures):", ""]
    for c in failed:
        cs = c["case"]
        down = "" if cs["ramp_down_s"] is None else f"/{cs['ramp_down_s']:g}"
        out.append(f"- {cs['speed_rpm']:g} rpm, {cs['ramp_s']:g}{down} s, f={cs['smoothing']:g} "
                   f"({cs['kind']}): {c['failure']}")
    in_seeds = f" in at least {conf * 100:g} % of {n_seeds} seeds" if spread else ""
    out += ["", f"Recommended ramp time: shortest tested ramp whose DRA meets RMSE < 1 % and MAE < 2 %{in_seeds} "
            "(and every longer one does too); one sweep = 2 x 10 s low hold + 10 s high hold + 2 ramps.", "",
            "| rpm | observer ramp s | sweep s | saved vs 60 x 120 s steady state | vs dual slow ramp (20 min) "
            "| vs single slow ramp | MAF-only ramp s | observer + TLC ramp s |"
            + (" observer k/N | observer RMSE / MAE median | worst | MAF-only k/N |" if spread else ""),
            "|---:|---:|---:|---:|---:|---:|---:|---:|" + ("---:|---:|---:|---:|" if spread else "")]
    notes = []
    for rec in d["recommended"]:
        o, m = rec.get("observer") or {}, rec.get("maf") or {}
        s = o.get("savings") or {}
        sv = lambda k: (f"{s[k]['t_save_s'] / 60:.1f} min ({s[k]['saving_pct']:.1f} %)" if k in s else "-")  # noqa: E731
        line = (f"| {rec['speed_rpm']:g} | {_f(o.get('ramp_s'), '{:g}')} | {_f(o.get('sweep_s'), '{:g}')} "
                f"| {sv('steady_state')} | {sv('slow_dual')} | {sv('slow_single')} | {_ramp_or_more(m)} "
                f"| {_ramp_or_more(rec.get('observer_tlc'))} |")
        if spread:
            line += (f" {_kn(o)} | {_f(o.get('rmse_pct'))} / {_f(o.get('mae_pct'))} "
                     f"| {_f(o.get('rmse_pct_worst'))} / {_f(o.get('mae_pct_worst'))} | {_kn(m)} |")
        out.append(line)
        for who, r in (("observer", o), ("MAF-only", m)):
            if r.get("note"):
                notes.append(f"- {rec['speed_rpm']:g} rpm, {who}: {r['note']}")
    for speed, why in (d.get("extension_stopped") or {}).items():
        notes.append(f"- {float(speed):g} rpm: longer ramps not tried: {why}")
    if notes:
        out += [""] + notes
    study = sorted({(float(r["speed_rpm"]), float(r["ramp_s"])) for r in d["rows"] if r.get("kind") == "smoothing"})
    idx0 = index_rows(first_seed_rows(d))  # the smoothing study runs on the first seed
    g = lambda n, r, m, meas, rr="dra", ff=f, dn=None: idx0.get((n, r, ff, dn, m, rr), {}).get(meas)  # noqa: E731
    if study:
        if spread:
            out += ["", "Smoothing study and asymmetric case: first seed only."]
        fs = sorted({float(r["smoothing"]) for r in d["rows"] if r.get("ramp_down_s") is None
                     and (float(r["speed_rpm"]), float(r["ramp_s"])) in study})
        out += ["", "Smoothing study: DRA MAE [%], observer / MAF-based.", "",
                "| rpm | ramp s | " + " | ".join(f"f = {x:g}" for x in fs) + " |",
                "|---:|---:|" + "---:|" * len(fs)]
        for n, r in study:
            cells = [f"{_f(g(n, r, 'observer', 'mae_pct', ff=x))} / {_f(g(n, r, 'maf', 'mae_pct', ff=x))}"
                     for x in fs]
            out.append(f"| {n:g} | {r:g} | " + " | ".join(cells) + " |")
    if d.get("asymmetric"):
        out += ["", "Asymmetric ramps: DRA RMSE / MAE [%], beside the symmetric sweep with the same up-ramp.", "",
                "| rpm | up / down s | observer | observer, symmetric | MAF-based | MAF-based, symmetric |",
                "|---:|---:|---:|---:|---:|---:|"]
        for a in d["asymmetric"]:
            pr = lambda e: "-" if not e else f"{_f(e['rmse_pct'])} / {_f(e['mae_pct'])}"  # noqa: E731
            out.append(f"| {a['speed_rpm']:g} | {a['ramp_up_s']:g} / {a['ramp_down_s']:g} "
                       f"| {pr(a['observer']['asymmetric'])} | {pr(a['observer']['symmetric'])} "
                       f"| {pr(a['maf']['asymmetric'])} | {pr(a['maf']['symmetric'])} |")
    comp, title = comparison_for(d)
    if comp:
        out += ["", f"{title}:", "",
                "| finding | thesis | this run |", "|---|---|---|"]
        out += [f"| {a} | {b} | {c} |" for a, b, c in comp]
    sim = sum(c["simulated_s"] for c in d["cases"] if c["simulated_s"] is not None)
    out += ["", f"{len(d['cases'])} sweeps ({sim / 60:.0f} min simulated) in {d['wall_s']:.0f} s wall time "
            f"on {d['workers']} worker process(es); {len(failed)} failed."]
    return "\n".join(out) + "\n"


def _kn(rec: Mapping) -> str:
    """``k/N`` at the recommended ramp, or at the longest tested one when none qualifies."""
    counts = rec.get("pass_counts") or []
    if rec.get("ramp_s") is not None:
        return f"{rec.get('passes')}/{rec.get('seeds')}"
    if counts:
        ramp, k, n = counts[-1]
        return f"{k}/{n} at {ramp:g} s"
    return "-"


def comparison_for(d: Mapping) -> tuple[list[tuple[str, str, str]], str]:
    """The thesis findings this study is held against, and the table's title: its real
    engine (chapter 9) on the cell profile, its simulation (chapter 8) on the ideal one."""
    if (d.get("config") or {}).get("profile", "ideal") == "cell":
        return real_engine_comparison(d), "Beside the thesis's real engine (its chapter 9)"
    return thesis_comparison(d), "Beside the thesis's simulation study (its chapter 8; method.md 5)"


#: the thesis's real-engine findings (1.0 l GTDI, Sec. 9.4) the cell profile is held against
THESIS_REAL = {
    "dra_30": "fails: a sharp rise of the error below 60 s (Sec. 9.4.2, Fig. 9.19/9.20)",
    "dra_60": "MAE < 2 % after DRA (Sec. 9.4.1)",
    "dra_120": "meets RMSE < 1 %, MAE < 2 % above 2000 rpm (Sec. 9.4.4)",
    "single_60": "significant, largest at low p_im (Fig. 9.17/9.18)",
    "maf_ratio": "almost identical on symmetric ramps (Sec. 9.4.3, Fig. 9.25/9.26)",
    "min_ramp": "120 s above 2000 rpm; ~300 s at 1000 rpm (Sec. 8.4.5, 9.4.4)",
    "asymmetric": "MAF-only DRA needs equal up/down rates; the observer does not (Sec. 9.4.3)",
}


def _verdict(rmse, mae) -> str:
    if rmse is None or mae is None:
        return "-"
    ok = rmse < 1.0 and mae < 2.0
    return f"{'passes' if ok else 'fails'}: {rmse:.2f} / {mae:.2f} %"


def real_engine_comparison(d: Mapping) -> list[tuple[str, str, str]]:
    """(finding, thesis real engine, this run) for the calibration targets of the cell profile."""
    f = 0.2 if 0.2 in d["config"]["smoothings"] else float(d["config"]["smoothings"][0])
    idx = index_rows(grid_rows(d))
    g = lambda n, r, m, meas, rr="dra", down=None: idx.get((n, r, f, down, m, rr), {}).get(meas)  # noqa: E731
    rows = []
    n = 3000.0
    n_seeds, conf = seed_count(d), float(d["config"].get("confidence", 0.95))
    for r, key in ((30.0, "dra_30"), (60.0, "dra_60"), (120.0, "dra_120")):
        if g(n, r, "observer", "mae_pct") is not None:
            text = _verdict(g(n, r, "observer", "rmse_pct"), g(n, r, "observer", "mae_pct"))
            if n_seeds > 1:  # the verdict of the confidence criterion, the median beside it
                row = idx.get((n, r, f, None, "observer", "dra"))
                text = (f"{'passes' if confidence_verdict(row, conf) == 'pass' else 'fails'} in "
                        f"{pass_count(row)} seeds: median {text.split(': ', 1)[-1]}, worst "
                        f"{_f(g(n, r, 'observer', 'rmse_pct_worst'))} / {_f(g(n, r, 'observer', 'mae_pct_worst'))} %")
            rows.append((f"observer DRA RMSE / MAE, 3000 rpm, {r:g} s", THESIS_REAL[key], text))
    up, dn = g(n, 60.0, "observer", "mae_pct", "up"), g(n, 60.0, "observer", "mae_pct", "down")
    if up is not None and dn is not None:
        rows.append(("observer single-ramp MAE, 3000 rpm, 60 s", THESIS_REAL["single_60"],
                     f"up {up:.2f} %, down {dn:.2f} %"))
    ratios = []
    for r in (60.0, 120.0):
        om, fm = g(n, r, "maf", "mae_pct"), g(n, r, "observer", "mae_pct")
        if om and fm:
            ratios.append(f"{r:g} s: {om / fm:.2f}x")
    if ratios:
        rows.append(("MAF-only DRA MAE / observer DRA MAE, 3000 rpm", THESIS_REAL["maf_ratio"], ", ".join(ratios)))
    recs = {float(x["speed_rpm"]): x for x in d["recommended"]}
    if recs:
        txt = ", ".join(f"{s:g} rpm: {_f((x.get('observer') or {}).get('ramp_s'), '{:g} s')}"
                        for s, x in sorted(recs.items()))
        rows.append(("shortest observer ramp meeting RMSE < 1 %, MAE < 2 %", THESIS_REAL["min_ramp"], txt))
        tlc = ", ".join(f"{s:g} rpm: {_ramp_or_more(x.get('observer_tlc'))} s" for s, x in sorted(recs.items())
                        if x.get("observer_tlc"))
        if tlc:
            rows.append(("the same with the thermal-lag correction (beyond the thesis, sweeps.thermal_lag)",
                         "(further work: Sec. 9.4.3, 10.3)", tlc))
    for a in d.get("asymmetric") or []:
        o, m = a["observer"]["asymmetric"], a["maf"]["asymmetric"]
        rows.append((f"asymmetric {a['ramp_up_s']:g} s up / {a['ramp_down_s']:g} s down, {a['speed_rpm']:g} rpm",
                     THESIS_REAL["asymmetric"],
                     f"observer {_verdict(o['rmse_pct'], o['mae_pct'])}; MAF-only {_verdict(m['rmse_pct'], m['mae_pct'])}"))
    return rows


#: the thesis's simulation results that the study can be held against (method.md 5)
THESIS = {
    "obs_dra_mae": "0.4 %",
    "obs_single_mae": "up to 1.5 %",
    "mae_ratio": "~4x",
    "rmse_ratio": "~3x",
    "min_ramp": "~30 s (simulation); 120 s on the real engine above 2000 rpm",
    "low_speed": "errors much higher at 1000-2000 rpm; real engine: ~300 s at 1000 rpm",
    "smoothing": "f = 0.2 cuts the maximum error about threefold at 2000 rpm, RMSE unchanged",
}


def thesis_comparison(d: Mapping) -> list[tuple[str, str, str]]:
    """(finding, thesis, this run) for the headline results of the thesis's chapter 8."""
    f = 0.2 if 0.2 in d["config"]["smoothings"] else float(d["config"]["smoothings"][0])
    idx = index_rows(grid_rows(d))
    g = lambda n, r, m, meas, rr="dra", ff=f: idx.get((n, r, ff, None, m, rr), {}).get(meas)  # noqa: E731
    rows = []
    n, r = 3000.0, 30.0
    if g(n, r, "observer", "mae_pct") is not None:
        rows.append(("observer eta_v, DRA MAE, 3000 rpm, 30 s", THESIS["obs_dra_mae"],
                     f"{g(n, r, 'observer', 'mae_pct'):.2f} % (RMSE {g(n, r, 'observer', 'rmse_pct'):.2f} %)"))
        up, dn = g(n, r, "observer", "mae_pct", "up"), g(n, r, "observer", "mae_pct", "down")
        mu, md = g(n, r, "maf", "mae_pct", "up"), g(n, r, "maf", "mae_pct", "down")
        rows.append(("observer eta_v, single-ramp MAE, 3000 rpm, 30 s", THESIS["obs_single_mae"],
                     f"up {_f(up)} %, down {_f(dn)} %"))
        if up and dn and mu is not None and md is not None:
            rows.append(("MAF-based / observer MAE on single ramps, 3000 rpm, 30 s", "(not stated)",
                         f"up {mu / up:.1f}x, down {md / dn:.1f}x"))
        om, fm = g(n, r, "observer", "mae_pct"), g(n, r, "maf", "mae_pct")
        orm, frm = g(n, r, "observer", "rmse_pct"), g(n, r, "maf", "rmse_pct")
        if om and orm:
            rows.append(("MAF-based / observer, DRA, 3000 rpm, 30 s",
                         f"{THESIS['mae_ratio']} MAE, {THESIS['rmse_ratio']} RMSE",
                         f"{fm / om:.1f}x MAE, {frm / orm:.1f}x RMSE"))
    recs = {float(x["speed_rpm"]): x for x in d["recommended"]}
    if recs:
        txt = ", ".join(f"{s:g} rpm: {_f((x.get('observer') or {}).get('ramp_s'), '{:g} s')}"
                        for s, x in sorted(recs.items()))
        rows.append(("shortest observer ramp meeting RMSE < 1 %, MAE < 2 %", THESIS["min_ramp"], txt))
    study = sorted({(float(x["speed_rpm"]), float(x["ramp_s"])) for x in d["rows"] if x.get("kind") == "smoothing"})
    parts = []
    for sn, sr in study:
        m0 = idx.get((sn, sr, 0.0, None, "observer", "dra"), {}).get("mae_pct")
        m2 = idx.get((sn, sr, 0.2, None, "observer", "dra"), {}).get("mae_pct")
        if m0 and m2:
            parts.append(f"{sr:g} s: {m0:.2f} -> {m2:.2f} %")
    if parts:
        rows.append((f"observer DRA MAE, smoothing 0 -> 0.2, {study[0][0]:g} rpm", THESIS["smoothing"],
                     "; ".join(parts)))
    return rows
