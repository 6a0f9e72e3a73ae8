"""The vehicle unit FMR (seeds/001, 3.5), every 10 ms.

Accelerator pedal map to torque demand; cruise control (set, resume, +/-, off; brake suspends it; above
the set speed downhill it asks for engine brake, then retarder); road speed limiter (85 km/h); engine
brake control; torque reduction on an anti-slip request; engine speed reference for accessories (PTO, in
neutral only). From the vehicle network it reads what a real vehicle unit reads (J1939, `restbus`): the
transmission's TSC1 override in its torque-demand path (a shift's torque limit) and ETC2's current gear.
It sends torque demand, brake requests and speed reference over CAN.

Parameters are frozen dataclasses compiled to arrays; state lives in float and int arrays, so a snapshot
is a copy. The task is a numba kernel with a plain-Python twin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from server.errors import UserInputError
from server.sim.ecu.can_bus import CanBus, CanMailbox, TruckCan
from server.sim.ecu.frames import FMR_FRAMES, frame_sends, task_steps
from server.sim.ecu.maps import check_axis, check_table, float_array, interp2
from server.sim.trucks.params import Engine

CRUISE_OFF, CRUISE_ACTIVE, CRUISE_SUSPENDED = 0, 1, 2
# TSC1's override control modes (SPN 695)
TSC1_NO_OVERRIDE, TSC1_SPEED_CONTROL, TSC1_TORQUE_CONTROL, TSC1_SPEED_TORQUE_LIMIT = range(4)
GEAR_UNKNOWN = -126  # no ETC2 received yet (ETC2's current gear runs from -125)
ETC2_CYCLE_S = 0.1  # ETC2's standard rate (j1939_vehicle.dbc's, which `restbus` checks)
BUTTON_SET, BUTTON_RESUME, BUTTON_PLUS, BUTTON_MINUS, BUTTON_OFF = 1, 2, 4, 8, 16


@dataclass(frozen=True)
class FmrParams:
    """Vehicle unit calibration. pedal_map_nm[pedal node, speed node]: torque demand (drag at pedal 0)."""

    pedal_axis: np.ndarray
    speed_axis_rpm: np.ndarray
    pedal_map_nm: np.ndarray
    speed_limit_kmh: float = 85.0
    limiter_band_kmh: float = 2.0
    cruise_min_kmh: float = 30.0
    cruise_step_kmh: float = 1.0
    cruise_kp_nm_per_kmh: float = 800.0
    cruise_ki_nm_per_kmh_s: float = 200.0
    cruise_brake_offset_kmh: float = 1.5
    cruise_brake_per_kmh: float = 1.0
    brake_pedal_threshold: float = 0.05
    engine_brake_min_rpm: float = 900.0
    engine_brake_stages: int = 3
    pedal_released: float = 0.02
    pto_min_rpm: float = 700.0
    pto_max_rpm: float = 1800.0
    pto_max_vehicle_kmh: float = 2.0
    limp_home_torque_nm: float = 800.0
    task_s: float = 0.01

    def __post_init__(self) -> None:
        for name in ("pedal_axis", "speed_axis_rpm", "pedal_map_nm"):
            object.__setattr__(self, name, float_array(getattr(self, name)))
        check_axis("FmrParams", "pedal_axis", self.pedal_axis)
        check_axis("FmrParams", "speed_axis_rpm", self.speed_axis_rpm)
        if self.pedal_axis[0] != 0.0 or self.pedal_axis[-1] != 1.0:
            raise UserInputError("FmrParams.pedal_axis must run from 0 to 1")
        check_table(
            "FmrParams", "pedal_map_nm", self.pedal_map_nm, (self.pedal_axis.size, self.speed_axis_rpm.size)
        )
        if not np.all(np.diff(self.pedal_map_nm, axis=0) >= 0):
            raise UserInputError("FmrParams.pedal_map_nm must not fall with pedal at any speed")
        checks = {
            "speed_limit_kmh": (30, 130),
            "limiter_band_kmh": (0.5, 10),
            "cruise_min_kmh": (5, 80),
            "cruise_step_kmh": (0.1, 10),
            "task_s": (1e-3, 0.1),
        }
        for name, (lo, hi) in checks.items():
            value = getattr(self, name)
            if not (math.isfinite(value) and lo <= value <= hi):
                raise UserInputError(f"FmrParams.{name} must be within [{lo:g}, {hi:g}], got {value}")

    @classmethod
    def from_engine_curves(
        cls,
        speed_rpm,
        full_load_torque_nm,
        drag_torque_nm,
        progression: float = 1.0,
        pedal_nodes: int = 11,
        **settings,
    ) -> FmrParams:
        """A pedal map from the engine's curves: drag + pedal**progression * (full load - drag)."""
        if not 0.5 <= progression <= 3.0:
            raise UserInputError(f"pedal progression must be within [0.5, 3], got {progression}")
        pedal = np.linspace(0.0, 1.0, pedal_nodes)
        full, drag = float_array(full_load_torque_nm), float_array(drag_torque_nm)
        table = drag[None, :] + (pedal[:, None] ** progression) * (full - drag)[None, :]
        return cls(pedal, float_array(speed_rpm), table, **settings)

    @property
    def max_torque_nm(self) -> float:
        return float(self.pedal_map_nm[-1].max())


