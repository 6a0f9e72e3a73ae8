"""The kernels a command needs, compiled first when numba's cache is cold, with one progress line on
stderr ("compiling kernels 7/23, first run only"); nothing is printed when the cache is warm."""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import TextIO


class ProgressLine:
    """One line on a stream, rewritten in place as the count grows, ended when the work is done."""

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream or sys.stderr
        self.started = time.perf_counter()
        self.width = 0

    def show(self, done: int, total: int, name: str) -> None:
        self._write(f"compiling kernels {done}/{total}, first run only")

    def end(self) -> None:
        self.stream.write(f" ({time.perf_counter() - self.started:.0f} s)\n")
        self.stream.flush()

    def _write(self, text: str) -> None:
        self.stream.write("\r" + text.ljust(self.width))
        self.stream.flush()
        self.width = len(text)


def compile_kernels(workloads: Sequence[str] | None = None, stream: TextIO | None = None):
    """When numba's cache lacks any kernel of these warm-up workloads (default: all), compile them now with
    the progress line on `stream` (default stderr) and return the `warmup.WarmUpReport`; None when the
    cache holds them all."""
    from server.sim import warmup

    if warmup.cache_is_warm(workloads):
        return None
    line = ProgressLine(stream)
    report = warmup.warm_up(line.show, workloads)
    line.end()
    return report


def loop_workloads(profile, loop: str = "closed loop") -> list[str]:
    """The warm-up workloads a closed-loop drive profile runs: the loop's (the compiled "closed loop", or
    the "reference" plant's chunk by chunk), and what its bus and its turbo add."""
    workloads = [loop]
    if profile.bus != "inprocess":
        workloads.append("closed loop on python-can")
    if profile.turbo != "physical":
        workloads.append("closed loop with the LOLIMOT turbo")
    return workloads
