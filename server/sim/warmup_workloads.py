"""What `warmup.warm_up` runs to compile the kernels missing from numba's cache: the commands' own code
paths on the built-in truck, each for a few ECU tasks, so every kernel compiles for the types a run
gives it. Each workload is a name (the one `warmup.KERNELS` gives its kernels) and a function."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from server.sim.driver.automated import SELECT_DRIVE, SELECT_GEAR
from server.sim.driver.controls import DriverControls
from server.sim.driver.cycles import SpeedCycle, cycle_from_table
from server.sim.driver.kernels import B_ROAD_GRADIENT_PCT, B_VEHICLE_SPEED_KMH, speed_after_shift_kmh
from server.sim.ecu.faults import ScheduledFault
from server.sim.events import blocks
from server.sim.identify.surrogate import LolimotTurbo
from server.sim.identify.turbo import identify_turbo, physical_training_data, physical_validation_data
from server.sim.loop import periods
from server.sim.loop.closed_loop import ClosedLoop
from server.sim.plant.stepper import Plant, ScheduleEntry, run_schedule
from server.sim.plant.turbo import TurboParams
from server.sim.reference.integrator import run_reference
from server.sim.reference.plant import reference_plant_factory
from server.sim.si_engine import kernel as v6_kernel
from server.sim.si_engine import params as v6_params
from server.sim.si_engine.loop import initial_state, run_fixed_step
from server.sim.si_engine.reference import run_reference as run_v6_reference
from server.sim.si_engine.scenarios import load_scenario
from server.sim.trucks.params import Truck
from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

RUN_S = 0.1  # ten ECU tasks, two of the driver's; the first task is the loop's own warm-up
SAMPLE_S = 0.2  # the LOLIMOT turbo's sample time, as `hilbench identify turbo` by default


def _truck() -> Truck:
    return load_truck(DEFAULT_TRUCK)


def _cycle() -> SpeedCycle:
    """A drive-away, so the driver leaves its standing phase within the run."""
    return cycle_from_table([[0.0, 0.0], [0.02, 20.0], [60.0, 20.0]], "warm-up cycle")


def _open_loop() -> None:
    """`hilbench run` of an open-loop profile: a schedule with a gear and a cylinder cut, the charge-air
    pressure as an input and from the physical turbocharger."""
    schedule = [ScheduleEntry(0.0, {"injection_quantity_mg": 80.0, "gear": 1}),
                ScheduleEntry(0.005, cut_cylinders=(1,))]
    for physical in (False, True):
        plant = Plant(_truck())
        plant.set_turbo_model(physical)
        run_schedule(plant, schedule, 0.01, 2)


def _closed_loop() -> None:
    """`hilbench run` of a closed-loop profile: the compiled periods, the driver following a cycle, and at
    a fault switching the period on its own (the fault falls in the period that ends at a driver task, so
    that task runs from Python too)."""
    loop = ClosedLoop(_truck(), _cycle(), faults=(ScheduledFault("cyl4", "injector_off", 0.045),))
    loop.run(RUN_S)


def closed_loop_ecu_and_driver_tasks() -> None:
    """The ECU task (with its low-load task) and the driver's task (observation, driver, controls to the
    plant), called as the closed loop calls them: with a cold cache another process compiles them into the
    cache while the warm-up compiles the plant's period and the rest (`closed_loop_plant_period`), and the
    compiled periods that call them all then load them (`warmup.SPLITS`)."""
    loop = ClosedLoop(_truck(), _cycle())
    loop._ecu_task(loop.task_steps)  # the loop's own calls, with its own argument tuples
    loop._driver_due(loop.task_steps)
    loop._driver_task()


def closed_loop_plant_period() -> None:
    """The compiled plant period and the recorded row, called as the closed loop calls them (see
    `closed_loop_ecu_and_driver_tasks`)."""
    loop = ClosedLoop(_truck(), _cycle())
    periods.plant_until(loop.task_steps, loop.task_steps, False, *loop._plant_args)
    loop._ecu_row(np.zeros(len(loop.names)))


def _hand_driving() -> None:
    """The service's hand-driven run: the automated gearbox (D) working from Python on the person's pedal:
    a start-off and an upshift, neutral while rolling and D again, a chosen gear, braking to a stop; and
    the speed a downshift near idle would leave, which the gearbox asks only as the engine nears idle."""
    loop = ClosedLoop(_truck())
    for controls, selector, seconds in (
            (DriverControls(pedal=0.6), SELECT_DRIVE, 6.0), (DriverControls(), SELECT_GEAR, 1.0),
            (DriverControls(pedal=0.3), SELECT_DRIVE, 2.0),
            (DriverControls(pedal=0.3, gear=3), SELECT_GEAR, 1.0),
            (DriverControls(brake=0.6), SELECT_DRIVE, 6.0)):
        loop.set_controls(controls, selector)
        loop.run(seconds)
    obs = loop._obs
    speed_after_shift_kmh(obs[B_VEHICLE_SPEED_KMH], obs[B_ROAD_GRADIENT_PCT], loop.driver.tables)


def _python_can_loop() -> None:
    """A closed loop on python-can's virtual bus: the ECU unit by unit through its classes."""
    loop = ClosedLoop(_truck(), _cycle(), bus=f"virtual:hilbench-warm-up-{id(object())}")
    try:
        loop.run(RUN_S)
    finally:
        loop.bus.close()


