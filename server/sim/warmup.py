"""Every kernel the bench runs, compiled (or loaded from numba's cache) before anyone waits for one.

A kernel compiles the first time it is called with a cold cache: after an install, in a new image or CI
machine, in a campaign's fresh worker, after any edit (the cache folder follows the sources, see
`server.sim`). `warm_up` does that work up front, for the command line (`hilbench warmup`, and one
progress line when any other command finds the cache cold) and for the service at its start-up.

The kernels are the ones Python calls (`KERNELS`); numba compiles the kernels they call along with
them, into their machine code. With a warm cache `warm_up` only loads each kernel's cached
specializations. Anything not in the cache is compiled by running what the commands run, a few ECU
tasks of each (`WORKLOADS`): the closed loop (compiled periods and the chunk-by-chunk path, its driver,
faults, a python-can bus, the LOLIMOT turbo), the open loop, the variable-step reference, the turbo
identification, the first source's event blocks and its V-6, so every kernel compiles for exactly the
types the commands give it.

One warm-up at a time: a thread lock in the process and a file lock in the cache folder, so a campaign's
workers starting together on a cold cache compile once and the others load what the first compiled.

Which specializations the cache holds is read from numba's own index files, through numba's private
cache objects (`FunctionCache._cache_file`, `_index_key`); should a numba release change them, the cache
reads as cold: a command then shows the progress line while `warm_up` runs the workloads, which load
what the cache holds instead of compiling it.
"""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import import_module
from pathlib import Path

import numba
from numba.core import event

from server.errors import UserInputError
from server.sim import warmup_workloads

Progress = Callable[[int, int, str], None]

