"""The campaign journal: one SQLite file (WAL mode) that survives ``kill -9`` at any moment.

Everything the daemon knows about a campaign lives here: the campaign itself, every
sweep with its status and attempt number, every attempt (kept, also the discarded
ones), the analysis outbox, the analysis results and an append-only event log. Every
state change is one transaction, so a crash leaves the journal either before or after
a change, never half-way.

Sweep life cycle::

    pending --start_attempt--> running --finish_recorded--> recorded --store_result--> analysed
                                  |  \\--discard_attempt (pause / fault mid-ramp)--> pending
                                  |   \\--fail_sweep (limit trip, ...)-------------> failed
    pending --skip_sweep--> skipped
    running --(crash)--> recover() --> pending (attempt kept as 'interrupted')
                              or --> recorded, if the attempt's recording was complete

Recovery rules (:meth:`Journal.recover`, called by the daemon at start-up):

* a sweep left ``running`` becomes ``pending``; its attempt is kept with outcome
  ``interrupted`` and the next start is a new attempt number. If the attempt's
  recording file is complete (the recorder renames ``.part`` only after fsync), it
  is adopted instead: no recording is lost.
* a ``recorded`` sweep without a result stays in the outbox and is re-offered.
* results are keyed by sweep id: a second result for the same sweep is ignored
  (:meth:`Journal.store_result` returns ``False``), so nothing counts twice.

Upgrades: ``meta.schema_version`` is read at every open. A journal written by an older
release is migrated forward (:data:`_MIGRATIONS`, one transaction: it is at the old
version or the new one, never half-way, and a failing migration leaves it unchanged); a
journal from a newer release is refused in one line (also read-only), never guessed at.
A new journal is created at version 1 and migrated like any other, so both are the same.
Rows are written with named columns, so a column added by a migration breaks no insert.
A migration only adds (tables, nullable or defaulted columns, indexes): the version-1
layout in :data:`_SCHEMA_V1` is never edited.

Read API (used by ``cellctl report``, ``cellctl status`` and the tests)::

    j = Journal.open(state_dir, readonly=True)
    j.campaign()  -> CampaignRow | None
    j.sweeps()    -> list[SweepRow]        (in campaign order)
    j.sweep(sweep_id) -> SweepRow
    j.attempts(sweep_id=None) -> list[AttemptRow]
    j.results()   -> list[ResultRow];  j.result(sweep_id) -> ResultRow | None
    j.events(since_id=0, kind=None) -> list[EventRow]
    j.counts()    -> dict[status, n]
    j.outbox(pending_only=True) -> list[OutboxRow]
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
import threading
from pathlib import Path

from cellctl.errors import UserError
from cellctl.journal_rows import (AttemptRow, CampaignRow, EventRow, OutboxRow, ResultRow, SweepRow,
                                  _row, utc_now)

__all__ = ["Journal", "JOURNAL_FILE", "SWEEP_STATUSES", "CampaignRow", "SweepRow", "AttemptRow",
           "OutboxRow", "ResultRow", "EventRow", "utc_now"]

JOURNAL_FILE = "journal.sqlite"
SWEEP_STATUSES = ("pending", "running", "recorded", "analysed", "failed", "skipped")
SCHEMA_VERSION = 3  # the journal layout this code writes; older journals are migrated forward

# The layout of schema version 1 (cellctl up to the first release): every journal starts
# here and is brought to SCHEMA_VERSION by the _MIGRATIONS, so a new journal and a
# migrated one are the same. Never edit it: add a migration instead.
_SCHEMA_V1 = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE campaign (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    name TEXT NOT NULL, cell_id TEXT NOT NULL, campaign_path TEXT NOT NULL,
    campaign_sha256 TEXT NOT NULL, campaign_toml TEXT NOT NULL,
    engine_name TEXT, engine_sha256 TEXT, software_version TEXT,
    state TEXT NOT NULL, created_utc TEXT NOT NULL, updated_utc TEXT NOT NULL);
CREATE TABLE sweeps (
    sweep_id TEXT PRIMARY KEY, seq INTEGER NOT NULL,
    speed_rpm REAL NOT NULL, ivo_deg REAL NOT NULL, evc_deg REAL NOT NULL,
    p_min_pa REAL, p_max_pa REAL, t_ramp_s REAL, est_duration_s REAL,
    definition_json TEXT NOT NULL,
    status TEXT NOT NULL, attempt INTEGER NOT NULL DEFAULT 0, reason TEXT,
    recording_path TEXT, result_path TEXT, started_utc TEXT, finished_utc TEXT,
    parent_id TEXT, superseded_by TEXT, quality_ok INTEGER, quality_reason TEXT);
CREATE TABLE attempts (
    sweep_id TEXT NOT NULL, attempt INTEGER NOT NULL,
    started_utc TEXT NOT NULL, finished_utc TEXT, outcome TEXT NOT NULL,
    reason TEXT, recording_path TEXT,
    PRIMARY KEY (sweep_id, attempt));
CREATE TABLE outbox (
    sweep_id TEXT PRIMARY KEY, attempt INTEGER NOT NULL, recording_path TEXT NOT NULL,
    enqueued_utc TEXT NOT NULL, offers INTEGER NOT NULL DEFAULT 0, last_offer_utc TEXT,
    acked_utc TEXT);
CREATE TABLE results (
    sweep_id TEXT PRIMARY KEY, attempt INTEGER NOT NULL, result_path TEXT,
    summary_json TEXT NOT NULL, worker TEXT, received_utc TEXT NOT NULL);
CREATE TABLE events (
    id INTEGER PRIMARY KEY AUTOINCREMENT, time_utc TEXT NOT NULL, kind TEXT NOT NULL,
    sweep_id TEXT, message TEXT NOT NULL, data_json TEXT);
"""

