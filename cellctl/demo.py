"""``cellctl demo``: a self-contained dry-run campaign on the simulated engine.

Runs the shipped ``campaigns/demo.toml`` through the whole daemon (pre-flight,
journal, executor, bridge with its in-process worker over zenoh, status server;
the progress display is itself a zenoh status client), then prints the resulting
eta_v curves beside the simulator's steady-state reference and their errors
(8.5)-(8.7) against the measure of success (RMSE < 1 %, MAE < 2 %).
"""

from __future__ import annotations

import json
import math
import socket
import time
from datetime import datetime, timezone
from pathlib import Path

SUCCESS_RMSE_PCT = 1.0
SUCCESS_MAE_PCT = 2.0


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _fmt(x, spec=".2f") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def reference_at(ref: dict, p_im_pa: float) -> float | None:
    """The stored reference curve's eta_v at ``p_im_pa``; None outside what it covers.

    A stored curve holds null where the steady state was not reached (JSON has no NaN),
    so those points are dropped, never interpolated through."""
    import numpy as np

    p = np.asarray([np.nan if v is None else v for v in ref.get("p_im_pa") or []], float)
    eta = np.asarray([np.nan if v is None else v for v in ref.get("eta_v") or []], float)
    if len(p) != len(eta):
        return None
    ok = np.isfinite(p) & np.isfinite(eta)
    if ok.sum() < 2 or not p[ok].min() <= p_im_pa <= p[ok].max():
        return None
    return float(np.interp(p_im_pa, p[ok], eta[ok]))


def result_tables(state_dir: Path):
    """(errors table, curves table) of a finished campaign, as rich Tables."""
    import numpy as np
    from rich.table import Table

    from cellctl.journal import Journal

    j = Journal.open(state_dir, readonly=True)
    rows = [s for s in j.sweeps() if s.status == "analysed" and s.superseded_by is None]
    err = Table(title="eta_v error against the simulator's steady state, dual-ramp averaged [%]",
                caption="success: observer RMSE < 1 % and MAE < 2 % (method.md 5)")
    for col in ("rpm", "ramp s", "observer RMSE", "observer MAE", "MAF-only RMSE", "MAF-only MAE",
                "up/down hyst.", "ref. covers", "success"):
        err.add_column(col, justify="right")
    curves = {}
    for s in rows:
        res = json.loads(Path(s.result_path).read_text())["result"] or {}
        e = res.get("errors") or {}
        obs = (e.get("observer") or {}).get("dra") or {}
        maf = (e.get("maf") or {}).get("dra") or {}
        # the reference is stored on the result's grid: its share of finite values is its
        # coverage of the sweep; a partial reference is never a success (issue 13, item 2)
        ref_eta = [v for v in ((res.get("reference") or {}).get("eta_v") or [])]
        cov = (sum(v is not None for v in ref_eta) / len(ref_eta)) if ref_eta else None
        ok = obs.get("rmse_pct") is not None and obs["rmse_pct"] < SUCCESS_RMSE_PCT and \
            obs.get("mae_pct") is not None and obs["mae_pct"] < SUCCESS_MAE_PCT and cov == 1.0
        h = (res.get("quality") or {}).get("hysteresis_rms_pct")
        err.add_row(f"{s.speed_rpm:g}", f"{s.t_ramp_s:g}", _fmt(obs.get("rmse_pct")),
                    _fmt(obs.get("mae_pct")), _fmt(maf.get("rmse_pct")), _fmt(maf.get("mae_pct")),
                    _fmt(h), "-" if cov is None else f"{100 * cov:.0f} %",
                    "[green]yes[/green]" if ok else "[red]no[/red]")
        p = np.asarray(res.get("p_im_pa") or [], float)
        eta = np.asarray([np.nan if v is None else v for v in
                          ((res.get("curves") or {}).get("observer") or {}).get("dra") or []], float)
        ref = res.get("reference") or {}
        curves[s.speed_rpm] = (p, eta, ref)
    cur = Table(title="eta_v curves: observer DRA / steady-state reference")
    cur.add_column("p_im [kPa]", justify="right")
    speeds = sorted(curves)
    for n in speeds:
        cur.add_column(f"{n:g} rpm", justify="right")
    if curves:
        finite = [c[0][np.isfinite(c[1])] for c in curves.values()]
        lo = min(f.min() for f in finite if len(f))
        hi = max(f.max() for f in finite if len(f))
        for p_q in np.linspace(lo, hi, 8):
            cells = []
            for n in speeds:
                p, eta, ref = curves[n]
                ok = np.isfinite(eta)
                if not ok.any() or p_q < p[ok].min() - 1.0 or p_q > p[ok].max() + 1.0:
                    cells.append("-")  # outside what this sweep covered
                    continue
                k = int(np.argmin(np.abs(np.where(ok, p, np.inf) - p_q)))
                r = reference_at(ref, float(p[k]))
                cells.append(f"{_fmt(float(eta[k]), '.3f')} / {_fmt(r, '.3f')}")
            cur.add_row(f"{p_q / 1e3:.0f}", *cells)
    return err, cur