# workload -> the kernels it calls from Python (numba compiles the kernels those call along with them)
KERNELS: dict[str, tuple[str, ...]] = {
    "open loop": (
        "plant.engine.indicated_torque_from_quantity_nm", "plant.kernel.advance_chunk",
        "plant.kernel.crank_torque_nm", "plant.kernel.held_terms", "plant.kernel.plant_derivatives",
        "plant.kernel.record_row", "plant.turbo.fuel_flow", "plant.turbo.turbo_derivatives",
        "plant.turbo.turbo_step_rk4",
    ),
    "closed loop": (
        "driver.kernels.driver_update", "ecu.pld.inverse_torque_map", "ecu.pld.smoke_limit_quantity_mg",
        "ecu.task.ecu_task", "identify.smoke_map.build_up_time_s", "loop.periods.apply_driver_controls",
        "loop.periods.driver_due", "loop.periods.ecu_row", "loop.periods.low_load_task",
        "loop.periods.observe_driver", "loop.periods.plant_until", "loop.periods.run_periods",
        "plant.engine.indicated_torque_from_quantity_nm", "plant.kernel.crank_torque_nm",
        "plant.kernel.held_terms", "plant.kernel.plant_derivatives", "plant.kernel.record_row",
        "plant.turbo.fuel_flow", "plant.turbo.turbo_derivatives", "plant.turbo.turbo_step_rk4",
    ),
    "hand driving": (
        "driver.kernels.gear_choice", "driver.kernels.gear_for_speed", "driver.kernels.manual_guard",
        "driver.kernels.pedal_torque_nm", "driver.kernels.resistance_n",
        "driver.kernels.speed_after_shift_kmh", "driver.kernels.stall_risk", "driver.kernels.start_gear",
        "ecu.pld.inverse_torque_map",
        "ecu.pld.smoke_limit_quantity_mg", "ecu.task.ecu_task", "identify.smoke_map.build_up_time_s",
        "loop.periods.apply_driver_controls", "loop.periods.driver_due", "loop.periods.ecu_row",
        "loop.periods.low_load_task", "loop.periods.observe_driver", "loop.periods.plant_until",
        "loop.periods.run_periods", "plant.engine.indicated_torque_from_quantity_nm",
        "plant.kernel.crank_torque_nm", "plant.kernel.held_terms", "plant.kernel.plant_derivatives",
        "plant.kernel.record_row", "plant.turbo.fuel_flow", "plant.turbo.turbo_derivatives",
        "plant.turbo.turbo_step_rk4",
    ),
    "closed loop on python-can": (
        "driver.kernels.driver_update", "ecu.can_bus.queue_pop_due", "ecu.can_bus.queue_push",
        "ecu.faults.diagnose", "ecu.fmr.fmr_frame_values", "ecu.fmr.fmr_task_kernel",
        "ecu.pld.inverse_torque_map", "ecu.pld.pld_frame_values", "ecu.pld.pld_task_kernel",
        "ecu.pld.smoke_limit_quantity_mg", "ecu.sensors.sample_analog_sensors",
        "identify.smoke_map.build_up_time_s", "loop.periods.apply_driver_controls", "loop.periods.driver_due",
        "loop.periods.ecu_row", "loop.periods.low_load_task", "loop.periods.observe_driver",
        "loop.periods.plant_until", "plant.engine.indicated_torque_from_quantity_nm",
        "plant.kernel.crank_torque_nm", "plant.kernel.held_terms", "plant.kernel.plant_derivatives",
        "plant.kernel.record_row", "plant.turbo.fuel_flow", "plant.turbo.turbo_derivatives",
        "plant.turbo.turbo_step_rk4",
    ),
    "turbo identification": (
        "identify.lolimot.narx_simulate", "plant.turbo.fuel_flow", "plant.turbo.turbo_derivatives",
        "plant.turbo.turbo_simulate_kernel", "plant.turbo.turbo_step_rk4",
    ),
    "closed loop with the LOLIMOT turbo": (
        "ecu.pld.inverse_torque_map", "ecu.pld.smoke_limit_quantity_mg", "ecu.task.ecu_task",
        "identify.lolimot.narx_simulate", "identify.lolimot.narx_steady_output",
        "identify.smoke_map.build_up_time_s", "loop.periods.driver_due", "loop.periods.ecu_row",
        "loop.periods.lolimot_task", "loop.periods.low_load_task", "loop.periods.plant_until",
        "loop.periods.run_periods", "plant.engine.indicated_torque_from_quantity_nm",
        "plant.kernel.crank_torque_nm", "plant.kernel.held_terms", "plant.kernel.plant_derivatives",
        "plant.kernel.record_row", "plant.turbo.fuel_flow", "plant.turbo.turbo_derivatives",
        "plant.turbo.turbo_simulate_kernel", "plant.turbo.turbo_step_rk4",
    ),
    "reference": (
        "ecu.pld.inverse_torque_map", "ecu.pld.smoke_limit_quantity_mg", "ecu.sensors.crank_sensor_chunk",
        "ecu.task.ecu_task", "identify.smoke_map.build_up_time_s", "loop.periods.chunk_crank_events",
        "loop.periods.driver_due", "loop.periods.ecu_row", "loop.periods.low_load_task",
        "loop.periods.steps_to_next_crank_event", "plant.engine.indicated_torque_from_quantity_nm",
        "plant.kernel.apply_clutch_event", "plant.kernel.apply_held_inputs",
        "plant.kernel.apply_motion_event", "plant.kernel.check_mode_holds", "plant.kernel.crank_torque_nm",
        "plant.kernel.end_shift", "plant.kernel.held_terms", "plant.kernel.plant_derivatives",
        "plant.kernel.record_row", "plant.kernel.start_gear_change", "plant.turbo.fuel_flow",
        "plant.turbo.turbo_derivatives", "plant.turbo.turbo_step_rk4", "reference.integrator.breakaway_g",
        "reference.integrator.record_rows", "reference.integrator.reference_derivatives",
    ),
    "event blocks": (
        "events.blocks.grid_reset_kernel", "events.blocks.reset_integrator_kernel",
        "events.blocks.self_reset_integrator_kernel",
    ),
    "V-6": (
        "si_engine.kernel.advance", "si_engine.loop.apply_test_inputs", "si_engine.loop.ecu_step",
        "si_engine.loop.record_row", "si_engine.loop.run_tasks", "si_engine.model.cylinder_phase_rad",
        "si_engine.model.mbt_spark_deg", "si_engine.model.pumping_flow_g_s",
        "si_engine.model.torque_regression_nm", "si_engine.reference.apply_crank_boundary",
        "si_engine.reference.reference_rhs",
    ),
}