#: version -> (why, SQL statements) taking a journal from version - 1 to version. Each
#: runs inside the one transaction that also updates meta.schema_version, so a journal
#: is at one version or the next, never half-way (SQLite DDL is transactional).
_MIGRATIONS: dict[int, tuple[str, tuple[str, ...]]] = {
    2: ("index the event log by kind and sweep (the bridge counts a sweep's analysis tries, "
        "status and report read events by kind)",
        ("CREATE INDEX events_by_kind ON events (kind, sweep_id)",)),
    3: ("ramp times found in the cell (ramp_s = \"auto\"): a sweep's role in a speed's ramp "
        "search, and each auto speed's search state (cellctl.ramp_search_hook)",
        ("ALTER TABLE sweeps ADD COLUMN ramp_search TEXT",
         "CREATE TABLE ramp_searches (speed_rpm REAL PRIMARY KEY, state TEXT NOT NULL, ramp_s REAL,"
         " sweep_id TEXT, reason TEXT, data_json TEXT, updated_utc TEXT NOT NULL)")),
}


def _statements(script: str) -> list[str]:
    return [x.strip() for x in script.split(";") if x.strip()]


class Journal:
    """The durable state of one campaign, in ``<state_dir>/journal.sqlite``.

    Thread-safe: one connection guarded by a lock (the executor, the bridge and the
    status server share it). Other processes may read it at the same time (WAL).
    """

    def __init__(self, path: Path, readonly: bool = False):
        self.path = Path(path)
        self.readonly = readonly
        self._lock = threading.RLock()
        if readonly:
            if not self.path.exists():
                raise UserError(f"{self.path.parent}: no campaign journal ({JOURNAL_FILE}) there")
            uri = f"file:{self.path}?mode=ro"
            self._db = sqlite3.connect(uri, uri=True, check_same_thread=False, timeout=10.0)
            with self._not_a_journal():  # no table check: a daemon may be creating them right now
                self._db.execute("SELECT name FROM sqlite_master LIMIT 1").fetchall()
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(str(self.path), check_same_thread=False, timeout=10.0,
                                       isolation_level=None)
            with self._not_a_journal():
                self._db.execute("PRAGMA journal_mode=WAL")
            # FULL: a committed transaction survives power loss too, not only kill -9.
            self._db.execute("PRAGMA synchronous=FULL")
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA busy_timeout=10000")
        try:
            with self._not_a_journal():
                if readonly:
                    self._check_version(self._stored_version())
                else:
                    self._migrate()
        except BaseException:
            self._db.close()
            raise

    # -- schema versions -----------------------------------------------------------
    def _stored_version(self) -> int:
        """The journal's schema version: 0 for an empty file (a new journal)."""
        tables = {r[0] for r in self._db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if "meta" not in tables:
            return 1 if "campaign" in tables else 0
        row = self._db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
        if row is None:
            return 1
        try:
            return int(row[0])
        except ValueError:
            raise UserError(f"{self.path}: unreadable journal schema version {row[0]!r}") from None

    def _check_version(self, version: int) -> None:
        if version > SCHEMA_VERSION:
            raise UserError(f"{self.path}: journal schema version {version} was written by a newer "
                            f"cellctl (this one reads up to {SCHEMA_VERSION}): upgrade cellctl, or use "
                            "another --state-dir")

    def _migrate(self) -> None:
        """Create a new journal or bring an older one to SCHEMA_VERSION, in one transaction."""
        with self._tx() as db:
            version = self._stored_version()
            self._check_version(version)
            if version == SCHEMA_VERSION:
                return
            start = version
            if version == 0:
                for stmt in _statements(_SCHEMA_V1):  # a new journal: version 1, then migrated
                    db.execute(stmt)
                db.execute("INSERT INTO meta VALUES ('schema_version', '1')")
                version = 1
            done = []
            for target in range(version + 1, SCHEMA_VERSION + 1):
                why, stmts = _MIGRATIONS[target]
                try:
                    for stmt in stmts:
                        db.execute(stmt)
                except sqlite3.DatabaseError as exc:  # rolled back by _tx: the journal is unchanged
                    raise UserError(f"{self.path}: journal migration to schema {target} failed "
                                    f"({exc}); the journal is unchanged at schema {start}") from None
                done.append(f"{target}: {why}")
            db.execute("INSERT OR REPLACE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
            if start > 0:
                self._event(db, "journal_migrated",
                            f"journal schema {start} -> {SCHEMA_VERSION} ({'; '.join(done)})",
                            data={"from": start, "to": SCHEMA_VERSION})

    @contextlib.contextmanager
    def _not_a_journal(self):
        """A file that is not an SQLite database at all (garbage, a recording) is the user's."""
        try:
            yield
        except sqlite3.DatabaseError as exc:
            if isinstance(exc, sqlite3.OperationalError):  # locked, I/O: not a user mistake
                raise
            self._db.close()
            raise UserError(f"{self.path}: cannot read the journal (not a cellctl journal: {exc})") from None

    @classmethod
    def open(cls, state_dir: str | Path, readonly: bool = False) -> "Journal":
        """Open (or, unless ``readonly``, create) the journal of a state directory."""
        return cls(Path(state_dir) / JOURNAL_FILE, readonly=readonly)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def __enter__(self) -> "Journal":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- transactions ------------------------------------------------------------
    def _tx(self):
        journal = self

        class _Tx:
            def __enter__(self_inner):
                journal._lock.acquire()
                journal._db.execute("BEGIN IMMEDIATE")
                return journal._db

            def __exit__(self_inner, exc_type, exc, tb):
                try:
                    journal._db.execute("COMMIT" if exc_type is None else "ROLLBACK")
                finally:
                    journal._lock.release()
                return False

        return _Tx()

    def _query(self, sql: str, args: tuple = ()) -> list[sqlite3.Row]:
        with self._lock:
            return self._db.execute(sql, args).fetchall()

    @staticmethod
    def _event(db, kind: str, message: str, sweep_id: str | None = None,
               data: dict | None = None) -> int:
        cur = db.execute(
            "INSERT INTO events (time_utc, kind, sweep_id, message, data_json) VALUES (?,?,?,?,?)",
            (utc_now(), kind, sweep_id, message, json.dumps(data) if data is not None else None))
        return int(cur.lastrowid)

    # -- read API ----------------------------------------------------------------
    def campaign(self) -> CampaignRow | None:
        rows = self._query("SELECT * FROM campaign WHERE id = 1")
        return _row(CampaignRow, rows[0]) if rows else None

    def sweeps(self) -> list[SweepRow]:
        rows = self._query("SELECT * FROM sweeps ORDER BY seq")
        return [_row(SweepRow, r, {"definition": "definition_json"}) for r in rows]

    def sweep(self, sweep_id: str) -> SweepRow:
        rows = self._query("SELECT * FROM sweeps WHERE sweep_id = ?", (sweep_id,))
        if not rows:
            raise KeyError(sweep_id)
        return _row(SweepRow, rows[0], {"definition": "definition_json"})

    def attempts(self, sweep_id: str | None = None) -> list[AttemptRow]:
        if sweep_id is None:
            rows = self._query("SELECT * FROM attempts ORDER BY started_utc, sweep_id, attempt")
        else:
            rows = self._query("SELECT * FROM attempts WHERE sweep_id = ? ORDER BY attempt",
                               (sweep_id,))
        return [_row(AttemptRow, r) for r in rows]

    def outbox(self, pending_only: bool = True) -> list[OutboxRow]:
        where = "WHERE acked_utc IS NULL" if pending_only else ""
        rows = self._query(f"SELECT * FROM outbox {where} ORDER BY enqueued_utc")
        return [_row(OutboxRow, r) for r in rows]

    def results(self) -> list[ResultRow]:
        rows = self._query("SELECT r.* FROM results r JOIN sweeps s USING (sweep_id) ORDER BY s.seq")
        return [_row(ResultRow, r, {"summary": "summary_json"}) for r in rows]

    def result(self, sweep_id: str) -> ResultRow | None:
        rows = self._query("SELECT * FROM results WHERE sweep_id = ?", (sweep_id,))
        return _row(ResultRow, rows[0], {"summary": "summary_json"}) if rows else None

    def events(self, since_id: int = 0, kind: str | None = None) -> list[EventRow]:
        if kind is None:
            rows = self._query("SELECT * FROM events WHERE id > ? ORDER BY id", (since_id,))
        else:
            rows = self._query("SELECT * FROM events WHERE id > ? AND kind = ? ORDER BY id",
                               (since_id, kind))
        return [_row(EventRow, r, {"data": "data_json"}) for r in rows]

    def counts(self) -> dict[str, int]:
        out = {s: 0 for s in SWEEP_STATUSES}
        for r in self._query("SELECT status, COUNT(*) AS n FROM sweeps GROUP BY status"):
            out[r["status"]] = int(r["n"])
        return out

    def next_pending(self) -> SweepRow | None:
        # a sweep held for its speed's ramp search ('held') waits until the ramp is decided
        rows = self._query("SELECT * FROM sweeps WHERE status = 'pending' AND "
                           "(ramp_search IS NULL OR ramp_search != 'held') ORDER BY seq LIMIT 1")
        return _row(SweepRow, rows[0], {"definition": "definition_json"}) if rows else None

    # -- campaign ----------------------------------------------------------------
    def init_campaign(self, *, name: str, cell_id: str, campaign_path: str, campaign_sha256: str,
                      campaign_toml: str, engine_name: str | None, engine_sha256: str | None,
                      software_version: str, sweeps: list[dict]) -> bool:
        """Record a new campaign and its planned sweeps; ``False`` if it is already there.

        A state directory belongs to one campaign. Resuming with an edited campaign file
        is accepted only if the plan is unchanged (same sweeps, same definitions: a new
        credential or description is fine); a changed plan is refused, naming the first
        difference, because it must not silently mix with recorded sweeps.
        """
        with self._tx() as db:
            row = db.execute("SELECT campaign_sha256, campaign_path FROM campaign").fetchone()
            if row is not None:
                if row["campaign_sha256"] != campaign_sha256:
                    diff = self._plan_difference(db, sweeps)
                    if diff:
                        raise UserError(
                            f"{self.path.parent}: the campaign's plan changed ({diff}); use a new "
                            "--state-dir for a changed campaign")
                    db.execute("UPDATE campaign SET campaign_sha256=?, campaign_toml=?, campaign_path=?,"
                               " updated_utc=?", (campaign_sha256, campaign_toml, campaign_path, utc_now()))
                    self._event(db, "campaign_file_changed",
                                f"campaign file {campaign_path} edited; the plan is unchanged")
                return False
            now = utc_now()
            db.execute("INSERT INTO campaign (id, name, cell_id, campaign_path, campaign_sha256, "
                       "campaign_toml, engine_name, engine_sha256, software_version, state, "
                       "created_utc, updated_utc) VALUES (1,?,?,?,?,?,?,?,?,?,?,?)",
                       (name, cell_id, campaign_path, campaign_sha256, campaign_toml, engine_name,
                        engine_sha256, software_version, "created", now, now))
            for s in sweeps:
                self._insert_sweep(db, s)
            self._event(db, "campaign_created", f"campaign {name}: {len(sweeps)} sweeps planned",
                        data={"n_sweeps": len(sweeps)})
            return True

    @staticmethod
    def _plan_difference(db, sweeps: list[dict]) -> str | None:
        """First difference between the stored plan (quality re-runs aside) and ``sweeps``."""
        stored = db.execute("SELECT sweep_id, definition_json, ramp_search FROM sweeps WHERE parent_id"
                            " IS NULL ORDER BY seq").fetchall()
        old = {r["sweep_id"]: json.loads(r["definition_json"]) for r in stored}
        for r in stored:  # a held sweep's ramp was set by its speed's search, not by the file
            if r["ramp_search"] == "released" and r["sweep_id"] in old:
                new_def = next((s["definition"] for s in sweeps if s["sweep_id"] == r["sweep_id"]), None)
                if new_def is not None:
                    old[r["sweep_id"]] = {**old[r["sweep_id"]], "t_ramp_s": new_def.get("t_ramp_s")}
        new = {s["sweep_id"]: s["definition"] for s in sweeps}
        for sid in old.keys() | new.keys():
            if sid not in new:
                return f"sweep {sid} removed"
            if sid not in old:
                return f"sweep {sid} added"
            for k in sorted(old[sid].keys() | new[sid].keys()):
                if old[sid].get(k) != new[sid].get(k):
                    return f"sweep {sid}: {k} {old[sid].get(k)!r} -> {new[sid].get(k)!r}"
        if [r["sweep_id"] for r in stored] != [s["sweep_id"] for s in sweeps]:
            return "sweep order"
        return None

    @staticmethod
    def _insert_sweep(db, s: dict) -> None:
        d = s["definition"]
        db.execute(
            "INSERT INTO sweeps (sweep_id, seq, speed_rpm, ivo_deg, evc_deg, p_min_pa, p_max_pa,"
            " t_ramp_s, est_duration_s, definition_json, status, attempt, parent_id, ramp_search)"
            " VALUES (?,?,?,?,?,?,?,?,?,?,'pending',0,?,?)",
            (s["sweep_id"], s["seq"], d["speed_rpm"], d["ivo_deg"], d["evc_deg"], d.get("p_min_pa"),
             d.get("p_max_pa"), d.get("t_ramp_s"), s.get("est_duration_s"), json.dumps(d),
             s.get("parent_id"), s.get("ramp_search")))

    def scrub_campaign_toml(self, campaign_toml: str) -> bool:
        """Replace the stored campaign text (e.g. by its redacted form), zeroing the old
        bytes on disk (secure_delete, WAL checkpoint); ``True`` if it changed."""
        with self._lock:
            row = self._db.execute("SELECT campaign_toml FROM campaign").fetchone()
            if row is None or row[0] == campaign_toml:
                return False
            self._db.execute("PRAGMA secure_delete=ON")
            with self._tx() as db:
                db.execute("UPDATE campaign SET campaign_toml = ?", (campaign_toml,))
            self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            return True

    def set_campaign_state(self, state: str, message: str | None = None) -> None:
        with self._tx() as db:
            db.execute("UPDATE campaign SET state = ?, updated_utc = ?", (state, utc_now()))
            self._event(db, "campaign_state", message or f"campaign {state}", data={"state": state})

    def add_event(self, kind: str, message: str, sweep_id: str | None = None,
                  data: dict | None = None) -> int:
        with self._tx() as db:
            return self._event(db, kind, message, sweep_id, data)

    # -- recovery ----------------------------------------------------------------
    def recover(self) -> list[str]:
        """Repair the state a crash left behind; returns what was done, one line each."""
        done: list[str] = []
        with self._tx() as db:
            for r in db.execute("SELECT * FROM sweeps WHERE status = 'running'").fetchall():
                sid, n = r["sweep_id"], r["attempt"]
                a = db.execute("SELECT recording_path FROM attempts WHERE sweep_id=? AND attempt=?",
                               (sid, n)).fetchone()
                rec = a["recording_path"] if a is not None else None
                if rec and Path(rec).is_file():
                    self._record(db, sid, n, rec, "adopted after restart")
                    done.append(f"{sid}: attempt {n} adopted (its recording is complete)")
                    continue
                db.execute("UPDATE attempts SET outcome='interrupted', finished_utc=?, reason=?"
                           " WHERE sweep_id=? AND attempt=?",
                           (utc_now(), "daemon stopped during the sweep", sid, n))
                db.execute("UPDATE sweeps SET status='pending', reason=? WHERE sweep_id=?",
                           (f"attempt {n} interrupted by a daemon restart", sid))
                self._event(db, "sweep_interrupted", f"{sid}: attempt {n} interrupted; re-run",
                            sid, {"attempt": n})
                done.append(f"{sid}: attempt {n} interrupted, will be re-run as attempt {n + 1}")
        return done

    # -- sweep transitions ---------------------------------------------------------
    def start_attempt(self, sweep_id: str, recording_path_for) -> tuple[int, str]:
        """Mark a pending sweep running as a new attempt.

        ``recording_path_for(attempt) -> str`` names the attempt's recording file.
        Returns ``(attempt, recording_path)``.
        """
        with self._tx() as db:
            r = db.execute("SELECT status, attempt FROM sweeps WHERE sweep_id=?", (sweep_id,)).fetchone()
            if r is None or r["status"] != "pending":
                raise RuntimeError(f"{sweep_id}: cannot start, status is {r and r['status']}")
            n = int(r["attempt"]) + 1
            rec = str(recording_path_for(n))
            now = utc_now()
            db.execute("UPDATE sweeps SET status='running', attempt=?, started_utc=?, "
                       "finished_utc=NULL WHERE sweep_id=?", (n, now, sweep_id))
            db.execute("INSERT INTO attempts (sweep_id, attempt, started_utc, finished_utc, outcome, "
                       "reason, recording_path) VALUES (?,?,?,NULL,'running',NULL,?)",
                       (sweep_id, n, now, rec))
            self._event(db, "sweep_started", f"{sweep_id}: attempt {n} started", sweep_id,
                        {"attempt": n})
            return n, rec

    def _record(self, db, sweep_id: str, attempt: int, recording_path: str, note: str) -> None:
        now = utc_now()
        db.execute("UPDATE attempts SET outcome='recorded', finished_utc=?, recording_path=?"
                   " WHERE sweep_id=? AND attempt=?", (now, recording_path, sweep_id, attempt))
        db.execute("UPDATE sweeps SET status='recorded', recording_path=?, finished_utc=?, reason=NULL"
                   " WHERE sweep_id=?", (recording_path, now, sweep_id))
        db.execute("INSERT INTO outbox (sweep_id, attempt, recording_path, enqueued_utc) VALUES (?,?,?,?)"
                   " ON CONFLICT(sweep_id) DO UPDATE SET attempt=excluded.attempt,"
                   " recording_path=excluded.recording_path, enqueued_utc=excluded.enqueued_utc,"
                   " offers=0, last_offer_utc=NULL, acked_utc=NULL",
                   (sweep_id, attempt, recording_path, now))
        self._event(db, "sweep_recorded", f"{sweep_id}: attempt {attempt} recorded ({note})",
                    sweep_id, {"attempt": attempt, "recording_path": recording_path})

    def finish_recorded(self, sweep_id: str, attempt: int, recording_path: str) -> None:
        """The attempt's recording is complete: sweep -> recorded, and into the outbox."""
        with self._tx() as db:
            self._record(db, sweep_id, attempt, str(recording_path), "complete")

    def discard_attempt(self, sweep_id: str, attempt: int, reason: str) -> None:
        """A ramp is atomic: an interrupted attempt is kept as 'discarded', the sweep re-runs."""
        with self._tx() as db:
            db.execute("UPDATE attempts SET outcome='discarded', finished_utc=?, reason=?"
                       " WHERE sweep_id=? AND attempt=?", (utc_now(), reason, sweep_id, attempt))
            db.execute("UPDATE sweeps SET status='pending', reason=? WHERE sweep_id=?",
                       (f"attempt {attempt} discarded: {reason}", sweep_id))
            self._event(db, "sweep_discarded", f"{sweep_id}: attempt {attempt} discarded ({reason})",
                        sweep_id, {"attempt": attempt, "reason": reason})

    def fail_sweep(self, sweep_id: str, attempt: int, reason: str) -> None:
        with self._tx() as db:
            now = utc_now()
            db.execute("UPDATE attempts SET outcome='failed', finished_utc=?, reason=?"
                       " WHERE sweep_id=? AND attempt=?", (now, reason, sweep_id, attempt))
            db.execute("UPDATE sweeps SET status='failed', reason=?, finished_utc=? WHERE sweep_id=?",
                       (reason, now, sweep_id))
            self._event(db, "sweep_failed", f"{sweep_id}: failed: {reason}", sweep_id,
                        {"attempt": attempt, "reason": reason})

    def skip_sweep(self, sweep_id: str, reason: str) -> None:
        with self._tx() as db:
            r = db.execute("SELECT status FROM sweeps WHERE sweep_id=?", (sweep_id,)).fetchone()
            if r is None or r["status"] not in ("pending", "running"):
                return
            db.execute("UPDATE attempts SET outcome='discarded', finished_utc=?, reason=?"
                       " WHERE sweep_id=? AND outcome='running'", (utc_now(), reason, sweep_id))
            db.execute("UPDATE sweeps SET status='skipped', reason=? WHERE sweep_id=?",
                       (reason, sweep_id))
            self._event(db, "sweep_skipped", f"{sweep_id}: skipped ({reason})", sweep_id)

    def retry_failed(self) -> list[str]:
        """Put failed and skipped sweeps back to pending (each runs as a new attempt)."""
        with self._tx() as db:
            rows = db.execute("SELECT sweep_id, status FROM sweeps WHERE status IN ('failed', 'skipped')"
                              " ORDER BY seq").fetchall()
            for r in rows:
                db.execute("UPDATE sweeps SET status='pending', reason=? WHERE sweep_id=?",
                           (f"retry after {r['status']}", r["sweep_id"]))
                self._event(db, "sweep_retry", f"{r['sweep_id']}: {r['status']} -> pending (retry)",
                            r["sweep_id"])
            return [r["sweep_id"] for r in rows]

    # -- outbox and results -------------------------------------------------------------
    def mark_offered(self, sweep_id: str) -> None:
        with self._tx() as db:
            db.execute("UPDATE outbox SET offers = offers + 1, last_offer_utc = ? WHERE sweep_id=?",
                       (utc_now(), sweep_id))

    def store_result(self, sweep_id: str, attempt: int, summary: dict, result_path: str | None,
                     worker: str | None, quality_ok: bool | None = None,
                     quality_reason: str | None = None) -> bool:
        """Store an analysis result; idempotent per sweep id (``False``: already stored)."""
        with self._tx() as db:
            r = db.execute("SELECT status, attempt FROM sweeps WHERE sweep_id=?", (sweep_id,)).fetchone()
            if r is None:
                return False
            cur = db.execute("INSERT OR IGNORE INTO results (sweep_id, attempt, result_path, summary_json, "
                             "worker, received_utc) VALUES (?,?,?,?,?,?)",
                             (sweep_id, attempt, result_path, json.dumps(summary), worker, utc_now()))
            if cur.rowcount == 0:
                return False
            db.execute("UPDATE outbox SET acked_utc = ? WHERE sweep_id = ?", (utc_now(), sweep_id))
            db.execute("UPDATE sweeps SET status='analysed', result_path=?, quality_ok=?, "
                       "quality_reason=? WHERE sweep_id=?",
                       (result_path, None if quality_ok is None else int(quality_ok),
                        quality_reason, sweep_id))
            self._event(db, "sweep_analysed", f"{sweep_id}: analysed by {worker}", sweep_id,
                        {"attempt": attempt, "summary": summary})
            return True

    def store_analysis_failure(self, sweep_id: str, reason: str, worker: str | None) -> bool:
        """The analysis itself failed (bad recording): the sweep fails, the outbox entry is acked."""
        with self._tx() as db:
            r = db.execute("SELECT status FROM sweeps WHERE sweep_id=?", (sweep_id,)).fetchone()
            if r is None or r["status"] != "recorded":
                return False
            db.execute("UPDATE outbox SET acked_utc = ? WHERE sweep_id = ?", (utc_now(), sweep_id))
            db.execute("UPDATE sweeps SET status='failed', reason=? WHERE sweep_id=?",
                       (f"analysis failed: {reason}", sweep_id))
            self._event(db, "analysis_failed", f"{sweep_id}: analysis failed on {worker}: {reason}",
                        sweep_id, {"reason": reason})
            return True

    def set_quality(self, sweep_id: str, ok: bool, reason: str | None) -> None:
        """Replace an analysed sweep's gate verdict (the convergence check runs after storing)."""
        with self._tx() as db:
            db.execute("UPDATE sweeps SET quality_ok=?, quality_reason=? WHERE sweep_id=?",
                       (int(ok), reason, sweep_id))
            self._event(db, "quality_gate", f"{sweep_id}: {reason or 'converged'}", sweep_id)

    def add_rerun(self, parent_id: str, sweep_id: str, definition: dict, est_duration_s: float,
                  reason: str) -> None:
        """Queue a quality-gate re-run right after its parent; the parent is superseded."""
        with self._tx() as db:
            p = db.execute("SELECT seq FROM sweeps WHERE sweep_id=?", (parent_id,)).fetchone()
            # Insert right behind the parent: shift the later sweeps up by one.
            db.execute("UPDATE sweeps SET seq = seq + 1 WHERE seq > ?", (p["seq"],))
            self._insert_sweep(db, {"sweep_id": sweep_id, "seq": p["seq"] + 1,
                                    "definition": definition, "est_duration_s": est_duration_s,
                                    "parent_id": parent_id})
            db.execute("UPDATE sweeps SET superseded_by=? WHERE sweep_id=?", (sweep_id, parent_id))
            self._event(db, "quality_rerun", f"{parent_id}: re-queued as {sweep_id} ({reason})",
                        parent_id, {"rerun_id": sweep_id, "reason": reason})

    # -- ramp search (ramp_s = "auto", cellctl.ramp_search_hook) --------------------------
    def ramp_searches(self) -> list[dict]:
        """Every auto speed's search state: speed_rpm, state (searching | decided | gave_up),
        ramp_s, sweep_id (the sweep that decided), reason, data, updated_utc."""
        try:
            rows = self._query("SELECT * FROM ramp_searches ORDER BY speed_rpm")
        except sqlite3.OperationalError:  # an older journal opened read-only: no search there
            return []
        return [{**{k: r[k] for k in r.keys() if k != "data_json"},
                 "data": json.loads(r["data_json"]) if r["data_json"] else {}} for r in rows]

    def set_ramp_search(self, speed_rpm: float, state: str, reason: str, *, ramp_s: float | None = None,
                        sweep_id: str | None = None, data: dict | None = None,
                        event: str | None = None) -> None:
        """Write one speed's search state (and, with ``event``, log it in the same transaction)."""
        with self._tx() as db:
            db.execute("INSERT INTO ramp_searches (speed_rpm, state, ramp_s, sweep_id, reason, data_json,"
                       " updated_utc) VALUES (?,?,?,?,?,?,?) ON CONFLICT(speed_rpm) DO UPDATE SET"
                       " state=excluded.state, ramp_s=excluded.ramp_s, sweep_id=excluded.sweep_id,"
                       " reason=excluded.reason, data_json=excluded.data_json,"
                       " updated_utc=excluded.updated_utc",
                       (float(speed_rpm), state, ramp_s, sweep_id, reason,
                        json.dumps(data) if data is not None else None, utc_now()))
            if event is not None:
                self._event(db, event, f"{speed_rpm:g} rpm: {reason}", sweep_id,
                            {"speed_rpm": speed_rpm, "state": state, "ramp_s": ramp_s, **(data or {})})

    def add_search_sweep(self, after_id: str, sweep_id: str, definition: dict, est_duration_s: float,
                         reason: str) -> bool:
        """Queue the next, longer search sweep right behind ``after_id``; ``False`` if it is there."""
        with self._tx() as db:
            if db.execute("SELECT 1 FROM sweeps WHERE sweep_id=?", (sweep_id,)).fetchone():
                return False
            p = db.execute("SELECT seq FROM sweeps WHERE sweep_id=?", (after_id,)).fetchone()
            db.execute("UPDATE sweeps SET seq = seq + 1 WHERE seq > ?", (p["seq"],))
            self._insert_sweep(db, {"sweep_id": sweep_id, "seq": p["seq"] + 1, "definition": definition,
                                    "est_duration_s": est_duration_s, "parent_id": after_id,
                                    "ramp_search": "search"})
            self._event(db, "ramp_search", f"{after_id}: {reason}; next search sweep {sweep_id} "
                        f"({definition['t_ramp_s']:g} s)", sweep_id,
                        {"after": after_id, "t_ramp_s": definition["t_ramp_s"]})
            return True

    def release_held(self, speed_rpm: float, ramp_s: float, est_duration_s_of, keep_id: str | None,
                     search_ids: list[str]) -> list[str]:
        """A speed's ramp is decided: its held sweeps get ``ramp_s`` and may run; the other
        search sweeps are superseded by ``keep_id`` (the one in the map). One transaction."""
        with self._tx() as db:
            rows = db.execute("SELECT sweep_id, definition_json FROM sweeps WHERE speed_rpm=? AND "
                              "ramp_search='held'", (float(speed_rpm),)).fetchall()
            out = []
            for r in rows:
                d = json.loads(r["definition_json"])
                d["t_ramp_s"] = float(ramp_s)
                db.execute("UPDATE sweeps SET definition_json=?, t_ramp_s=?, est_duration_s=?,"
                           " ramp_search='released' WHERE sweep_id=?",
                           (json.dumps(d), float(ramp_s), est_duration_s_of(d), r["sweep_id"]))
                out.append(r["sweep_id"])
            if keep_id is not None:
                for sid in search_ids:
                    if sid != keep_id:
                        db.execute("UPDATE sweeps SET superseded_by=? WHERE sweep_id=? AND "
                                   "superseded_by IS NULL", (keep_id, sid))
            return out
