"""Operator interface over zenoh: presence, status, events and commands of one cell.

Keys (everything of a cell lives under ``cell/<id>/``, JSON payloads)::

    cell/<id>/alive              liveliness token: present exactly while the daemon lives
    cell/<id>/status             queryable (snapshot on request) and put every status_period_s
    cell/<id>/events             put: sweep started/recorded/analysed/failed, limit trips,
                                 suspender transitions, state changes, commands
    cell/<id>/cmd/<command>      queryable, command in pause | resume | abort | skip
                                 request  {"reason": "...", "client": "..."}  (both optional)
                                 reply    {"ok": true, "command": ..., "message": ..., "state": ...}
                                 refusal  {"ok": false, "command", "error", "message", "state"},
                                          a signed reply like any other (never reply_err: an
                                          error reply cannot be signed, so a client takes
                                          one as "no answer from the cell")
    cell/<id>/identity           queryable: {"cell_id", "public_key", "proof"} (below)
    cell/<id>/sweep/<kind>       put, kind in start | progress | eta_v | stop: the sweep
                                 documents of :mod:`cellctl.documents` (``to_dict()``) plus
                                 "seq", a counter from 0 per attempt. progress and eta_v
                                 are batched: at most one put per 0.25 s of wall time each
                                 (eta_v: per ramp); progress carries the decimated trace
                                 (t_s, p_im_target_pa, p_im_pa, throttle_deg, wastegate)
                                 since the previous put; eta_v the online observer's new
                                 points of one ramp, "preliminary": true
    cell/<id>/sweep/current      queryable: the current attempt so far, for a late joiner:
                                 {"start", "progress" (latest), "trace" (whole attempt, at
                                 most 2000 rows), "eta_v": {"up": {p_im_pa, eta_v},
                                 "down": {...}}, "stop"} (documents or null)
    cell/<id>/map                queryable: the map so far, every number with its source sweep
    cell/<id>/results            queryable: the latest finished sweeps with their verdicts
    cell/<id>/results/<sweep_id>/figure   queryable: the sweep's report figure (PNG bytes)
    cell/<id>/events/recent      queryable: the journal's latest events
                                 (these four: :mod:`cellctl.status_data`, for ``cellctl console``)

The status snapshot: ``state``, ``campaign_state``, ``current`` (sweep_id, attempt,
phase, progress_pct), ``progress_pct`` (campaign), ``eta_utc`` and ``eta_s``,
``counts`` (done, failed, pending, ... per sweep status), ``pause_reasons``,
``last_result`` (summary of the latest analysed sweep), ``outbox_pending`` and
``change`` (a counter that grows on every change, so a client knows when to refresh).

Authentication (:mod:`cellctl.auth`): a command carries no credential; its attachment
is a MAC made with the credential, with a timestamp and a nonce. A command whose MAC
does not verify, is stale or replayed is refused; refusals are counted and reported
at a bounded rate (:mod:`cellctl.refusals`), never one journal row each. Payloads are
checked for size and nesting depth before they are parsed.

Everything the cell says (status, events, replies) is signed with its Ed25519 key; a
reply signs the nonce of the query it answers (the query's attachment ``nonce``).
``identity`` answers a query's nonce with the cell's public key, signed, and, if the
query itself carries a valid MAC of the credential, ``proof``: an HMAC with the
credential over cell id, key and nonce, so a client that holds the credential can pin
the key on first use without trusting the network (and a stranger gets no proof to
guess the credential against offline).

Everything the daemon encodes is strict JSON: non-finite floats become null.
"""

from __future__ import annotations

import hmac
import json
import logging
import threading
import time
from collections.abc import Callable

from cellctl.auth import (AUTH_VERSION, REQUEST_VERSION, CellIdentity, CellVerifier, PublicationGuard,
                          RequestSigner, RequestVerifier, _attachment_dict, fingerprint, identity_proof,
                          known_cells_path, new_nonce, pin_key)
from cellctl.refusals import RefusalCounter
from cellctl.safe_json import PayloadError, dumps_strict, loads_limited

log = logging.getLogger("cellctl.status")

COMMANDS = ("pause", "resume", "abort", "skip")
MAX_COMMAND_BYTES = 4096