def fmr_params_for_engine(engine: Engine, **settings) -> FmrParams:
    """The FMR's pedal map from a truck's engine curves (drag at pedal 0, full load at pedal 1)."""
    curves = engine.curves
    return FmrParams.from_engine_curves(
        curves.speed_rpm, curves.full_load_torque_nm, curves.drag_torque_nm, **settings
    )


@dataclass(frozen=True)
class FmrInputs:
    """What the vehicle unit reads at a task: driver controls, vehicle speed, engine data from CAN."""

    pedal: float
    brake: float
    vehicle_speed_kmh: float
    engine_speed_rpm: float
    engine_torque_nm: float = 0.0
    cruise_buttons: int = 0  # BUTTON_* bits pressed since the last task
    engine_brake_stage: int = 0  # driver's engine brake lever, 0..engine_brake_stages
    anti_slip_reduction: float = 0.0  # fraction of the driving torque the anti-slip control takes away
    pto_active: bool = False
    pto_speed_rpm: float = 0.0
    limp_home: bool = False  # an FMR input (pedal, vehicle speed) has a confirmed DTC
    gear: int = 0  # ETC2's current gear (0 neutral or shifting, GEAR_UNKNOWN before the first ETC2)
    override_mode: int = TSC1_NO_OVERRIDE  # TSC1's override control mode (the transmission during a shift)
    override_torque_pct: float = 0.0  # TSC1's torque (limit) in whole percent of the reference torque


@dataclass(frozen=True)
class FmrOutputs:
    """What the vehicle unit decided (and sends over CAN)."""

    torque_demand_nm: float
    engine_speed_reference_rpm: float
    engine_brake_request: float
    retarder_request: float
    torque_reduction_request: float
    speed_limit_kmh: float
    cruise_set_kmh: float
    cruise_state: int
    speed_limited: bool
    limp_home: bool


# FMR state slots
F_CRUISE_SET_KMH, F_CRUISE_I_NM = range(2)
FMR_FLOATS = 2
F_CRUISE_MODE, F_COUNTER, F_GEAR = range(3)  # F_GEAR: the current gear of the latest ETC2
FMR_INTS = 3
# FMR calibration scalars, in `Fmr.scalars`
(FS_SPEED_LIMIT_KMH, FS_LIMITER_BAND_KMH, FS_CRUISE_MIN_KMH, FS_CRUISE_STEP_KMH, FS_CRUISE_KP, FS_CRUISE_KI,
 FS_BRAKE_OFFSET_KMH, FS_BRAKE_PER_KMH, FS_BRAKE_PEDAL_THRESHOLD, FS_ENGINE_BRAKE_MIN_RPM,
 FS_ENGINE_BRAKE_STAGES, FS_PEDAL_RELEASED, FS_PTO_MIN_RPM, FS_PTO_MAX_RPM, FS_PTO_MAX_VEHICLE_KMH,
 FS_LIMP_HOME_NM, FS_TASK_S, FS_REFERENCE_TORQUE_NM) = range(18)
# FMR outputs, in `Fmr.out` (O_VALID is 0 until the first task)
(O_TORQUE_DEMAND_NM, O_SPEED_REFERENCE_RPM, O_ENGINE_BRAKE, O_RETARDER, O_TORQUE_REDUCTION, O_SPEED_LIMIT_KMH,
 O_CRUISE_SET_KMH, O_CRUISE_STATE, O_SPEED_LIMITED, O_LIMP_HOME, O_VEHICLE_SPEED_KMH, O_VALID) = range(12)
