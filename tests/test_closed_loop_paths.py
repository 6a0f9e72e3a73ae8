"""The closed loop's compiled paths give the run of the unit-by-unit, chunk-by-chunk path bit for bit."""

import numpy as np
import pytest

from server.sim.driver.cycles import cycle_from_table
from server.sim.ecu.faults import ScheduledFault
from server.sim.loop import periods as pk
from server.sim.loop.closed_loop import ClosedLoop
from server.sim.plant.stepper import Plant
from server.sim.trucks.presets import load_truck

FAULTS = (ScheduledFault("cyl2", "injector_off", 0.7025, 1.4),
          ScheduledFault("coolant_temperature_degc", "open_circuit", 0.3, 0.9))


class ChunkByChunkPlant(Plant):
    """The bench's plant driven through `advance_rows` one sub-chunk at a time (the path a plant that
    integrates differently takes)."""

    def advance_rows(self, n_steps: int, out: np.ndarray) -> int:
        return super().advance_rows(n_steps, out)


@pytest.fixture(scope="module")
def truck():
    return load_truck("v8_420kw_40t")


@pytest.fixture(scope="module")
def cycle():
    return cycle_from_table([[0, 0], [1, 0], [12, 30], [60, 30]], "test cycle")


def test_compiled_periods_equal_the_chunk_by_chunk_path_with_faults_and_a_driver(truck, cycle):
    compiled = ClosedLoop(truck, cycle, faults=FAULTS, seed=3)
    assert compiled._compiled_plant and compiled._compiled_ecu
    by_chunk = ClosedLoop(truck, cycle, faults=FAULTS, seed=3, plant_factory=ChunkByChunkPlant)
    assert not by_chunk._compiled_plant
    fast, slow = compiled.run(4.0), by_chunk.run(4.0)
    assert np.array_equal(fast.data, slow.data)
    assert fast.fault_events == slow.fault_events and fast.dtcs == slow.dtcs
    assert {d.code for d in fast.dtcs} >= {"P0202", "P0118"}  # the valve off, the open coolant sensor
    assert fast.column("vehicle_speed_kmh")[-1] > 3.0  # the driver started off


def test_run_periods_equals_its_python_twin(truck, cycle, monkeypatch):
    reference = ClosedLoop(truck, cycle, faults=FAULTS).run(1.5)
    monkeypatch.setattr(pk, "run_periods", pk.run_periods.py_func)
    twin = ClosedLoop(truck, cycle, faults=FAULTS).run(1.5)
    assert np.array_equal(reference.data, twin.data) and reference.dtcs == twin.dtcs


@pytest.fixture(scope="module")
def lolimot_turbo(tmp_path_factory):
    """A small identified LOLIMOT turbo (few local models: the test is about the paths, not accuracy)."""
    from server.sim.identify.surrogate import load_lolimot_turbo
    from server.sim.identify.turbo import identify_turbo, physical_training_data, physical_validation_data
    from server.sim.plant.turbo import TurboParams

    params = TurboParams()
    identified = identify_turbo(physical_training_data(params, 0.2), physical_validation_data(params, 0.2),
                                max_models=6)
    path = tmp_path_factory.mktemp("lolimot") / "turbo.npz"
    identified.model.save(path)
    return load_lolimot_turbo(path)


def test_lolimot_turbo_runs_in_the_compiled_periods_as_chunk_by_chunk(truck, cycle, lolimot_turbo):
    compiled = ClosedLoop(truck, cycle, turbo=lolimot_turbo, seed=3)
    by_chunk = ClosedLoop(truck, cycle, turbo=lolimot_turbo, seed=3, plant_factory=ChunkByChunkPlant)
    fast, slow = compiled.run(3.0), by_chunk.run(3.0)
    assert np.array_equal(fast.data, slow.data)
    pressure = fast.column("charge_air_pressure_bar")
    changes = np.flatnonzero(np.diff(pressure)) + 1
    # a sampled-data model: the pressure input changes only at its 0.2 s sample instants
    assert changes.size >= 5
    samples = np.diff(fast.column("time_s")[changes]) / 0.2
    np.testing.assert_allclose(samples, np.round(samples), atol=1e-6)


def test_a_run_to_the_cycle_end_stops_at_the_same_task_in_the_compiled_periods(truck):
    """The driver's task runs inside the compiled periods; the run that stops once the truck has reached
    the end of its cycle stops at the same task, with the same rows, as the chunk-by-chunk path, which
    runs the driver's task from Python."""
    short = cycle_from_table([[0, 0], [1, 0], [6, 15], [9, 15]], "short cycle")
    compiled = ClosedLoop(truck, short, seed=2)
    by_chunk = ClosedLoop(truck, short, seed=2, plant_factory=ChunkByChunkPlant)
    fast = compiled.run(60.0, stop_when_cycle_ends=True)
    slow = by_chunk.run(60.0, stop_when_cycle_ends=True)
    assert compiled.driver.cycle_ended and by_chunk.driver.cycle_ended
    assert np.array_equal(fast.data, slow.data)
    # a time-based cycle ends at its last row's time, with the truck on its way
    assert 9.0 <= fast.column("time_s")[-1] < 9.1 and fast.column("vehicle_speed_kmh")[-1] > 3.0