def _decode(payload) -> dict:
    raw = payload.to_bytes() if payload is not None else b"{}"
    try:
        msg = loads_limited(raw, MAX_COMMAND_BYTES, max_depth=2)
    except PayloadError as exc:
        raise ValueError(str(exc)) from None
    if not isinstance(msg, dict):
        raise ValueError("payload must be a JSON object")
    if "credential" in msg:  # an old client: refuse, and tell it why, without echoing the secret
        raise ValueError("a credential in the payload is refused: sign the request instead "
                         "(cellctl >= 0.2 does; the credential must never cross the network)")
    unknown = set(msg) - {"reason", "client"}
    if unknown:
        raise ValueError(f"unknown field(s) {sorted(unknown)[:5]}")
    for k in ("reason", "client"):
        if k in msg and not isinstance(msg[k], str):
            raise ValueError(f"{k} must be a string")
    return msg


def cell_refusal(raw: bytes) -> dict | None:
    """The refusal in a (verified) reply of the cell: its JSON object with ``"ok": false``,
    else None (a status, a map, a recording's or a figure's bytes)."""
    if not raw[:1] == b"{" or len(raw) > 65536:
        return None
    try:
        body = json.loads(raw.decode())
    except (ValueError, UnicodeDecodeError):
        return None
    return body if isinstance(body, dict) and body.get("ok") is False else None


def publication_stream(key_expr) -> str | None:
    """The ordering scope of a cell publication for :class:`PublicationGuard`: events come
    from several daemon threads (unordered: None); the sweep documents from one publisher
    thread (one stream for all kinds, so an earlier sweep's stop cannot follow a new start);
    everything else per key."""
    k = str(key_expr)
    parts = k.split("/")
    if len(parts) >= 3 and parts[0] == "cell" and parts[2] == "events":
        return None
    if len(parts) >= 4 and parts[0] == "cell" and parts[2] == "sweep":
        return "/".join(parts[:3])
    return k


def every_reply() -> dict:
    """``Session.get`` options that deliver every queryable's every reply: zenoh's default
    consolidation keeps one reply per key expression and its default target the best
    matching queryable, so a peer squatting a key could hide the cell's own answer."""
    import zenoh

    return {"target": zenoh.QueryTarget.ALL, "consolidation": zenoh.ConsolidationMode.NONE}


