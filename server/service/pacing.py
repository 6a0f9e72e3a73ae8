"""Real-time pacing, as MuJoCo's viewer does it: simulate in bursts of whole ECU tasks until simulated
time has caught the wall clock times the rate, then sleep; measure each burst's lateness; after a long
stall re-synchronise instead of racing to catch up.

A task (t_k-1, t_k] runs once the wall clock has reached t_k (scaled by the rate), so simulated time
never leads the wall clock. A burst's lateness is how long after its last task's due instant it
finished; an overrun is a burst later than one task period.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

STALL_S = 0.5  # behind the wall clock by more than this: re-synchronise (counted as a stall)
MAX_BURST_TASKS_REALTIME = 10  # at most 100 ms simulated per burst in real time (commands wait no longer)
FAST_BURST_TASKS = 200  # 2 s simulated per burst in fast mode, ~5 ms of wall time: the compiled call's fixed
# cost (~0.4 ms to pass its hundred-odd arguments) weighs under a tenth of it (at 50 tasks it cost a quarter)
LATENESS_WINDOW = 20_000  # bursts the lateness percentiles are taken over
RATE_WINDOW_S = 5.0  # the achieved real-time factor is measured over this much wall time


@dataclass
class Pacer:
    """Burst sizes and timing figures for one ECU task period of `task_s` simulated seconds."""

    task_s: float
    rate: float = 1.0
    realtime: bool = True
    clock: callable = time.monotonic
    overruns: int = 0
    stalls: int = 0
    bursts: int = 0
    _anchor_wall: float = 0.0
    _anchor_sim: float = 0.0
    _started: float = 0.0
    _lateness: deque = field(default_factory=lambda: deque(maxlen=LATENESS_WINDOW))
    _history: deque = field(default_factory=lambda: deque())

    def __post_init__(self) -> None:
        self._started = self.clock()

    def restart(self, sim_s: float, *, realtime: bool, rate: float | None = None) -> None:
        """Anchor the wall clock to the simulated time now (a start, a resume, a new rate, a restore)."""
        self.realtime = realtime
        if rate is not None:
            self.rate = rate
        self._anchor_wall = self.clock()
        self._anchor_sim = sim_s
        self._history.clear()
        self._history.append((self._anchor_wall, sim_s))

    def due_tasks(self, sim_s: float) -> tuple[int, float]:
        """(tasks to run now, seconds to wait before asking again when none is due)."""
        if not self.realtime:
            return FAST_BURST_TASKS, 0.0
        now = self.clock()
        ahead_s = (now - self._anchor_wall) * self.rate - (sim_s - self._anchor_sim)  # simulated seconds due
        if ahead_s > STALL_S * self.rate:
            self.stalls += 1
            self._anchor_wall, self._anchor_sim = now - self.task_s / self.rate, sim_s
            ahead_s = self.task_s
        tasks = int(math.floor(ahead_s / self.task_s + 1e-9))
        if tasks <= 0:
            return 0, (self.task_s - ahead_s) / self.rate
        return min(tasks, MAX_BURST_TASKS_REALTIME), 0.0

    def burst_done(self, sim_s: float) -> None:
        """After a burst that ended at simulated time sim_s: lateness, overruns, achieved rate."""
        now = self.clock()
        self.bursts += 1
        if self.realtime:
            due = self._anchor_wall + (sim_s - self._anchor_sim) / self.rate
            lateness = max(now - due, 0.0)
            self._lateness.append(lateness)
            if lateness > self.task_s / self.rate:
                self.overruns += 1
        self._history.append((now, sim_s))
        while len(self._history) > 2 and now - self._history[1][0] > RATE_WINDOW_S:
            self._history.popleft()

    def achieved_rate(self) -> float | None:
        """Simulated seconds per wall second over the last few seconds (None before a second burst)."""
        if len(self._history) < 2:
            return None
        (w0, s0), (w1, s1) = self._history[0], self._history[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else None

    def lateness_ms(self) -> dict[str, float]:
        if not self._lateness:
            return {"p50": 0.0, "p95": 0.0, "p99": 0.0, "max": 0.0}
        values = np.array(self._lateness) * 1e3
        p50, p95, p99 = np.percentile(values, [50, 95, 99])
        return {"p50": float(p50), "p95": float(p95), "p99": float(p99), "max": float(values.max())}

    def reset_figures(self) -> None:
        self.overruns = self.stalls = self.bursts = 0
        self._lateness.clear()
        self._started = self.clock()

    @property
    def wall_time_s(self) -> float:
        return self.clock() - self._started
