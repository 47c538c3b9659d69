"""Refused requests, counted and reported at a bounded rate.

A peer that floods the daemon with bad commands, unsigned results or bad claims must
not make it write (and fsync) a journal row, a log line and an event per message. The
first refusal of each kind in a period is reported at once, with its reason; the rest
are only counted, and one summary ("1000 command refused in the last 10 s: bad
signature 990, malformed 10") is reported when the period ends.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable

SUMMARY_PERIOD_S = 10.0


class RefusalCounter:
    """Counts refusals per kind and reason; calls ``report(kind, message, data)`` rarely.

    Parameters
    ----------
    report : callable(kind, message, data)
        The daemon's event publisher (journal row, log line, event).
    period_s : float
        At most one immediate report per kind, and one summary, per period.
    """

    def __init__(self, report: Callable[[str, str, dict], None], period_s: float = SUMMARY_PERIOD_S):
        self.report = report
        self.period_s = period_s
        self.totals: Counter = Counter()  # kind -> refusals since start
        self._pending: dict[str, Counter] = {}  # kind -> reason -> not yet summarised
        self._reported_at: dict[str, float] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> "RefusalCounter":
        self._thread = threading.Thread(target=self._loop, name="refusals", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.flush()

    def refuse(self, kind: str, reason: str, message: str, data: dict | None = None) -> None:
        """Count one refusal; report it now only if none of its kind was reported this period."""
        now = time.monotonic()
        with self._lock:
            self.totals[kind] += 1
            last = self._reported_at.get(kind)
            immediate = last is None or now - last >= self.period_s
            if immediate:
                self._reported_at[kind] = now
            else:
                self._pending.setdefault(kind, Counter())[reason] += 1
        if immediate:
            self.report(kind, message, {**(data or {}), "why": reason})

    def flush(self) -> None:
        """Report the refusals counted but not reported yet, one summary per kind."""
        with self._lock:
            pending, self._pending = self._pending, {}
        for kind, reasons in pending.items():
            n = sum(reasons.values())
            detail = ", ".join(f"{why} {k}" for why, k in reasons.most_common())
            self.report(f"{kind}_summary", f"{n} more {kind.replace('_', ' ')} in the last "
                        f"{self.period_s:g} s: {detail}", {"count": n, "reasons": dict(reasons),
                                                          "total": self.totals[kind]})

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            self.flush()
