"""The warm-up (issue 18): every kernel the commands call, compiled once and loaded after; one progress line
on stderr when the cache is cold and nothing when it is warm; two processes on one cold cache."""

import json
import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from server.cli import main
from server.errors import UserInputError
from server.paths import vecto_dir
from server.sim import warmup
from server.sim.warmup_workloads import WORKLOADS

PROGRESS_LINE = re.compile(r"^(\rcompiling kernels \d+/(\d+), first run only *)+ \(\d+ s\)\n$")


def _python(code: str, *args: str, cache: Path | None = None) -> subprocess.CompletedProcess:
    """`python -c code args` in a fresh process, on numba cache folder `cache` (default: the tests' own)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)} if cache else None
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env,
                          timeout=600, check=False)


def _hilbench(*argv: str, cache: Path) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of `hilbench argv` on numba cache folder `cache`, the output as
    written (no newline translation: the progress line rewrites itself with carriage returns)."""
    done = subprocess.run([sys.executable, "-m", "server", *argv], capture_output=True,
                          env={**os.environ, "NUMBA_CACHE_DIR": str(cache)}, timeout=600, check=False)
    return done.returncode, done.stdout.decode(), done.stderr.decode()


WARM_UP_JSON = """
import json, sys
from server.sim import warmup
workloads = json.loads(sys.argv[1]) if len(sys.argv) > 1 else None
report = warmup.warm_up(workloads=workloads)
print(json.dumps({"warm": warmup.cache_is_warm(workloads), "compiled": report.compiled,
                  "kernels": len(report.kernels), "extra": list(report.extra)}))
"""


def test_the_workloads_and_their_kernels():
    assert list(warmup.KERNELS) == list(WORKLOADS)
    for workload, split in warmup.SPLITS.items():
        assert {kernel for _, kernels in split for kernel in kernels} <= set(warmup.KERNELS[workload])
    names = warmup.kernel_names()
    assert len(names) == len(set(names)) == warmup.kernel_count()
    assert warmup.kernel_names(["event blocks"]) == ("events.blocks.grid_reset_kernel",
                                                    "events.blocks.reset_integrator_kernel",
                                                    "events.blocks.self_reset_integrator_kernel")
    assert warmup.kernel_count(["open loop", "closed loop"]) < (
        len(warmup.KERNELS["open loop"]) + len(warmup.KERNELS["closed loop"]))  # shared kernels count once
    with pytest.raises(UserInputError, match="unknown warm-up workload 'nope'; workloads are open loop, "
                                             "closed loop, hand driving, closed loop on python-can"):
        warmup.cache_is_warm(["event blocks", "nope"])


def test_a_warm_cache_loads_every_kernel_in_a_fresh_process():
    done = _python(WARM_UP_JSON)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == {"warm": True, "compiled": 0, "kernels": warmup.kernel_count(),
                                       "extra": []}


def test_an_empty_cache_is_cold_and_asking_compiles_nothing(tmp_path):
    done = _python("from server.sim import warmup; print(warmup.cache_is_warm())", cache=tmp_path)
    assert done.stdout.strip() == "False"
    assert not list(tmp_path.rglob("*.nbi"))


def test_warm_up_from_a_thread_reports_each_kernel_as_it_is_ready():
    calls = []
    reports = []
    thread = threading.Thread(target=lambda: reports.append(warmup.warm_up(
        lambda done, total, name: calls.append((done, total, name, threading.current_thread())),
        ["event blocks"])))
    thread.start()
    thread.join(timeout=120)
    (report,) = reports
    assert [(done, total) for done, total, _, _ in calls] == [(1, 3), (2, 3), (3, 3)]
    assert {name for _, _, name, _ in calls} == set(warmup.kernel_names(["event blocks"]))
    assert {caller for _, _, _, caller in calls} == {thread}
    assert [k.name for k in report.kernels] == [name for _, _, name, _ in calls]
    assert report.total_s >= sum(k.seconds for k in report.kernels) > 0.0


def test_a_command_prints_one_progress_line_on_a_cold_cache_and_nothing_on_a_warm_one(tmp_path):
    status, cold_out, cold_err = _hilbench("demo", "reset-integrator", "--json", cache=tmp_path)
    assert status == 0, cold_err
    line = PROGRESS_LINE.match(cold_err)
    assert line and line.group(2) == str(warmup.kernel_count(["event blocks"])), repr(cold_err)
    assert cold_err.count("compiling kernels 3/3, first run only") == 1
    status, warm_out, warm_err = _hilbench("demo", "reset-integrator", "--json", cache=tmp_path)
    assert status == 0 and warm_err == ""
    assert json.loads(warm_out) == json.loads(cold_out)


