"""The V-6's test scenarios, of the first source's kind: throttle steps, idle with a load step, sensor
faults, and the 100 s scenario of its Table 1 (both). Each is a list of segments from a start time on:
pedal (0..1), dynamometer torque (Nm), the vehicle coupled or not, and the sensor faults switched on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from server.errors import UserInputError
from server.sim.si_engine.ecu import TASK_S
from server.sim.si_engine.loop import TestInputs
from server.sim.si_engine.sensors import FAULT_NAMES

IDLE_LOAD_NM = 5.0  # accessories on the dynamometer at idle
DURATION_MAX_S = 3600.0


@dataclass(frozen=True)
class Segment:
    """From start_s on (until the next segment): these inputs."""

    start_s: float
    pedal: float = 0.0
    dyno_nm: float = IDLE_LOAD_NM
    vehicle: bool = False
    faults: tuple[str, ...] = ()


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    segments: tuple[Segment, ...]

    def inputs(self, duration_s: float | None = None) -> TestInputs:
        """The inputs per ECU task over duration_s (default the scenario's own)."""
        duration = self.duration_s if duration_s is None else check_duration_s(duration_s)
        tasks = int(round(duration / TASK_S))
        times = np.arange(tasks) * TASK_S
        pedal = np.zeros(tasks)
        dyno = np.zeros(tasks)
        vehicle = np.zeros(tasks)
        faults = np.zeros(tasks, dtype=np.int64)
        for seg in self.segments:
            on = times >= seg.start_s - 1e-9
            pedal[on] = seg.pedal
            dyno[on] = seg.dyno_nm
            vehicle[on] = 1.0 if seg.vehicle else 0.0
            mask = 0
            for name in seg.faults:
                mask |= FAULT_NAMES[name]
            faults[on] = mask
        return TestInputs(pedal=pedal, dyno_nm=dyno, vehicle=vehicle, faults=faults)


def check_duration_s(duration_s: float) -> float:
    if not (0.0 < duration_s <= DURATION_MAX_S):
        raise UserInputError(f"duration must be within (0, {DURATION_MAX_S:g}] s, got {duration_s}")
    return float(duration_s)


def _source_100s(faults: tuple[str, ...] = ()) -> tuple[Segment, ...]:
    """Idle with a 10 Nm load step (5-15 s), throttle steps (20-70 s), idle with the load step again."""
    load_step = IDLE_LOAD_NM + 10.0
    segments = (Segment(0.0), Segment(5.0, dyno_nm=load_step), Segment(15.0), *_throttle_steps(20.0),
                Segment(70.0), Segment(80.0, dyno_nm=load_step), Segment(90.0))
    return tuple(Segment(s.start_s, s.pedal, s.dyno_nm, s.vehicle, faults) for s in segments)


def _throttle_steps(t0: float) -> tuple[Segment, ...]:
    return (Segment(t0, 0.3), Segment(t0 + 8, 0.5), Segment(t0 + 16, 0.4), Segment(t0 + 24, 0.6),
            Segment(t0 + 32, 0.2), Segment(t0 + 40, 0.45))


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    Scenario("throttle_steps", "idle, then six throttle steps on the dynamometer (fan law), 50 s", 50.0,
             (Segment(0.0), *_throttle_steps(4.0))),
    Scenario("idle_load_step", "idle-speed control: a 10 Nm load step at 5 s, removed at 15 s, 25 s", 25.0,
             (Segment(0.0), Segment(5.0, dyno_nm=IDLE_LOAD_NM + 10.0), Segment(15.0))),
    Scenario("o2_stuck_lean", "part load in closed loop, the oxygen sensor stuck lean from 10 s, 25 s", 25.0,
             (Segment(0.0), Segment(2.0, 0.3), Segment(10.0, 0.3, faults=("o2_stuck_lean",)))),
    Scenario("o2_slow", "part load, the oxygen sensor slow (8 x its time constant) from 10 s, 40 s", 40.0,
             (Segment(0.0), Segment(2.0, 0.3), Segment(10.0, 0.3, faults=("o2_slow",)))),
    Scenario("maf_open", "part load, the MAF open circuit from 10 s: speed-density substitute, 20 s", 20.0,
             (Segment(0.0), Segment(2.0, 0.3), Segment(10.0, 0.3, faults=("maf_open",)))),
    Scenario("vehicle_drive", "the simple vehicle coupled: tip-in from idle and back, 30 s", 30.0,
             (Segment(0.0, vehicle=True), Segment(3.0, 0.4, vehicle=True), Segment(18.0, 0.15, vehicle=True),
              Segment(25.0, 0.0, vehicle=True))),
    Scenario("source_100s", "the Table 1 scenario: idle with a 10 Nm load step (5-15 s), throttle steps "
                            "(20-70 s), idle again, 100 s", 100.0, _source_100s()),
    Scenario("source_100s_open_loop", "the same with the oxygen sensor disconnected (reading lean) from "
                                      "the start: P0131 at 6 s, then open-loop fuelling, so no switch of the "
                                      "sensor can fall a task apart between two runs", 100.0,
             _source_100s(("o2_stuck_lean",))),
)}


def load_scenario(name: str) -> Scenario:
    """A scenario by name; an unknown one is one clear error listing the names."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise UserInputError(f"V-6 scenario must be one of {', '.join(sorted(SCENARIOS))}, got {name!r}"
                             ) from None