# workload -> its split on a cold cache: (a part, the kernels it compiles) for a second process, then the
# same for this one, meanwhile. The closed loop's compiled periods link in every kernel they call, so those
# compile first, in two parts of about equal cost (the plant's period is about two fifths of the closed
# loop's compile work, the driver's task and the ECU task a fifth each): on two cores a cold run then waits
# for the longer part and the periods themselves, not for every kernel one after the other
Part = tuple[Callable[[], None], tuple[str, ...]]
SPLITS: dict[str, tuple[Part, Part]] = {
    "closed loop": ((warmup_workloads.closed_loop_ecu_and_driver_tasks,
                     ("ecu.task.ecu_task", "loop.periods.low_load_task", "loop.periods.driver_due",
                      "loop.periods.observe_driver", "driver.kernels.driver_update",
                      "loop.periods.apply_driver_controls")),
                    (warmup_workloads.closed_loop_plant_period,
                     ("loop.periods.plant_until", "loop.periods.ecu_row"))),
}

LOCK_NAME = "hilbench-warm-up.lock"
_thread_lock = threading.Lock()


@dataclass(frozen=True)
class KernelTime:
    """One kernel of a warm-up: seconds until it was ready, and whether it compiled or came from the cache."""

    name: str
    seconds: float
    compiled: bool


@dataclass(frozen=True)
class WarmUpReport:
    """What `warm_up` did: every kernel in the order it became ready, the total, the cache folder."""

    total_s: float
    kernels: tuple[KernelTime, ...]
    cache_dir: str
    extra: tuple[str, ...] = ()  # kernels the workloads compiled from Python that KERNELS does not name

    @property
    def compiled(self) -> int:
        return sum(k.compiled for k in self.kernels)

    def slowest(self, count: int = 10) -> tuple[KernelTime, ...]:
        """The `count` kernels that took longest, slowest first."""
        return tuple(sorted(self.kernels, key=lambda k: k.seconds, reverse=True)[:count])


def kernel_count(workloads: Sequence[str] | None = None) -> int:
    """How many kernels `warm_up` goes through (its progress counts them)."""
    return len(kernel_names(workloads))


def kernel_names(workloads: Sequence[str] | None = None) -> tuple[str, ...]:
    """The kernels of these workloads (default: all), each once, in `KERNELS` order."""
    chosen = tuple(KERNELS) if workloads is None else tuple(workloads)
    unknown = [name for name in chosen if name not in KERNELS]
    if unknown:
        raise UserInputError(f"unknown warm-up workload {unknown[0]!r}; workloads are {', '.join(KERNELS)}")
    return tuple(dict.fromkeys(kernel for name in chosen for kernel in KERNELS[name]))


def cache_dir() -> Path:
    """numba's cache folder (source-keyed unless NUMBA_CACHE_DIR says otherwise, see `server.sim`)."""
    return Path(numba.config.CACHE_DIR)


def cache_is_warm(workloads: Sequence[str] | None = None) -> bool:
    """True when numba's cache holds every kernel of these workloads (default: all) for the present
    sources and machine; it reads the cache's index files and compiles nothing."""
    return all(_cached_signatures(_dispatcher(name)) for name in kernel_names(workloads))


