"""The daemon runtime: one campaign, unattended, from pre-flight to the last analysed sweep.

Assembles the parts, each in its own module: pre-flight (:mod:`cellctl.preflight`),
the journal (:mod:`cellctl.journal`), the executor and its suspenders
(:mod:`cellctl.executor`, :mod:`cellctl.suspenders`), the analysis bridge
(:mod:`cellctl.bridge`), the operator interface (:mod:`cellctl.status`) and the
quality gate (:mod:`cellctl.quality_gate`). ``cellctl run`` and ``cellctl demo``
are thin wrappers around :class:`Daemon`.

Start-up is recovery: the journal repairs what a crash left (an interrupted sweep
becomes a new attempt, a complete recording is adopted), recorded-but-unanalysed
sweeps are offered again, and quality-gate re-runs lost in a crash are re-queued.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import signal
import threading
import time
from collections.abc import Callable
from datetime import datetime, timedelta, timezone
from pathlib import Path

from cellctl import __version__
from cellctl.bridge import Outbox
from cellctl.worker import Worker
from cellctl.campaign import Campaign, parse_pace
from cellctl.documents import DocumentBus
from cellctl.cell import make_probe, make_run_attempt, open_adapter
from cellctl.errors import UserError
from cellctl.executor import Executor
from cellctl.journal import Journal
from cellctl.peer_paths import relative_to_state
from cellctl.preflight import Plan, build_plan, limit_config_for
from cellctl.quality_gate import maybe_requeue, requeue_missed, verdict
from cellctl.suspenders import Observation, SensorStale, SuspenderSet, suspenders_for

log = logging.getLogger("cellctl.daemon")

# Event kinds the journal already logs inside its own transactions.
_JOURNALED = {"sweep_started", "sweep_recorded", "sweep_discarded", "sweep_failed", "sweep_skipped",
              "sweep_analysed", "analysis_failed", "analysis_error"}
DONE_STATUSES = ("recorded", "analysed", "failed", "skipped")


def ensure_credential(campaign: Campaign, state_dir: Path) -> str:
    """The configured credential, else the state directory's own (created once, mode 0600).

    An inline credential (``operator.credential``) is also kept in ``STATE_DIR/credential``
    (0600): the copies of the campaign file in the state directory are redacted, and the
    operator commands on this machine read the credential from there."""
    cred = campaign.configured_credential()
    path = Path(state_dir) / "credential"
    if cred:
        warn_short_credential(campaign, cred)
        if campaign.operator.credential is not None and \
                (not path.exists() or path.read_text().strip() != cred):
            _write_private(path, cred + "\n")
        return cred
    if path.exists():
        os.chmod(path, 0o600)
        return path.read_text().strip()
    _write_private(path, secrets.token_urlsafe(24) + "\n")
    return path.read_text().strip()


def warn_short_credential(campaign: Campaign, cred: str) -> str | None:
    """Warn (one line, naming the field) about a configured credential short enough to
    guess: anyone who captures one signed request can test guesses offline (each costs a
    slow scrypt, but a word-like secret falls all the same). Returns the warning."""
    from cellctl.auth import MIN_CREDENTIAL_CHARS

    if len(cred) >= MIN_CREDENTIAL_CHARS:
        return None
    op = campaign.operator
    field = ("operator.credential" if op.credential is not None else
             "operator.credential_file" if op.credential_file is not None else "operator.credential_env")
    msg = (f"{field}: the credential has {len(cred)} characters; use at least {MIN_CREDENTIAL_CHARS} random "
           "ones (remove the field and the daemon makes one, or `python -c \"import secrets; "
           "print(secrets.token_urlsafe(24))\"`)")
    log.warning(msg)
    return msg


def _write_private(path: Path, text: str) -> None:
    """Write a file only its owner can read, atomically."""
    tmp = path.with_suffix(".part")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def redact_credential(toml_text: str, credential: str | None) -> str:
    """The campaign text with an inline credential's value replaced by ``"<redacted>"``."""
    import re

    out = re.sub(r'(?m)^(\s*credential\s*=\s*)("(?:[^"\\]|\\.)*"|\'[^\']*\')',
                 r'\1"<redacted>"', toml_text)
    out = re.sub(r'(\bcredential\s*=\s*)("(?:[^"\\]|\\.)*"|\'[^\']*\')', r'\1"<redacted>"', out)
    if credential and len(credential) >= 8:
        out = out.replace(credential, "<redacted>")
    return out