def _identified_turbo() -> LolimotTurbo:
    """`hilbench identify turbo` on a short record: a two-model LOLIMOT turbo."""
    params = TurboParams()
    identified = identify_turbo(physical_training_data(params, SAMPLE_S, duration_s=60.0),
                                physical_validation_data(params, SAMPLE_S, duration_s=20.0), max_models=2,
                                patience=1)
    model = identified.model
    return LolimotTurbo(Path("warm-up"), model.compile(), SAMPLE_S, model.names[0])


def _lolimot_loop() -> None:
    """A closed loop with the identified turbo (`turbo: lolimot:PATH`), a sampled-data model."""
    ClosedLoop(_truck(), _cycle(), turbo=_identified_turbo()).run(RUN_S)


def _reference() -> None:
    """`hilbench reference` and `compare`: the variable-step reference, open loop and in the closed loop."""
    plant = Plant(_truck())
    plant.set_input("injection_quantity_mg", 80.0)
    run_reference(plant, [ScheduleEntry(0.001, {"gear": 1})], 0.002)
    ClosedLoop(_truck(), _cycle(), plant_factory=reference_plant_factory()).run(0.02)


def _event_blocks() -> None:
    """`hilbench demo`: the first source's reset integrators."""
    samples = np.ones(11)
    for compensated in (True, False):
        blocks.self_reset_integrator(samples, 0.01, 0.055, compensated=compensated)
    blocks.grid_reset_integrator(samples * 0.01, 0.055)
    blocks.reset_integrator(samples, 0.01, blocks.compare(np.linspace(0.0, 1.0, 11), 0.5))


def _v6_engine() -> None:
    """`hilbench run|reference|compare|bench --engine v6`: the V-6's loop both ways, its reference, and
    the plant kernel alone (the ECU-process split calls it from Python)."""
    inputs = load_scenario("idle_load_step").inputs(0.05)
    for compensated in (True, False):
        run_fixed_step(inputs, 500e-6, compensated)
    run_v6_reference(inputs)
    state = initial_state()
    v6_kernel.advance(state.x, state.z, state.modes, state.u, v6_params.parameter_array(),
                      v6_params.cylinder_offsets_rad(), 1, 500e-6, True, v6_kernel.new_work())


WORKLOADS: dict[str, Callable[[], None]] = {
    "open loop": _open_loop,
    "closed loop": _closed_loop,
    "hand driving": _hand_driving,
    "closed loop on python-can": _python_can_loop,
    "turbo identification": _identified_turbo,
    "closed loop with the LOLIMOT turbo": _lolimot_loop,
    "reference": _reference,
    "event blocks": _event_blocks,
    "V-6": _v6_engine,
}