FMR_OUTPUTS = 12


def fmr_scalars(p: FmrParams) -> np.ndarray:
    """The FMR calibration scalars in FS_* order, for `fmr_task_kernel`."""
    return np.array([
        p.speed_limit_kmh, p.limiter_band_kmh, p.cruise_min_kmh, p.cruise_step_kmh, p.cruise_kp_nm_per_kmh,
        p.cruise_ki_nm_per_kmh_s, p.cruise_brake_offset_kmh, p.cruise_brake_per_kmh, p.brake_pedal_threshold,
        p.engine_brake_min_rpm, p.engine_brake_stages, p.pedal_released, p.pto_min_rpm, p.pto_max_rpm,
        p.pto_max_vehicle_kmh, p.limp_home_torque_nm, p.task_s, p.max_torque_nm,
    ])


@njit(cache=True, nogil=True)
def fmr_cruise(v: float, brake: float, buttons: int, engine_torque_nm: float, limp_home: bool, drag_nm: float,
               full_nm: float, scalars: np.ndarray, state_f: np.ndarray, state_i: np.ndarray
               ) -> tuple[bool, float, float]:
    """Cruise control: mode logic on the buttons and brake, then PI on speed and the brake request;
    returns (active, torque, brake demand 0..2: above 1 the retarder joins the engine brake)."""
    s, i = state_f, state_i
    mode = i[F_CRUISE_MODE]
    if limp_home or buttons & BUTTON_OFF:
        mode, s[F_CRUISE_SET_KMH] = CRUISE_OFF, 0.0
    elif brake > scalars[FS_BRAKE_PEDAL_THRESHOLD]:
        mode = CRUISE_SUSPENDED if mode == CRUISE_ACTIVE else mode
    elif buttons & BUTTON_SET and v >= scalars[FS_CRUISE_MIN_KMH]:
        mode, s[F_CRUISE_SET_KMH] = CRUISE_ACTIVE, min(v, scalars[FS_SPEED_LIMIT_KMH])
        s[F_CRUISE_I_NM] = engine_torque_nm
    elif buttons & BUTTON_RESUME and mode == CRUISE_SUSPENDED and s[F_CRUISE_SET_KMH] > 0.0:
        mode = CRUISE_ACTIVE
        s[F_CRUISE_I_NM] = engine_torque_nm
    elif mode == CRUISE_ACTIVE and buttons & (BUTTON_PLUS | BUTTON_MINUS):
        step = scalars[FS_CRUISE_STEP_KMH] if buttons & BUTTON_PLUS else -scalars[FS_CRUISE_STEP_KMH]
        s[F_CRUISE_SET_KMH] = min(max(s[F_CRUISE_SET_KMH] + step, scalars[FS_CRUISE_MIN_KMH]),
                                  scalars[FS_SPEED_LIMIT_KMH])
    i[F_CRUISE_MODE] = mode
    if mode != CRUISE_ACTIVE:
        return False, 0.0, 0.0
    error = s[F_CRUISE_SET_KMH] - v
    proportional = scalars[FS_CRUISE_KP] * error
    candidate = s[F_CRUISE_I_NM] + scalars[FS_CRUISE_KI] * error * scalars[FS_TASK_S]
    unsaturated = proportional + candidate
    if not ((unsaturated > full_nm and error > 0) or (unsaturated < drag_nm and error < 0)):
        s[F_CRUISE_I_NM] = min(max(candidate, drag_nm), full_nm)
    torque = min(max(proportional + s[F_CRUISE_I_NM], drag_nm), full_nm)
    overspeed = v - s[F_CRUISE_SET_KMH] - scalars[FS_BRAKE_OFFSET_KMH]
    brake_demand = min(max(scalars[FS_BRAKE_PER_KMH] * overspeed, 0.0), 2.0)
    return True, torque, brake_demand


