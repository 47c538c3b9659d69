"""The one way a gateway, a simulated ECU or a link server runs in the background.

Each of them serves its link from a daemon thread until ``stop()``; this holds the
thread and its stop event so that starting twice, stopping twice and stopping before
starting all behave the same everywhere.
"""

from __future__ import annotations

import threading
from collections.abc import Callable


class ServiceThread:
    """A daemon thread running ``target`` until :meth:`stop_thread` sets :attr:`stopping`.

    Parameters
    ----------
    name : str
        Thread name (shows in ``py-spy`` and tracebacks).
    join_timeout_s : float
        How long :meth:`stop_thread` waits for the thread [s]; the serve loops poll
        :attr:`stopping` more often than that.
    """

    def __init__(self, name: str, join_timeout_s: float = 2.0) -> None:
        self.name = name
        self.join_timeout_s = join_timeout_s
        self.stopping = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start_thread(self, target: Callable[[], None]) -> None:
        """Start serving (a second call while it runs does nothing)."""
        if self.running:
            return
        self.stopping.clear()
        self._thread = threading.Thread(target=target, name=self.name, daemon=True)
        self._thread.start()

    def stop_thread(self) -> None:
        """Ask the loop to end and wait for it (idempotent, fine before start)."""
        self.stopping.set()
        if self._thread is not None:
            self._thread.join(timeout=self.join_timeout_s)
            self._thread = None


def warm_up(simulator) -> None:
    """Read the simulator's sensors and truth once, here and now.

    Without a numba cache (a fresh checkout) the first read compiles its kernel for
    seconds; a simulated peer must do that before it serves, not inside a master's open
    timeout while its first answer is awaited."""
    for read in ("sensors", "truth"):
        fn = getattr(simulator, read, None)
        if callable(fn):
            fn()
