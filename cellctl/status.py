"""Operator interface over zenoh: presence, status, events and commands of one cell.

Keys (everything of a cell lives under ``cell/<id>/``, JSON payloads)::

    cell/<id>/alive              liveliness token: present exactly while the daemon lives
    cell/<id>/status             queryable (snapshot on request) and put every status_period_s
    cell/<id>/events             put: sweep started/recorded/analysed/failed, limit trips,
                                 suspender transitions, state changes, commands
    cell/<id>/cmd/<command>      queryable, command in pause | resume | abort | skip
                                 request  {"credential": "...", "reason": "..."}  (reason optional)
                                 reply    {"ok": true, "command": ..., "message": ..., "state": ...}
                                 error    {"ok": false, "error": ...}   (via reply_err)

The status snapshot: ``state``, ``campaign_state``, ``current`` (sweep_id, attempt,
phase, progress_pct), ``progress_pct`` (campaign), ``eta_utc`` and ``eta_s``,
``counts`` (done, failed, pending, ... per sweep status), ``pause_reasons``,
``last_result`` (summary of the latest analysed sweep), ``outbox_pending`` and
``change`` (a counter that grows on every change, so a client knows when to refresh).

Commands must carry the cell's credential; it is compared with
``hmac.compare_digest``. A command without it, or with a wrong one, is refused and
logged in the journal; a malformed payload gets an error reply and changes nothing.
"""

from __future__ import annotations

import hmac
import json
import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger("cellctl.status")

COMMANDS = ("pause", "resume", "abort", "skip")


def _decode(payload) -> object:
    if payload is None:
        raise ValueError("empty payload: send a JSON object with the credential")
    raw = payload.to_bytes()
    if len(raw) > 4096:
        raise ValueError("payload too large")
    try:
        msg = json.loads(raw.decode())
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"payload is not JSON: {exc}") from None
    if not isinstance(msg, dict):
        raise ValueError("payload must be a JSON object")
    unknown = set(msg) - {"credential", "reason", "client"}
    if unknown:
        raise ValueError(f"unknown field(s) {sorted(unknown)}")
    for k in ("credential", "reason", "client"):
        if k in msg and not isinstance(msg[k], str):
            raise ValueError(f"{k} must be a string")
    return msg