@njit(cache=True, nogil=True)
def fmr_task_kernel(
    pedal: float, brake: float, vehicle_speed_kmh: float, engine_speed_rpm: float, engine_torque_nm: float,
    cruise_buttons: int, engine_brake_stage: int, anti_slip_reduction: float, pto_active: bool,
    pto_speed_rpm: float, limp_home: bool, gear: int, override_mode: int, override_torque_pct: float,
    pedal_axis: np.ndarray, speed_axis_rpm: np.ndarray, pedal_map_nm: np.ndarray, scalars: np.ndarray,
    state_f: np.ndarray, state_i: np.ndarray, out: np.ndarray,
) -> None:
    """One 10 ms FMR task (inputs already range-checked): pedal, cruise control, limiter, TSC1's override,
    engine brake, anti-slip and PTO; the decisions go to out[O_*].

    TSC1's torque is indicated torque in whole percent of the reference torque (J1939-71, 1 %/bit), so the
    net torque it asks for is that percentage of the reference less the friction torque (plus the drag at
    pedal 0); the builtin FMR gets the very percentage the frame carries, so it and an FMR reading TSC1
    compute the same torque bit for bit."""
    # signal conditioning: sensor noise can read a little past the pedal's stops or below standstill
    if not (0.0 <= pedal <= 1.0 and 0.0 <= brake <= 1.0 and vehicle_speed_kmh >= 0.0):
        pedal = min(max(pedal, 0.0), 1.0)
        brake = min(max(brake, 0.0), 1.0)
        vehicle_speed_kmh = max(vehicle_speed_kmh, 0.0)
    v = vehicle_speed_kmh
    drag_nm = interp2(0.0, engine_speed_rpm, pedal_axis, speed_axis_rpm, pedal_map_nm)
    full_nm = interp2(1.0, engine_speed_rpm, pedal_axis, speed_axis_rpm, pedal_map_nm)
    driver_nm = interp2(pedal, engine_speed_rpm, pedal_axis, speed_axis_rpm, pedal_map_nm)
    cruising, cruise_nm, brake_demand = fmr_cruise(v, brake, cruise_buttons, engine_torque_nm, limp_home,
                                                   drag_nm, full_nm, scalars, state_f, state_i)
    torque = max(driver_nm, cruise_nm) if cruising else driver_nm
    limit_kmh = scalars[FS_SPEED_LIMIT_KMH]
    band = min(max((limit_kmh - v) / scalars[FS_LIMITER_BAND_KMH], 0.0), 1.0)
    ceiling = drag_nm + (full_nm - drag_nm) * band
    speed_limited = torque > ceiling
    torque = min(torque, ceiling)
    reduction = min(max(anti_slip_reduction, 0.0), 1.0)
    if torque > 0.0:
        torque *= 1.0 - reduction
    if override_mode in (TSC1_TORQUE_CONTROL, TSC1_SPEED_TORQUE_LIMIT):
        requested = override_torque_pct * 0.01 * scalars[FS_REFERENCE_TORQUE_NM] + drag_nm
        torque = requested if override_mode == TSC1_TORQUE_CONTROL else min(torque, requested)
    if limp_home:  # after the override: no other node's TSC1 lifts the limp-home torque
        torque = min(torque, scalars[FS_LIMP_HOME_NM])
    lever = engine_brake_stage / scalars[FS_ENGINE_BRAKE_STAGES]
    engine_brake = max(lever, min(brake_demand, 1.0))
    if pedal > scalars[FS_PEDAL_RELEASED] or engine_speed_rpm < scalars[FS_ENGINE_BRAKE_MIN_RPM]:
        engine_brake = 0.0
    retarder = min(max(brake_demand - 1.0, 0.0), 1.0)
    if engine_brake > 0.0:
        torque = drag_nm
    reference = 0.0
    if pto_active and gear == 0 and v <= scalars[FS_PTO_MAX_VEHICLE_KMH]:
        reference = min(max(pto_speed_rpm, scalars[FS_PTO_MIN_RPM]), scalars[FS_PTO_MAX_RPM])
    out[O_TORQUE_DEMAND_NM] = torque
    out[O_SPEED_REFERENCE_RPM] = reference
    out[O_ENGINE_BRAKE] = engine_brake
    out[O_RETARDER] = retarder
    out[O_TORQUE_REDUCTION] = reduction
    out[O_SPEED_LIMIT_KMH] = limit_kmh
    out[O_CRUISE_SET_KMH] = state_f[F_CRUISE_SET_KMH]
    out[O_CRUISE_STATE] = state_i[F_CRUISE_MODE]
    out[O_SPEED_LIMITED] = 1.0 if speed_limited else 0.0
    out[O_LIMP_HOME] = 1.0 if limp_home else 0.0
    out[O_VEHICLE_SPEED_KMH] = v
    out[O_VALID] = 1.0


