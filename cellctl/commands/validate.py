"""``cellctl validate``: the methodology validation study; bare ``cellctl bench``: every benchmark.

The study itself is :mod:`cellctl.validation`; the benchmarks :mod:`cellctl.benchmarks`.
Progress goes to stderr, so ``--json`` output on stdout stays machine-readable.
"""

from __future__ import annotations

import json
import os
import shlex
import sys
from pathlib import Path
from typing import Optional

import typer

from cellctl.cli_app import app, bench_app
from cellctl.errors import UserError
from cellctl.commands.profile_option import PROFILE_HELP, parse_profile


def _floats(values: Optional[list[str]], name: str, default: tuple[float, ...]) -> tuple[float, ...]:
    """``--speeds 1000,2000 --speeds 3000`` -> (1000.0, 2000.0, 3000.0)."""
    if not values:
        return default
    out: list[float] = []
    for v in values:
        for part in v.replace(" ", ",").split(","):
            if not part:
                continue
            try:
                out.append(float(part))
            except ValueError:
                raise UserError(f"--{name}: {part!r} is not a number") from None
    if not out:
        raise UserError(f"--{name}: no values given")
    return tuple(dict.fromkeys(out))  # de-duplicated, order kept


def _check_args(speeds, ramps, smoothings, workers) -> None:
    for n in speeds:
        if not 0 < n <= 20000:
            raise UserError(f"--speeds: {n:g} rpm is not a valid engine speed")
    for r in ramps:
        if not 1 <= r <= 3600:
            raise UserError(f"--ramps: {r:g} s is not a valid ramp time (1 .. 3600 s)")
    for f in smoothings:
        if not 0 <= f <= 1:
            raise UserError(f"--smoothing: {f:g} is outside [0, 1]")
    if workers is not None and workers < 1:
        raise UserError(f"--workers: {workers} must be at least 1")