def connect_endpoint(listen_endpoint: str) -> str:
    """Where a local client reaches a listening endpoint (0.0.0.0 / [::] -> loopback)."""
    return listen_endpoint.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]")


def _write_json(path: Path, data: dict) -> None:
    _write_private(path, json.dumps(data, indent=1))


def _make_private_dir(path: Path) -> None:
    """Create (or tighten) a directory only its owner can enter: 0700."""
    path.mkdir(parents=True, exist_ok=True)
    os.chmod(path, 0o700)


# `cellctl run` exits with this when its endpoint stays taken (EX_TEMPFAIL): a service
# manager restarts it (README: RestartPreventExitStatus lists 2 3 4 only).
EXIT_ENDPOINT_BUSY = 75
BIND_RETRY_S = 2.0


class EndpointBusy(Exception):
    """The operator endpoint is held by another process (a squatter, or a daemon still exiting)."""


def open_listening_session(listen: list[str], wait_s: float, tls=None, sleep=time.sleep):
    """Listen on ``listen``; while the port is taken, retry every BIND_RETRY_S seconds for
    up to ``wait_s`` with one log line, then raise EndpointBusy. Other errors are the user's."""
    from adapters.zenoh_session import open_session

    end = time.monotonic() + wait_s
    said = False
    while True:
        try:
            return open_session(listen=listen, tls=tls)
        except Exception as exc:
            text = str(exc)
            if "in use" not in text.lower() and "addrinuse" not in text.lower():
                raise UserError(f"operator.endpoints: cannot listen on {', '.join(listen)}: {exc}") from None
            if time.monotonic() >= end:
                raise EndpointBusy(f"operator.endpoints: {', '.join(listen)} is still taken by another "
                                   f"process after {wait_s:g} s; exiting with {EXIT_ENDPOINT_BUSY} so "
                                   "the service manager restarts the daemon") from None
            if not said:
                log.warning("operator endpoint %s is taken by another process (address in use); "
                            "retrying every %g s for up to %g s", ", ".join(listen), BIND_RETRY_S, wait_s)
                said = True
            sleep(BIND_RETRY_S)