@njit(cache=True, nogil=True)
def fmr_frame_values(which: int, out: np.ndarray, state_i: np.ndarray, diagnostics: np.ndarray,
                     values: np.ndarray) -> None:
    """The physical values of FMR frame `which` (0 EngineRequest, 1 VehicleState, 2 Diagnostics) in
    FMR_FRAMES order; diagnostics = (active DTC count, latest DTC number, limp-home)."""
    if which == 0:
        values[0] = min(max(out[O_TORQUE_DEMAND_NM], -2000.0), 14000.0)
        values[1] = out[O_SPEED_REFERENCE_RPM]
        values[2] = out[O_ENGINE_BRAKE]
        values[3] = out[O_RETARDER]
        values[4] = out[O_TORQUE_REDUCTION]
        values[5] = state_i[F_COUNTER] % 16
    elif which == 1:
        values[0] = min(max(out[O_VEHICLE_SPEED_KMH], 0.0), 255.0)
        values[1] = out[O_SPEED_LIMIT_KMH]
        values[2] = out[O_CRUISE_SET_KMH]
        values[3] = out[O_CRUISE_STATE]
        values[4] = 1.0 if out[O_SPEED_REFERENCE_RPM] > 0 else 0.0
        values[5] = out[O_LIMP_HOME]
    else:
        values[0] = min(diagnostics[0], 255.0)
        values[1] = diagnostics[1]
        values[2] = diagnostics[2]


class Fmr:
    """Vehicle unit: `task` every 10 ms, `transmit` its due frames, `receive` the PLD's."""

    def __init__(self, params: FmrParams, codec: TruckCan, step_s: float) -> None:
        self.params = params
        self.codec = codec
        self.step_s = step_s
        self.task_steps = task_steps(params.task_s, step_s, "FmrParams.task_s")
        self.timing = {name: t for name, t in codec.timing(step_s).items() if t.sender == "FMR"}
        self.sends = frame_sends(codec, step_s, FMR_FRAMES)
        self._names = tuple(FMR_FRAMES)
        self.counter_period_steps = self.timing["FMR_EngineRequest"].period_steps
        self.mailbox = CanMailbox(codec, listen_to=("PLD",))
        self.scalars = fmr_scalars(params)
        self.state_f = np.zeros(FMR_FLOATS)
        self.state_i = np.zeros(FMR_INTS, dtype=np.int64)
        self.state_i[F_GEAR] = GEAR_UNKNOWN
        self.etc2_period_steps = task_steps(ETC2_CYCLE_S, step_s, "ETC2's cycle")
        self.out = np.zeros(FMR_OUTPUTS)
        self.diagnostics = np.zeros(3)  # what FMR_Diagnostics reports: count, latest DTC number, limp-home
        self._values = np.zeros(codec.layout_i.shape[1])

    @property
    def outputs(self) -> FmrOutputs | None:
        """What the last task decided (None before the first task)."""
        o = self.out
        if o[O_VALID] == 0.0:
            return None
        return FmrOutputs(
            torque_demand_nm=float(o[O_TORQUE_DEMAND_NM]),
            engine_speed_reference_rpm=float(o[O_SPEED_REFERENCE_RPM]),
            engine_brake_request=float(o[O_ENGINE_BRAKE]),
            retarder_request=float(o[O_RETARDER]),
            torque_reduction_request=float(o[O_TORQUE_REDUCTION]),
            speed_limit_kmh=float(o[O_SPEED_LIMIT_KMH]),
            cruise_set_kmh=float(o[O_CRUISE_SET_KMH]),
            cruise_state=int(o[O_CRUISE_STATE]),
            speed_limited=bool(o[O_SPEED_LIMITED]),
            limp_home=bool(o[O_LIMP_HOME]),
        )

    @property
    def vehicle_speed_kmh(self) -> float:
        return float(self.out[O_VEHICLE_SPEED_KMH])

    def pedal_torque_nm(self, pedal: float, engine_speed_rpm: float) -> float:
        """The accelerator pedal map."""
        p = self.params
        return interp2(
            min(max(pedal, 0.0), 1.0), engine_speed_rpm, p.pedal_axis, p.speed_axis_rpm, p.pedal_map_nm
        )

    def task(self, inputs: FmrInputs) -> FmrOutputs:
        """One 10 ms task: pedal, cruise control, limiter, engine brake, anti-slip and PTO."""
        p = self.params
        check_fmr_inputs(inputs, p)
        fmr_task_kernel(
            float(inputs.pedal), float(inputs.brake), float(inputs.vehicle_speed_kmh),
            float(inputs.engine_speed_rpm), float(inputs.engine_torque_nm), int(inputs.cruise_buttons),
            int(inputs.engine_brake_stage), float(inputs.anti_slip_reduction), bool(inputs.pto_active),
            float(inputs.pto_speed_rpm), bool(inputs.limp_home), int(inputs.gear), int(inputs.override_mode),
            float(inputs.override_torque_pct), p.pedal_axis, p.speed_axis_rpm, p.pedal_map_nm, self.scalars,
            self.state_f, self.state_i, self.out,
        )
        return self.outputs

    def receive_gear(self, step: int, gear: int) -> int:
        """The transmission's current gear as ETC2 brings it (at ETC2's instants, held in between): the
        gear this task reads."""
        if step % self.etc2_period_steps == 0:
            self.state_i[F_GEAR] = gear
        return int(self.state_i[F_GEAR])

    def set_diagnostics(self, active_dtc_count: int, latest_dtc_number: int, limp_home: bool) -> None:
        self.diagnostics[:] = (active_dtc_count, latest_dtc_number, 1.0 if limp_home else 0.0)

    def transmit(self, step: int, bus: CanBus) -> None:
        """Send the FMR's messages due at `step` (after at least one task; each frame built only when due)."""
        if self.out[O_VALID] == 0.0:
            return
        for which, (message, period_steps, _) in enumerate(self.sends.tolist()):
            if step % period_steps == 0:
                fmr_frame_values(which, self.out, self.state_i, self.diagnostics, self._values)
                name = self._names[which]
                values = dict(zip(FMR_FRAMES[name], self._values.tolist(), strict=False))
                bus.send(step, int(self.codec.frame_ids[message]), self.codec.encode(name, values))
        if step % self.counter_period_steps == 0:
            self.state_i[F_COUNTER] += 1

    def _state_arrays(self) -> tuple[np.ndarray, ...]:
        return self.state_f, self.state_i, self.out, self.diagnostics

    def snapshot(self) -> tuple:
        """A copy of everything the FMR changes; `restore` puts it back."""
        return tuple(a.copy() for a in self._state_arrays()), self.mailbox.snapshot()

    def restore(self, snapshot: tuple) -> None:
        arrays, mailbox = snapshot
        for target, source in zip(self._state_arrays(), arrays, strict=True):
            target[...] = source
        self.mailbox.restore(mailbox)


