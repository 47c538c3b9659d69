"""From zenoh's threads to the page's event streams: one bounded queue per open page.

Messages are JSON objects ``{"type", "data", "put_ts", "seq"}`` (``put_ts``: the cell's
signing time of the zenoh message, UNIX seconds, so the page can time their arrival).
A page that cannot keep up (its queue is full) is cut off; its EventSource reconnects
and starts again from a snapshot, so it never sees a gap silently.

Every message is encoded (strict JSON, no NaN) *before* it changes the state: a message
that cannot be encoded is dropped alone and never stored, so the snapshot every new page
starts from stays encodable. The snapshot's text is encoded once per state change and
shared by the pages that connect meanwhile. At most ``MAX_STREAMS`` pages are served at
once (each costs a queue and a task); :meth:`Hub.subscribe` returns None beyond that.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
from collections.abc import Callable

QUEUE_LEN = 2000
MAX_STREAMS = 32
log = logging.getLogger("cellctl.console")


def _encode(obj) -> str:
    return json.dumps(obj, default=str, allow_nan=False)


class Hub:
    """Fan-out of messages to every connected page.

    Parameters
    ----------
    snapshot : callable() -> dict
        The state a newly connected page starts from (taken under the hub's lock, so no
        message falls between it and the first live one).
    """

    def __init__(self, snapshot: Callable[[], dict]):
        self.snapshot = snapshot
        self._lock = threading.Lock()
        self._clients: dict[asyncio.Queue, asyncio.AbstractEventLoop] = {}
        self._seq = 0
        self._snapshot_text: str | None = None  # the snapshot's encoding, until the next change
        self.dropped = 0  # messages that could not be encoded (never stored, never sent)
        self.closed = False

    def publish(self, kind: str, data, put_ts: float | None = None, mutate: Callable[[], None] | None = None):
        """Send one message to every page; ``mutate`` updates the snapshot's state under the
        same lock, so a page connecting meanwhile sees the change exactly once. A callable
        ``data`` is called after ``mutate`` (it reads the state it changed); any other
        ``data`` is encoded first, and a message that cannot be encoded changes nothing."""
        with self._lock:
            if not callable(data):
                text = self._message(kind, data, put_ts)
                if text is None:
                    return
            if mutate is not None:
                mutate()
                self._snapshot_text = None
            if callable(data):
                text = self._message(kind, data(), put_ts)
                if text is None:
                    return
            for q, loop in list(self._clients.items()):
                try:
                    loop.call_soon_threadsafe(self._offer, q, text)
                except RuntimeError:  # that page's server loop has closed (shutdown)
                    self._clients.pop(q, None)

    def _message(self, kind: str, data, put_ts) -> str | None:
        """The message's text (the next seq), or None (logged, counted) if it cannot be encoded."""
        try:
            text = _encode({"type": kind, "data": data, "put_ts": put_ts, "seq": self._seq + 1})
        except (ValueError, TypeError, RecursionError) as exc:
            self.dropped += 1
            log.warning("console: a %s message dropped (not encodable as JSON: %s)", kind, exc)
            return None
        self._seq += 1
        return text

    def _offer(self, q: asyncio.Queue, text: str | None) -> None:
        try:
            q.put_nowait(text)
        except asyncio.QueueFull:  # a stalled page: end its stream, it reconnects afresh
            self._clients.pop(q, None)
            while not q.empty():
                q.get_nowait()
            q.put_nowait(None)

    def subscribe(self) -> asyncio.Queue | None:
        """A queue for the calling event loop, primed with the snapshot message; None when
        ``MAX_STREAMS`` pages are already served (the caller answers "busy")."""
        q: asyncio.Queue = asyncio.Queue(QUEUE_LEN)
        with self._lock:
            if self.closed:
                q.put_nowait(None)
                return q
            if len(self._clients) >= MAX_STREAMS:
                return None
            if self._snapshot_text is None:
                # "seq": the state as of that message (shared by the pages connecting until
                # the next change)
                self._snapshot_text = _encode({"type": "snapshot", "data": self.snapshot(), "put_ts": None,
                                               "seq": self._seq})
            q.put_nowait(self._snapshot_text)
            self._clients[q] = asyncio.get_running_loop()
        return q

    def unsubscribe(self, q: asyncio.Queue) -> None:
        with self._lock:
            self._clients.pop(q, None)

    @property
    def n_clients(self) -> int:
        return len(self._clients)

    def close(self) -> None:
        """End every stream (server shutdown)."""
        with self._lock:
            self.closed = True
            for q, loop in list(self._clients.items()):
                try:
                    loop.call_soon_threadsafe(self._offer, q, None)
                except RuntimeError:
                    pass
            self._clients.clear()