def warm_up(progress: Progress | None = None, workloads: Sequence[str] | None = None) -> WarmUpReport:
    """Compile or load every kernel of these workloads (default: all); `progress(done, total, name)` as
    each is ready. Safe from any thread; a second caller, in this process or another on the same cache,
    waits for the first and then loads what it compiled."""
    names = kernel_names(workloads)
    tell = progress or (lambda done, total, name: None)
    with _thread_lock, _cache_lock():
        started = time.perf_counter()
        ready: dict[str, KernelTime] = {}
        mark = [started]

        def done(name: str, compiled: bool) -> None:
            now = time.perf_counter()
            ready[name] = KernelTime(name, now - mark[0], compiled)
            mark[0] = now
            tell(len(ready), len(names), name)

        for name in names:
            dispatcher = _dispatcher(name)
            signatures = _cached_signatures(dispatcher)
            for signature in signatures:
                dispatcher.compile(signature)  # a load: the cache holds it
            if signatures:
                done(name, compiled=False)
        extra: list[str] = []
        by_function = {_dispatcher(name).py_func: name for name in names}

        def on_compiled(dispatcher) -> None:
            name = by_function.get(dispatcher.py_func)
            if name is None:
                extra.append(f"{dispatcher.py_func.__module__}.{dispatcher.py_func.__qualname__}")
            elif name not in ready:
                done(name, compiled=True)

        with _top_level_compiles(on_compiled):
            for workload in KERNELS if workloads is None else workloads:
                if any(name not in ready for name in KERNELS[workload]):
                    split = SPLITS.get(workload)
                    if split is not None and not any(kernel in ready for _, kernels in split
                                                     for kernel in kernels):
                        _compile_split(split)
                    warmup_workloads.WORKLOADS[workload]()
                    for name in KERNELS[workload]:  # compiled for another kernel before Python called it
                        if name not in ready and _dispatcher(name).overloads:
                            done(name, compiled=True)
        return WarmUpReport(time.perf_counter() - started, tuple(ready.values()), str(cache_dir()),
                            tuple(dict.fromkeys(extra)))


def _compile_split(split: tuple[Part, Part]) -> None:
    """On two cores or more, a workload's split (`SPLITS`): its first part compiled into the cache by a child
    process while this one compiles the second. A child that fails costs nothing but time: the workload then
    compiles what the cache lacks."""
    if (os.cpu_count() or 1) < 2:
        return
    (child_part, _), (own_part, _) = split
    package_root = str(Path(__file__).resolve().parents[2])
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir()),
           "PYTHONPATH": os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")]))}
    code = f"from {child_part.__module__} import {child_part.__name__} as part; part()"
    child = subprocess.Popen([sys.executable, "-c", code], env=env, stdin=subprocess.DEVNULL,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        own_part()
        child.wait()
    except BaseException:
        child.kill()
        child.wait()
        raise


def _dispatcher(name: str):
    module, _, function = name.rpartition(".")
    return getattr(import_module(f"server.sim.{module}"), function)


def _cached_signatures(dispatcher) -> list[tuple]:
    """The argument types of the dispatcher's specializations in numba's cache for the present code and
    machine (numba's own index: what `Dispatcher.compile` would load rather than compile)."""
    cache = dispatcher._cache
    try:
        codegen = dispatcher.targetctx.codegen()
        index = cache._cache_file._load_index()
        magic, code = cache._index_key((), codegen)[1:]
    except (AttributeError, OSError, EOFError, ValueError):
        return []
    return [key[0] for key in index if key[1:] == (magic, code)]


@contextmanager
def _cache_lock() -> Iterator[None]:
    """An exclusive lock on a file in the cache folder, held for a whole warm-up."""
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / LOCK_NAME, "a") as handle:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)


@contextmanager
def _top_level_compiles(callback: Callable[[object], None]) -> Iterator[None]:
    """callback(dispatcher) after each compilation this thread starts from Python (not the kernels numba
    compiles for it)."""
    thread = threading.get_ident()
    depth = [0]

    class Listener(event.Listener):
        def on_start(self, ev: event.Event) -> None:
            if threading.get_ident() == thread:
                depth[0] += 1

        def on_end(self, ev: event.Event) -> None:
            if threading.get_ident() == thread:
                depth[0] -= 1
                if depth[0] == 0:
                    callback(ev.data["dispatcher"])

    with event.install_listener("numba:compile", Listener()):
        yield
