"""Who speaks on a cell's zenoh network, proven without sending a secret.

Two proofs, both carried in a message's zenoh *attachment* (the payload stays as it was):

* **Requests** (operator commands, worker queries, analysis results) carry an
  HMAC-SHA256 made with a key derived from the cell's credential, over the key
  expression, a timestamp, a random nonce and the payload. The credential never
  crosses the network; the daemon refuses a MAC it cannot verify, a timestamp outside
  its replay window (``MAX_SKEW_S``) and a nonce it has already seen in that window.
* **The cell's own messages** (status, events, command replies, sweep offers, acks,
  recordings) are signed with the daemon's Ed25519 key (``STATE_DIR/cell_key``, mode
  0600). A reply also signs the nonce of the request it answers, so it cannot be
  replayed. Clients verify with the cell's public key: from ``STATE_DIR/cell_key.pub``
  on the daemon's machine, or pinned in a known-cells file (``$CELLCTL_KNOWN_CELLS``,
  default ``~/.config/cellctl/known_cells.json``) on first use. A client that holds the
  credential pins a key only if the cell also proves it knows the credential
  (``identity`` query), so a squatter on the port cannot get itself pinned.

The MAC key is derived from the credential with scrypt, salted by the cell id, once per
process (an offline guesser pays that per guess). :class:`PublicationGuard` drops the
cell's own publications replayed by another peer within their age window.

Attachment formats (JSON, UTF-8)::

    request  {"v": 2, "ts": "1734000000.123", "nonce": "<32 hex>", "mac": "<64 hex>"}
    cell     {"v": 1, "ts": "1734000000.123", "sig": "<base64 Ed25519 signature>"}

The signed bytes are ``b"cellctl-<kind>/1\\n" + key_expr + "\\n" + ts + "\\n" + nonce +
"\\n" + payload`` (for a cell message the nonce is that of the request answered, or
empty for a publication).
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import os
import secrets
import threading
import time
from collections import OrderedDict
from pathlib import Path

from cellctl.errors import UserError

AUTH_VERSION = 1  # the cell's signatures (Ed25519) and the attachment format
REQUEST_VERSION = 2  # request MACs: 2 = scrypt-derived key (1: a fast HMAC, refused since)
MAX_SKEW_S = 30.0  # request timestamps older or newer than this are refused (replay window)
PUBLICATION_MAX_AGE_S = 120.0  # a signed publication older than this is dropped (offers repeat)
CELL_KEY_FILE = "cell_key"
CELL_PUB_FILE = "cell_key.pub"
_MAX_ATTACHMENT = 1024


# scrypt cost: ~0.1-0.2 s and 32 MiB per guess, paid once per process and cell (cached).
# A captured MAC or identity proof then costs an offline guesser that much per guess
# instead of two SHA-256 HMACs (a human-chosen credential no longer falls in seconds).
KDF_N, KDF_R, KDF_P = 2 ** 15, 8, 1
MIN_CREDENTIAL_CHARS = 20  # shorter configured credentials get a warning (a generated one has 32)
_base_keys: dict[tuple[str, str], bytes] = {}
_base_lock = threading.Lock()


def _base_key(credential: str, cell_id: str) -> bytes:
    """The slow, salted (by cell id) key behind every MAC; derived once per process."""
    k = (credential, cell_id)
    with _base_lock:
        if k not in _base_keys:
            _base_keys[k] = hashlib.scrypt(credential.encode(), salt=b"cellctl/2 " + cell_id.encode(),
                                           n=KDF_N, r=KDF_R, p=KDF_P, maxmem=64 << 20, dklen=32)
        return _base_keys[k]


def _cell_of(key_expr: str) -> str:
    parts = str(key_expr).split("/")
    return parts[1] if len(parts) >= 2 and parts[0] == "cell" else ""


def _derive(credential: str, purpose: bytes, cell_id: str = "") -> bytes:
    """A key per purpose, so a MAC made for one use never verifies for another."""
    return hmac.new(_base_key(credential, cell_id), b"cellctl/2 " + purpose, hashlib.sha256).digest()


def _signed_bytes(kind: str, key_expr: str, ts: str, nonce: str, payload: bytes) -> bytes:
    return b"\n".join([f"cellctl-{kind}/{AUTH_VERSION}".encode(), str(key_expr).encode(), ts.encode(),
                       nonce.encode(), payload])


def _attachment_dict(attachment, versions=(AUTH_VERSION,)) -> dict | None:
    if attachment is None:
        return None
    raw = attachment if isinstance(attachment, bytes) else attachment.to_bytes()
    if len(raw) > _MAX_ATTACHMENT:
        return None
    try:
        att = json.loads(raw.decode())
    except (ValueError, UnicodeDecodeError):
        return None
    return att if isinstance(att, dict) and att.get("v") in versions else None


def _payload_bytes(payload) -> bytes:
    if payload is None:
        return b""
    if isinstance(payload, bytes):
        return payload
    if isinstance(payload, str):
        return payload.encode()
    return payload.to_bytes()


def new_nonce() -> str:
    return secrets.token_hex(16)


class RequestSigner:
    """The client side: MACs requests with the credential (which stays here). The key is
    salted with the cell id of the key expression (``cell/<id>/...``)."""

    def __init__(self, credential: str, cell_id: str | None = None):
        self._credential = credential
        if cell_id is not None:  # pay the slow derivation now, not on the first request
            _base_key(credential, cell_id)

    def attachment(self, key_expr: str, payload: bytes | str, nonce: str | None = None) -> bytes:
        ts = f"{time.time():.3f}"
        nonce = nonce or new_nonce()
        key = _derive(self._credential, b"request", _cell_of(key_expr))
        mac = hmac.new(key, _signed_bytes("request", key_expr, ts, nonce, _payload_bytes(payload)),
                       hashlib.sha256).hexdigest()
        return json.dumps({"v": REQUEST_VERSION, "ts": ts, "nonce": nonce, "mac": mac}).encode()


class RequestVerifier:
    """The daemon side: checks a request's MAC, timestamp and nonce (each nonce counts once)."""

    def __init__(self, credential: str, window_s: float = MAX_SKEW_S, max_nonces: int = 200_000,
                 cell_id: str | None = None):
        self._credential = credential
        if cell_id is not None:  # pay the slow derivation at start, not on a zenoh thread
            _base_key(credential, cell_id)
        self.window_s = window_s
        self._seen: OrderedDict[str, float] = OrderedDict()  # nonce -> time it expires
        self._max_nonces = max_nonces
        self._lock = threading.Lock()

    def check(self, key_expr, payload, attachment) -> str | None:
        """None if the request is authentic and fresh, else the reason it is not."""
        att = _attachment_dict(attachment, (AUTH_VERSION, REQUEST_VERSION))
        if att is None or "mac" not in att:
            return "not signed"
        if att.get("v") != REQUEST_VERSION:
            return (f"signed by an older cellctl (request protocol {att.get('v')}, this cell needs "
                    f"{REQUEST_VERSION}): upgrade that client")
        ts, nonce, mac = att.get("ts"), att.get("nonce"), att.get("mac")
        if not all(isinstance(x, str) and 0 < len(x) <= 128 for x in (ts, nonce, mac)):
            return "malformed signature"
        key = _derive(self._credential, b"request", _cell_of(key_expr))
        want = hmac.new(key, _signed_bytes("request", str(key_expr), ts, nonce, _payload_bytes(payload)),
                        hashlib.sha256).hexdigest()
        if not hmac.compare_digest(want, mac):
            return "bad signature (not the cell's credential)"
        try:
            age_s = time.time() - float(ts)
        except ValueError:
            return "malformed signature"
        if not abs(age_s) <= self.window_s:
            return f"stale timestamp ({age_s:+.0f} s)"
        now = time.monotonic()
        with self._lock:
            while self._seen and (next(iter(self._seen.values())) < now or len(self._seen) >= self._max_nonces):
                self._seen.popitem(last=False)
            if nonce in self._seen:
                return "replayed"
            self._seen[nonce] = now + 2 * self.window_s
        return None


