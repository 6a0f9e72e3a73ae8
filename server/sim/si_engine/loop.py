"""The V-6 in closed loop at a fixed step, compiled: per 10 ms task the test's inputs, the sensors, the ECU,
then the plant's steps to the next task; one recorded row per task (`SIGNALS`).

`V6State` holds every array of a run (plant x, z, modes, inputs u, ECU state e, the noise generator);
`initial_state` starts the engine at a steady idle guess; the reference (reference.py) runs the same
`run_task`-level pieces (`apply_test_inputs`, sensors, `ecu.ecu_task`, `record_row`) around its
variable-step plant, so the two differ only in how the plant is integrated.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from server.errors import UserInputError
from server.sim.si_engine import ecu as ec
from server.sim.si_engine import kernel as kn
from server.sim.si_engine import model as md
from server.sim.si_engine import params as pm
from server.sim.si_engine import sensors as sn

SIGNALS = (
    "time_s", "engine_speed_rpm", "manifold_pressure_bar", "throttle_deg", "mean_torque_nm",
    "crank_torque_nm", "crank_angle_deg", "exhaust_afr", "o2_sensor_afr", "o2_sensor_v", "maf_v",
    "fuel_trim", "spark_deg", "fuel_mg", "egr_cmd", "closed_loop", "burned_fraction", "dtc_mask",
    "vehicle_speed_kmh", "crank_events", "load_torque_nm",
)
COLUMN = {name: i for i, name in enumerate(SIGNALS)}
N_SIGNALS = len(SIGNALS)
STEP_US_RANGE = (50, 2000)
TASK_US = int(round(ec.TASK_S * 1e6))
IDLE_MANIFOLD_BAR = 0.4675  # the steady idle at 900 rpm with the 5 Nm accessory load (idle_load_step, 25 s)
IDLE_THROTTLE_DEG = 2.47  # its throttle, all of it the idle-speed controller's integral


@dataclass
class V6State:
    """Every mutable array of a V-6 run; a snapshot is a copy of each."""

    x: np.ndarray
    z: np.ndarray
    modes: np.ndarray
    u: np.ndarray
    e: np.ndarray
    rng: np.ndarray

    def copy(self) -> V6State:
        return V6State(*(a.copy() for a in (self.x, self.z, self.modes, self.u, self.e, self.rng)))


def initial_state(seed: int = 0, speed_rpm: float = 900.0,
                  manifold_bar: float = IDLE_MANIFOLD_BAR) -> V6State:
    """A warm engine at its steady idle: strokes from the crank angle 0, the charges, torques, throttle and
    idle-speed controller of the idle the ECU holds."""
    offsets = pm.cylinder_offsets_rad()
    w = speed_rpm / md.RPM_PER_RAD_S
    x = np.zeros(md.X_SIZE)
    z = np.zeros(md.Z_SIZE)
    modes = np.zeros(md.M_SIZE, dtype=np.int64)
    u = np.zeros(md.U_SIZE)
    x[md.X_SPEED_RAD_S] = w
    x[md.X_MANIFOLD_BAR] = manifold_bar
    x[md.X_O2_AFR] = pm.STOICHIOMETRIC_AFR
    x[md.X_THROTTLE_DEG] = IDLE_THROTTLE_DEG
    m_ao = md.pumping_flow_g_s(w, manifold_bar)
    charge = m_ao * math.pi / w
    fuel = md.FRESH_SHARE * charge / pm.STOICHIOMETRIC_AFR
    torque = md.torque_regression_nm(charge, pm.STOICHIOMETRIC_AFR, ec.SPARK_IDLE_DEG, w)
    for i in range(pm.CYLINDERS):
        phi = md.cylinder_phase_rad(0.0, offsets[i])
        stroke = int(phi // math.pi)
        modes[md.M_STROKE_BASE + i] = stroke
        x[md.X_CHARGE_BASE + i] = m_ao * (phi if stroke == md.INTAKE else math.pi) / w
        z[md.Z_AIR_CHARGE_BASE + i] = charge
        z[md.Z_AFR_BASE + i] = pm.STOICHIOMETRIC_AFR
        z[md.Z_TORQUE_BASE + i] = torque
        z[md.Z_SPARK_BASE + i] = ec.SPARK_IDLE_DEG
    z[md.Z_EXHAUST_AFR] = pm.STOICHIOMETRIC_AFR
    u[md.U_FUEL_G] = fuel
    u[md.U_SPARK_DEG] = ec.SPARK_IDLE_DEG
    u[md.U_O2_TAU_FACTOR] = 1.0
    u[md.U_THROTTLE_CMD_DEG] = IDLE_THROTTLE_DEG
    e = ec.new_state()
    e[ec.E_ISC_DEG] = IDLE_THROTTLE_DEG
    return V6State(x=x, z=z, modes=modes, u=u, e=e, rng=sn.new_rng(seed))


@njit(cache=True, nogil=True)
def apply_test_inputs(u, dyno_nm: float, vehicle: float, faults: int) -> None:
    """The test's own inputs for this task: dynamometer torque, vehicle coupled, the slow-sensor fault."""
    u[md.U_DYNO_NM] = dyno_nm
    u[md.U_VEHICLE] = vehicle
    u[md.U_O2_TAU_FACTOR] = sn.o2_tau_factor(faults)


@njit(cache=True, nogil=True)
def ecu_step(x, u, e, rng, p, pedal: float, faults: int, spark_table, spark_speeds, spark_charges,
             readings) -> None:
    """Sensors at this instant, then one ECU task writing the actuator commands into u."""
    sn.read_sensors(x, p, faults, rng, readings)
    ec.ecu_task(e, readings, pedal, spark_table, spark_speeds, spark_charges, u)