@app.command()
def validate(
    engine: Optional[Path] = typer.Option(None, "--engine", help="Engine definition TOML (default: the shipped 1.0 l GTDI)."),
    speeds: Optional[list[str]] = typer.Option(None, "--speeds", help="Speeds [rpm], comma-separated (default 1000,2000,3000,4500,6000)."),
    ramps: Optional[list[str]] = typer.Option(None, "--ramps", help="Ramp times [s], comma-separated (default 3,10,30,60,120)."),
    smoothing: Optional[list[str]] = typer.Option(None, "--smoothing", help="Smoothing factors of the grid (default 0.2)."),
    extras: bool = typer.Option(True, "--extras/--no-extras", help="Also run the smoothing study (0, 0.2, 0.5) and the asymmetric case."),
    extend_max: float = typer.Option(480.0, "--extend-max", help="Where no ramp passes for the observer, double the longest ramp up to this [s]; 0: off."),
    workers: Optional[int] = typer.Option(None, "--workers", help="Worker processes (default: one per core)."),
    json_out: bool = typer.Option(False, "--json", help="Print the full result as JSON."),
    out: Optional[Path] = typer.Option(None, "--out", help="Write figures, validation.json, validation.md, ramp_times.toml and the case log cases.jsonl here."),
    resume: bool = typer.Option(False, "--resume", help="Reuse the finished cases logged in --out DIR/cases.jsonl by an interrupted run."),
    feedforward: str = typer.Option("learned", "--feedforward", help="Controller feed-forward: learned (from a first slow sweep on the PIDs alone, as a real cell has it) | exact (the simulator's steady state) | none (PID alone)."),
    tune_volumes: bool = typer.Option(False, "--tune-volumes/--measured-volumes", help="Tune the observer volumes on the calibration sweep (thesis 6.3.2) or use the engine file's."),
    profile: str = typer.Option("cell", "--profile", help=PROFILE_HELP),
    seeds: int = typer.Option(1, "--seeds", help="Run every grid case on this many noise seeds (0, 1, ...); the recommendation then needs --confidence of them to pass."),
    confidence: float = typer.Option(0.95, "--confidence", help="Share of the seeds whose DRA must meet RMSE < 1 %, MAE < 2 % for a ramp to be recommended (0 < c <= 1)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Run the cases on the Dask distributed cluster of this scheduler (tcp://host:8786); default: worker processes here."),
    perturb: float = typer.Option(0.0, "--perturb", help="Also perturb volumes, thermal capacities / time constants and turbocharger maps of the simulated engine by up to +/- this fraction, per seed (e.g. 0.1; docs/validation.md)."),
) -> None:
    """Validate the method on the simulated engine: errors per speed x ramp time, recommended ramp times."""
    from cellctl.validation import study as st

    sp = _floats(speeds, "speeds", st.DEFAULT_SPEEDS_RPM)
    rp = _floats(ramps, "ramps", st.DEFAULT_RAMPS_S)
    sm = _floats(smoothing, "smoothing", st.DEFAULT_SMOOTHING)
    _check_args(sp, rp, sm, workers)
    _check_confidence_args(seeds, confidence, perturb)
    if extend_max < 0:
        raise UserError(f"--extend-max: {extend_max:g} s must be >= 0")
    if engine is not None and not engine.is_file():
        raise UserError(f"--engine: {engine}: no such file")
    from cellctl.calibration import FEEDFORWARD_CHOICES

    if feedforward not in FEEDFORWARD_CHOICES:
        raise UserError(f"--feedforward: {feedforward!r} is not one of {' | '.join(FEEDFORWARD_CHOICES)}")
    cfg = st.StudyConfig(speeds_rpm=sp, ramps_s=rp, smoothings=sm,
                         engine_path=None if engine is None else str(engine),
                         smoothing_study=extras, asymmetric=extras, extend_max_s=extend_max,
                         workers=workers, profile=parse_profile(profile), feedforward=feedforward,
                         tune_volumes=tune_volumes, seeds=seeds, confidence=confidence,
                         perturb=perturb, scheduler=_check_scheduler(scheduler))
    from cellctl.validation._case import preflight, speeds_for_engine

    if not speeds:  # the defaults adapt to the engine; explicit speeds are checked strictly
        kept, dropped = speeds_for_engine(sp, cfg.engine_path)
        if not kept:
            raise UserError("no default speed is inside the engine's sweep range: give --speeds")
        if dropped:
            typer.echo(f"cellctl: note: default speed(s) {', '.join(f'{n:g}' for n in dropped)} rpm "
                       "outside the engine's sweep range, left out", err=True)
        cfg.speeds_rpm = kept
    preflight(cfg)  # bad engine file or sweep definition -> one line, exit 2, before any work
    if resume and out is None:
        raise UserError("--resume needs --out DIR (the directory of the interrupted run)")
    log = None if out is None else CaseLog(out, cfg.engine_path)
    previous = log.load() if (log is not None and resume) else []
    try:
        report = _run_with_progress(cfg, log, previous)
    except KeyboardInterrupt:
        _say_interrupted(cfg, extras, extend_max, workers, json_out, out, log)
        # Every kept case is already in cases.jsonl (written and closed as it finished).
        # Leave now: the process pool's exit hook joins its manager thread, which can wait
        # for ever on the workers the interrupt terminated.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    d = report.to_dict()
    d["command"] = _command(cfg, extras, extend_max, workers, json_out, out)
    if out is not None:
        _write_outputs(report, d, out)
    if json_out:
        from sweeps.sweep_result import jsonable

        typer.echo(json.dumps(jsonable(d), indent=1, allow_nan=False))  # strict JSON: NaN -> null
    else:
        from cellctl.validation.tables import print_report

        print_report(d, out)
    if report.failures and len(report.failures) == len(report.results):
        raise typer.Exit(1)


