"""The closed loop: plant, sensors, fault relays, ECU (FMR + PLD over CAN), injection valves, turbo, driver.

Per base step (inside compiled plant chunks) the crankshaft, drive chain and truck move with the
per-cylinder quantities held. A chunk ends at the next ECU task (every 10 ms), at the next scheduled
fault switching, and just after the next cylinder's crank event (`event_before_tdc_deg` before its
firing TDC), so the PLD's quantity for that cylinder reaches the plant before the plant latches it at
firing TDC. After each chunk the recorded per-step crank angles and engine speeds drive the 60-2 crank
wheel and the cam into the ECU's tooth-period speed meter (edges located inside the step on the angle's
Hermite interpolant, or on the grid without compensation), and the crank events found in the chunk's
angles trigger the PLD's per-cylinder start and pulse width, the injection valves (a switched-off valve
delivers nothing and shows no current) and the plant's quantity inputs.

Every ECU task: the analog sensors are sampled through the fault relays, diagnosed (DTCs, substitutes,
limp-home), FMR and PLD run on what arrived over the CAN bus and send their due frames; FMR's
engine-brake and retarder requests and the driver's brake, clutch and gear go to the plant.

The physical turbocharger is part of the plant (its states are integrated with the crankshaft in
every base step, `Plant.set_turbo_model(physical=True)`); the ECU samples its charge-air pressure at
each task. The LOLIMOT surrogate is a sampled-data model: it runs at its own sample time (a whole
number of ECU tasks) on the task-mean input over that period, and its pressure is the plant's
`charge_air_pressure_bar` input, held until its next sample.

Two paths compute the same run bit for bit (tested): on the in-process bus and the bench's own `Plant`
each ECU period is two compiled calls, `periods.plant_until` (plant sub-chunks, crank wheel, cam
and crank events) and `task.ecu_task` (the whole ECU task), and `run` goes further: with the
physical turbo, the periods from one driver task to the next (or to a fault switching) are one call of
`periods.run_periods`, rows included. On a python-can bus the ECU task runs unit by unit through
the classes, and with a plant that integrates differently (`plant_factory`) the sub-chunks run one by
one through its `advance_rows`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from server.errors import UserInputError
from server.sim.driver import kernels as dk
from server.sim.driver.controls import DriverControls
from server.sim.driver.cycles import SpeedCycle
from server.sim.driver.model import Driver, DriverParams, controls_array, controls_from_array
from server.sim.ecu import sensors as sn
from server.sim.ecu import task as ek
from server.sim.ecu.boundary import EcuSpec
from server.sim.ecu.can_bus import InProcessBus, TruckCan, open_bus
from server.sim.ecu.faults import (
    Diagnostics,
    DtcRecord,
    EcuCrossChecks,
    FaultEvent,
    FaultRelays,
    FaultSchedule,
    ScheduledFault,
    dtc_number,
    switch_fault,
)
from server.sim.ecu.fmr import F_GEAR, O_ENGINE_BRAKE, O_RETARDER, Fmr, FmrInputs, fmr_params_for_engine
from server.sim.ecu.pld import P_FMR_TIMEOUT, Pld, PldSensors, pld_params_for_engine
from server.sim.ecu.restbus import TransmissionFrames, shift_override
from server.sim.identify.smoke_map import smoke_map
from server.sim.identify.surrogate import LolimotTurbo
from server.sim.loop import periods as pk
from server.sim.plant import kernel as md
from server.sim.plant.stepper import CRANK_EVENT_CAPACITY, DEFAULT_STEP_S, Plant, RecordedRun
from server.sim.trucks.params import AMBIENT_PRESSURE_BAR, Truck

RPM_PER_RAD_S = 30.0 / math.pi
FMR_LOST_CODE = "U1001"  # manufacturer-specific (SAE J2012 U1xxx): lost communication with the vehicle unit
CHARGE_AIR_TEMPERATURE_DEGC = 47.0  # after the charge-air cooler (the turbo model's 320 K)
FUEL_TEMPERATURE_DEGC = 40.0
COOLANT_TEMPERATURE_DEGC = 85.0
CHARGE_AIR_LIMITS_BAR = (0.5, 5.0)  # the plant's input range
LOW_LOAD_QUANTITY_MG = 40.0  # below this (and below 1000 rpm) there is no boost to speak of
LOW_LOAD_SPEED_RPM = 1000.0
LOW_LOAD_SETTLE_S = 3.0  # the boost needs this long to decay before the ambient cross-check applies

# the ECU and driver columns each recording carries after the plant's signals
ECU_SIGNALS = (
    "engine_speed_measured_rpm", "pedal", "pulse_width_ms", "injectors_active", "smoke_limited",
    "speed_limit_kmh", "cruise_set_kmh", "torque_demand_nm", "engine_brake_request", "retarder_request",
    "turbo_speed_rpm", "limp_home",
)


def loop_signal_names(cylinders: int) -> tuple[str, ...]:
    """A closed loop's recorded columns: the plant's signals, the ECU's, then each cylinder's pulse width."""
    pulse_widths = (f"cyl{i + 1}_pulse_width_ms" for i in range(cylinders))
    return (*md.signal_names(cylinders), *ECU_SIGNALS, *pulse_widths)


@dataclass(frozen=True)
class ClosedLoopResult(RecordedRun):
    """A finished run: time first, one named column per signal, the faults and DTCs with their times, and
    what the plant summed over the run (`accounts`: each `Plant.energy_balance_j` entry's change from the
    run's start to its end, J, and the fuel burnt, `fuel_g`; the trip summary reads them) and which FMR it
    had (`ecu`: `ClosedLoop.ecu_summary`)."""

    names: tuple[str, ...]
    data: np.ndarray
    steps: int
    step_s: float
    wall_time_s: float
    fault_events: tuple[FaultEvent, ...]
    dtcs: tuple[DtcRecord, ...]
    success: bool
    message: str
    compile_time_s: float = 0.0
    accounts: dict[str, float] = field(default_factory=dict)
    ecu: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ClosedLoopSnapshot:
    """Everything the closed loop changes, as one value."""

    plant: object
    fmr: tuple
    pld: tuple
    bus: object
    meter: tuple[np.ndarray, np.ndarray]
    driver: object
    relays: tuple
    diagnostics: tuple
    analog: tuple[np.ndarray, ...]
    narx: np.ndarray
    valves: tuple[np.ndarray, np.ndarray, np.ndarray]
    controls: DriverControls
    scalars: tuple
    fault_events: tuple[FaultEvent, ...]


class ClosedLoop:
    """One truck in the loop with its ECU and a driver (following `cycle`, or manual when it is None)."""

    def __init__(
        self,
        truck: Truck,
        cycle: SpeedCycle | None = None,
        *,
        driver_params: DriverParams | None = None,
        step_s: float = DEFAULT_STEP_S,
        compensate: bool = True,
        bus: str = "inprocess",
        turbo: LolimotTurbo | None = None,
        faults: tuple[ScheduledFault, ...] = (),
        seed: int = 1,
        road: list[tuple[float, float]] | None = None,
        plant_factory: Callable[..., Plant] = Plant,
        ecu: EcuSpec | None = None,
    ) -> None:
        self.truck = truck
        self.compensate = bool(compensate)
        if road is None and cycle is not None:
            road = cycle.road_points()
        # plant_factory(truck, step_s=, compensate=, road=) builds the plant: `Plant` itself, a Plant with
        # fine_step, or a subclass that integrates differently (the variable-step reference)
        self.plant = plant_factory(truck, step_s=step_s, compensate=compensate, road=road)
        self.step_s = self.plant.step_s
        self.cylinders = truck.engine.cylinders
        self.codec = TruckCan(compiled=bus == "inprocess")  # cantools itself on a python-can bus
        self.bus = open_bus(bus, self.step_s, self.codec)
        self.fmr = Fmr(fmr_params_for_engine(truck.engine), self.codec, self.step_s)
        smoke = smoke_map(truck.engine)  # the smoke limit calibrated against the turbo
        self.pld = Pld(pld_params_for_engine(truck.engine, smoke_air_fuel_ratio=smoke.air_fuel_ratio,
                                             fmr_timeout_s=self.codec.timeout_s("FMR_EngineRequest")),
                       self.codec, self.step_s)
        self.task_steps = self.fmr.task_steps
        if self.pld.task_steps != self.task_steps:
            raise UserInputError("FMR and PLD task periods must be equal")
        self.ecu = (ecu or EcuSpec()).resolved()
        self.remote, self.fmr_process, self._pld_bus = None, None, self.bus
        self.fmr_silent = False  # the PLD timed out on a remote FMR's frames (U1001 set)
        self.silences: list[dict] = []  # each: the last request's arrival, its detection, the resumption (s)
        self.driver = Driver(driver_params or DriverParams(), truck, cycle)
        self.driver_steps = max(1, round(self.driver.params.period_s / self.step_s))
        self.crank_edges = sn.table_edges(*sn.tooth_wheel_table())
        self.cam_edges = sn.table_edges(*sn.cam_table())
        self.meter_params = sn.ToothSpeedMeterParams().compile()
        self.meter_f, self.meter_i = sn.new_meter_state()
        self._scratch_i = np.zeros(sn.MAX_EDGES_PER_STEP, dtype=np.int64)
        self._scratch_a = np.zeros(sn.MAX_EDGES_PER_STEP)
        self.event_angles_deg = self.pld.params.crank_event_angles_deg()
        self._event_angles = self.event_angles_deg.tolist()
        self.analog = sn.AnalogSensors(seed=seed)
        self.analog_noise_v = self.analog.params[:, 4].copy()  # as specified (tuning scales it)
        self.relays = FaultRelays(self.analog.names, self.cylinders)
        self.diagnostics = Diagnostics(self.analog.names, self.cylinders, self.pld.params.task_s)
        self.cross_checks = EcuCrossChecks(self.analog.names)
        self.schedule = FaultSchedule(faults, self.relays, self.step_s)
        self.valve = sn.InjectionValveParams()
        self._valve = np.array([self.valve.flow_area_mm2, self.valve.opening_delay_ms,
                                self.valve.fuel_density_kg_m3])
        self.delivered_mg = np.zeros(self.cylinders)
        self.current_seen = np.zeros(self.cylinders, dtype=np.int64)
        self.commanded = np.zeros(self.cylinders, dtype=np.int64)
        self.lolimot = turbo
        self.plant.set_turbo_model(physical=turbo is None)
        self.narx_state = turbo.new_state() if turbo is not None else np.zeros(0)
        self.turbo_sample_tasks = 1
        if turbo is not None:
            self.turbo_sample_tasks = round(turbo.sample_s / self.pld.params.task_s)
            if self.turbo_sample_tasks < 1 or abs(
                self.turbo_sample_tasks * self.pld.params.task_s - turbo.sample_s
            ) > 1e-9:
                raise UserInputError(
                    f"LOLIMOT turbo sample time {turbo.sample_s:g} s must be a whole number of ECU tasks "
                    f"of {self.pld.params.task_s:g} s"
                )
        lo, hi = CHARGE_AIR_LIMITS_BAR
        # lolimot_task's arguments from model_arr on; an empty model: the physical turbo in the plant
        self._lolimot_args = (
            turbo.model_arr if turbo is not None else np.zeros(0), self.narx_state, self.turbo_sample_tasks,
            turbo is not None and turbo.input_name == "pulse_width_ms", lo, hi,
        )
        self.physical = np.zeros(len(self.analog.names))
        self.controls = DriverControls()
        self.plant_names = self.plant.signal_names
        self.names = loop_signal_names(self.cylinders)
        self._column = {name: i for i, name in enumerate(self.plant_names)}
        self._buffer = np.zeros((self.task_steps + 1, len(self.plant_names)))
        self._angles = np.zeros(self.task_steps + 1)
        self._speeds_rpm = np.zeros(self.task_steps + 1)
        self.fault_events: list[FaultEvent] = []
        self.loop_f = np.zeros(pk.LOOP_FLOATS)
        self.loop_i = np.zeros(pk.LOOP_INTS, dtype=np.int64)
        self.loop_i[pk.L_LAST_CHUNK_STEPS] = 1
        self._task_error = np.zeros(ek.ERROR_SIZE, dtype=np.int64)
        self.constants = np.array([  # in period_kernels.C_* order
            CHARGE_AIR_TEMPERATURE_DEGC, FUEL_TEMPERATURE_DEGC, COOLANT_TEMPERATURE_DEGC,
            LOW_LOAD_QUANTITY_MG, LOW_LOAD_SPEED_RPM, LOW_LOAD_SETTLE_S, self.pld.params.task_s,
            self.fmr.params.speed_limit_kmh, self.step_s])
        # the compiled paths: the bench's own plant kernel, the in-process bus
        self._compiled_plant = type(self.plant).advance_rows is Plant.advance_rows
        self._events = np.zeros((CRANK_EVENT_CAPACITY, 3))  # the plant kernel's scratch for the compiled path
        self._work = md.work_array(self.cylinders)
        if self.ecu.kind != "builtin":
            self._open_remote_fmr(bus)
        self._compiled_ecu = isinstance(self.bus, InProcessBus) and self.remote is None
        self._crank_angle_column = self._column["crank_angle_deg"]
        self._engine_speed_column = self._column["engine_speed_rpm"]
        self._quantity_column = self._column["injection_quantity_mg"]
        self._brake_column = self._column["brake"]
        self._row_columns = np.array([len(self.plant_names), self._quantity_column, self._brake_column,
                                      md.X_TURBO_SHAFT_SPEED_RAD_S if turbo is None else -1,
                                      self._column["road_gradient_pct"]], dtype=np.int64)  # pk.RC_* order
        self._obs = np.zeros(dk.OBS_SIZE)
        self._controls = np.zeros(dk.CONTROLS_SIZE)  # self.controls for and from the compiled periods
        self._bind_kernel_arguments()
        # the whole loop as built (ECU, bus queue, meter, driver, relays, diagnostics, sensor noise,
        # valves), which `reset` puts back before it resets the plant; a python-can bus keeps its own frames
        self._as_built = self._snapshot() if isinstance(self.bus, InProcessBus) else None
        self.reset()

    def _open_remote_fmr(self, bus: str) -> None:
        """The FMR elsewhere: its process started (`process`), the bus to it opened, the PLD's frames to
        both buses; an FMR process that cannot start or a bus that does not open ends it all again."""
        from server.sim.ecu.fmr_process import FmrProcess
        from server.sim.ecu.remote_fmr import RemoteFmr, TeeBus

        if bus != "inprocess":
            raise UserInputError(f"--ecu {self.ecu.kind} talks to the FMR over its own bus; the profile's "
                                 f"bus must be inprocess, got {bus!r}")
        if self.ecu.kind == "process":
            self.fmr_process = FmrProcess(self.ecu, self.fmr.params, self.step_s)
        try:
            ratios = np.array([0.0, *(g.ratio for g in self.truck.gearbox.gears)])
            self.remote = RemoteFmr(self.ecu, self.fmr, self.step_s, TransmissionFrames(ratios, self.step_s))
        except BaseException:
            self.close()
            raise
        self._pld_bus = TeeBus(self.bus, self.remote)
        names = self.analog.names
        self._fmr_analog = [names.index(name) for name in ("pedal", "pedal_redundant", "vehicle_speed_kmh")]

    def ecu_summary(self) -> dict:
        """Which FMR the loop has and, for one elsewhere, the link's figures so far (frames each way,
        missing, the wait for answers and their latency) and the FMR's silences the PLD detected."""
        link = {} if self.remote is None else {"link": self.remote.counts.summary(),
                                               "silences": [dict(s) for s in self.silences]}
        return {**self.ecu.as_dict(), **link}

    def close(self) -> None:
        """Close the bus to a remote FMR and end the FMR process this loop started (nothing for builtin)."""
        if self.remote is not None:
            self.remote.close()
            self.remote = None
        if self.fmr_process is not None:
            self.fmr_process.close()
            self.fmr_process = None

    def _bind_kernel_arguments(self) -> None:
        """The argument tuples of the two compiled calls per period (views of the state arrays, so they
        are built once, and again after a restore)."""
        pld, p = self.pld, self.pld.params
        plant = self.plant
        self._plant_args = (
            plant.x, plant.modes, plant.z, plant.u, plant.tables, self.step_s, self.compensate, self._buffer,
            self._angles, self._speeds_rpm, self._events, self._work, *self.crank_edges,
            *self.cam_edges,
            self.meter_params, self.meter_f, self.meter_i, self._scratch_i, self._scratch_a,
            self.event_angles_deg, pld.sensor_values, pld.state_f, p.quantity_axis_mg, p.speed_axis_rpm,
            p.soi_map_deg, p.pressure_map_bar, pld.calibration, pld.quantity_mg, pld.soi_deg,
            pld.pressure_bar, pld.pulse_width_ms, self.relays.injector_enabled, self._valve,
            self.delivered_mg, self.current_seen, self.commanded, self.loop_f, self.loop_i,
        ) if self._compiled_plant else ()
        self._ecu_args = ek.ecu_task_arguments(
            self.bus, self.fmr, pld, self.analog, self.relays, self.diagnostics, self.cross_checks,
            AMBIENT_PRESSURE_BAR, self.commanded, self.current_seen, self.physical, self._task_error,
        ) if self._compiled_ecu else ()

    # --- state -------------------------------------------------------------------------------------
    def reset(self, *, engine_speed_rpm: float | None = None, vehicle_speed_kmh: float = 0.0,
              gear: int = 0) -> None:
        """Time 0: every part as built (with the in-process bus), then the plant as `Plant.reset`, the
        turbo and the ECU's governor settled at that state; a run after a reset repeats the first."""
        if self.remote is not None and self.remote.counts.tasks:
            raise UserInputError(f"reset needs the builtin FMR (an FMR on --ecu {self.ecu.kind} keeps its "
                                 f"own state): start a new run")
        if self._as_built is not None:
            self.restore(self._as_built)
        self.plant.reset(engine_speed_rpm=engine_speed_rpm, vehicle_speed_kmh=vehicle_speed_kmh, gear=gear)
        speed_rpm = self.plant.x[md.X_ENGINE_SPEED_RAD_S] * RPM_PER_RAD_S
        self.controls = DriverControls(gear=gear)
        idle_q = self._steady_quantity_mg(speed_rpm)
        self.plant.u[md.U_QUANTITY_BASE : md.U_QUANTITY_BASE + self.cylinders] = idle_q
        self.plant.latch_quantities()
        if self.lolimot is None:
            self.plant.settle_turbo()
        else:
            first = idle_q if self.lolimot.input_name == "injection_quantity_mg" else float(
                self.pld.pulse_width_ms.mean())
            pressure = self.lolimot.settle(self.narx_state, first, speed_rpm, AMBIENT_PRESSURE_BAR)
            self._set_lolimot_pressure(pressure)
            self.plant.x[md.X_CHARGE_AIR_PRESSURE_PA] = self.plant.u[md.U_CHARGE_AIR_PRESSURE_BAR] * 1e5
        self.loop_f[pk.L_QUANTITY_SUM_MG] = idle_q * self.cylinders
        self.loop_i[pk.L_LOW_LOAD_TASKS] = 0
        self.loop_f[pk.L_DRIVER_SPEED_KMH] = vehicle_speed_kmh
        self.loop_f[pk.L_DRIVER_TIME_S] = 0.0

    def _steady_quantity_mg(self, speed_rpm: float) -> float:
        """The quantity that holds this speed unloaded (the drag torque's inverse), for a quiet start."""
        from server.sim.ecu.pld import inverse_torque_map

        p = self.pld.params
        return float(inverse_torque_map(0.0, max(speed_rpm, p.idle_speed_rpm), p.quantity_axis_mg,
                                        p.speed_axis_rpm, p.torque_map_nm))

    def snapshot(self) -> ClosedLoopSnapshot:
        """The whole closed loop as one value (plant, ECU, bus queue, meter, driver, faults, RNG, turbo)."""
        if not isinstance(self.bus, InProcessBus):
            raise UserInputError("snapshot needs the in-process CAN bus (a real bus keeps its own frames)")
        if self.remote is not None:
            raise UserInputError(f"snapshot needs the builtin FMR (an FMR on --ecu {self.ecu.kind} keeps its "
                                 f"own state)")
        return self._snapshot()

    def _snapshot(self) -> ClosedLoopSnapshot:
        return ClosedLoopSnapshot(
            plant=self.plant.snapshot(),
            fmr=self.fmr.snapshot(),
            pld=self.pld.snapshot(),
            bus=self.bus.snapshot(),
            meter=(self.meter_f.copy(), self.meter_i.copy()),
            driver=self.driver.snapshot(),
            relays=self.relays.snapshot(),
            diagnostics=self.diagnostics.snapshot(),
            analog=(self.analog.rng_state.copy(), self.analog.voltage_v.copy(), self.analog.code.copy(),
                    self.analog.value.copy()),
            narx=self.narx_state.copy(),
            valves=(self.delivered_mg.copy(), self.current_seen.copy(), self.commanded.copy()),
            controls=self.controls,
            scalars=(self.loop_f.copy(), self.loop_i.copy()),
            fault_events=tuple(self.fault_events),
        )

    def restore(self, snap: ClosedLoopSnapshot) -> None:
        """Put a snapshot back; the run continues bit for bit as from the snapshot's moment."""
        if not isinstance(snap, ClosedLoopSnapshot):
            raise UserInputError(f"restore needs a ClosedLoopSnapshot, got {type(snap).__name__}")
        self.plant.restore(snap.plant)
        self.fmr.restore(snap.fmr)
        self.pld.restore(snap.pld)
        self.bus.restore(snap.bus)
        self.meter_f[:], self.meter_i[:] = snap.meter
        self.driver.restore(snap.driver)
        self.relays.restore(snap.relays)
        self.diagnostics.restore(snap.diagnostics)
        for target, source in zip(
            (self.analog.rng_state, self.analog.voltage_v, self.analog.code, self.analog.value),
            snap.analog, strict=True,
        ):
            target[...] = source
        self.narx_state[...] = snap.narx
        for target, source in zip((self.delivered_mg, self.current_seen, self.commanded), snap.valves,
                                  strict=True):
            target[...] = source
        self.controls = snap.controls
        self.loop_f[:], self.loop_i[:] = snap.scalars
        self.fault_events = list(snap.fault_events)
        self._bind_kernel_arguments()

    def invalidate_cached_terms(self) -> None:
        """Forget the plant's cached held terms and cylinder start terms, after a parameter they read (the
        vehicle's mass, the gradient offset) changed; the next step computes them afresh."""
        for work in (self._work, self.plant._work):
            work[md.W_HELD_KEY, md.K_VALID] = 0.0
            work[md.W_START_TERMS_VALID, 0] = 0.0

    # --- commands from outside -------------------------------------------------------------------------
    def switch_fault(self, target: str, kind: str, value: float = 0.0, active: bool = True) -> FaultEvent:
        """Switch a fault now (run time, e.g. from the cockpit); it goes into the recording."""
        event = switch_fault(self.relays, self.plant.time_s, target, kind, value, active)
        self.fault_events.append(event)
        return event

    def set_controls(self, controls: DriverControls, selector: int | None = None) -> None:
        """A person's controls from outside (cockpit, API), acting from now; `selector` as
        `Driver.set_controls`. A driver following a cycle hands over to the person, in D."""
        driver = self.driver
        if not driver.is_manual:
            driver.take_over(self.controls, int(self.plant.modes[md.M_GEAR]))
        driver.set_controls(controls, selector)
        self.controls = driver.controls_now(self.controls)
        pk.apply_driver_controls(self.plant.u, controls_array(self.controls, self._controls))

    # --- stepping --------------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.plant.time_s

    def _set_lolimot_pressure(self, pressure_bar: float) -> None:
        """The LOLIMOT output as the plant's pressure input, kept to the input's range (the identified
        model is only valid inside its training data, which lies well within it)."""
        lo, hi = CHARGE_AIR_LIMITS_BAR
        self.plant.u[md.U_CHARGE_AIR_PRESSURE_BAR] = min(max(float(pressure_bar), lo), hi)

    def _lolimot_task(self, speed_rpm: float) -> None:
        """One ECU task of the LOLIMOT turbo (`periods.lolimot_task`, as in the compiled periods)."""
        pk.lolimot_task(self.plant.u, speed_rpm, self.pld.pulse_width_ms, self.loop_f, self.loop_i,
                        *self._lolimot_args)

    def _plant_chunk(self, n_steps: int) -> None:
        """Advance the plant, feed the speed meter from the per-step angles and speeds, run the crank
        events found."""
        plant = self.plant
        x = plant.x
        first_step = plant.step_count + 1
        theta0 = math.degrees(x[md.X_CRANK_ANGLE_RAD])
        speeds = self._speeds_rpm
        speeds[0] = x[md.X_ENGINE_SPEED_RAD_S] * pk.RPM_PER_RAD_S
        q_mean = self.loop_f[pk.L_QUANTITY_SUM_MG] / self.cylinders
        steps = plant.advance_rows(n_steps, self._buffer)
        angles = self._angles[: steps + 1]
        angles[0] = theta0
        angles[1:] = self._buffer[:steps, self._crank_angle_column]
        speeds[1 : steps + 1] = self._buffer[:steps, self._engine_speed_column]
        sn.crank_sensor_chunk(angles, speeds[: steps + 1], first_step, self.step_s, self.compensate,
                              *self.crank_edges, *self.cam_edges, self.meter_params, self.meter_f,
                              self.meter_i, self._scratch_i, self._scratch_a)
        if self.lolimot is not None:
            self.loop_f[pk.L_QUANTITY_STEPS] += q_mean * steps
            self.loop_i[pk.L_STEPS] += steps
        self.loop_i[pk.L_LAST_CHUNK_STEPS] = steps
        pld, p = self.pld, self.pld.params
        pk.chunk_crank_events(angles, speeds, steps, self.step_s, self.compensate, self.event_angles_deg,
                              self._scratch_i, self._scratch_a, plant.x, plant.modes, plant.tables.ep,
                              plant.u, pld.sensor_values, pld.state_f, p.quantity_axis_mg, p.speed_axis_rpm,
                              p.soi_map_deg, p.pressure_map_bar, pld.calibration, pld.quantity_mg,
                              pld.soi_deg, pld.pressure_bar, pld.pulse_width_ms, self.relays.injector_enabled,
                              self._valve, self.delivered_mg, self.current_seen, self.commanded, self.loop_f)

    def _ecu_task(self, step: int) -> None:
        """One 10 ms ECU period: sensors, relays, diagnosis, FMR and PLD over CAN; requests to the plant."""
        plant, fmr, pld = self.plant, self.fmr, self.pld
        x = plant.x
        speed_rpm = x[md.X_ENGINE_SPEED_RAD_S] * RPM_PER_RAD_S
        if self.lolimot is None:
            pressure_bar = x[md.X_CHARGE_AIR_PRESSURE_PA] / 1e5
        else:
            self._lolimot_task(speed_rpm)
            pressure_bar = plant.u[md.U_CHARGE_AIR_PRESSURE_BAR]
        physical = self.physical
        physical[:] = (pressure_bar, CHARGE_AIR_TEMPERATURE_DEGC, FUEL_TEMPERATURE_DEGC,
                       COOLANT_TEMPERATURE_DEGC,
                       self.controls.pedal, self.controls.pedal, max(x[md.X_VEHICLE_SPEED_M_S] * 3.6, 0.0))
        low_load = pk.low_load_task(x, pld.state_f, self.constants, self.loop_i)
        c = self.controls
        # the compiled periods' own predicate, in Python (a call into a kernel costs more than it does)
        gear, shifting = int(plant.modes[md.M_GEAR]), bool(pk.gearbox_shifting.py_func(plant.modes, x))
        if self._compiled_ecu:
            changed = ek.ecu_task(step, c.brake, c.cruise_buttons, c.engine_brake_stage,
                                  self.meter_f[sn.F_SEGMENT_SPEED_RPM], low_load, gear, shifting,
                                  *self._ecu_args)
            if changed:
                self.diagnostics.record_changes(step * self.step_s)
            if self._task_error[0] != ek.E_NONE:
                self._raise_task_error()
        else:
            self._ecu_units(step, low_load, gear, shifting)
        out = fmr.out
        plant.u[md.U_ENGINE_BRAKE] = min(max(out[O_ENGINE_BRAKE], 0.0), 1.0)
        plant.u[md.U_RETARDER] = min(max(max(out[O_RETARDER], c.retarder), 0.0), 1.0)
        if c.cruise_buttons:  # a button press is taken by one FMR task
            self.controls = replace(c, cruise_buttons=0)

    def _fmr_inputs(self, used: np.ndarray, limp_home: bool, shifting: bool) -> FmrInputs:
        state = self.fmr.mailbox.values.get("PLD_EngineState", {})
        c = self.controls
        mode, torque_pct = shift_override(shifting)
        return FmrInputs(
            pedal=float(used[4]), brake=c.brake, vehicle_speed_kmh=float(used[6]),
            engine_speed_rpm=state.get("engine_speed_rpm", 0.0),
            engine_torque_nm=state.get("engine_torque_nm", 0.0),
            cruise_buttons=c.cruise_buttons, engine_brake_stage=c.engine_brake_stage, limp_home=limp_home,
            gear=int(self.fmr.state_i[F_GEAR]), override_mode=mode, override_torque_pct=torque_pct,
        )

    def _raise_task_error(self) -> None:
        """The compiled task stopped: raise what the units one by one raise."""
        inputs = self._fmr_inputs(self.diagnostics.used, self.diagnostics.limp_home,
                                  bool(pk.gearbox_shifting.py_func(self.plant.modes, self.plant.x)))
        ek.raise_task_error(self._task_error, self.codec, self._ecu_args[-2], inputs, self.fmr.params)

    def _ecu_units(self, step: int, low_load: bool, gear: int, shifting: bool) -> None:
        """The ECU task unit by unit (python-can, a remote FMR): what `task.ecu_task` does in one call."""
        fmr, pld = self.fmr, self.pld
        frames = self.bus.receive(step)
        fmr.mailbox.take(frames)
        pld.mailbox.take(frames)
        values = self.analog.read(self.physical, self.relays.kind, self.relays.value, self.relays.stuck_v)
        reference = self.cross_checks.references(values, AMBIENT_PRESSURE_BAR, low_load)
        used = self.diagnostics.update(step, self.step_s, self.analog.voltage_v, self.analog.code, values,
                                       reference, self.commanded, self.current_seen)
        limp_home = self.diagnostics.limp_home
        if self.remote is None:
            fmr.receive_gear(step, gear)
            fmr.task(self._fmr_inputs(used, limp_home, shifting))
            fmr.set_diagnostics(0, 0, limp_home)
            fmr.transmit(step, self.bus)
        else:
            c = self.controls
            target = int(self.plant.modes[md.M_SHIFT_TARGET])  # -1: no shift under way
            self.remote.exchange(step, self.analog.code[self._fmr_analog],
                                 c.brake > fmr.params.brake_pedal_threshold,
                                 c.clutch_pedal > fmr.params.brake_pedal_threshold, c.cruise_buttons,
                                 c.engine_brake_stage, c.retarder, gear, target if target >= 0 else gear,
                                 shifting, self.bus)
        pld.task(step, PldSensors(self.meter_f[sn.F_SEGMENT_SPEED_RPM], used[0], used[1], used[2], used[3]),
                 limp_home)
        if self.remote is not None:
            self._watch_fmr(step)
        active = self.diagnostics.active
        pld.set_diagnostics(len(active), dtc_number(active[-1].code) if active else 0, limp_home,
                            self.diagnostics.injector_fault_mask)
        pld.transmit(step, self._pld_bus)

    def _watch_fmr(self, step: int) -> None:
        """The PLD's reaction to a remote FMR going silent: once it had heard it, a request older than the
        DBC timeout sets U1001 (the PLD already fuels for idle only, with no demand); the next request heals
        it."""
        pld = self.pld
        silent = bool(pld.state_i[P_FMR_TIMEOUT]) and pld.mailbox.arrived[pld.request_message] >= 0
        if silent != self.fmr_silent:
            self.fmr_silent = silent
            now_s = step * self.step_s
            self.diagnostics.set_link_fault(FMR_LOST_CODE, "fmr", "timeout", now_s, silent)
            if silent:
                last_s = int(pld.mailbox.arrived[pld.request_message]) * self.step_s
                self.silences.append({"last_request_s": last_s, "detected_s": now_s, "resumed_s": None,
                                      "timeout_s": pld.params.fmr_timeout_s})
            else:
                self.silences[-1]["resumed_s"] = now_s
        if silent:
            self.remote.silent()

    def _driver_task(self) -> None:
        """The driver's task from Python (as `periods.run_periods` runs it in the compiled periods)."""
        plant = self.plant
        pk.observe_driver(self._obs, plant.x, plant.modes, self.step_s,
                          self._buffer[0, self._row_columns[pk.RC_ROAD_GRADIENT]], self.fmr.out, self.loop_f)
        self.controls = self.driver.update_array(self._obs)
        pk.apply_driver_controls(plant.u, controls_array(self.controls, self._controls))

    def _ecu_row(self, row: np.ndarray) -> None:
        """The ECU's columns of one recorded row."""
        pld, x = self.pld, self.plant.x
        turbo_rpm = x[md.X_TURBO_SHAFT_SPEED_RAD_S] * RPM_PER_RAD_S if self.lolimot is None else 0.0
        pk.ecu_row(row, len(self.plant_names), self._quantity_column, self._brake_column, self.controls.pedal,
                   self.controls.brake, turbo_rpm, self.constants[pk.C_SPEED_LIMIT_KMH], self.meter_f,
                   pld.state_f, pld.state_i, pld.pulse_width_ms, self.relays.injector_enabled, self.fmr.out)

    def advance_task(self, row: np.ndarray | None = None) -> None:
        """One ECU period of plant steps (split at crank events and fault switchings), then the ECU task,
        the driver when due and, if `row` is given, the recorded row at the period's end."""
        plant = self.plant
        end = (plant.step_count // self.task_steps + 1) * self.task_steps
        sum_quantity = self.lolimot is not None
        while plant.step_count < end:
            n = plant.step_count
            self.fault_events.extend(self.schedule.apply(n, self.relays))
            switch = self.schedule.next_step(n + 1)
            stop = end if switch is None else min(end, switch)
            if self._compiled_plant:
                pk.plant_until(stop, self.task_steps, sum_quantity, *self._plant_args)
                continue
            while plant.step_count < stop:
                ahead = pk.steps_to_next_crank_event(plant.x, self.step_s, self.event_angles_deg,
                                                     self.task_steps)
                self._plant_chunk(min(stop - plant.step_count, ahead))
        step = plant.step_count
        self._ecu_task(step)
        if self._driver_due(step):
            self._driver_task()
        if row is not None:
            row[: len(self.plant_names)] = self._buffer[self.loop_i[pk.L_LAST_CHUNK_STEPS] - 1]
            self._ecu_row(row)

    def _run_batch(self, data: np.ndarray, first_row: int, most: int, stop_when_cycle_ends: bool) -> int:
        """Up to `most` periods in one compiled call, to the period before a fault switching; a manual
        driver (whose task runs in Python after the call, before the last period's row) ends the call at its
        next task. Returns the rows recorded (negated when the last became non-finite), 0 when the next
        period must run on its own (a fault switches at its start or inside it)."""
        plant = self.plant
        n = plant.step_count
        switch = self.schedule.next_step(n)
        task = self.task_steps
        first_end = (n // task + 1) * task
        driver_inside = not self.driver.is_manual
        periods = most if driver_inside else 1
        while periods < most and not self._driver_due(first_end + (periods - 1) * task):
            periods += 1
        if switch is not None:
            if switch < first_end:
                return 0
            periods = min(periods, (switch - first_end) // task + 1)
        driver_last = not driver_inside and self._driver_due(first_end + (periods - 1) * task)
        pld, driver = self.pld, self.driver
        done, stopped = pk.run_periods(
            periods, not driver_last, data, first_row, task, controls_array(self.controls, self._controls),
            self.driver_steps if driver_inside else 0, stop_when_cycle_ends, self._obs, driver.state_f,
            driver.state_i, driver.tables, self.constants, self._row_columns, plant.x, plant.modes, plant.u,
            self._buffer, self.physical, self.meter_f, pld.state_f, pld.state_i, pld.pulse_width_ms,
            self.relays.injector_enabled, self.fmr.out, self._task_error, self.loop_i, self._plant_args,
            self._ecu_args, self._lolimot_args,
        )
        self.controls = controls_from_array(self._controls)
        if stopped & pk.R_DTC_CHANGED:
            self.diagnostics.record_changes(plant.step_count * self.step_s)
        if stopped & pk.R_TASK_ERROR:
            self._raise_task_error()
        if stopped & pk.R_NOT_FINITE:
            return -done
        if done == periods and driver_last:
            self._driver_task()
            row = data[first_row + done - 1]
            row[: len(self.plant_names)] = self._buffer[self.loop_i[pk.L_LAST_CHUNK_STEPS] - 1]
            self._ecu_row(row)
            if not np.isfinite(row).all():
                return -done
        return done

    def _driver_due(self, step: int) -> bool:
        return pk.driver_due(step, self.driver_steps, self.task_steps)

    def first_row(self, row: np.ndarray) -> None:
        """The present state as a recorded row (what a run records first)."""
        self._buffer[0, : len(self.plant_names)] = list(self.plant.observe().values())
        row[: len(self.plant_names)] = self._buffer[0]
        self._ecu_row(row)

    def load_kernels(self) -> float:
        """Compile (or load from the cache) every kernel a run calls, from a throw-away period that leaves
        the loop as it was; returns the seconds it took."""
        start = time.perf_counter()
        if isinstance(self.bus, InProcessBus) and self.remote is None:
            snap = self.snapshot()
            self.advance_task()
            if self._compiled_plant and self._compiled_ecu:
                self._run_batch(np.zeros((2, len(self.names))), 0, 1, False)
            self.restore(snap)
        return time.perf_counter() - start

    def advance_periods(self, data: np.ndarray, first_row: int, tasks: int,
                        stop_when_cycle_ends: bool = False) -> tuple[int, str]:
        """Up to `tasks` ECU periods from the present state, one row each into data[first_row:]. Returns the
        rows recorded and "ok"; or the rows up to the first non-finite one and that message; or, when the
        driver's physics guard trips (the run left physics), the rows up to that period and the guard's
        message. With `stop_when_cycle_ends` it stops after the period in which the truck reached its
        cycle's end."""
        batches = self._compiled_plant and self._compiled_ecu
        rows = first_row
        end = first_row + tasks
        while rows < end:
            done = self._run_batch(data, rows, end - rows, stop_when_cycle_ends) if batches else 0
            if done < 0:
                return rows - done - first_row, "state became non-finite"
            if done == 0:
                self.advance_task(data[rows])
                done = 1
                if not np.isfinite(data[rows]).all():
                    return rows + 1 - first_row, "state became non-finite"
            rows += done
            guard = self.driver.guard_message()
            if guard is not None:
                return rows - first_row, guard
            if stop_when_cycle_ends and self.driver.cycle_ended:
                break
        return rows - first_row, "ok"

    def run(self, duration_s: float, *, stop_when_cycle_ends: bool = False,
            on_rows: Callable[[np.ndarray], None] | None = None, chunk_rows: int = 6000) -> ClosedLoopResult:
        """Run for duration_s (whole ECU periods) from the present state; one row per ECU period, the first
        at the start. With `stop_when_cycle_ends` it ends once the truck has reached its cycle's end. A run
        the driver's physics guard stops ends at once, failed, with the guard's message. With `on_rows` the
        rows go to it in chunks of up to `chunk_rows` as the run goes, so memory stays flat however long it
        runs, and the result keeps only the last row."""
        if not (math.isfinite(duration_s) and 0.0 < duration_s <= 36000.0):
            raise UserInputError(f"duration must be within (0, 36000] s, got {duration_s}")
        tasks = max(1, round(duration_s / (self.task_steps * self.step_s)))
        data = np.zeros((tasks + 1 if on_rows is None else min(tasks + 1, chunk_rows), len(self.names)))
        self.first_row(data[0])
        start_step = self.plant.step_count
        compile_s = self.load_kernels()
        start_accounts = self.energy_accounts()
        wall = time.perf_counter()
        rows, done_tasks, message = 1, 0, "ok"
        while done_tasks < tasks and message == "ok":
            if rows == data.shape[0]:
                on_rows(data)
                rows = 0
            done, message = self.advance_periods(data, rows, min(tasks - done_tasks, data.shape[0] - rows),
                                                 stop_when_cycle_ends)
            rows += done
            done_tasks += done
            if stop_when_cycle_ends and self.driver.cycle_ended:
                break
        wall = time.perf_counter() - wall
        if on_rows is not None:
            on_rows(data[:rows])
            data = data[rows - 1 : rows].copy()
            rows = 1
        steps = self.plant.step_count - start_step
        accounts = self.energy_accounts(since=start_accounts)
        return ClosedLoopResult(self.names, data[:rows], steps, self.step_s, wall,
                                tuple(self.fault_events), tuple(self.diagnostics.records), message == "ok",
                                message, compile_s, accounts, self.ecu_summary())

    def energy_accounts(self, since: dict[str, float] | None = None) -> dict[str, float]:
        """The plant's energy accounts and fuel burnt now, or their change since the accounts `since`
        (`ClosedLoopResult.accounts`)."""
        accounts = {k: float(v) for k, v in self.plant.energy_balance_j().items()}
        accounts["fuel_g"] = float(self.plant.x[md.X_FUEL_G])
        return accounts if since is None else {k: v - since[k] for k, v in accounts.items()}