def test_two_processes_warming_one_cold_cache_at_once_both_succeed_and_one_compiles(tmp_path):
    workloads = json.dumps(["event blocks"])
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    both = [subprocess.Popen([sys.executable, "-c", WARM_UP_JSON, workloads], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    results = [process.communicate(timeout=600) for process in both]
    assert [process.returncode for process in both] == [0, 0], [err for _, err in results]
    reports = [json.loads(out) for out, _ in results]
    assert sorted(report["compiled"] for report in reports) == [0, 3]  # the second waited, then loaded
    assert all(report["warm"] and report["kernels"] == 3 for report in reports)


def test_two_processes_compiling_one_kernel_into_one_cold_cache_at_once_leave_it_loadable(tmp_path):
    """Without the warm-up's lock (two runs of the same command): numba writes each cache file whole."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    code = "from server.sim.warmup_workloads import WORKLOADS; WORKLOADS['event blocks']()"
    both = [subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True, env=env)
            for _ in range(2)]
    errors = [process.communicate(timeout=600)[1] for process in both]
    assert [process.returncode for process in both] == [0, 0], errors
    after = _python(WARM_UP_JSON, json.dumps(["event blocks"]), cache=tmp_path)
    assert json.loads(after.stdout)["compiled"] == 0, after.stderr


@pytest.mark.slow
def test_each_workload_calls_from_python_exactly_the_kernels_it_lists():
    code = """
import gc, json, sys
from numba.core.registry import CPUDispatcher
from server.sim.warmup_workloads import WORKLOADS
WORKLOADS[sys.argv[1]]()
print(json.dumps(sorted(f"{d.py_func.__module__.removeprefix('server.sim.')}.{d.py_func.__name__}"
                        for d in gc.get_objects() if isinstance(d, CPUDispatcher) and d.overloads)))
"""
    for workload, kernels in warmup.KERNELS.items():
        done = _python(code, workload)  # a warm cache: numba loads only what Python calls
        assert done.returncode == 0, done.stderr
        assert json.loads(done.stdout) == sorted(kernels), workload


COMMANDS_COMPILE_NOTHING = """
import contextlib, io, json, sys
from numba.core import event
from server.cli import main
from server.sim import warmup

warmup.warm_up()
compiled = []

class Compiles(event.Listener):
    def on_start(self, ev):
        compiled.append(ev.data["dispatcher"].py_func.__qualname__)
    def on_end(self, ev):
        pass

with event.install_listener("numba:compile", Compiles()), contextlib.redirect_stdout(io.StringIO()):
    for argv in json.loads(sys.argv[1]):
        assert main(argv) in (0, 1), argv
    # the service's live run: the default truck, a person driving
    from server.service.specs import build_run
    from server.sim.driver.automated import SELECT_DRIVE
    from server.sim.driver.controls import DriverControls
    loop = build_run({"profile": None, "truck": None, "cycle": None, "step_us": 500, "compensation": True,
                      "seed": 1}).loop
    loop.load_kernels()
    loop.set_controls(DriverControls(pedal=0.6, gear=1))
    loop.run(0.1)
    loop.set_controls(DriverControls(pedal=0.8), SELECT_DRIVE)
    loop.run(0.1)
print(json.dumps(compiled))
"""


@pytest.mark.slow
def test_after_the_warm_up_the_commands_compile_nothing():
    commands = [
        ["run", "idle_injector_cutoff", "--duration", "3.1", "--json"],  # the fault at 3 s, the driver
        ["run", "full_power_acceleration_40t", "--duration", "0.5", "--no-compensation", "--json"],
        ["run", "open_loop_full_load", "--duration", "0.05", "--json"],
        ["run", "open_loop_idle_cylinder_cut", "--duration", "0.05", "--json"],
        ["reference", "idle_injector_cutoff", "--duration", "0.03", "--json"],
        ["reference", "open_loop_coast_to_stop", "--duration", "0.01", "--json"],
        ["compare", "open_loop_full_load", "--duration", "0.01", "--json"],
        ["compare", "cruise_control_gradient", "--duration", "0.03", "--json"],
        ["identify", "turbo", "--max-models", "1", "--json"],
        ["demo", "reset-integrator", "--json"],
        ["demo", "latch", "--json"],
    ]
    truck = vecto_dir() / "truck_40t_engineering" / "40t_Long_Haul_Truck.vecto"
    cycle = vecto_dir() / "cycles_driver_strategy" / "Cycle_Drive_stop_85_stop_85_level.vdri"
    if truck.exists() and cycle.exists():
        commands.append(["run", "--truck", str(truck), "--cycle", str(cycle), "--duration", "0.5", "--json"])
    done = _python(COMMANDS_COMPILE_NOTHING, json.dumps(commands))
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == []


def test_hilbench_warmup_reports_every_kernel(capsys):
    assert main(["warmup", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [k["name"] for k in report["kernels"]] == list(warmup.kernel_names())
    assert report["extra"] == [] and report["compiled"] == 0  # the session started warm
    assert main(["warmup"]) == 0
    assert re.fullmatch(rf"{warmup.kernel_count()} kernels ready in \d+\.\d s: 0 compiled, "
                        rf"{warmup.kernel_count()} loaded from the cache .+\n", capsys.readouterr().out)


@pytest.mark.slow
@pytest.mark.parametrize(("part", "kernels"), [part for split in warmup.SPLITS.values() for part in split],
                         ids=lambda value: value.__name__ if callable(value) else "")
def test_each_split_part_calls_its_kernels_with_the_types_the_compiled_periods_call_them_with(part, kernels):
    """A cold warm-up compiles the parts of `SPLITS` side by side; the closed loop then loads what they
    compiled only if each part gives its kernels the very types the compiled periods give them. On the
    tests' cache (the whole warm-up's), a part in a fresh process must load every kernel's one cached
    specialization and compile none: a type of its own would be a second specialization, or a compile."""
    code = f"""
import sys
from server.sim import warmup, warmup_workloads
warmup_workloads.{part.__name__}()
for kernel in sys.argv[1:]:
    dispatcher = warmup._dispatcher(kernel)
    loaded = sorted(str(s) for s in dispatcher.signatures)
    cached = sorted(str(s) for s in warmup._cached_signatures(dispatcher))
    misses = sum(dispatcher.stats.cache_misses.values())
    print(kernel, bool(loaded) and loaded == cached, misses, loaded, cached)
"""
    done = _python(code, *kernels)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert [line.split(" ", 3)[:3] for line in lines] == [[kernel, "True", "0"] for kernel in kernels], lines

