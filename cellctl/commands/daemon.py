"""CLI of the daemon: run, plan, status, pause/resume/abort/skip, worker, demo.

Heavy imports (zenoh, numpy, the simulator) stay inside the command functions.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import typer

from cellctl.cli_app import app
from cellctl.errors import UserError

# Exit codes of `cellctl run` (2 is every user mistake; 1 an unexpected crash): a service
# manager restarts on crashes, not on an operator's abort or a limit stop.
EXIT_CODES = {"completed": 0, "aborted": 3, "failed": 4}

CampaignArg = typer.Argument(..., help="campaign TOML file", show_default=False)
AdapterOpt = typer.Option(None, "--adapter", help="sim | can | zenoh (default: the campaign's)")
PaceOpt = typer.Option(None, "--pace", help="sim only: max | realtime | xN (default: the campaign's)")
StateOpt = typer.Option(None, "--state-dir", help="state directory (default: the campaign's)")


def _console():
    from rich.console import Console

    return Console()


# -- run / plan -------------------------------------------------------------------------
def _is_simulated(kind: str, option: str = "adapter") -> bool:
    """Whether back end ``kind`` is a simulated cell (its pace is simulated time); valid
    names come from the adapter registry, an unknown one is the user's mistake."""
    from adapters.base import AdapterError, adapter_class
    from adapters.capabilities import SimulatedCell

    try:
        return issubclass(adapter_class(kind), SimulatedCell)
    except AdapterError as exc:
        raise UserError(f"{option}: {exc}") from None


@app.command("plan")
def plan_cmd(campaign: Path = CampaignArg, pace: str = PaceOpt,
             json_out: bool = typer.Option(False, "--json", help="print the plan as JSON (every sweep, "
                                           "its start time, reachability, the violations)"),
             reach: bool = typer.Option(True, "--reach/--no-reach", help="check that every sweep's start "
                                        "point and p_max are reachable (steady state of the engine file)")) -> None:
    """Pre-flight: the ordered sweep list, estimated duration and finish time, limit and reachability checks."""
    from cellctl.campaign import load_campaign, parse_pace
    from cellctl.preflight import build_plan, check_reachability, load_engine_for, plan_json, print_plan

    camp = load_campaign(campaign)
    eng = load_engine_for(camp)
    plan = build_plan(camp, engine=eng)
    try:
        factor = parse_pace(pace or camp.adapter.pace) if _is_simulated(camp.adapter.kind) else 1.0
    except ValueError as exc:
        raise UserError(f"--pace: {exc}") from None
    reachability = None
    if reach and plan.sweeps:
        from rich.console import Console

        err = Console(stderr=True)
        with err.status("reachability: steady state at each sweep's p_min and p_max ...") as status:
            reachability = check_reachability(
                plan, eng, progress=lambda i, n: status.update(f"reachability: sweep {i} of {n} ..."))
    if json_out:
        import json

        typer.echo(json.dumps(plan_json(plan, reachability, pace=factor), indent=1))
    else:
        print_plan(plan, _console(), pace=factor, reach=reachability)
    if plan.violations:  # the table above lists them all; stderr gets the one-line verdict
        more = f" (and {len(plan.violations) - 1} more, listed above)" if len(plan.violations) > 1 else ""
        raise UserError(f"{campaign.name}: pre-flight failed: {plan.violations[0]}{more}")