class Daemon:
    """Runs one campaign.

    Parameters
    ----------
    campaign : Campaign
    state_dir, adapter_kind, pace, listen : overrides of the campaign file.
    run_attempt, probe : inject a fake cell (tests of the state machine only); default:
        the real adapter and ``cellctl.sweep_runner.run_sweep``.
    analyze : inject a fake analysis into the in-process worker (tests only).
    on_update : callable(kind, message, data), e.g. a progress display.
    """

    def __init__(self, campaign: Campaign, *, state_dir: str | Path | None = None,
                 adapter_kind: str | None = None, pace: str | None = None,
                 listen: list[str] | None = None, run_attempt=None,
                 probe: Callable[[], Observation] | None = None, analyze=None,
                 in_process_worker: bool | None = None, drain_timeout_s: float = 900.0,
                 on_update: Callable[[str, str, dict], None] | None = None,
                 report: bool = False, retry_failed: bool = False, bind_wait_s: float | None = None):
        self.campaign = campaign
        # how long a taken endpoint is retried before EndpointBusy
        self.bind_wait_s = campaign.operator.bind_wait_s if bind_wait_s is None else bind_wait_s
        self.identity = None
        self.state_dir = campaign.state_path(state_dir).resolve()
        self.adapter_kind = adapter_kind or campaign.adapter.kind
        self.pace = pace or campaign.adapter.pace
        self._pace_explicit = pace is not None or "pace" in campaign.adapter.model_fields_set
        try:
            self.pace_factor = parse_pace(self.pace)
        except ValueError as exc:
            raise UserError(f"--pace: {exc}") from None
        self.listen = list(listen or campaign.operator.endpoints)
        self._fake_run_attempt = run_attempt
        self._fake_probe = probe
        self.analyze = analyze
        self.in_process_worker = campaign.bridge.in_process_worker if in_process_worker is None \
            else in_process_worker
        self.drain_timeout_s = drain_timeout_s
        self.on_update = on_update or (lambda kind, msg, data: None)
        self.want_report = report
        self.retry_failed = retry_failed
        self.phase = "starting"
        self.last_result: dict | None = None
        self._changes = 0
        self._abort_drain = False
        self._lock = threading.Lock()
        self.executor: Executor | None = None
        self.status = None
        self.journal: Journal | None = None
        self.plan: Plan | None = None
        self._wall0 = time.monotonic()
        self._cell_done_at_start = 0.0
        self.report_path: Path | None = None
        self._figures = None  # BackgroundFigures: each sweep's report figures as it is stored
        self._search_lock = threading.Lock()  # the bridge and the executor both advance the search
        self._search_polled = 0.0
        # the sweep documents (cellctl.documents): the executor, the zenoh publisher and any
        # in-process display (cellctl.progress) subscribe
        self.documents = DocumentBus()

    # -- preparation -----------------------------------------------------------------
    def prepare(self) -> list[str]:
        """Pre-flight, state directory, journal, recovery. Returns recovery notes."""
        self.plan = build_plan(self.campaign)
        self.plan.check()
        sd = self.state_dir
        try:
            _make_private_dir(sd)  # recordings, results, journal and secrets: owner only
        except FileExistsError:
            raise UserError(f"{sd}: state directory is a file, not a directory") from None
        except OSError as exc:
            raise UserError(f"{sd}: cannot create the state directory: {exc.strerror}") from None
        self._lock_state_dir(sd)
        _make_private_dir(sd / "recordings")
        _make_private_dir(sd / "results")
        old_umask = os.umask(0o077)  # the journal and its WAL files: 0600
        try:
            self.journal = Journal.open(sd)
        finally:
            os.umask(old_umask)
        for f in sd.glob("journal.sqlite*"):
            os.chmod(f, 0o600)
        c = self.campaign
        self.credential = ensure_credential(c, sd)
        from cellctl.auth import CellIdentity

        self.identity = CellIdentity.load_or_create(sd)
        source_text = redact_credential(c.source_text, c.operator.credential)
        created = self.journal.init_campaign(
            name=c.name, cell_id=c.cell_id, campaign_path=c.source_path or "<memory>",
            campaign_sha256=c.sha256, campaign_toml=source_text, engine_name=self.plan.engine_name,
            engine_sha256=self.plan.engine_sha256, software_version=__version__,
            sweeps=[{"sweep_id": s.sweep_id, "seq": s.seq, "definition": s.definition,
                     "est_duration_s": s.est_duration_s, "ramp_search": s.ramp_search}
                    for s in self.plan.sweeps])
        self.journal.scrub_campaign_toml(source_text)  # a journal of an older cellctl held the secret
        copy = sd / "campaign.toml"
        if source_text and (created or not copy.exists() or copy.read_text() != source_text):
            _write_private(copy, source_text)  # the file as last run, redacted (the journal keeps it too)
        notes = self.journal.recover()
        if self.retry_failed:
            notes += [f"{sid}: failed/skipped, queued again" for sid in self.journal.retry_failed()]
        for n in notes:
            self.journal.add_event("recovery", n)
        notes += [f"re-queued lost quality re-run {r}" for r in requeue_missed(self.journal, c.quality)]
        notes += self._advance_ramp_search()  # a decision or next search sweep a crash lost
        return notes

    def _lock_state_dir(self, sd: Path) -> None:
        """One daemon per state directory: an flock that dies with the process (kill -9 too)."""
        import fcntl

        fd = os.open(sd / "daemon.lock", os.O_RDWR | os.O_CREAT, 0o600)
        fh = os.fdopen(fd, "a+")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            other = fh.read().strip() or "?"
            fh.close()
            raise UserError(f"{sd}: another daemon (pid {other}) is running on this state directory")
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        self._lock_file = fh  # held until this process exits

    def release(self) -> None:
        """Release the state directory (the process exiting does it too)."""
        fh = getattr(self, "_lock_file", None)
        if fh is not None:
            fh.close()
            self._lock_file = None
        if self.journal is not None:
            self.journal.close()
            self.journal = None

    # -- events and status -----------------------------------------------------------------
    def publish(self, kind: str, message: str, data: dict | None = None) -> None:
        data = data or {}
        if kind not in _JOURNALED and self.journal is not None:
            try:
                self.journal.add_event(kind, message, data.get("sweep_id"), data)
            except Exception as exc:  # the journal is closed during shutdown
                log.debug("event not journaled: %s", exc)
        with self._lock:
            self._changes += 1
        if self.status is not None:  # peers get paths relative to the state directory
            self.status.publish_event(kind, relative_to_state(message, getattr(self, "state_dir", None)),
                                      relative_to_state(data, getattr(self, "state_dir", None)))
        log.info("%s: %s", kind, message)
        self.on_update(kind, message, data)

    def snapshot(self) -> dict:
        """The status document (see :mod:`cellctl.status`)."""
        j, ex = self.journal, self.executor
        rows = j.sweeps()
        counts = {s: 0 for s in ("pending", "running", "recorded", "analysed", "failed", "skipped")}
        for r in rows:
            counts[r.status] = counts.get(r.status, 0) + 1
        total = sum(r.est_duration_s or 0.0 for r in rows) or 1.0
        done = sum(r.est_duration_s or 0.0 for r in rows if r.status in DONE_STATUSES)
        cur = {}
        cur_s = 0.0
        if ex is not None and ex.progress.sweep_id is not None:
            p = ex.progress
            est = next((r.est_duration_s or 0.0 for r in rows if r.sweep_id == p.sweep_id), 0.0)
            cur_s = p.fraction * est
            cur = {"sweep_id": p.sweep_id, "attempt": p.attempt, "phase": p.phase,
                   "progress_pct": round(100.0 * p.fraction, 1)}
        remaining = max(total - done - cur_s, 0.0)
        elapsed = time.monotonic() - self._wall0
        done_here = done + cur_s - self._cell_done_at_start
        if done_here > 1.0 and elapsed > 1.0:
            rate = elapsed / done_here  # measured wall seconds per cell second
        else:
            rate = 1.0 / self.pace_factor if self.pace_factor else None
        eta_s = remaining * rate if rate is not None else None
        c = j.campaign()
        with self._lock:
            change = self._changes + (ex.change_counter if ex is not None else 0)
        return {
            "cell_id": self.campaign.cell_id, "campaign": self.campaign.name,
            "state": ex.state.value if ex is not None else "idle", "phase": self.phase,
            "campaign_state": c.state if c is not None else None,
            "current": cur, "progress_pct": round(100.0 * (done + cur_s) / total, 1),
            "eta_s": None if eta_s is None else round(eta_s, 1),
            "eta_utc": None if eta_s is None else
            (datetime.now(timezone.utc) + timedelta(seconds=eta_s)).isoformat(timespec="seconds"),
            "counts": counts, "done": counts["recorded"] + counts["analysed"],
            "failed": counts["failed"], "pending": counts["pending"] + counts["running"],
            "pause_reasons": list(ex.pause_reasons) if ex is not None else [],
            "outbox_pending": len(j.outbox(pending_only=True)),
            "last_result": self.last_result, "change": change,
            **self._ramp_search_snapshot(j, ex),
            "time_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        }

    @staticmethod
    def _ramp_search_snapshot(j, ex) -> dict:
        """``ramp_search``: per auto speed its state, ramp and why (only in auto campaigns)."""
        from cellctl.ramp_search_hook import status_lines

        lines = status_lines(j)
        if not lines:
            return {}
        return {"ramp_search": lines, "holding": ex.holding if ex is not None else None}

    def command(self, name: str, reason: str) -> tuple[bool, str]:
        ex = self.executor
        if ex is None:
            return False, f"daemon is {self.phase}; try again in a moment"
        if name == "abort" and self.phase == "waiting for analysis":
            self._abort_drain = True
            return True, "stop waiting for analysis; unanalysed sweeps stay in the outbox"
        return {"pause": ex.request_pause, "resume": lambda r: ex.request_resume(),
                "abort": ex.request_abort, "skip": ex.request_skip}[name](reason)

    # -- the bridge's hooks ------------------------------------------------------------------
    def _request_for(self, row) -> dict:
        cal = self.campaign.resolve(self.campaign.analysis.calibration)
        req: dict = {"analysis": dict(self.campaign.analysis.options), "reference": None,
                     "calibration": str(cal) if cal else None}
        if self._simulated_cell() and self.campaign.analysis.sim_reference:
            d = row.definition
            engine = self.campaign.engine_path()
            req["reference"] = {"engine_file": str(engine) if engine else None,
                                "profile": self.campaign.engine.profile,
                                "speed_rpm": d["speed_rpm"], "ivo_deg": d["ivo_deg"],
                                "evc_deg": d["evc_deg"], "dp_th_pa": d["dp_th_pa"],
                                "p_min_pa": d["p_min_pa"], "p_max_pa": d["p_max_pa"]}
        return req

    def _simulated_cell(self) -> bool:
        """The campaign's cell is the simulated engine of its engine file (reference curve valid)."""
        from adapters.base import AdapterError, adapter_class
        from adapters.capabilities import SimulatedCell

        try:
            return issubclass(adapter_class(self.adapter_kind), SimulatedCell)
        except AdapterError:
            return False

    def _on_result(self, row, summary: dict):
        return verdict(summary, self.campaign.quality)

    def _on_stored(self, sweep_id: str, summary: dict) -> None:
        self.last_result = {"sweep_id": sweep_id, **summary}
        if self.want_report:  # draw its figures now, so the report is ready when the campaign ends
            if self._figures is None:
                from cellctl.report.figure_cache import BackgroundFigures

                self._figures = BackgroundFigures(self.state_dir)
            self._figures.submit(sweep_id)
        row = self.journal.sweep(sweep_id)
        if row.ramp_search == "search":
            self._advance_ramp_search()
        elif self.campaign.quality.converge and row.parent_id is not None and row.quality_ok is not False:
            from cellctl.quality_gate import convergence_verdict

            ok, why = convergence_verdict(self.journal, row, self.campaign.sweeps.auto_ramp)
            if ok is False:
                self.journal.set_quality(sweep_id, False, why)
                row = self.journal.sweep(sweep_id)
        rerun = maybe_requeue(self.journal, row, row.quality_ok, row.quality_reason, self.campaign.quality)
        if rerun:
            self.publish("quality_rerun", f"{sweep_id}: {row.quality_reason}; re-queued as {rerun}",
                         {"sweep_id": sweep_id, "rerun_id": rerun})

    # -- the ramp search (ramp_s = "auto", cellctl.ramp_search_hook) ------------------------
    def _advance_ramp_search(self) -> list[str]:
        from cellctl.ramp_search_hook import advance

        if self.journal is None:
            return []
        with self._search_lock:
            return advance(self.journal, self.campaign, self.publish)

    def _hold(self) -> str | None:
        """The executor's hold: no sweep can run, but a ramp search still waits."""
        from cellctl.ramp_search_hook import waiting_reason

        if time.monotonic() - self._search_polled > 1.0:  # a failed search sweep moves it on too
            self._search_polled = time.monotonic()
            self._advance_ramp_search()
        return waiting_reason(self.journal)

    def _next_sweep(self):
        from cellctl.ramp_search_hook import next_sweep

        return next_sweep(self.journal, self.campaign)

    # -- the cell ------------------------------------------------------------------------
    # -- run -------------------------------------------------------------------------------
    def run(self) -> str:
        """Run the campaign to its end; returns completed | aborted | failed."""
        from adapters.capabilities import Resumable, SimulatedCell
        from adapters.zenoh_session import open_session

        if self.journal is None:
            self.prepare()
        sd = self.state_dir
        c = self.campaign
        session = worker = worker_session = outbox = adapter = sweep_publisher = status_data = None
        os.close(os.open(sd / "daemon.log", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600))
        os.chmod(sd / "daemon.log", 0o600)
        handler = logging.FileHandler(sd / "daemon.log")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        logging.getLogger("cellctl").addHandler(handler)
        logging.getLogger("cellctl").setLevel(logging.INFO)
        old_signals = self._install_signals()
        refusals = None
        try:
            tls = self.tls_files("cell")
            session = open_listening_session(self.listen, self.bind_wait_s, tls=tls)
            from cellctl.refusals import RefusalCounter
            from cellctl.status import StatusServer

            refusals = RefusalCounter(self.publish).start()

            _write_json(sd / "daemon.json", {"pid": os.getpid(), "cell_id": c.cell_id,
                                             "endpoints": self.listen, "campaign": c.name,
                                             "started_utc": datetime.now(timezone.utc).isoformat()})
            self.status = StatusServer(session, c.cell_id, self.snapshot, self.command, self.credential,
                                       log_event=self.publish, identity=self.identity,
                                       refusals=refusals, period_s=c.operator.status_period_s).start()
            from cellctl.status_data import StatusData

            status_data = StatusData(self.status, sd).start()  # map, results, figures: undeclared with the server
            from cellctl.sweep_publisher import SweepPublisher

            sweep_publisher = SweepPublisher(session, c.cell_id, self.identity, self.documents,
                                             state_dir=sd).start()
            outbox = Outbox(session, self.journal, c.cell_id, sd / "results",
                            request_for=self._request_for, on_result=self._on_result,
                            on_stored=self._on_stored, reoffer_s=c.bridge.reoffer_s,
                            credential=self.credential, publish=self.publish,
                            identity=self.identity, refusals=refusals).start()
            if self.in_process_worker:
                worker_session = open_session(connect=[connect_endpoint(self.listen[0])], tls=tls)
                worker = Worker(worker_session, c.cell_id, f"daemon-{os.getpid()}",
                                analyze=self.analyze, credential=self.credential,
                                cell_key=self.identity.public_b64).start()
            if self._fake_run_attempt is not None:
                run_attempt, probe = self._fake_run_attempt, self._fake_probe
                on_pause = on_resume = None
                limit_map = self.plan.limits
                stale_channels = None
            else:
                from cellctl.preflight import load_engine_for

                engine = load_engine_for(c)
                limits = limit_config_for(c, engine)
                first = self.journal.next_pending()
                adapter = open_adapter(c, self.adapter_kind, self.pace, self._pace_explicit,
                                       first.speed_rpm if first is not None else None)
                run_attempt = make_run_attempt(adapter, c, engine if isinstance(adapter, SimulatedCell) else None,
                                               limits, self.publish, engine_file=engine)
                stale_channels = limits.stale_watch()  # every limit's own channel too
                probe = make_probe(adapter, 0.1, stale_channels)
                on_pause = adapter.safe_state
                on_resume = adapter.resume if isinstance(adapter, Resumable) else None
                limit_map = self.plan.limits
            sus = suspenders_for(c, limit_map, sd)
            if stale_channels is not None:
                sus = [SensorStale(stale_channels) if isinstance(s, SensorStale) else s for s in sus]
            self.executor = Executor(
                self.journal, run_attempt, probe=probe,
                suspenders=SuspenderSet(sus, c.suspenders.settle_s, publish=self.publish),
                on_recorded=lambda sid: outbox.kick(), publish=self.publish, on_pause=on_pause,
                on_resume=on_resume, paused_poll_s=c.suspenders.poll_s,
                recording_path_for=lambda sid, n: str(sd / "recordings" / f"{sid}.a{n}.mf4"),
                hold=self._hold, next_sweep=self._next_sweep, bus=self.documents)
            self._wall0 = time.monotonic()
            self._cell_done_at_start = sum(r.est_duration_s or 0.0 for r in self.journal.sweeps()
                                           if r.status in DONE_STATUSES)
            outcome = self._loop(outbox)
            return outcome
        finally:
            self.phase = "stopping"
            for part in (worker, outbox):
                if part is not None:
                    part.stop()
            if adapter is not None:
                try:
                    adapter.close()  # drives the cell to the safe state first
                except Exception as exc:
                    log.warning("adapter close failed: %s", exc)
            if sweep_publisher is not None:
                sweep_publisher.stop()
            if self.status is not None:
                self.status.stop()
            if status_data is not None:
                status_data.close()
            if refusals is not None:
                refusals.stop()
            for s in (worker_session, session):
                if s is not None:
                    try:
                        s.close()
                    except Exception:
                        pass
            try:
                (sd / "daemon.json").unlink()
            except FileNotFoundError:
                pass
            for sig, h in old_signals.items():
                signal.signal(sig, h)
            logging.getLogger("cellctl").removeHandler(handler)
            handler.close()

    def tls_files(self, role: str):
        """The TLS files of ``operator.tls_dir`` for ``role`` (cell | client), or None."""
        from adapters.zenoh_session import TlsFiles

        d = self.campaign.operator.tls_dir
        if d is None:
            return None
        try:
            return TlsFiles.from_dir(self.campaign.resolve(d), role)
        except FileNotFoundError as exc:
            raise UserError(f"operator.tls_dir: {exc}") from None

    def _install_signals(self) -> dict:
        """SIGTERM / first Ctrl-C: abort cleanly (attempt discarded, cell safe); second: exit now."""
        if threading.current_thread() is not threading.main_thread():
            return {}

        def on_signal(signum, frame):
            name = signal.Signals(signum).name
            ex = self.executor
            if ex is None or ex.outcome is not None or getattr(self, "_signalled", False):
                raise KeyboardInterrupt
            self._signalled = True
            self._abort_drain = True
            ex.request_abort(f"{name} received")
        old = {}
        for sig in (signal.SIGTERM, signal.SIGINT):
            old[sig] = signal.signal(sig, on_signal)
        return old

    def _loop(self, outbox: Outbox) -> str:
        ex = self.executor
        while True:
            self.phase = "sweeping"
            outcome = ex.run()
            if outcome != "completed":
                break
            self.phase = "waiting for analysis"
            self.publish("phase", f"all sweeps run; waiting for {outbox.pending()} analyses",
                         {"pending": outbox.pending()})
            drained = outbox.wait_drained(self.drain_timeout_s,
                                          should_stop=lambda: self._abort_drain)
            if not drained:
                self.publish("phase", f"{outbox.pending()} sweeps still wait for analysis; they are "
                             "offered again when the daemon runs on this state directory", {})
                if self._abort_drain:  # the operator stopped the wait: not a completed campaign
                    outcome = "aborted"
                    self.journal.set_campaign_state("aborted", "aborted while waiting for analysis")
                break
            if self.journal.next_pending() is None:
                break  # no quality-gate re-runs queued meanwhile
        self.phase = "finished"
        self.publish("finished", f"campaign {outcome}", {"outcome": outcome,
                                                          "counts": self.journal.counts()})
        if self.want_report:
            if self._figures is not None:
                self._figures.finish()
            self.report_path = build_report_if_available(self.state_dir, self.publish)
        return outcome


def build_report_if_available(state_dir: Path, publish=None) -> Path | None:
    """The campaign report (issue 6) when that package is installed; a clear note if not."""
    try:
        from cellctl.report import build_report
    except ImportError:
        if publish:
            publish("report", "campaign report not available (cellctl.report is not installed)", {})
        return None
    try:
        path = Path(build_report(state_dir))
    except Exception as exc:  # the report must never cost the campaign its exit status
        if publish:
            publish("report", f"campaign report failed: {type(exc).__name__}: {exc}", {})
        return None
    if publish:
        publish("report", f"campaign report: {path}", {"path": str(path)})
    return path