def identity_proof(credential: str, cell_id: str, public_b64: str, nonce: str) -> str:
    """HMAC showing that whoever offers ``public_b64`` for ``cell_id`` knows the credential."""
    return hmac.new(_derive(credential, b"identity", cell_id), f"{cell_id}\n{public_b64}\n{nonce}".encode(),
                    hashlib.sha256).hexdigest()


def _write_private(path: Path, data: bytes) -> None:
    tmp = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.part")  # two writers at once
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class CellIdentity:
    """The daemon's Ed25519 key pair: it signs everything the cell says."""

    def __init__(self, private_key):
        from cryptography.hazmat.primitives import serialization

        self._key = private_key
        raw = private_key.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
        self.public_b64 = base64.b64encode(raw).decode()

    @classmethod
    def generate(cls) -> "CellIdentity":
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

        return cls(Ed25519PrivateKey.generate())

    @classmethod
    def load_or_create(cls, state_dir: Path) -> "CellIdentity":
        """``STATE_DIR/cell_key`` (created once, mode 0600) and its public half ``cell_key.pub``."""
        from cryptography.hazmat.primitives import serialization

        path = Path(state_dir) / CELL_KEY_FILE
        if path.exists():
            try:
                ident = cls(serialization.load_pem_private_key(path.read_bytes(), password=None))
            except (ValueError, TypeError) as exc:
                raise UserError(f"{path}: not a cellctl cell key ({exc}); move it away to make a new one") \
                    from None
        else:
            ident = cls.generate()
            _write_private(path, ident._key.private_bytes(serialization.Encoding.PEM,
                                                          serialization.PrivateFormat.PKCS8,
                                                          serialization.NoEncryption()))
        pub = Path(state_dir) / CELL_PUB_FILE
        if not pub.exists() or pub.read_text().strip() != ident.public_b64:
            _write_private(pub, (ident.public_b64 + "\n").encode())
        return ident

    def attachment(self, key_expr: str, payload, request_nonce: str = "") -> bytes:
        ts = f"{time.time():.3f}"
        sig = self._key.sign(_signed_bytes("cell", key_expr, ts, request_nonce, _payload_bytes(payload)))
        return json.dumps({"v": AUTH_VERSION, "ts": ts, "sig": base64.b64encode(sig).decode()}).encode()