CONSOLE_PACE = "x20"  # `cellctl demo --console`: slow enough to watch the sweeps grow


def run_demo(state_dir: Path | None = None, pace: str = "max", console=None, *, campaign_path=None,
             web_bind: str | None = None, web_keep_s: float = 600.0) -> str:
    """Run the demo campaign; with ``web_bind`` the live console is served beside it.

    Parameters
    ----------
    state_dir : Path, optional
        Default ``./cellctl-demo/<UTC time>``.
    pace : str
        max | realtime | xN.
    console : rich.console.Console, optional
    campaign_path : Path, optional
        Another campaign file in the demo's place (tests use a shorter one).
    web_bind : str, optional
        ``HOST:PORT`` of the web console (:class:`cellctl.console.ConsoleServer`); None: none.
    web_keep_s : float
        Seconds the web console keeps serving after the campaign (Ctrl-C ends it sooner).
    """
    from rich.console import Console

    from cellctl.campaign import demo_campaign_path, load_campaign
    from cellctl.commands.daemon import _run_daemon

    console = console or Console()
    camp = load_campaign(campaign_path or demo_campaign_path())
    sd = Path(state_dir) if state_dir else \
        Path.cwd() / "cellctl-demo" / datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    listen = [f"tcp/127.0.0.1:{free_loopback_port()}"]
    web = None
    if web_bind is not None:
        from cellctl.console import ConsoleServer

        web = ConsoleServer(camp.cell_id, listen[0], web_bind, state_dir=sd).start()
        console.print(f"console: [bold]{web.url}[/bold] (live page of this demo; pace {pace})", soft_wrap=True)
    t0 = time.monotonic()
    try:
        outcome, daemon = _run_daemon(camp, pace=pace, state_dir=sd, listen=listen, worker=True,
                                      report=True, console=console, over_zenoh=True, title="cellctl demo")
    except BaseException:
        if web is not None:
            web.stop()
        raise
    wall = time.monotonic() - t0
    _show_tables(daemon, outcome, wall, console)
    if web is not None:
        _keep_serving(web, web_keep_s, console)
    return outcome


def _keep_serving(web, keep_s: float, console) -> None:
    """The console stays up after the campaign so its final page can be read."""
    if keep_s > 0:
        console.print(f"console: still serving {web.url} for {keep_s:g} s after the campaign "
                      "(Ctrl-C to stop now)", soft_wrap=True)
        try:
            end = time.monotonic() + keep_s
            while time.monotonic() < end:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
    web.stop()


def _show_tables(daemon, outcome: str, wall: float, console) -> None:
    err, cur = result_tables(daemon.state_dir)
    console.print(err)
    console.print(cur)
    console.print(f"demo {outcome} in {wall:.0f} s wall time; state directory {daemon.state_dir}")
    if daemon.report_path is not None:
        # The last line is the report: what the user opens next.
        console.print(f"report: {daemon.report_path}", soft_wrap=True)
