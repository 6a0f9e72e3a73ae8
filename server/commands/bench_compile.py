"""`hilbench bench compile`: what a cold cache costs, measured on the commands themselves in fresh
processes, each with its own new numba cache folder (NUMBA_CACHE_DIR):

1. `hilbench warmup --json` on an empty folder: every kernel compiled, the total and each kernel's time;
2. the same on that folder again: every kernel loaded from the warm cache;
3. `hilbench run idle_injector_cutoff --json` (the README's first run) on another empty folder, then again
   on that folder: the wall times a new user sees on the first and the second run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

FIRST_RUN = ("run", "idle_injector_cutoff", "--json")
TARGET_COLD_S = 45.0  # issue 18: the first run after an install
TARGET_WARM_S = 2.0
SLOWEST = 10


def _hilbench(argv: tuple[str, ...], cache: Path) -> tuple[float, str]:
    """(wall seconds, stdout) of `hilbench ARGV` in a fresh process on the numba cache folder `cache`;
    its stderr (the progress line) passes through."""
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "server", *argv], stdout=subprocess.PIPE, text=True,
                          env={**os.environ, "NUMBA_CACHE_DIR": str(cache)}, check=False)
    wall = time.perf_counter() - started
    if done.returncode not in (0, 1):  # 1: the profile's expectations, which this bench does not judge
        raise RuntimeError(f"hilbench {' '.join(argv)} exited with status {done.returncode}")
    return wall, done.stdout


def measure(say: Callable[[str], None]) -> dict:
    """The bench's JSON (see the module docstring)."""
    with tempfile.TemporaryDirectory(prefix="hilbench-bench-compile-") as folder:
        warm_up_cache = Path(folder) / "warm-up"
        run_cache = Path(folder) / "first-run"
        say("hilbench warmup on an empty cache")
        cold_wall, cold = _hilbench(("warmup", "--json"), warm_up_cache)
        say("hilbench warmup on that cache again")
        warm_wall, warm = _hilbench(("warmup", "--json"), warm_up_cache)
        say(f"hilbench {' '.join(FIRST_RUN)} on an empty cache, then again")
        first_wall, _ = _hilbench(FIRST_RUN, run_cache)
        second_wall, _ = _hilbench(FIRST_RUN, run_cache)
    cold_report, warm_report = json.loads(cold), json.loads(warm)
    kernels = sorted(cold_report["kernels"], key=lambda k: k["seconds"], reverse=True)
    return {
        "kernels": len(kernels),
        "compile_s": cold_report["total_s"],
        "compile_process_wall_s": cold_wall,
        "load_s": warm_report["total_s"],
        "load_process_wall_s": warm_wall,
        "kernel_s": [{"name": k["name"], "seconds": k["seconds"]} for k in kernels],
        "first_run": {"command": "hilbench " + " ".join(FIRST_RUN), "cold_wall_s": first_wall,
                      "warm_wall_s": second_wall, "target_cold_s": TARGET_COLD_S,
                      "target_warm_s": TARGET_WARM_S},
    }


def format_summary(summary: dict) -> str:
    """The figures as text, the ten slowest kernels first."""
    first = summary["first_run"]
    lines = [
        f"{summary['kernels']} kernels from an empty cache: {summary['compile_s']:.1f} s to compile "
        f"({summary['compile_process_wall_s']:.1f} s for the whole process)",
        f"from the warm cache: {summary['load_s']:.2f} s to load "
        f"({summary['load_process_wall_s']:.1f} s for the whole process)",
        f"{first['command']}: {first['cold_wall_s']:.1f} s the first time "
        f"(target {first['target_cold_s']:g} s), {first['warm_wall_s']:.1f} s the second "
        f"(target {first['target_warm_s']:g} s)",
        "",
        f"the {SLOWEST} slowest kernels (seconds until ready, with the kernels they call compiled for them)",
    ]
    lines += [f"{k['seconds']:8.2f}  {k['name']}" for k in summary["kernel_s"][:SLOWEST]]
    return "\n".join(lines)