class CellVerifier:
    """A client's check that a message was signed by the cell it means."""

    def __init__(self, public_b64: str):
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

        try:
            self._pub = Ed25519PublicKey.from_public_bytes(base64.b64decode(public_b64, validate=True))
        except ValueError as exc:
            raise UserError(f"cell key {public_b64[:16]!r}...: not an Ed25519 public key ({exc})") from None
        self.public_b64 = public_b64

    def check(self, key_expr, payload, attachment, request_nonce: str = "",
              max_age_s: float | None = PUBLICATION_MAX_AGE_S) -> str | None:
        """None if the cell signed this (for this request nonce), else the reason it did not."""
        from cryptography.exceptions import InvalidSignature

        att = _attachment_dict(attachment)
        if att is None:
            return "not signed by the cell"
        ts, sig = att.get("ts"), att.get("sig")
        if not (isinstance(ts, str) and isinstance(sig, str) and len(ts) <= 32 and len(sig) <= 128):
            return "malformed cell signature"
        try:
            self._pub.verify(base64.b64decode(sig),
                             _signed_bytes("cell", str(key_expr), ts, request_nonce, _payload_bytes(payload)))
        except (InvalidSignature, ValueError):
            return "not signed with the cell's key"
        if not request_nonce and max_age_s is not None:
            try:
                if abs(time.time() - float(ts)) > max_age_s:
                    return "an old message replayed"
            except ValueError:
                return "malformed cell signature"
        return None


class PublicationGuard:
    """Drops the cell's own signed publications replayed by another peer (within the age
    window a signature alone still verifies).

    A publication counts once: its signature is remembered while its age is inside the
    window (older ones fail :meth:`CellVerifier.check` anyway). On an *ordered* stream
    (status puts of one key, the sweep documents, offers and acks of one sweep) a
    publication signed before the newest one accepted on that stream is dropped too, so
    an older status or an earlier sweep's ``start`` cannot be played back. Events come from
    several threads of the daemon, not in signing order: pass ``stream=None`` for them.
    Call :meth:`admit` only after the signature verified (a forger must not fill it).

    Parameters
    ----------
    max_age_s : float
        The age window of :meth:`CellVerifier.check` (signatures older are forgotten).
    """

    def __init__(self, max_age_s: float = PUBLICATION_MAX_AGE_S, max_entries: int = 100_000):
        self.max_age_s = max_age_s
        self._max_entries = max_entries
        self._seen: OrderedDict[str, float] = OrderedDict()  # signature -> its signed ts
        self._newest: dict[str, float] = {}  # stream -> newest signed ts accepted
        self._lock = threading.Lock()
        self.replayed = 0

    def admit(self, attachment, stream: str | None) -> str | None:
        """None if this (verified) publication is new, else why it is dropped."""
        att = _attachment_dict(attachment)
        try:
            ts, sig = float(att["ts"]), str(att["sig"])
        except (TypeError, KeyError, ValueError):
            return "malformed cell signature"
        horizon = time.time() - 2 * self.max_age_s
        with self._lock:
            while self._seen and (next(iter(self._seen.values())) < horizon
                                  or len(self._seen) >= self._max_entries):
                self._seen.popitem(last=False)
            if sig in self._seen:
                self.replayed += 1
                return "a replayed message (seen before)"
            if stream is not None and ts < self._newest.get(stream, float("-inf")):
                self.replayed += 1
                return "a replayed message (older than the last one on this key)"
            self._seen[sig] = ts
            if stream is not None:
                self._newest[stream] = ts
        return None


# -- pinning ---------------------------------------------------------------------------------
def known_cells_path() -> Path:
    env = os.environ.get("CELLCTL_KNOWN_CELLS")
    if env:
        return Path(env)
    return Path(os.path.expanduser("~")) / ".config" / "cellctl" / "known_cells.json"


def _read_known(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: cannot read the known-cells file: {exc}") from None
    return data if isinstance(data, dict) else {}


def pinned_key(cell_id: str, state_dir: Path | None = None) -> str | None:
    """The cell's public key from its state directory, else from the known-cells file."""
    if state_dir is not None:
        pub = Path(state_dir) / CELL_PUB_FILE
        if pub.exists():
            return pub.read_text().strip()
    entry = _read_known(known_cells_path()).get(cell_id)
    return entry if isinstance(entry, str) else None


def pin_key(cell_id: str, public_b64: str) -> Path:
    path = known_cells_path()
    known = _read_known(path)
    known[cell_id] = public_b64
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_private(path, (json.dumps(known, indent=1, sort_keys=True) + "\n").encode())
    return path


def fingerprint(public_b64: str) -> str:
    return hashlib.sha256(public_b64.encode()).hexdigest()[:16]