FMR_INPUT_RANGES = {
    "pedal": (-0.1, 1.1),
    "brake": (-0.1, 1.1),
    "vehicle_speed_kmh": (-5.0, 250.0),
    "engine_speed_rpm": (0.0, 4000.0),
    "anti_slip_reduction": (0.0, 1.0),
    "pto_speed_rpm": (0.0, 4000.0),
}


def check_fmr_inputs(inputs: FmrInputs, params: FmrParams) -> None:
    """Refuse what no sensor could read; pedal, brake and speed may pass their ends by sensor noise."""
    for name, (lo, hi) in FMR_INPUT_RANGES.items():
        value = getattr(inputs, name)
        if not (math.isfinite(value) and lo <= value <= hi):
            raise UserInputError(f"FMR input {name} must be within [{lo:g}, {hi:g}], got {value}")
    if not 0 <= inputs.engine_brake_stage <= params.engine_brake_stages:
        raise UserInputError(
            f"FMR input engine_brake_stage must be within [0, {params.engine_brake_stages}], "
            f"got {inputs.engine_brake_stage}"
        )
    modes = (TSC1_NO_OVERRIDE, TSC1_SPEED_CONTROL, TSC1_TORQUE_CONTROL, TSC1_SPEED_TORQUE_LIMIT)
    if inputs.override_mode not in modes or not -125.0 <= inputs.override_torque_pct <= 125.0:
        raise UserInputError(f"FMR input TSC1: override mode 0..3 and torque -125..125 %, got mode "
                             f"{inputs.override_mode}, {inputs.override_torque_pct} %")
    if not 0 <= inputs.cruise_buttons < 32:
        raise UserInputError(
            f"FMR input cruise_buttons must be a bit mask within [0, 31], got {inputs.cruise_buttons}"
        )
