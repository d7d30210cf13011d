"""A drift-free periodic tick: deadlines are start + k * period, never 'now + period'.

A tick that starts more than one period late is a missed deadline: it is counted and
the clock skips to the next future deadline instead of bursting to catch up.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field


@dataclass
class TickClock:
    period_s: float
    start_ns: int  # wall clock (time.time_ns) of tick 0, shared by every device of a run
    phase_s: float = 0.0  # this device's offset within the period (real radios are not aligned)
    ticks: int = 0
    missed: int = 0
    _k: int = field(default=0, repr=False)

    def deadline_ns(self, k: int) -> int:
        return self.start_ns + int((k * self.period_s + self.phase_s) * 1e9)

    def wait(self) -> tuple[int, float]:
        """Sleep until the next deadline; returns (tick index, scenario time in s)."""
        target = self.deadline_ns(self._k)
        now = time.time_ns()
        if now < target:
            time.sleep((target - now) / 1e9)
        else:
            late = (now - target) / 1e9
            if late > self.period_s:
                skipped = int(late / self.period_s)
                self.missed += skipped
                self._k += skipped
                target = self.deadline_ns(self._k)
        k = self._k
        self._k += 1
        self.ticks += 1
        return k, (target - self.start_ns) / 1e9

    @property
    def miss_ratio(self) -> float:
        total = self.ticks + self.missed
        return self.missed / total if total else 0.0