def _check_scheduler(address: Optional[str]) -> Optional[str]:
    """A scheduler address as Dask takes it (``tcp://host:port``; ``host:port`` gets tcp://)."""
    if address is None:
        return None
    address = address.strip()
    if "://" not in address:
        address = f"tcp://{address}"
    scheme, _, rest = address.partition("://")
    host, _, port = rest.rpartition(":")
    if scheme not in ("tcp", "tls", "inproc", "ws", "wss") or not host or not port.isdigit():
        raise UserError(f"--scheduler: {address!r} is not a scheduler address (tcp://host:port)")
    return address


def _check_confidence_args(seeds: int, confidence: float, perturb: float) -> None:
    from cellctl.validation.perturb import MAX_PERTURB

    if not 1 <= seeds <= 1000:
        raise UserError(f"--seeds: {seeds} must be 1 .. 1000")
    if not (confidence == confidence and 0 < confidence <= 1):
        raise UserError(f"--confidence: {confidence:g} must be in (0, 1], e.g. 0.95")
    if not (perturb == perturb and 0 <= perturb <= MAX_PERTURB):
        raise UserError(f"--perturb: {perturb:g} must be in [0, {MAX_PERTURB:g}] (a fraction: 0.1 = +/-10 %)")


def _say_interrupted(cfg, extras, extend_max, workers, json_out, out, log) -> None:
    """Ctrl-C: one message on what was kept and how to go on (issue 13, item 7)."""
    if log is None:
        typer.echo("cellctl: validate stopped (Ctrl-C); without --out nothing was kept. Run with "
                   "--out DIR to keep each finished case and continue an interrupted run with --resume.",
                   err=True)
        return
    n = 0
    if log.path.is_file():
        n = sum(1 for line in log.path.read_text().splitlines() if line.strip())
    again = _command(cfg, extras, extend_max, workers, json_out, out) + " --resume"
    typer.echo(f"cellctl: validate stopped (Ctrl-C); {n} finished case(s) kept in {log.path}. "
               f"Continue with: {again}", err=True)


def _command(cfg, extras, extend_max, workers, json_out, out) -> str:
    """The command line that reproduces this study (for the outputs' provenance)."""
    j = lambda xs: ",".join(f"{x:g}" for x in xs)  # noqa: E731
    parts = ["cellctl validate"]
    if cfg.profile != "cell":
        parts.append(f"--profile {cfg.profile}")
    if cfg.engine_path:
        parts.append(f"--engine {shlex.quote(cfg.engine_path)}")
    parts.append(f"--speeds {j(cfg.speeds_rpm)} --ramps {j(cfg.ramps_s)} --smoothing {j(cfg.smoothings)}")
    if cfg.seeds != 1:
        parts.append(f"--seeds {cfg.seeds}")
    if cfg.confidence != 0.95:
        parts.append(f"--confidence {cfg.confidence:g}")
    if cfg.perturb:
        parts.append(f"--perturb {cfg.perturb:g}")
    if not extras:
        parts.append("--no-extras")
    if extend_max != 480.0:
        parts.append(f"--extend-max {extend_max:g}")
    if workers is not None:
        parts.append(f"--workers {workers}")
    if cfg.feedforward != "learned":
        parts.append(f"--feedforward {cfg.feedforward}")
    if cfg.tune_volumes:
        parts.append("--tune-volumes")
    if json_out:
        parts.append("--json")
    if out is not None:
        parts.append(f"--out {shlex.quote(str(out))}")
    return " ".join(parts)