@njit(cache=True, nogil=True)
def record_row(t: float, x, z, modes, u, e, p, offsets, row) -> None:
    """One recorded row (SIGNALS) of the state at t."""
    w = x[md.X_SPEED_RAD_S]
    row[0] = t
    row[1] = w * md.RPM_PER_RAD_S
    row[2] = x[md.X_MANIFOLD_BAR]
    row[3] = x[md.X_THROTTLE_DEG]
    row[4] = md.mean_torque_nm(z)
    row[5] = md.crank_torque_nm(x[md.X_CRANK_RAD], modes, z, offsets)
    row[6] = x[md.X_CRANK_RAD] * 180.0 / math.pi
    row[7] = z[md.Z_EXHAUST_AFR]
    row[8] = x[md.X_O2_AFR]
    row[9] = e[ec.E_O2_V]
    row[10] = e[ec.E_MAF_V]
    row[11] = e[ec.E_TRIM]
    row[12] = u[md.U_SPARK_DEG]
    row[13] = u[md.U_FUEL_G] * 1000.0
    row[14] = u[md.U_EGR_CMD]
    row[15] = e[ec.E_CLOSED_LOOP]
    row[16] = x[md.X_BURNED_FRACTION]
    row[17] = float(ec.dtc_mask(e))
    row[18] = md.vehicle_speed_m_s(w, u, p) * 3.6
    row[19] = float(modes[md.M_CRANK_EVENTS])
    row[20] = md.load_torque_nm(w, u, p)


@njit(cache=True, nogil=True)
def run_tasks(x, z, modes, u, e, rng, p, offsets, spark_table, spark_speeds, spark_charges, pedal, dyno_nm,
              vehicle, faults, first_task: int, steps_per_task: int, h: float, compensate: bool, work,
              readings, rows) -> None:
    """Tasks first_task .. first_task + len(rows) - 1 of the test: inputs, ECU, plant steps, a row each."""
    for j in range(rows.shape[0]):
        k = first_task + j
        apply_test_inputs(u, dyno_nm[k], vehicle[k], faults[k])
        ecu_step(x, u, e, rng, p, pedal[k], faults[k], spark_table, spark_speeds, spark_charges, readings)
        kn.advance(x, z, modes, u, p, offsets, steps_per_task, h, compensate, work)
        record_row(modes[md.M_STEP] * h, x, z, modes, u, e, p, offsets, rows[j])


@dataclass(frozen=True)
class TestInputs:
    """The test's inputs per ECU task: pedal 0..1, dynamometer torque Nm, vehicle coupled 0/1, fault mask."""

    pedal: np.ndarray
    dyno_nm: np.ndarray
    vehicle: np.ndarray
    faults: np.ndarray

    @property
    def tasks(self) -> int:
        return int(self.pedal.shape[0])


@dataclass(frozen=True)
class TaskRows:
    """Rows of a V-6 run, one per ECU task (row 0 the initial state), SIGNALS as columns, and the wall
    time they cost: the fixed-step runs' and the reference's."""

    data: np.ndarray
    wall_time_s: float

    def column(self, name: str) -> np.ndarray:
        return self.data[:, COLUMN[name]]

    @property
    def simulated_time_s(self) -> float:
        return float(self.data[-1, 0])

    @property
    def real_time_factor(self) -> float:
        return self.simulated_time_s / max(self.wall_time_s, 1e-12)


@dataclass(frozen=True)
class V6Run(TaskRows):
    """A recorded fixed-step V-6 run."""

    step_s: float
    compensate: bool
    final: V6State


def steps_per_task(step_s: float) -> int:
    """Whole plant steps per 10 ms task; the step must divide the task."""
    step_us = step_s * 1e6
    whole = round(step_us)
    if abs(step_us - whole) > 1e-6 or not STEP_US_RANGE[0] <= whole <= STEP_US_RANGE[1] or TASK_US % whole:
        lo, hi = STEP_US_RANGE
        raise UserInputError(f"step must be whole microseconds within [{lo}, {hi}] "
                             f"dividing the {TASK_US} us ECU task, got {step_us:g} us")
    return TASK_US // whole


def initial_row(state: V6State) -> np.ndarray:
    """The recorded row of a state before its first task."""
    row = np.zeros(N_SIGNALS)
    record_row(0.0, state.x, state.z, state.modes, state.u, state.e, pm.parameter_array(),
               pm.cylinder_offsets_rad(), row)
    return row


def run_fixed_step(inputs: TestInputs, step_s: float = 500e-6, compensate: bool = True, seed: int = 0
                   ) -> V6Run:
    """The whole test at a fixed step, compensated or not."""
    n = steps_per_task(step_s)
    state = initial_state(seed)
    p = pm.parameter_array()
    offsets = pm.cylinder_offsets_rad()
    table = ec.spark_map()
    rows = np.empty((inputs.tasks + 1, N_SIGNALS))
    rows[0] = initial_row(state)
    work = kn.new_work()
    readings = np.zeros(sn.S_SIZE)
    start = time.perf_counter()
    run_tasks(state.x, state.z, state.modes, state.u, state.e, state.rng, p, offsets, table,
              ec.SPARK_SPEEDS_RPM, ec.SPARK_CHARGES_G, inputs.pedal, inputs.dyno_nm, inputs.vehicle,
              inputs.faults, 0, n, step_s, bool(compensate),
              work, readings, rows[1:])
    wall = time.perf_counter() - start
    return V6Run(data=rows, step_s=step_s, compensate=bool(compensate), wall_time_s=wall, final=state)