def request_nonce(query) -> str:
    """The nonce a query asks the cell to sign in its reply ('' if none or malformed)."""
    att = _attachment_dict(query.attachment, (AUTH_VERSION, REQUEST_VERSION))
    nonce = att.get("nonce") if att else None
    return nonce if isinstance(nonce, str) and 0 < len(nonce) <= 64 else ""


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
        Journal logger for accepted commands and (rate-limited) refusals.
    identity : CellIdentity
        The cell's key pair (default: a new one, for tests and benchmarks).
    refusals : RefusalCounter
        Shared with the bridge (default: one of its own reporting to ``log_event``).
    """

    def __init__(self, session, cell_id: str, snapshot: Callable[[], dict],
                 handle_command: Callable[[str, str], tuple[bool, str]], credential: str, *,
                 log_event: Callable[[str, str, dict], None] | None = None, period_s: float = 1.0,
                 identity: CellIdentity | None = None, refusals: RefusalCounter | None = None):
        if not credential:
            raise ValueError("a cell needs a credential")
        self.session = session
        self.cell_id = cell_id
        self.snapshot = snapshot
        self.handle_command = handle_command
        self._credential = credential
        self._verifier = RequestVerifier(credential, cell_id=cell_id)
        self.identity = identity or CellIdentity.generate()
        self.log_event = log_event or (lambda kind, msg, data: None)
        self._own_refusals = refusals is None
        self.refusals = refusals or RefusalCounter(self.log_event)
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
        self._decls.append(s.declare_queryable(self.key("identity"), self._on_identity))
        for cmd in COMMANDS:
            self._decls.append(s.declare_queryable(self.key("cmd", cmd),
                                                   lambda q, c=cmd: self._on_command(q, c)))
        self._token = s.liveliness().declare_token(self.key("alive"))
        self._thread = threading.Thread(target=self._loop, name="status", daemon=True)
        self._thread.start()
        if self._own_refusals:
            self.refusals.start()
        return self

    def serve(self, key_expr: str, handler: Callable) -> None:
        """Declare one more queryable that lives and dies with this server
        (:mod:`cellctl.status_data`: map, results, figures); reply with ``_reply_signed``."""
        self._decls.append(self.session.declare_queryable(key_expr, handler))

    def stop(self) -> None:
        self._stop.set()
        if self._own_refusals:
            self.refusals.stop()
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
            self._put_signed(self.key("events"), dumps_strict(ev))
        except Exception as exc:  # a closed session at shutdown must not break the caller
            log.debug("event not published: %s", exc)

    def put_status(self) -> None:
        try:
            self._put_signed(self.key("status"), dumps_strict(self.snapshot()))
        except Exception as exc:
            log.debug("status not published: %s", exc)

    def _put_signed(self, key_expr: str, body: bytes) -> None:
        self.session.put(key_expr, body, attachment=self.identity.attachment(key_expr, body))

    def _reply_signed(self, query, key_expr: str, body: bytes) -> None:
        query.reply(key_expr, body, attachment=self.identity.attachment(key_expr, body, request_nonce(query)))

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            self.put_status()

    def _on_status(self, query) -> None:
        self._reply_signed(query, self.key("status"), dumps_strict(self.snapshot()))

    def _on_identity(self, query) -> None:
        nonce = request_nonce(query)
        pub = self.identity.public_b64
        proof = None
        if nonce and query.attachment is not None:  # only a client that has the credential gets it
            why = self._verifier.check(query.key_expr, query.payload, query.attachment)
            if why is None:
                proof = identity_proof(self._credential, self.cell_id, pub, nonce)
            elif why != "not signed":
                self.refusals.refuse("identity_refused", why, f"identity proof refused: {why}", {})
        body = {"cell_id": self.cell_id, "public_key": pub, "proof": proof}
        self._reply_signed(query, self.key("identity"), dumps_strict(body))

    def _refusal_reply(self, query, command: str, error: str, extra: dict | None = None) -> None:
        """A refusal as a signed reply with ``"ok": false`` (an error reply cannot be signed)."""
        body = {"ok": False, "command": command, "message": error, "state": self.snapshot().get("state"),
                **(extra or {}), "error": error}
        self._reply_signed(query, self.key("cmd", command), dumps_strict(body))

    def _refuse(self, query, command: str, why: str, detail: str, client=None) -> None:
        self.refusals.refuse("command_refused", why, f"{command} refused: {detail}",
                             {"command": command, "client": client if isinstance(client, str) else None})
        self._refusal_reply(query, command, f"refused: {detail}")

    def _on_command(self, query, command: str) -> None:
        try:
            msg = _decode(query.payload)
        except ValueError as exc:
            self._refuse(query, command, "malformed", f"malformed payload ({exc})")
            return
        why = self._verifier.check(query.key_expr, query.payload, query.attachment)
        if why is not None:
            self._refuse(query, command, why, why, msg.get("client"))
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
            self._reply_signed(query, self.key("cmd", command), dumps_strict(body))
        else:
            self._refusal_reply(query, command, message)
        self.put_status()


_WRONG_CREDENTIAL = "its pinned key"


class NotTheCell(Exception):
    """The peer that answered cannot prove it is the cell (a squatter or an impostor);
    ``answered`` is False when nobody answered at all."""

    def __init__(self, message: str, answered: bool = True):
        super().__init__(message)
        self.answered = answered


class CellClient:
    """A client of one cell (the CLI, a dashboard, the tests); connects, listens nowhere.

    Parameters
    ----------
    session : zenoh.Session
    cell_id : str
    timeout_s : float
    cell_key : str, optional
        The cell's public key (base64), pinned or configured. Without it, :meth:`identify`
        asks the cell and pins the key it offers if the cell proves it knows the credential
        (a client without the credential trusts it for this client only). A client that
        holds the credential demands that proof even with a pinned key.
    credential : str, optional
        Signs commands (it is never sent).
    pin : bool
        Record a key learnt by :meth:`identify` in the known-cells file.
    """

    def __init__(self, session, cell_id: str, timeout_s: float = 5.0, *, cell_key: str | None = None,
                 credential: str | None = None, pin: bool = True):
        self.session = session
        self.cell_id = cell_id
        self.timeout_s = timeout_s
        self.verifier = CellVerifier(cell_key) if cell_key else None
        self.credential = credential
        self._signer = RequestSigner(credential, cell_id) if credential else None
        self.pin = pin
        self.notes: list[str] = []  # first-use pinning, shown by the CLI
        self.dropped = 0  # messages not signed by the cell, or replayed
        self.guard = PublicationGuard()  # one per client: its subscriptions see each publication once

    def key(self, *parts: str) -> str:
        return "/".join(["cell", self.cell_id, *parts])

    def _ask(self, selector: str, payload: bytes | None, sign: bool):
        """(nonce, replies) of one query; the attachment asks for a signed reply to the nonce."""
        nonce = new_nonce()
        body = payload if payload is not None else b""
        if sign and self._signer is not None:
            att = self._signer.attachment(selector, body, nonce)
        else:
            att = json.dumps({"v": 1, "nonce": nonce}).encode()
        kw = {"timeout": self.timeout_s, "attachment": att, **every_reply()}
        if payload is not None:
            kw["payload"] = payload
        return nonce, list(self.session.get(selector, **kw))

    def identify(self) -> str:
        """Make sure the peer is the cell; returns its public key, NotTheCell (with the
        reason) otherwise.

        Every reply to one identity query is weighed: a key counts if the reply is signed
        with it over this query's nonce, names this cell, is the pinned key (if one is
        pinned) and, whenever this client holds the credential, carries the credential
        proof (the query is MAC-signed so the cell gives one). Two different keys that both
        count are refused, naming both: nobody can tell which is the cell without a pin.
        Only a key proven with the credential is written to the known-cells file; a key
        trusted on first use (no credential, nothing pinned) is used for this client only."""
        nonce, replies = self._ask(self.key("identity"), None, sign=self._signer is not None)
        reasons, keys = [], {}
        for reply in replies:
            if reply.ok is None:
                reasons.append("an (unsigned) error reply to the identity query")
                continue
            pub, why = self._weigh_identity(reply.ok, nonce)
            if why is not None:
                reasons.append(why)
            else:
                keys.setdefault(pub, True)
        if len(keys) > 1:
            fps = " and ".join(fingerprint(k) for k in keys)
            raise NotTheCell(f"two different keys answer as cell {self.cell_id} ({fps}): one is not the "
                             "cell; pin the right one (the daemon's STATE_DIR/cell_key.pub, in "
                             f"{known_cells_path()} or with --state-dir), or give the credential")
        if keys:
            pub = next(iter(keys))
            if self.verifier is None:
                self.verifier = CellVerifier(pub)
                if self.credential is not None and self.pin:
                    where = pin_key(self.cell_id, pub)
                    self.notes.append(f"cell {self.cell_id}: key {fingerprint(pub)} pinned in {where} "
                                      "(proven with the credential)")
                elif self.credential is None:
                    self.notes.append(f"cell {self.cell_id}: key {fingerprint(pub)} trusted on first use, "
                                      "unverified and not pinned (pin STATE_DIR/cell_key.pub, or run a "
                                      "command with the credential)")
            return pub
        if not replies:
            raise NotTheCell(f"no reply from cell {self.cell_id} within {self.timeout_s:g} s "
                             "(daemon not running?)", answered=False)
        wrong_credential = [r for r in reasons if r.startswith(_WRONG_CREDENTIAL)]
        if wrong_credential:
            raise NotTheCell(f"cell {self.cell_id}: {wrong_credential[0]}")
        raise NotTheCell(f"the peer that answered is not cell {self.cell_id}: {reasons[0]}")

    def _weigh_identity(self, ok, nonce: str) -> tuple[str | None, str | None]:
        """(key, None) if this identity reply counts, else (key or None, why not)."""
        try:
            info = json.loads(ok.payload.to_bytes()[:4096].decode())
            pub = info["public_key"]
            why = CellVerifier(pub).check(ok.key_expr, ok.payload, ok.attachment, nonce)
        except Exception:
            return None, "a malformed identity reply"
        if why is None and info.get("cell_id") != self.cell_id:
            why = f"it says it is cell {info.get('cell_id')!r}"
        if why is None and self.verifier is not None and pub != self.verifier.public_b64:
            why = (f"its key {fingerprint(pub)} is not the pinned key {fingerprint(self.verifier.public_b64)} "
                   f"of cell {self.cell_id} (a re-created cell has a new key: then remove the old one "
                   f"from {known_cells_path()})")
        if why is None and self.credential is not None:
            want = identity_proof(self.credential, self.cell_id, pub, nonce)
            if not isinstance(info.get("proof"), str) or not hmac.compare_digest(want, info["proof"]):
                why = "it cannot prove it knows the cell's credential"
                if self.verifier is not None:  # the pinned key signed: most likely our credential is wrong
                    why = (f"{_WRONG_CREDENTIAL} {fingerprint(pub)} answers but does not confirm this credential: "
                           "the credential is wrong (or the pinned key is not the cell's: compare it with "
                           "the daemon's STATE_DIR/cell_key.pub)")
        return pub, why

    def _get(self, selector: str, payload: str | bytes | None = None, sign: bool = False) -> tuple[bool, dict]:
        ok, body = self.get_bytes(selector, payload, sign)
        return (True, json.loads(body.decode())) if ok else (False, body)

    def get_bytes(self, selector: str, payload: str | bytes | None = None,
                  sign: bool = False) -> tuple[bool, bytes | dict]:
        """(True, the payload the cell signed) of a query, or (False, why as a dict); also for
        replies that are not JSON (a report figure's PNG).

        The cell's signed reply wins over anything else that answered: a signed refusal
        (``"ok": false``) is returned as (False, it); unsigned error replies (which anyone
        who reaches the network can send, and older daemons sent) count as no answer from
        the cell and are only quoted, marked ``unverified``, if the cell said nothing."""
        if self.verifier is None:
            try:
                self.identify()
            except NotTheCell as exc:
                return False, {"ok": False, "error": str(exc), "not_the_cell": exc.answered}
        if isinstance(payload, str):
            payload = payload.encode()
        nonce, replies = self._ask(selector, payload, sign)
        impostor = unsigned_error = None
        for reply in replies:
            if reply.ok is None:
                unsigned_error = reply.err.payload.to_bytes()[:4096].decode(errors="replace")
                continue
            why = self.verifier.check(reply.ok.key_expr, reply.ok.payload, reply.ok.attachment, nonce)
            if why is not None:
                self.dropped += 1
                impostor = why
                continue
            raw = reply.ok.payload.to_bytes()
            refusal = cell_refusal(raw)
            return (False, refusal) if refusal is not None else (True, raw)
        if unsigned_error is not None:
            try:
                said = json.loads(unsigned_error).get("error") or unsigned_error
            except (ValueError, AttributeError):
                said = unsigned_error
            return False, {"ok": False, "unverified": True,
                           "error": f"no signed answer from cell {self.cell_id} within {self.timeout_s:g} s; "
                                    f"an unsigned error reply (from another peer, or a daemon older than this "
                                    f"client) said: {str(said)[:300]}"}
        if impostor is not None:
            return False, {"ok": False, "not_the_cell": True,
                           "error": f"the peer that answered is not cell {self.cell_id}: {impostor}"}
        return False, {"ok": False, "error": f"no reply from cell {self.cell_id} "
                                              f"within {self.timeout_s:g} s (daemon not running?)"}

    def status(self) -> dict | None:
        ok, body = self._get(self.key("status"))
        if not ok and body.get("not_the_cell"):
            raise NotTheCell(body["error"])
        return body if ok else None

    def sweep_current(self) -> dict | None:
        """The current sweep attempt so far (``sweep/current``), or None if no signed reply."""
        ok, body = self._get(self.key("sweep", "current"))
        return body if ok else None

    def alive(self) -> bool:
        for reply in self.session.liveliness().get(self.key("alive"), timeout=self.timeout_s):
            if reply.ok is not None:
                return True
        return False

    def command(self, command: str, credential: str | None = None, reason: str | None = None,
                raw_payload: str | bytes | None = None) -> tuple[bool, dict]:
        """Send a command, signed with the credential (given here or to the client); the cell's
        identity is checked first, so an impostor gets nothing. ``raw_payload`` overrides the
        JSON body (tests send garbage with it)."""
        if command not in COMMANDS:
            raise ValueError(f"unknown command {command!r}; one of {', '.join(COMMANDS)}")
        if credential is not None and credential != self.credential:
            self.credential, self._signer = credential, RequestSigner(credential, self.cell_id)
        if raw_payload is None:
            body: dict = {"client": "cellctl"}
            if reason:
                body["reason"] = reason
            raw_payload = json.dumps(body)
        if self.verifier is None or self.credential is not None:
            try:  # a fresh credential proof that the peer is the cell, before anything signed is sent
                self.identify()
            except NotTheCell as exc:
                return False, {"ok": False, "error": str(exc), "not_the_cell": exc.answered}
        return self._get(self.key("cmd", command), raw_payload, sign=True)

    def subscribe(self, what: str, callback: Callable[[dict], None]):
        """Subscribe to ``status``, ``events`` or ``sweep/<kind>`` (``sweep/*`` for all of a
        sweep's documents); the callback gets the decoded JSON of messages the cell signed,
        each once (:class:`PublicationGuard`: a replayed one is dropped); others are counted
        in ``dropped`` and ignored."""
        if self.verifier is None:
            self.identify()

        def on_sample(sample):
            if (self.verifier.check(sample.key_expr, sample.payload, sample.attachment) is not None
                    or self.guard.admit(sample.attachment, publication_stream(sample.key_expr)) is not None):
                self.dropped += 1
                return
            try:
                callback(json.loads(sample.payload.to_bytes().decode()))
            except ValueError:
                pass
        return self.session.declare_subscriber(self.key(what), on_sample)
