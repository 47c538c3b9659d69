"""From zenoh's threads to the page's event streams: one bounded queue per open page.

Messages are JSON objects ``{"type", "data", "put_ts", "seq"}`` (``put_ts``: the cell's
signing time of the zenoh message, UNIX seconds, so the page can time their arrival).
A page that cannot keep up (its queue is full) is cut off; its EventSource reconnects
and starts again from a snapshot, so it never sees a gap silently.
"""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import Callable

QUEUE_LEN = 2000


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
        self.closed = False

    def publish(self, kind: str, data, put_ts: float | None = None, mutate: Callable[[], None] | None = None):
        """Send one message to every page; ``mutate`` updates the snapshot's state under the
        same lock, so a page connecting meanwhile sees the change exactly once. A callable
        ``data`` is called after ``mutate``."""
        with self._lock:
            if mutate is not None:
                mutate()
            if callable(data):
                data = data()
            self._seq += 1
            text = json.dumps({"type": kind, "data": data, "put_ts": put_ts, "seq": self._seq},
                              default=str, allow_nan=False)
            for q, loop in list(self._clients.items()):
                try:
                    loop.call_soon_threadsafe(self._offer, q, text)
                except RuntimeError:  # that page's server loop has closed (shutdown)
                    self._clients.pop(q, None)

    def _offer(self, q: asyncio.Queue, text: str | None) -> None:
        try:
            q.put_nowait(text)
        except asyncio.QueueFull:  # a stalled page: end its stream, it reconnects afresh
            self._clients.pop(q, None)
            while not q.empty():
                q.get_nowait()
            q.put_nowait(None)

    def subscribe(self) -> asyncio.Queue:
        """A queue for the calling event loop, primed with the snapshot message."""
        q: asyncio.Queue = asyncio.Queue(QUEUE_LEN)
        with self._lock:
            if self.closed:
                q.put_nowait(None)
                return q
            self._seq += 1
            q.put_nowait(json.dumps({"type": "snapshot", "data": self.snapshot(), "put_ts": None,
                                     "seq": self._seq}, default=str, allow_nan=False))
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
