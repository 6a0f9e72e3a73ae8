"""The source's second example (seeds/000, Figs. 3, 7, 8): a ramp latched when it reaches a level.

Theory: the latch holds the level from the instant level / slope. A comparator places the crossing
inside its step; the compensated latch takes the ramp at that instant (the level), the
conventional one takes it at the step's end, later and higher.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from server.errors import UserInputError
from server.sim.events import blocks as events

MAX_STEPS = 2_000_000
HELD_BEFORE_LATCH = 0.0


@dataclass(frozen=True)
class LatchRun:
    """A latch's output at every step instant, the instant it latched and the value it holds."""

    output: np.ndarray
    latch_time_s: float
    value: float


@dataclass(frozen=True)
class LatchDemo:
    """The ramp, the theoretical latch and both fixed-step latches on t[k] = k * step_s."""

    slope: float
    level: float
    step_s: float
    time_s: np.ndarray
    ramp: np.ndarray
    theoretical: LatchRun
    methods: dict[str, LatchRun]

    def summary(self) -> dict[str, Any]:
        """The JSON object of `hilbench demo latch --json`."""

        def entry(run: LatchRun) -> dict[str, float]:
            return {
                "latch_time": run.latch_time_s,
                "value": run.value,
                "latch_time_error": run.latch_time_s - self.theoretical.latch_time_s,
                "value_error": run.value - self.theoretical.value,
            }

        return {
            "slope": self.slope,
            "level": self.level,
            "step": self.step_s,
            "theoretical": {"latch_time": self.theoretical.latch_time_s, "value": self.theoretical.value},
            "methods": {name: entry(run) for name, run in self.methods.items()},
        }


def check_options(slope: float, level: float, step_s: float) -> int:
    """Check the options together; the number of steps (twice the latch time), or a message."""
    for option, value in (("--slope", slope), ("--level", level), ("--step", step_s)):
        if not math.isfinite(value) or value <= 0.0:
            raise UserInputError(f"{option} must be a finite number > 0, got {value}")
    n_steps = max(2, math.ceil(2.0 * level / slope / step_s))
    if n_steps > MAX_STEPS:
        raise UserInputError(
            f"--step must give at most {MAX_STEPS} steps over twice the latch time --level/--slope "
            f"({level / slope:g} s), got {n_steps}"
        )
    return n_steps


def run_latch_demo(slope: float = 1.0, level: float = 1.675, step_s: float = 0.01) -> LatchDemo:
    """Latch the ramp slope * t when it reaches level: theory, compensated and conventional."""
    n_steps = check_options(slope, level, step_s)
    time_s = np.arange(n_steps + 1, dtype=np.float64) * step_s
    ramp = slope * time_s
    latch_time_s = level / slope
    theory = np.where(time_s >= latch_time_s, level, HELD_BEFORE_LATCH)
    crossing = events.compare(ramp, level, events.RISING)
    step_index = int(np.flatnonzero(crossing.fired)[0])
    compensated = events.latch(ramp, crossing, compensated=True, initial=HELD_BEFORE_LATCH)
    conventional = events.latch(ramp, crossing, compensated=False, initial=HELD_BEFORE_LATCH)
    return LatchDemo(
        slope=float(slope),
        level=float(level),
        step_s=float(step_s),
        time_s=time_s,
        ramp=ramp,
        theoretical=LatchRun(theory, latch_time_s, float(level)),
        methods={
            "compensated": LatchRun(compensated, float(crossing.times_s(step_s)[0]), float(compensated[-1])),
            "conventional": LatchRun(conventional, float(time_s[step_index]), float(conventional[-1])),
        },
    )


def format_table(demo: LatchDemo) -> str:
    """The readable table of `hilbench demo latch`."""
    summary = demo.summary()
    theory = summary["theoretical"]
    lines = [
        f"latch: ramp slope {demo.slope:g} /s reaching level {demo.level:g}, step {demo.step_s:g} s",
        "",
        f"{'method':<14}{'latch time s':>16}{'value':>16}{'time error s':>15}{'value error':>15}",
        f"{'theoretical':<14}{theory['latch_time']:>16.10g}{theory['value']:>16.10g}{'-':>15}{'-':>15}",
    ]
    for name, run in summary["methods"].items():
        lines.append(
            f"{name:<14}{run['latch_time']:>16.10g}{run['value']:>16.10g}"
            f"{run['latch_time_error']:>15.3e}{run['value_error']:>15.3e}"
        )
    return "\n".join(lines)