@app.command("run")
def run_cmd(campaign: Path = CampaignArg, adapter: str = AdapterOpt, pace: str = PaceOpt,
            state_dir: Path = StateOpt,
            listen: list[str] = typer.Option(None, "--listen", help="zenoh endpoint(s) to serve on "
                                             "(default: the campaign's operator.endpoints)"),
            worker: bool = typer.Option(True, "--worker/--no-worker",
                                        help="analyse in the daemon (off: `cellctl worker` does it)"),
            report: bool = typer.Option(True, "--report/--no-report", help="campaign report at the end"),
            retry_failed: bool = typer.Option(False, "--retry-failed",
                                              help="run failed and skipped sweeps again"),
            quiet: bool = typer.Option(False, "--quiet", help="no progress display")) -> None:
    """Run a campaign unattended (resumes where it stopped if the state directory has it).

    Exit code 0 completed, 3 aborted (command, SIGTERM, Ctrl-C), 4 stopped by a limit,
    2 a user mistake, 75 the operator endpoint stayed taken by another process (retried
    for operator.bind_wait_s, default 30 s; a service manager should restart on it).
    """
    from cellctl.campaign import load_campaign

    if adapter is not None:
        _is_simulated(adapter, option="--adapter")  # an unknown name: one line listing the valid ones
    camp = load_campaign(campaign)
    if listen:
        _check_listen(listen, allow_remote=camp.operator.allow_remote)
    from cellctl.daemon import EXIT_ENDPOINT_BUSY, EndpointBusy

    try:
        outcome, _ = _run_daemon(camp, adapter=adapter, pace=pace, state_dir=state_dir,
                                 listen=listen or None, worker=worker, report=report, quiet=quiet,
                                 retry_failed=retry_failed)
    except EndpointBusy as exc:  # not the user's mistake: a restart later may find the port free
        import sys

        print(f"cellctl: error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_ENDPOINT_BUSY) from None
    if outcome != "completed":
        raise typer.Exit(EXIT_CODES[outcome])


def _check_listen(listen: list[str], option: str = "--listen", allow_remote: bool = True) -> None:
    """Endpoints of an option, checked as the campaign file's: format, and loopback only
    unless ``allow_remote`` (the campaign's ``[operator] allow_remote``) permits others."""
    from pydantic import ValidationError

    from cellctl.campaign import OperatorSection

    try:
        OperatorSection(endpoints=list(listen), allow_remote=allow_remote)
    except ValidationError as exc:
        msg = str(exc.errors()[0]["msg"]).removeprefix("Value error, ")
        if len(listen) == 1:
            msg = msg.removeprefix("endpoints[0]: ")
        raise UserError(f"{option}: {msg}") from None


def _run_daemon(camp, *, adapter=None, pace=None, state_dir=None, listen=None, worker=None,
                report=True, quiet=False, title=None, console=None, over_zenoh=False,
                retry_failed=False):
    """Prepare and run a Daemon with a progress display; returns (outcome, daemon)."""
    from cellctl.daemon import Daemon
    from cellctl.progress import CampaignProgress

    console = console or _console()
    daemon = Daemon(camp, state_dir=state_dir, adapter_kind=adapter, pace=pace, listen=listen,
                    in_process_worker=worker, report=report, retry_failed=retry_failed)
    notes = daemon.prepare()
    console.print(f"[bold]{title or 'campaign ' + camp.name}[/bold]: state in {daemon.state_dir}")
    for n in notes:
        console.print(f"  recovered: {n}")
    console.print(f"  operator: cell [cyan]{camp.cell_id}[/cyan] on {', '.join(daemon.listen)}"
                  f" (`cellctl status --state-dir {daemon.state_dir}`)")
    with CampaignProgress(daemon, console, enabled=not quiet, over_zenoh=over_zenoh):
        outcome = daemon.run()
    counts = daemon.journal.counts()
    console.print(f"campaign {outcome}: " + ", ".join(f"{v} {k}" for k, v in counts.items() if v))
    from cellctl.preflight import planned_settle_s
    from cellctl.ramp_search_table import print_ramp_table  # ramp_s = "auto" speeds only

    print_ramp_table(daemon.journal, console, planned_settle_s(camp), camp.sweeps.auto_ramp.estimate)
    if daemon.report_path is not None:
        console.print(f"report: {daemon.report_path}")
    return outcome, daemon


# -- operator client ------------------------------------------------------------------------
def _target(state_dir: Path | None, cell: str | None, connect: str | None) -> tuple[str, str, Path | None]:
    """(cell_id, endpoint, state_dir) from --state-dir (daemon.json) or --cell/--connect."""
    from adapters.zenoh_session import DEFAULT_CELL_ENDPOINT

    if state_dir is not None:
        info = Path(state_dir) / "daemon.json"
        if info.exists():
            d = json.loads(info.read_text())
            from cellctl.daemon import connect_endpoint

            return cell or d["cell_id"], connect or connect_endpoint(d["endpoints"][0]), Path(state_dir)
        if cell is None or connect is None:
            return "", "", Path(state_dir)  # no daemon running there: offline status
    if cell is None:
        raise UserError("--cell: which cell? (or give --state-dir of a running daemon)")
    return cell, connect or DEFAULT_CELL_ENDPOINT, None


def _credential(state_dir: Path | None, credential: str | None, credential_file: Path | None) -> str | None:
    if credential:
        return credential
    if credential_file is not None:
        try:
            mode = credential_file.stat().st_mode & 0o777
            text = credential_file.read_text().strip()
        except OSError as exc:
            raise UserError(f"--credential-file: cannot read {credential_file}: {exc.strerror}") from None
        if mode & 0o077:
            raise UserError(f"--credential-file: {credential_file} can be read by other users (mode "
                            f"{mode:04o}); `chmod 600 {credential_file}` and change the credential")
        return text
    if os.environ.get("CELLCTL_CREDENTIAL"):
        return os.environ["CELLCTL_CREDENTIAL"]
    if state_dir is not None:
        p = Path(state_dir) / "credential"
        if p.exists():
            return p.read_text().strip()
        toml = Path(state_dir) / "campaign.toml"
        if toml.exists():
            from cellctl.campaign import parse_campaign

            camp = parse_campaign(toml.read_text(), str(toml), str(toml))
            return camp.configured_credential()
    return None


def _tls(tls_dir: Path | None):
    """Client TLS files (ca.pem, client.pem, client.key) of --tls-dir or $CELLCTL_TLS_DIR."""
    from adapters.zenoh_session import TlsFiles

    d = tls_dir or (Path(os.environ["CELLCTL_TLS_DIR"]) if os.environ.get("CELLCTL_TLS_DIR") else None)
    if d is None:
        return None
    try:
        return TlsFiles.from_dir(d, "client")
    except FileNotFoundError as exc:
        raise UserError(f"--tls-dir: {exc}") from None


def _client(cell: str, endpoint: str, timeout_s: float, state_dir: Path | None = None,
            credential: str | None = None, tls_dir: Path | None = None):
    from adapters.zenoh_session import open_session
    from cellctl.auth import pinned_key
    from cellctl.status import CellClient

    _check_listen([endpoint], "--connect")
    try:
        session = open_session(connect=[endpoint], tls=_tls(tls_dir))
    except Exception as exc:
        raise UserError(f"--connect: cannot use endpoint {endpoint}: {exc}") from None
    return session, CellClient(session, cell, timeout_s=timeout_s, cell_key=pinned_key(cell, state_dir),
                               credential=credential)


def _print_notes(client, console) -> None:
    import sys

    for note in client.notes:
        print(f"cellctl: {note}", file=sys.stderr)


def _print_status(st: dict, console) -> None:
    cur = st.get("current") or {}
    c = st.get("counts", {})
    line = (f"[bold]{st.get('cell_id')}[/bold] {st.get('campaign')}: [cyan]{st.get('state')}[/cyan]"
            f" ({st.get('phase')}) {st.get('progress_pct', 0):.1f} %")
    if st.get("eta_utc"):
        line += f", ETA {st['eta_utc']}"
    console.print(line)
    if cur:
        console.print(f"  current: {cur.get('sweep_id')} attempt {cur.get('attempt')} "
                      f"{cur.get('phase')} {cur.get('progress_pct', 0):.0f} %")
    console.print("  sweeps: " + ", ".join(f"{v} {k}" for k, v in c.items() if v)
                  + f"; outbox {st.get('outbox_pending', 0)}")
    if st.get("pause_reasons"):
        console.print("  paused: " + "; ".join(st["pause_reasons"]))
    for r in st.get("ramp_search") or []:  # ramp_s = "auto": per speed, searching or decided
        what = r.get("reason") if r.get("state") == "searching" else f"{r.get('state')}: {r.get('reason')}"
        console.print(f"  ramp {r.get('speed_rpm'):g} rpm: {what}", soft_wrap=True, highlight=False)
    if st.get("last_result"):
        r = st["last_result"]
        figs = ", ".join(f"{k} {v:.3g}" for k, v in r.items() if isinstance(v, float) and k.endswith(
            ("pct", "fraction", "mean")))
        console.print(f"  last result: {r.get('sweep_id')}: {figs}")


def _offline_status(state_dir: Path, console, as_json: bool) -> None:
    from cellctl.journal import Journal

    j = Journal.open(state_dir, readonly=True)
    c = j.campaign()
    counts = j.counts()
    doc = {"cell_id": c.cell_id if c else None, "campaign": c.name if c else None,
           "state": "not running", "campaign_state": c.state if c else None, "counts": counts,
           "outbox_pending": len(j.outbox())}
    if as_json:
        print(json.dumps(doc))
        return
    console.print(f"{doc['campaign']}: daemon not running (campaign {doc['campaign_state']}); sweeps: "
                  + ", ".join(f"{v} {k}" for k, v in counts.items() if v))
    for r in j.ramp_searches():
        console.print(f"  ramp {r['speed_rpm']:g} rpm: {r['state']}: {r['reason']}", soft_wrap=True,
                      highlight=False)
    _print_sweeps(j, console)


def _print_sweeps(j, console) -> None:
    """The journal's sweep table: status, attempts and quality of every sweep."""
    from rich.table import Table

    t = Table(title="sweeps")
    for col in ("sweep id", "status", "att.", "ramp s", "quality", "reason"):
        t.add_column(col, overflow="fold")
    colour = {"analysed": "green", "failed": "red", "running": "cyan", "skipped": "yellow"}
    for s in j.sweeps():
        q = "-" if s.quality_ok is None else ("ok" if s.quality_ok else "missed")
        if s.superseded_by:
            q += f" -> {s.superseded_by}"
        st = f"[{colour[s.status]}]{s.status}[/]" if s.status in colour else s.status
        t.add_row(s.sweep_id, st, str(s.attempt), f"{s.t_ramp_s:g}", q, s.reason or s.quality_reason or "")
    console.print(t)


CellOpt = typer.Option(None, "--cell", help="cell id")
ConnectOpt = typer.Option(None, "--connect", help="zenoh endpoint of the daemon, e.g. tcp/127.0.0.1:7447")
StateDirClientOpt = typer.Option(None, "--state-dir", help="state directory of a daemon on this machine")
TimeoutOpt = typer.Option(5.0, "--timeout", help="seconds to wait for the daemon's reply")
TlsDirOpt = typer.Option(None, "--tls-dir", help="ca.pem, client.pem, client.key for tls/ endpoints "
                         "(default $CELLCTL_TLS_DIR; `cellctl certs` makes them)")


@app.command("status")
def status_cmd(state_dir: Path = StateDirClientOpt, cell: str = CellOpt, connect: str = ConnectOpt,
               watch: bool = typer.Option(False, "--watch", help="follow status and events"),
               sweeps: bool = typer.Option(False, "--sweeps", help="also list every sweep "
                                           "(needs --state-dir)"),
               as_json: bool = typer.Option(False, "--json"), timeout: float = TimeoutOpt,
               tls_dir: Path = TlsDirOpt) -> None:
    """Status of a cell over zenoh (or from its journal when the daemon is not running)."""
    from cellctl.status import NotTheCell

    console = _console()
    cell_id, endpoint, sd = _target(state_dir, cell, connect)
    if not cell_id:
        _offline_status(sd, console, as_json)
        return
    session, client = _client(cell_id, endpoint, timeout, sd, tls_dir=tls_dir)
    try:
        try:
            st = client.status()
        except NotTheCell as exc:
            if exc.answered:
                raise UserError(f"{endpoint}: {exc}") from None
            st = None
        _print_notes(client, console)
        if st is None:
            if sd is not None:
                _offline_status(sd, console, as_json)
                return
            raise UserError(f"cell {cell_id} at {endpoint}: no status reply within {timeout:g} s")
        if as_json and not watch:
            print(json.dumps(st))
            return
        _print_status(st, console)
        if sweeps and sd is not None:
            from cellctl.journal import Journal

            _print_sweeps(Journal.open(sd, readonly=True), console)
        if watch:
            subs = [client.subscribe("events", lambda ev: console.print(
                        f"[dim]{time.strftime('%H:%M:%S', time.localtime(ev.get('time', 0)))}[/dim] "
                        f"{ev.get('kind')}: {ev.get('message')}"))]
            last = st.get("change")
            try:
                while client.alive():
                    time.sleep(2.0)
                    st = client.status()
                    if st is not None and st.get("change") != last:
                        last = st.get("change")
                        _print_status(st, console)
            except KeyboardInterrupt:
                pass
            console.print("daemon gone (liveliness token withdrawn)")
            for s in subs:
                s.undeclare()
    finally:
        session.close()


def _command(name: str, state_dir, cell, connect, credential, credential_file, reason, timeout,
             tls_dir=None) -> None:
    console = _console()
    cell_id, endpoint, sd = _target(state_dir, cell, connect)
    if not cell_id:
        raise UserError(f"{state_dir}: no daemon is running on this state directory")
    cred = _credential(sd, credential, credential_file)
    if not cred:
        raise UserError("no credential: use --credential-file, CELLCTL_CREDENTIAL or --state-dir")
    session, client = _client(cell_id, endpoint, timeout, sd, cred, tls_dir)
    try:
        ok, body = client.command(name, cred, reason)
    finally:
        session.close()
    _print_notes(client, console)
    if not ok:
        err = body.get("error") or body
        if body.get("not_the_cell"):
            raise UserError(f"{name}: {endpoint}: {err}; nothing was sent to it")
        if body.get("unverified"):  # only an unsigned error: the cell may have got it all the same
            raise UserError(f"{name}: {err}; the cell may have acted on it: check `cellctl status`")
        if "command" not in body:  # nobody answered
            raise UserError(f"{name}: {err}")
        raise UserError(f"{name} refused by cell {cell_id}: {err}")
    console.print(f"{name}: {body.get('message')} (state {body.get('state')})")


def _make_cmd(name: str, help_text: str):
    def cmd(state_dir: Path = StateDirClientOpt, cell: str = CellOpt, connect: str = ConnectOpt,
            credential: str = typer.Option(None, "--credential", help="the cell's credential "
                                           "(prefer --credential-file or CELLCTL_CREDENTIAL)"),
            credential_file: Path = typer.Option(None, "--credential-file"),
            reason: str = typer.Option(None, "--reason", help="logged with the command"),
            timeout: float = TimeoutOpt, tls_dir: Path = TlsDirOpt) -> None:
        _command(name, state_dir, cell, connect, credential, credential_file, reason, timeout, tls_dir)
    cmd.__doc__ = help_text
    app.command(name)(cmd)


_make_cmd("pause", "Pause the campaign (the current sweep attempt is discarded and re-run on resume).")
_make_cmd("resume", "Resume a campaign paused by an operator.")
_make_cmd("abort", "Abort the campaign (the current attempt is discarded; resume later with `run`).")
_make_cmd("skip", "Skip the current (or next) sweep.")


@app.command("worker")
def worker_cmd(cell: str = typer.Option(..., "--cell", help="cell id"), connect: str = ConnectOpt,
               name: str = typer.Option(None, "--name", help="worker name (default host-pid)"),
               count: int = typer.Option(1, "--count", min=1, max=16, help="analysis threads"),
               duration: float = typer.Option(None, "--duration", help="exit after this many seconds"),
               fetch: str = typer.Option("auto", "--fetch", help="auto: read the recording from its "
                                         "path if visible here, else fetch it over zenoh; always: "
                                         "always fetch it"),
               credential: str = typer.Option(None, "--credential", help="the cell's credential "
                                              "(prefer --credential-file or CELLCTL_CREDENTIAL)"),
               credential_file: Path = typer.Option(None, "--credential-file"),
               state_dir: Path = typer.Option(None, "--state-dir", help="read the credential from a "
                                              "state directory on this machine"),
               tls_dir: Path = TlsDirOpt) -> None:
    """Analyse recorded sweeps of a cell (sweeps.analyze_sweep) as a separate process."""
    import socket

    from adapters.zenoh_session import DEFAULT_CELL_ENDPOINT, open_session
    from cellctl.auth import pinned_key
    from cellctl.status import CellClient, NotTheCell
    from cellctl.worker import Worker

    if fetch not in ("auto", "always"):
        raise UserError(f"--fetch: {fetch!r} is not one of auto, always")
    endpoint = connect or DEFAULT_CELL_ENDPOINT
    cred = _credential(state_dir, credential, credential_file)
    if not cred:
        raise UserError("no credential: the daemon refuses unsigned results; use --credential-file, "
                        "CELLCTL_CREDENTIAL or --state-dir")
    _check_listen([endpoint], "--connect")
    base = name or f"{socket.gethostname()}-{os.getpid()}"
    try:
        session = open_session(connect=[endpoint], tls=_tls(tls_dir))
    except Exception as exc:
        raise UserError(f"--connect: cannot use endpoint {endpoint}: {exc}") from None
    console = _console()
    client = CellClient(session, cell, timeout_s=5.0, cell_key=pinned_key(cell, state_dir), credential=cred)
    cell_key = None
    try:
        cell_key = client.identify()  # before any request: an impostor gets nothing
    except NotTheCell as exc:
        if exc.answered:
            session.close()
            raise UserError(f"{endpoint}: {exc}; sending it nothing") from None
        console.print(f"worker: {exc}; waiting for the cell", highlight=False)
    _print_notes(client, console)
    workers = [Worker(session, cell, base if count == 1 else f"{base}-{i}", fetch=fetch, credential=cred,
                      cell_key=cell_key) for i in range(count)]
    for w in workers:
        w.start()
    console.print(f"worker {base} x{count}: analysing sweeps of cell {cell} via {endpoint}", highlight=False)
    end = time.monotonic() + duration if duration else None
    try:
        while end is None or time.monotonic() < end:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        for w in workers:
            w.stop()
        session.close()
        console.print(f"worker {base}: {sum(w.analysed_count for w in workers)} sweeps analysed, "
                      f"{sum(w.fetched_count for w in workers)} recordings fetched over zenoh")
        refused = sum(w.refused_count for w in workers)
        if refused:
            console.print(f"[red]worker {base}: {refused} requests refused by the daemon "
                          "(wrong credential?)[/red]")


@app.command("demo")
def demo_cmd(state_dir: Path = typer.Option(None, "--state-dir", help="default: ./cellctl-demo/<time>"),
             pace: str = typer.Option(None, "--pace", help="max | realtime | xN (default max; with "
                                      "--console x20: the demo takes about 80 s to watch)"),
             web: bool = typer.Option(False, "--console", help="serve the live web console beside the demo "
                                      "and print its URL (`cellctl console`)"),
             console_bind: str = typer.Option("127.0.0.1:0", "--console-bind", help="HOST:PORT of the console "
                                              "(loopback; port 0: a free one)"),
             console_keep: float = typer.Option(600.0, "--console-keep", help="seconds the console stays up "
                                                "after the campaign (0: exit at once; Ctrl-C ends it sooner)")) -> None:
    """A self-contained dry-run campaign on the simulated engine: run it, see the eta_v curves."""
    from cellctl.demo import CONSOLE_PACE, run_demo

    run_demo(state_dir=state_dir, pace=pace or (CONSOLE_PACE if web else "max"), console=_console(),
             web_bind=console_bind if web else None, web_keep_s=console_keep)
