"""Pacing a virtual clock against the wall clock: as fast as possible, real time, or N x real time."""

from __future__ import annotations

import math
import time

from adapters.base import parse_pace


class Pacer:
    """Sleeps so that ``k`` ticks of ``period_s`` virtual seconds take ``k * period_s / factor``
    wall seconds. ``pace="max"`` never sleeps.

    A tick that finds the deadline already passed by more than one period counts an
    overrun; after falling more than ten periods behind, the schedule restarts from now
    instead of rushing to catch up (a burst of unpaced steps is worse than a late one).
    """

    def __init__(self, pace: str | float, period_s: float) -> None:
        self.factor = parse_pace(pace)
        self.period_s = float(period_s)
        self.overruns = 0
        self.start()

    @property
    def is_max(self) -> bool:
        return math.isinf(self.factor)

    @property
    def wall_period_s(self) -> float:
        return 0.0 if self.is_max else self.period_s / self.factor

    def start(self) -> None:
        self._t0 = time.monotonic()
        self._k = 0

    def tick(self) -> None:
        self._k += 1
        if self.is_max:
            return
        deadline = self._t0 + self._k * self.wall_period_s
        late = time.monotonic() - deadline
        if late < 0.0:
            time.sleep(-late)
        elif late > self.wall_period_s:
            self.overruns += 1
            if late > 10 * self.wall_period_s:
                self._t0 = time.monotonic()
                self._k = 0