class CaseLog:
    """``cases.jsonl`` in the output directory: one line per finished case, written as it
    finishes, so an interrupted study loses nothing and ``--resume`` continues it.

    Lines carry the engine file's SHA-256; a line of another engine file is not reused.
    """

    def __init__(self, out: Path, engine_path: str | None):
        import hashlib

        from simulator import default_engine_path

        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"--out: cannot create {out}: {exc.strerror}") from None
        self.path = out / "cases.jsonl"
        self.engine_sha256 = hashlib.sha256(
            Path(engine_path or default_engine_path()).read_bytes()).hexdigest()

    def append(self, result) -> None:
        import os

        line = json.dumps({"engine_sha256": self.engine_sha256, **result.to_dict()})
        with open(self.path, "a") as fh:
            fh.write(line + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    def load(self) -> list:
        from cellctl.validation.study import CaseResult

        if not self.path.is_file():
            raise UserError(f"--resume: {self.path} does not exist")
        out = []
        for line in self.path.read_text().splitlines():
            try:
                d = json.loads(line)
            except ValueError:  # a line cut short by the crash: that case simply runs again
                continue
            if d.get("engine_sha256") == self.engine_sha256:
                out.append(CaseResult.from_dict(d))
        return out


def _run_with_progress(cfg, log=None, previous=()):
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from cellctl.validation.study import run_study

    console = Console(stderr=True)
    with Progress(TextColumn("[bold]validate[/]"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), TextColumn("{task.description}"), console=console,
                  transient=False) as progress:
        task = progress.add_task("planning", total=0)

        def planned(n: int) -> None:
            progress.update(task, total=(progress.tasks[0].total or 0) + n)

        def done(res) -> None:
            if log is not None:
                log.append(res)
            tag = "[red]failed[/]" if res.failure else f"{res.wall_s:.1f} s"
            progress.update(task, advance=1, description=f"{res.case.label()} ({tag})")

        if previous:
            console.print(f"resuming: {len(previous)} finished case(s) from {log.path}")
        return run_study(cfg, on_planned=planned, on_done=done, previous=previous)


def _write_outputs(report, d: dict, out: Path) -> None:
    from cellctl.validation.plots import plot_study
    from cellctl.validation.recommend import campaign_snippet, recommend

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out: cannot create {out}: {exc.strerror}") from None
    from cellctl.validation.tables import markdown_report

    (out / "validation.json").write_text(json.dumps(d, indent=1))
    (out / "validation.md").write_text(markdown_report(d))
    recs = recommend(report.rows, smoothing=report.config.recommend_smoothing(),
                     confidence=report.config.confidence, seeds=report.config.seeds)
    (out / "ramp_times.toml").write_text(
        campaign_snippet(recs, engine=report.engine_name, command=d.get("command", "")))
    d["figures"] = [str(p) for p in plot_study(report.rows, out,
                                               smoothing=report.config.recommend_smoothing(),
                                               engine=report.engine_name)]


@bench_app.callback(invoke_without_command=True)
def bench(
    ctx: typer.Context,
    json_out: bool = typer.Option(False, "--json", help="Print the figures as JSON."),
    only: Optional[list[str]] = typer.Option(None, "--only", help="Run only these (comma-separated): simulator, analysis, demo_campaign, control_loop, control_loop_observer, observer_runs, zenoh_status, console_latency."),
) -> None:
    """Run every benchmark (or one: `cellctl bench sim`, `cellctl bench analysis`)."""
    if ctx.invoked_subcommand is not None:
        return
    from rich.console import Console

    from cellctl import benchmarks

    names = None
    if only:
        names = [n for v in only for n in v.split(",") if n]
        unknown = [n for n in names if n not in benchmarks.BENCHMARKS]
        if unknown:
            raise UserError(f"--only: unknown benchmark {unknown[0]!r} "
                            f"(one of {', '.join(benchmarks.BENCHMARKS)})")
    console = Console(stderr=True)
    with console.status("benchmarks") as status:
        res = benchmarks.run_all(names, on_start=lambda n: status.update(f"bench: {n} ..."))
    if json_out:
        from sweeps.sweep_result import jsonable

        typer.echo(json.dumps(jsonable(res), indent=1, allow_nan=False))  # strict JSON: NaN -> null
    else:
        from cellctl.validation.tables import print_bench

        print_bench(res)