class StatusServer:
    """Serves the status, events and commands of one cell on a listening zenoh session.

    Parameters
    ----------
    session : zenoh.Session
    cell_id : str
    snapshot : callable() -> dict
        The current status (see module docstring).
    handle_command : callable(command, reason) -> (ok, message)
    credential : str
        The cell's secret.
    log_event : callable(kind, message, data)
        Journal logger for accepted and refused commands.
    """

    def __init__(self, session, cell_id: str, snapshot: Callable[[], dict],
                 handle_command: Callable[[str, str], tuple[bool, str]], credential: str, *,
                 log_event: Callable[[str, str, dict], None] | None = None, period_s: float = 1.0):
        if not credential:
            raise ValueError("a cell needs a credential")
        self.session = session
        self.cell_id = cell_id
        self.snapshot = snapshot
        self.handle_command = handle_command
        self._credential = credential.encode()
        self.log_event = log_event or (lambda kind, msg, data: None)
        self.period_s = period_s
        self._decls: list = []
        self._token = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cmd_lock = threading.Lock()

    def key(self, *parts: str) -> str:
        return "/".join(["cell", self.cell_id, *parts])

    def start(self) -> "StatusServer":
        s = self.session
        self._decls.append(s.declare_queryable(self.key("status"), self._on_status))
        for cmd in COMMANDS:
            self._decls.append(s.declare_queryable(self.key("cmd", cmd),
                                                   lambda q, c=cmd: self._on_command(q, c)))
        self._token = s.liveliness().declare_token(self.key("alive"))
        self._thread = threading.Thread(target=self._loop, name="status", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        for d in [*self._decls, self._token]:
            try:
                if d is not None:
                    d.undeclare()
            except Exception:
                pass
        self._decls, self._token = [], None

    def publish_event(self, kind: str, message: str, data: dict | None = None) -> None:
        ev = {"time": time.time(), "kind": kind, "message": message, "data": data or {}}
        try:
            self.session.put(self.key("events"), json.dumps(ev, default=str))
        except Exception as exc:  # a closed session at shutdown must not break the caller
            log.debug("event not published: %s", exc)

    def put_status(self) -> None:
        try:
            self.session.put(self.key("status"), json.dumps(self.snapshot(), default=str))
        except Exception as exc:
            log.debug("status not published: %s", exc)

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            self.put_status()

    def _on_status(self, query) -> None:
        query.reply(self.key("status"), json.dumps(self.snapshot(), default=str))

    def _on_command(self, query, command: str) -> None:
        try:
            msg = _decode(query.payload)
        except ValueError as exc:
            self.log_event("command_refused", f"{command}: malformed payload ({exc})",
                           {"command": command, "why": "malformed"})
            query.reply_err(json.dumps({"ok": False, "command": command,
                                        "error": f"malformed payload: {exc}"}))
            return
        given = msg.get("credential", "").encode()
        if not given or not hmac.compare_digest(given, self._credential):
            why = "no credential" if not given else "wrong credential"
            self.log_event("command_refused", f"{command} refused: {why}",
                           {"command": command, "why": why, "client": msg.get("client")})
            query.reply_err(json.dumps({"ok": False, "command": command,
                                        "error": f"refused: {why}"}))
            return
        reason = msg.get("reason") or f"operator {msg.get('client', '')}".strip()
        with self._cmd_lock:
            try:
                ok, message = self.handle_command(command, reason)
            except Exception as exc:
                ok, message = False, f"{type(exc).__name__}: {exc}"
        self.log_event("command", f"{command} ({reason}): {message}",
                       {"command": command, "ok": ok, "reason": reason})
        body = {"ok": ok, "command": command, "message": message,
                "state": self.snapshot().get("state")}
        if ok:
            query.reply(self.key("cmd", command), json.dumps(body))
        else:
            query.reply_err(json.dumps({**body, "error": message}))
        self.put_status()


class CellClient:
    """A client of one cell (the CLI, a dashboard, the tests); connects, listens nowhere."""

    def __init__(self, session, cell_id: str, timeout_s: float = 5.0):
        self.session = session
        self.cell_id = cell_id
        self.timeout_s = timeout_s

    def key(self, *parts: str) -> str:
        return "/".join(["cell", self.cell_id, *parts])

    def _get(self, selector: str, payload: str | bytes | None = None) -> tuple[bool, dict]:
        kw = {"timeout": self.timeout_s}
        if payload is not None:
            kw["payload"] = payload
        for reply in self.session.get(selector, **kw):
            if reply.ok is not None:
                return True, json.loads(reply.ok.payload.to_bytes().decode())
            err = reply.err.payload.to_bytes().decode()
            try:
                return False, json.loads(err)
            except ValueError:
                return False, {"ok": False, "error": err}
        return False, {"ok": False, "error": f"no reply from cell {self.cell_id} "
                                              f"within {self.timeout_s:g} s (daemon not running?)"}

    def status(self) -> dict | None:
        ok, body = self._get(self.key("status"))
        return body if ok else None

    def alive(self) -> bool:
        for reply in self.session.liveliness().get(self.key("alive"), timeout=self.timeout_s):
            if reply.ok is not None:
                return True
        return False

    def command(self, command: str, credential: str | None, reason: str | None = None,
                raw_payload: str | bytes | None = None) -> tuple[bool, dict]:
        """Send a command; ``raw_payload`` overrides the JSON body (tests send garbage with it)."""
        if command not in COMMANDS:
            raise ValueError(f"unknown command {command!r}; one of {', '.join(COMMANDS)}")
        if raw_payload is None:
            body: dict = {"client": "cellctl"}
            if credential is not None:
                body["credential"] = credential
            if reason:
                body["reason"] = reason
            raw_payload = json.dumps(body)
        return self._get(self.key("cmd", command), raw_payload)

    def subscribe(self, what: str, callback: Callable[[dict], None]):
        """Subscribe to ``status`` or ``events``; the callback gets the decoded JSON."""
        def on_sample(sample):
            try:
                callback(json.loads(sample.payload.to_bytes().decode()))
            except ValueError:
                pass
        return self.session.declare_subscriber(self.key(what), on_sample)
