"""The variable-step reference as a Plant, so the closed loop runs unchanged around it.

`ReferencePlant` keeps the Plant's arrays and interface; its `advance` and `advance_rows` integrate the
same equations with `reference.ReferenceIntegrator` (solve_ivp, every stroke boundary, clutch lock,
stop, breakaway and shift end an exact event) instead of the compiled fixed-step kernel, and fill the
rows at the grid instants with the kernel's columns (torques pointwise). Each call starts as a kernel
step does: it takes the inputs the closed loop has set since the last call (ECU quantities and
charge-air pressure, driver's clutch, brake and gear) through `kernel.apply_held_inputs` and the mode
checks. So in `ClosedLoop(..., plant_factory=partial(ReferencePlant, rtol=...))` the ECU tasks run at
their exact 10 ms instants, faults and driver at their sample instants, and every chunk ends just
after a cylinder's crank event, before the firing TDC latches the quantity the PLD has just decided.

`run_closed_reference(profile, ...)` runs a closed-loop profile that way and returns a
`reference.ReferenceResult` (the loop's rows, the exact event times and cycle starts, solver figures).

Tolerance: rtol 1e-10 by default (`CLOSED_LOOP_RTOL`), tenfold tighter than the open loop's. Measured on
the first 2 s of the full-power start, the compensated 500 us run's engine-speed RMS error against the
reference was 1.47e-3 rpm at rtol 1e-9, 0.89e-3 at 1e-10 and 0.87e-3 at 1e-11: at 1e-9 the reference's
own error was a third of what it measured, at 1e-10 it is 2 %.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import partial

import numpy as np

from server.errors import UserInputError
from server.sim.plant import kernel as md
from server.sim.plant.stepper import DEFAULT_STEP_S, ChunkResult, Plant, Snapshot
from server.sim.reference.integrator import (
    Y_TORQUE_INTEGRAL_NM_S,
    ReferenceIntegrator,
    ReferenceResult,
    check_rtol,
    reference_result,
    shift_end_s,
)
from server.sim.scenarios import profiles
from server.sim.trucks.params import Truck

CLOSED_LOOP_RTOL = 1e-10


@dataclass(frozen=True)
class ReferenceSnapshot(Snapshot):
    """A Plant snapshot plus what the integrator carries between pieces."""

    torque_integral_nm_s: float
    shift_end_s: float
    log_sizes: tuple[int, ...]
    solver_counts: tuple[int, int]


class ReferencePlant(Plant):
    """A Plant integrated by solve_ivp at relative tolerance `rtol` (see the module docstring)."""

    def __init__(self, truck: Truck, *, step_s: float = DEFAULT_STEP_S, compensate: bool = True,
                 road: list[tuple[float, float]] | None = None, fine_step: bool = False,
                 rtol: float = CLOSED_LOOP_RTOL) -> None:
        self.rtol = check_rtol(rtol)
        super().__init__(truck, step_s=step_s, compensate=compensate, road=road, fine_step=fine_step)

    def reset(self, *, engine_speed_rpm: float | None = None, vehicle_speed_kmh: float = 0.0, gear: int = 0,
              inputs: dict | None = None) -> None:
        """As `Plant.reset`, with a fresh integrator (no events, torque integral 0)."""
        super().reset(engine_speed_rpm=engine_speed_rpm, vehicle_speed_kmh=vehicle_speed_kmh, gear=gear,
                      inputs=inputs)
        self.integrator = ReferenceIntegrator(self, self.rtol)

    def snapshot(self) -> ReferenceSnapshot:
        base = super().snapshot()
        run = self.integrator
        return ReferenceSnapshot(base.x, base.modes, base.z, base.u, float(run.y[Y_TORQUE_INTEGRAL_NM_S]),
                                 run.shift_end_s, run.log.sizes(), (run.rhs_calls, run.segments))

    def restore(self, snap: Snapshot) -> None:
        if not isinstance(snap, ReferenceSnapshot):
            raise UserInputError(f"a ReferencePlant restores a ReferenceSnapshot, got {type(snap).__name__}")
        super().restore(snap)
        run = self.integrator
        run.y[Y_TORQUE_INTEGRAL_NM_S] = snap.torque_integral_nm_s
        run.shift_end_s = snap.shift_end_s
        run.log.truncate(snap.log_sizes)
        run.rhs_calls, run.segments = snap.solver_counts
        run.failure = ""

    def advance(self, n_steps: int, out: np.ndarray | None = None, out_row: int = 0, decimation: int = 1,
                stop_on_crank_event: bool = False) -> ChunkResult:
        """As `Plant.advance`: n_steps (or to the grid point after the first firing TDC), rows every
        `decimation` steps into out, the firing TDCs as (step, cylinder index, alpha in the step)."""
        out = self._checked_advance(n_steps, out, decimation)
        logged = len(self.integrator.log.firing_tdc)
        steps, rows = self._integrate(n_steps, out, out_row, decimation, stop_on_crank_event)
        tdc = self.integrator.log.firing_tdc[logged:]
        events = np.zeros((len(tdc), 3))
        for k, (time_s, cylinder) in enumerate(tdc):
            step = max(math.ceil(time_s / self.step_s) - 1, 0)
            events[k] = (step, cylinder - 1, time_s / self.step_s - step)
        return ChunkResult(steps, rows, events)

    def advance_rows(self, n_steps: int, out: np.ndarray) -> int:
        """As `Plant.advance_rows`: n_steps >= 1, every step's row into out; returns the steps done."""
        if not 1 <= n_steps <= out.shape[0] or out.shape[1] != len(self.signal_names):
            raise UserInputError(f"advance_rows needs 1 <= n_steps <= {out.shape[0]} rows of "
                                 f"{len(self.signal_names)} signals, got n_steps={n_steps}, out {out.shape}")
        return self._integrate(n_steps, out, 0, 1, False)[0]

    def _integrate(self, n_steps: int, out: np.ndarray, out_row: int, decimation: int,
                   stop_after_tdc: bool) -> tuple[int, int]:
        """From the present step with the present inputs; (steps done, rows written). A solver failure
        leaves the state and the unwritten rows non-finite, which the loop reports."""
        if n_steps == 0:
            return 0, 0
        run = self.integrator
        start = self.step_count
        run.y[:md.X_SIZE] = self.x  # the plant's arrays are the state between pieces (reset, restore)
        run.now_s = start * self.step_s
        run.take_inputs()
        first_row = (start // decimation + 1) * decimation
        rows = run.advance((start + n_steps) * self.step_s, out, out_row, first_row, decimation,
                           stop_after_tdc)
        steps = n_steps
        if stop_after_tdc and run.now_s < (start + n_steps) * self.step_s:
            steps = int(round(run.now_s / self.step_s)) - start
        if run.failure:
            self.x[:] = math.nan
            expected = (start + steps) // decimation - start // decimation
            out[out_row + rows: out_row + expected] = math.nan
        self.modes[md.M_STEP] = start + steps
        return steps, rows


def reference_snapshot(snap: Snapshot, step_s: float) -> ReferenceSnapshot:
    """A fixed-step plant's snapshot as a ReferencePlant's, so the reference goes on from a fixed-step
    run's state (a compare window): the integrator starts there afresh (torque integral 0, no events
    logged, no solver calls yet) and a shift in progress ends when the kernel's would have."""
    if isinstance(snap, ReferenceSnapshot):
        raise UserInputError("reference_snapshot takes a fixed-step plant's snapshot, got a reference one")
    return ReferenceSnapshot(snap.x.copy(), snap.modes.copy(), snap.z.copy(), snap.u.copy(), 0.0,
                             shift_end_s(snap.modes, snap.z, step_s), (0, 0, 0, 0, 0), (0, 0))


def reference_plant_factory(rtol: float = CLOSED_LOOP_RTOL) -> partial:
    """`plant_factory` for ClosedLoop and scenarios.profiles.build_loop: ReferencePlants at this rtol."""
    return partial(ReferencePlant, rtol=check_rtol(rtol))


def run_closed_reference(profile, *, truck: str | None = None, step_s: float = DEFAULT_STEP_S,
                         duration_s: float | None = None, rtol: float = CLOSED_LOOP_RTOL) -> ReferenceResult:
    """The closed-loop reference of a drive profile (`scenarios.profiles.DriveProfile`): the loop with a
    ReferencePlant and exact (compensated) edge and event placement in sensors and ECU, run for
    duration_s (default the profile's)."""
    loop = profiles.build_loop(profile, truck=truck, step_s=step_s, compensate=True,
                               plant_factory=reference_plant_factory(rtol))
    duration = duration_s if duration_s is not None else profile.duration_s
    until_cycle_end = duration is None
    if until_cycle_end:
        duration = profiles.cycle_duration_bound_s(profile.cycle)
    result = loop.run(duration, stop_when_cycle_ends=until_cycle_end)
    failure = loop.plant.integrator.failure
    if failure:
        result = replace(result, success=False, message=failure)
    return reference_result(result, loop.plant.integrator)
