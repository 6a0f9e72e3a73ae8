"""The driver model (seeds/001 §3.5): follows a speed cycle by operating pedal, brake, clutch and gears.

`Driver.update(obs)` is called by the closed loop at a fixed period (`DriverParams.period_s`) with what a
driver sees (`controls.Observation`) and returns the `controls.DriverControls` to apply. It works in phases:

- standing: at rest in neutral with the brake held; waits out a cycle stop, then starts off;
- engaging: clutch pressed, the start gear requested, waiting for the gearbox to engage it;
- releasing: the clutch released progressively until it locks; at a start-off the pedal holds a fixed
  engine speed, after a shift the speed controller drives; the release pauses and the clutch goes back
  down when the engine speed falls toward idle, so the engine never stalls;
- driving: a PI on the speed error plus feed-forward of the grade, the driving resistances and the
  acceleration (limited by the truck's acceleration limits, VECTO Truck.vacc) sets the wheel force;
  the engine torque that gives it becomes the pedal through the engine's curves (the FMR's pedal map),
  a force below what the engine's drag gives becomes service brake; up/downshifts by the truck's shift
  polygon (speed lines over the engine torque the pedal asks for) or by engine-speed thresholds;
- shifting: pedal released and clutch pressed while the gearbox changes gear (it interrupts the torque
  for its shift time), then releasing;
- stopping: clutch pressed near a stop (or the end of the cycle), braking with the planned deceleration
  until the truck is at rest.

With `cruise_kmh` set the driver presses the FMR's SET button near that speed and, while the cruise
control holds the speed, keeps its feet off the pedals (it still shifts and brakes for stops ahead).

The target speed is the lower of the cycle's speed and the look-ahead speed from which braking with the
planned deceleration meets every lower speed and stop ahead (`SpeedCycle.lookahead_target_kmh`).

All that changes is one frozen `DriverState`, so a snapshot is the state itself and a run is
deterministic. A manual driver (`Driver.manual(truck)`) passes the controls given with `set_controls`
through unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from server.errors import UserInputError
from server.sim.controls import DriverControls, Observation
from server.sim.cycles import SpeedCycle
from server.sim.ecu import BUTTON_SET, fmr_params_for_engine
from server.sim.scalar_tables import interp_held
from server.sim.trucks import Truck
from server.sim.vehicle import rolling_resistance_coefficient

STANDING, ENGAGING, RELEASING, DRIVING, SHIFTING, STOPPING, FINISHED, MANUAL = range(8)
PHASE_NAMES = ("standing", "engaging", "releasing", "driving", "shifting", "stopping", "finished", "manual")
AT_REST_KMH = 0.3  # below this the truck counts as standing still


@dataclass(frozen=True)
class DriverParams:
    """Driver settings; every value is checked against its range, and against the truck by `Driver`."""

    period_s: float = 0.05  # the closed loop calls `update` this often, s
    speed_time_constant_s: float = 1.5  # P part: accelerate by speed error / this, 1/s
    speed_ki_per_s2: float = 0.05  # I part: m/s^2 of force per (m/s error * s)
    integral_limit_m_s2: float = 0.5  # anti-windup bound of the I part, m/s^2
    follow_acceleration_limits: bool = True  # limit the accel/decel asked for to the truck's vacc table
    brake_decel_m_s2: float = 0.5  # planned deceleration for stops and lower speeds ahead (<= vacc), m/s^2
    drivetrain_efficiency: float = 0.95  # the driver's estimate of gearbox and axle efficiency
    start_gear: int = 1
    start_engine_speed_rpm: float = 900.0  # engine speed the pedal holds while the clutch slips at start-off
    start_pedal_per_rpm: float = 0.002  # start-off pedal: P gain on the engine speed error, 1/rpm
    start_pedal_ki_per_rpm_s: float = 0.004  # start-off pedal: I gain, 1/(rpm s)
    start_max_pedal: float = 0.6
    clutch_release_s: float = 2.0  # clutch from pressed to released at start-off, s
    shift_clutch_release_s: float = 0.4  # the same after a shift, s
    anti_stall_margin_rpm: float = 80.0  # clutch goes down when the engine falls below idle + this, rpm
    anti_stall_press_s: float = 0.3  # ... at this pace (pressed from released), s
    brake_release_clutch: float = 0.8  # at start-off the brake is off once the clutch pedal is up to here
    upshift_speed_rpm: float = 1600.0  # thresholds used when the truck has no shift polygon, rpm
    downshift_speed_rpm: float = 900.0
    shift_margin_rpm: float = 100.0  # after an upshift the engine must stay this far above the down line
    max_gear_step: int = 2  # gears skipped at most per shift
    shift_hold_s: float = 1.5  # no new shift for this long after a shift or start-off, s
    stopping_speed_kmh: float = 6.0  # below this, with a stop ahead, clutch down and brake to rest
    stop_capture_m: float = 15.0  # at rest this close before a stop counts as at the stop, m
    hold_brake: float = 0.4  # brake held while standing
    start_threshold_kmh: float = 1.0  # start off when the target exceeds this, km/h
    cruise_kmh: float = 0.0  # > 0: press SET within 1 km/h of this speed, then leave the pedal to the FMR

    def __post_init__(self) -> None:
        ranges = {
            "period_s": (0.005, 1.0), "speed_time_constant_s": (0.1, 20.0), "speed_ki_per_s2": (0.0, 5.0),
            "integral_limit_m_s2": (0.0, 5.0), "brake_decel_m_s2": (0.05, 5.0),
            "drivetrain_efficiency": (0.5, 1.0), "start_engine_speed_rpm": (300.0, 3000.0),
            "start_pedal_per_rpm": (0.0, 0.1), "start_pedal_ki_per_rpm_s": (0.0, 0.1),
            "start_max_pedal": (0.05, 1.0), "clutch_release_s": (0.05, 20.0),
            "shift_clutch_release_s": (0.01, 10.0), "anti_stall_margin_rpm": (0.0, 1000.0),
            "anti_stall_press_s": (0.01, 10.0), "brake_release_clutch": (0.0, 0.99),
            "upshift_speed_rpm": (300.0, 5000.0), "downshift_speed_rpm": (200.0, 5000.0),
            "shift_margin_rpm": (0.0, 1000.0), "shift_hold_s": (0.0, 60.0), "stopping_speed_kmh": (0.5, 30.0),
            "stop_capture_m": (0.0, 200.0), "hold_brake": (0.0, 1.0), "start_threshold_kmh": (0.1, 20.0),
            "cruise_kmh": (0.0, 130.0),
        }
        for name, (lo, hi) in ranges.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not (
                    math.isfinite(value) and lo <= value <= hi):
                raise UserInputError(f"driver.{name} must be within [{lo:g}, {hi:g}], got {value!r}")
        for name, lo, hi in (("start_gear", 1, 24), ("max_gear_step", 1, 6)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                raise UserInputError(f"driver.{name} must be an integer within [{lo}, {hi}], got {value!r}")
        if not isinstance(self.follow_acceleration_limits, bool):
            raise UserInputError(
                f"driver.follow_acceleration_limits must be true or false, "
                f"got {self.follow_acceleration_limits!r}"
            )
        if self.downshift_speed_rpm >= self.upshift_speed_rpm:
            raise UserInputError(
                f"driver.downshift_speed_rpm must be below driver.upshift_speed_rpm "
                f"({self.upshift_speed_rpm:g}), got {self.downshift_speed_rpm:g}"
            )

    @classmethod
    def from_mapping(cls, values: dict, where: str = "driver") -> DriverParams:
        """Settings from a profile's mapping; an unknown key is an error naming `where` and the keys."""
        if not isinstance(values, dict):
            raise UserInputError(f"{where}: expected a mapping of driver settings")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise UserInputError(f"{where}: unknown key {unknown[0]!r}; keys are {', '.join(sorted(known))}")
        try:
            return cls(**values)
        except UserInputError as exc:
            raise UserInputError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class DriverState:
    """Everything the driver remembers between updates (immutable: a snapshot is this value)."""

    phase: int = STANDING
    gear: int = 0  # gear requested from the gearbox
    pedal: float = 0.0
    brake: float = 0.0
    clutch_pedal: float = 0.0
    speed_integral_m_s2: float = 0.0
    start_integral: float = 0.0  # start-off pedal integrator
    start_off: bool = False  # releasing at a start-off (pedal holds engine speed) rather than after a shift
    last_time_s: float = math.nan
    last_shift_s: float = -math.inf
    served_stop_m: float = -math.inf  # the last stop waited out
    stop_until_s: float = math.nan  # end of the stop being waited out
    cruise_buttons: int = 0  # FMR cruise buttons pressed at this task
    cruise_pressed_s: float = -math.inf  # when SET was last pressed
    manual_controls: DriverControls = DriverControls()


class Driver:
    """A driver for one truck along one cycle (or a manual pass-through when `cycle` is None)."""

    def __init__(self, params: DriverParams, truck: Truck, cycle: SpeedCycle | None) -> None:
        self.params = params
        self.truck = truck
        self.cycle = cycle
        gears = truck.gearbox.gears
        self.gear_count = len(gears)
        if params.start_gear > self.gear_count:
            raise UserInputError(
                f"driver.start_gear must be within [1, {self.gear_count}] for truck {truck.name}, "
                f"got {params.start_gear}"
            )
        engine = truck.engine
        if params.start_engine_speed_rpm <= engine.idle_speed_rpm + params.anti_stall_margin_rpm:
            raise UserInputError(
                f"driver.start_engine_speed_rpm must exceed idle + anti_stall_margin_rpm "
                f"({engine.idle_speed_rpm + params.anti_stall_margin_rpm:g} rpm), "
                f"got {params.start_engine_speed_rpm:g}"
            )
        vehicle = truck.vehicle
        radius = vehicle.dynamic_radius_m
        self.ratios = np.array([1.0] + [g.ratio * truck.axle.ratio for g in gears])  # index 0: neutral
        rotating = engine.inertia_kg_m2 + truck.gearbox.input_inertia_kg_m2
        self.equivalent_mass_kg = (vehicle.total_mass_kg + vehicle.wheel_inertia_kg_m2 / radius**2
                                   + rotating * self.ratios**2 / radius**2)
        self.equivalent_mass_kg[0] = vehicle.total_mass_kg + vehicle.wheel_inertia_kg_m2 / radius**2
        self.rolling_coefficient = rolling_resistance_coefficient(truck)
        self.drag_factor_kg_m = 0.5 * vehicle.air_density_kg_m3 * vehicle.cdxa_m2
        curves = engine.curves
        # the tables as lists of floats for `interp_held` (the driver reads them a dozen times per task)
        self._curve_speed = _floats(curves.speed_rpm)
        self._full_nm = _floats(curves.full_load_torque_nm)
        self._drag_nm = _floats(curves.drag_torque_nm)
        limits = truck.acceleration_limits
        self._limit_speed = _floats(limits.speed_kmh)
        self._max_accel = _floats(limits.max_accel_m_s2)
        self._max_decel = _floats(limits.max_decel_m_s2)
        self.planned_decel_m_s2 = min(params.brake_decel_m_s2, min(abs(a) for a in self._max_decel))
        polygon = truck.gearbox.shift_polygon
        self._polygon = None if polygon is None else tuple(
            _floats(a) for a in (polygon.torque_nm, polygon.downshift_speed_rpm, polygon.upshift_speed_rpm))
        self.engine_brake_stages = fmr_params_for_engine(engine).engine_brake_stages
        self.state = DriverState(phase=MANUAL if cycle is None else STANDING)
        self._reference_memo: tuple = (None, 0.0, (0.0, 0.0))  # (observation, served stop, reference)

    @classmethod
    def manual(cls, truck: Truck, params: DriverParams | None = None) -> Driver:
        """A driver whose controls come from outside (cockpit, API) and pass through unchanged."""
        return cls(params or DriverParams(), truck, None)

    @property
    def is_manual(self) -> bool:
        return self.cycle is None

    @property
    def phase_name(self) -> str:
        return PHASE_NAMES[self.state.phase]

    # --- snapshot ------------------------------------------------------------------------------------
    def snapshot(self) -> DriverState:
        """The driver's whole state (an immutable value)."""
        return self.state

    def restore(self, snapshot: DriverState) -> None:
        if not isinstance(snapshot, DriverState):
            raise UserInputError(f"driver snapshot must be a DriverState, got {type(snapshot).__name__}")
        self.state = snapshot

    # --- manual mode ---------------------------------------------------------------------------------
    def set_controls(self, controls: DriverControls) -> None:
        """Controls for a manual driver, checked against the truck."""
        if not self.is_manual:
            raise UserInputError("set_controls is for a manual driver; this driver follows a cycle")
        controls.validate(self.gear_count, self.engine_brake_stages)
        self.state = _evolve(self.state, manual_controls=controls)

    # --- the truck as the driver knows it ------------------------------------------------------------
    def full_load_nm(self, engine_speed_rpm: float) -> float:
        return interp_held(engine_speed_rpm, self._curve_speed, self._full_nm)

    def drag_nm(self, engine_speed_rpm: float) -> float:
        return interp_held(engine_speed_rpm, self._curve_speed, self._drag_nm)

    def pedal_torque_nm(self, pedal: float, engine_speed_rpm: float) -> float:
        """Engine torque a pedal position asks for (the FMR's map: drag + pedal (full load - drag))."""
        drag = self.drag_nm(engine_speed_rpm)
        return drag + pedal * (self.full_load_nm(engine_speed_rpm) - drag)

    def acceleration_limits(self, speed_kmh: float) -> tuple[float, float]:
        """(strongest deceleration < 0, highest acceleration > 0) at a speed, m/s^2."""
        return (interp_held(speed_kmh, self._limit_speed, self._max_decel),
                interp_held(speed_kmh, self._limit_speed, self._max_accel))

    def resistance_n(self, speed_kmh: float, gradient_pct: float) -> float:
        """Rolling, climbing and air resistance at a speed and gradient, N."""
        vehicle = self.truck.vehicle
        g = gradient_pct / 100.0
        root = math.sqrt(1.0 + g * g)
        weight = vehicle.total_mass_kg * vehicle.gravity_m_s2
        v = speed_kmh / 3.6
        rolling = self.rolling_coefficient * weight / root if v > 0.0 else 0.0
        return weight * g / root + rolling + self.drag_factor_kg_m * v * v

    def shift_lines_rpm(self, engine_torque_nm: float) -> tuple[float, float]:
        """(downshift, upshift) engine speeds at an engine torque: the polygon, else the thresholds."""
        if self._polygon is None:
            return self.params.downshift_speed_rpm, self.params.upshift_speed_rpm
        torque, down, up = self._polygon
        return interp_held(engine_torque_nm, torque, down), interp_held(engine_torque_nm, torque, up)

    def gear_choice(self, gear: int, engine_speed_rpm: float, engine_torque_nm: float) -> int:
        """The gear to shift to from `gear` (itself when no shift is due): up when the engine speed is
        above the upshift line, to the highest gear within `max_gear_step` whose engine speed stays
        `shift_margin_rpm` above the downshift line; down when below the downshift line, as far as the
        engine speed stays below the upshift line."""
        down, up = self.shift_lines_rpm(engine_torque_nm)
        step = self.params.max_gear_step
        if engine_speed_rpm > up and gear < self.gear_count:
            for candidate in range(min(gear + step, self.gear_count), gear, -1):
                speed = engine_speed_rpm * self.ratios[candidate] / self.ratios[gear]
                torque = min(engine_torque_nm * self.ratios[gear] / self.ratios[candidate],
                             self.full_load_nm(speed))
                if speed >= self.shift_lines_rpm(torque)[0] + self.params.shift_margin_rpm:
                    return candidate
            return gear
        if engine_speed_rpm < down and gear > 1:
            choice = gear - 1
            for candidate in range(gear - 1, max(gear - step, 1) - 1, -1):
                speed = engine_speed_rpm * self.ratios[candidate] / self.ratios[gear]
                if speed >= up - self.params.shift_margin_rpm:
                    break
                choice = candidate
                if speed >= down:
                    break
            return choice
        return gear

    def gearbox_speed_rpm(self, speed_kmh: float, gear: int) -> float:
        """Gearbox input speed at a vehicle speed in a gear (0 in neutral), rpm."""
        if gear <= 0:
            return 0.0
        return speed_kmh / 3.6 / self.truck.vehicle.dynamic_radius_m * 30.0 / math.pi * self.ratios[gear]

    def stall_risk(self, obs: Observation, gear: int) -> bool:
        """The engine near idle while the gearbox turns near idle or slower: a closing clutch would drag
        the engine down (an idling engine behind a faster gearbox is pulled up, not down)."""
        floor = self.truck.engine.idle_speed_rpm + self.params.anti_stall_margin_rpm
        return obs.engine_speed_rpm < floor and self.gearbox_speed_rpm(obs.vehicle_speed_kmh, gear) < floor

    def gear_for_speed(self, speed_kmh: float) -> int:
        """The highest gear whose engine speed at this vehicle speed lies above the downshift line at
        drag torque plus the margin (where to engage after coasting with the clutch down); at least 1."""
        wheel_rpm = speed_kmh / 3.6 / self.truck.vehicle.dynamic_radius_m * 30.0 / math.pi
        floor = (max(self.shift_lines_rpm(0.0)[0], self.truck.engine.idle_speed_rpm)
                 + self.params.shift_margin_rpm)
        for gear in range(self.gear_count, 0, -1):
            if wheel_rpm * self.ratios[gear] >= floor:
                return gear
        return 1

    # --- the driver's task ---------------------------------------------------------------------------
    def update(self, obs: Observation) -> DriverControls:
        """One driver task: read the observation, return the controls to apply until the next one."""
        s = self.state
        if self.is_manual:
            self.state = _evolve(s, last_time_s=obs.time_s)
            return s.manual_controls
        for name in ("time_s", "distance_m", "vehicle_speed_kmh", "engine_speed_rpm", "road_gradient_pct"):
            if not math.isfinite(getattr(obs, name)):
                raise UserInputError(f"observation.{name} must be finite, got {getattr(obs, name)!r}")
        if math.isnan(s.last_time_s):
            dt = self.params.period_s
            s = self._first_state(s, obs)
        else:
            dt = min(max(obs.time_s - s.last_time_s, 0.0), 1.0)
        s = _evolve(s, last_time_s=obs.time_s, cruise_buttons=0)
        handler = (self._standing, self._engaging, self._releasing, self._driving, self._shifting,
                   self._stopping, self._finished)[s.phase]
        s = handler(s, obs, dt)
        self.state = s
        return DriverControls(pedal=_fraction(s.pedal), brake=_fraction(s.brake),
                              clutch_pedal=_fraction(s.clutch_pedal), gear=s.gear,
                              cruise_buttons=s.cruise_buttons)

    def _first_state(self, s: DriverState, obs: Observation) -> DriverState:
        """A truck that is already rolling in gear when the driver takes over is driven on, not stopped."""
        if obs.vehicle_speed_kmh > AT_REST_KMH and obs.gear > 0:
            return _evolve(s, phase=DRIVING, gear=obs.gear, last_shift_s=obs.time_s)
        return s

    def _reference_kmh(self, s: DriverState, obs: Observation) -> tuple[float, float]:
        """(target speed km/h, its feed-forward acceleration m/s^2) at the truck's place in the cycle;
        a task asks for it up to twice with the same observation and stop, the second time from a memo."""
        memo = self._reference_memo
        if memo[0] is obs and memo[1] == s.served_stop_m:
            return memo[2]
        reference = self._reference_at(s, obs)
        self._reference_memo = (obs, s.served_stop_m, reference)
        return reference

    def _reference_at(self, s: DriverState, obs: Observation) -> tuple[float, float]:
        cycle = self.cycle
        position = cycle.position_of(obs.time_s, obs.distance_m)
        if cycle.finished(position):
            return 0.0, -self.planned_decel_m_s2
        target = cycle.target_speed_at(position)
        ahead = cycle.lookahead_target_kmh(position, self.planned_decel_m_s2, s.served_stop_m)
        if ahead < target - 1e-6:
            return ahead, -self.planned_decel_m_s2
        if cycle.is_distance_based:
            return target, 0.0
        slope = (cycle.target_speed_at(position + 1.0) - target) / 3.6
        return target, slope

    def _stop_here(self, s: DriverState, obs: Observation):
        """The stop the truck stands at (not yet served), or None."""
        if not self.cycle.is_distance_based:
            return None
        stop = self.cycle.next_stop(s.served_stop_m)
        if stop is not None and obs.distance_m >= stop.distance_m - self.params.stop_capture_m:
            return stop
        return None

    def _standing(self, s: DriverState, obs: Observation, dt: float) -> DriverState:
        s = _evolve(s, gear=0, pedal=0.0, clutch_pedal=0.0, brake=self.params.hold_brake,
                    speed_integral_m_s2=0.0, start_integral=0.0)
        stop = self._stop_here(s, obs)
        if stop is not None:
            if math.isnan(s.stop_until_s):
                s = _evolve(s, stop_until_s=obs.time_s + stop.stop_time_s)
            if obs.time_s + 1e-9 < s.stop_until_s:
                return s
            s = _evolve(s, served_stop_m=stop.distance_m, stop_until_s=math.nan)
        position = self.cycle.position_of(obs.time_s, obs.distance_m)
        if self.cycle.finished(position):
            return _evolve(s, phase=FINISHED)
        target, _ = self._reference_kmh(s, obs)
        if target > self.params.start_threshold_kmh:
            return _evolve(s, phase=ENGAGING, gear=self.params.start_gear, clutch_pedal=1.0)
        return s

    def _engaging(self, s: DriverState, obs: Observation, dt: float) -> DriverState:
        s = _evolve(s, clutch_pedal=1.0, pedal=0.0, brake=self.params.hold_brake)
        if obs.gear == s.gear and not obs.shifting:
            s = _evolve(s, phase=RELEASING, start_off=True, start_integral=0.0, last_shift_s=obs.time_s)
            return self._releasing(s, obs, dt)
        return s

    def _release_rate(self, s: DriverState, obs: Observation, dt: float) -> float:
        """New clutch pedal: released at the phase's rate, pressed back when the engine nears idle."""
        p = self.params
        duration = p.clutch_release_s if s.start_off else p.shift_clutch_release_s
        if self.stall_risk(obs, s.gear):
            return min(s.clutch_pedal + dt / p.anti_stall_press_s, 1.0)
        return max(s.clutch_pedal - dt / duration, 0.0)

    def _releasing(self, s: DriverState, obs: Observation, dt: float) -> DriverState:
        p = self.params
        if not s.start_off:
            reference_kmh, accel_ff = self._reference_kmh(s, obs)
            if self._braking_to_rest(reference_kmh, accel_ff, obs):
                return _evolve(s, phase=STOPPING, clutch_pedal=1.0, pedal=0.0)
        clutch = self._release_rate(s, obs, dt)
        if s.start_off:
            error = p.start_engine_speed_rpm - obs.engine_speed_rpm
            integral = s.start_integral + p.start_pedal_ki_per_rpm_s * error * dt
            integral = min(max(integral, 0.0), p.start_max_pedal)
            pedal = min(max(p.start_pedal_per_rpm * error + integral, 0.0), p.start_max_pedal)
            brake_share = (clutch - p.brake_release_clutch) / (1.0 - p.brake_release_clutch)
            brake_share = min(max(brake_share, 0.0), 1.0)
            s = _evolve(s, clutch_pedal=clutch, pedal=pedal, start_integral=integral,
                        brake=p.hold_brake * brake_share)
        else:
            s = self._speed_control(_evolve(s, clutch_pedal=clutch), obs, dt)
        if (obs.clutch_locked and obs.gear == s.gear) or clutch <= 0.0:
            return _evolve(s, phase=DRIVING, clutch_pedal=0.0, last_shift_s=obs.time_s)
        return s

    def _speed_control(self, s: DriverState, obs: Observation, dt: float) -> DriverState:
        """Pedal and brake from the PI on speed plus feed-forward, for the gear engaged."""
        p = self.params
        reference_kmh, accel_ff = self._reference_kmh(s, obs)
        v = obs.vehicle_speed_kmh
        error_m_s = (reference_kmh - v) / 3.6
        integral = s.speed_integral_m_s2
        wanted = accel_ff + error_m_s / p.speed_time_constant_s + integral
        accel = wanted
        if p.follow_acceleration_limits:
            decel_limit, accel_limit = self.acceleration_limits(v)
            accel = min(max(wanted, decel_limit), accel_limit)
        # anti-windup: integrate only while neither the limits nor the pedal/brake stops hold the output
        held = accel != wanted or (error_m_s > 0.0 and s.pedal >= 1.0) or (error_m_s < 0.0 and s.brake >= 1.0)
        if not held:
            limit = p.integral_limit_m_s2
            integral = min(max(integral + p.speed_ki_per_s2 * error_m_s * dt, -limit), limit)
        gear = obs.gear if obs.gear > 0 else 0
        force_n = self.equivalent_mass_kg[gear] * accel + self.resistance_n(v, obs.road_gradient_pct)
        radius = self.truck.vehicle.dynamic_radius_m
        engaged = gear > 0 and s.clutch_pedal < 1.0
        if engaged:
            ratio = self.ratios[gear]
            eta = p.drivetrain_efficiency
            torque = force_n * radius / ratio / (eta if force_n > 0.0 else 1.0 / eta)
            drag = self.drag_nm(obs.engine_speed_rpm)
            full = self.full_load_nm(obs.engine_speed_rpm)
            pedal = min(max((torque - drag) / (full - drag), 0.0), 1.0) if full > drag else 0.0
            coast_force_n = drag * ratio * eta / radius
        else:
            pedal, coast_force_n = 0.0, 0.0
        brake = max(coast_force_n - force_n, 0.0) / self.truck.vehicle.service_brake_max_force_n
        return _evolve(s, pedal=pedal, brake=min(brake, 1.0), speed_integral_m_s2=integral)

    def _braking_to_rest(self, reference_kmh: float, accel_ff: float, obs: Observation) -> bool:
        """Slow, and the target is slow too and falling (a stop or the end ahead) or below the speed."""
        limit = self.params.stopping_speed_kmh
        v = obs.vehicle_speed_kmh
        return reference_kmh < limit and v < limit and (reference_kmh <= v or accel_ff < 0.0)

    def _driving(self, s: DriverState, obs: Observation, dt: float) -> DriverState:
        p = self.params
        s = self._speed_control(s, obs, dt)
        reference_kmh, accel_ff = self._reference_kmh(s, obs)
        if self._braking_to_rest(reference_kmh, accel_ff, obs):
            return _evolve(s, phase=STOPPING, clutch_pedal=1.0, pedal=0.0)
        torque_nm = self.pedal_torque_nm(s.pedal, obs.engine_speed_rpm)
        if p.cruise_kmh > 0.0:
            s = self._cruise(s, obs, accel_ff)
            if obs.cruise_set_kmh > 0.0:
                torque_nm = self.estimated_engine_torque_nm(obs)
        if self.stall_risk(obs, s.gear):
            # the engine is dragged toward idle: braking onto a stop or a lower speed ahead with the clutch
            # pressed, else a lower gear, else (first gear) the clutch slipping again
            if accel_ff < 0.0:
                return _evolve(s, phase=STOPPING, clutch_pedal=1.0, pedal=0.0)
            if s.gear > 1:
                return self._shift(s, obs, min(s.gear - 1, self.gear_for_speed(obs.vehicle_speed_kmh)))
            return _evolve(s, phase=RELEASING, start_off=True, clutch_pedal=max(s.clutch_pedal, 0.5),
                           start_integral=s.pedal)
        if obs.shifting or not obs.clutch_locked or obs.time_s - s.last_shift_s < p.shift_hold_s:
            return s
        target = self.gear_choice(s.gear, obs.engine_speed_rpm, torque_nm)
        return self._shift(s, obs, target) if target != s.gear else s

    def _cruise(self, s: DriverState, obs: Observation, accel_ff: float) -> DriverState:
        """With cruise control wanted: SET near the cruise speed; while it holds the speed, feet off the
        pedals, except the brake on a braking curve ahead (which switches cruise off, as in a truck)."""
        if accel_ff < 0.0:
            return s
        if obs.cruise_set_kmh > 0.0:
            return _evolve(s, pedal=0.0, brake=0.0, speed_integral_m_s2=0.0)
        near = abs(obs.vehicle_speed_kmh - self.params.cruise_kmh) <= 1.0
        if near and obs.clutch_locked and not obs.shifting and obs.time_s - s.cruise_pressed_s >= 1.0:
            return _evolve(s, cruise_buttons=BUTTON_SET, cruise_pressed_s=obs.time_s)
        return s

    def estimated_engine_torque_nm(self, obs: Observation) -> float:
        """Engine torque from the truck's motion (mass times acceleration plus resistances through the
        gear engaged): what the driver judges when the cruise control, not the pedal, sets the torque."""
        gear = max(obs.gear, 0)
        if gear == 0:
            return 0.0
        force_n = (self.equivalent_mass_kg[gear] * obs.vehicle_acceleration_m_s2
                   + self.resistance_n(obs.vehicle_speed_kmh, obs.road_gradient_pct))
        eta = self.params.drivetrain_efficiency
        return force_n * self.truck.vehicle.dynamic_radius_m / self.ratios[gear] / (
            eta if force_n > 0.0 else 1.0 / eta)

    def _shift(self, s: DriverState, obs: Observation, gear: int) -> DriverState:
        return _evolve(s, phase=SHIFTING, gear=gear, pedal=0.0, clutch_pedal=1.0, last_shift_s=obs.time_s)

    def _shifting(self, s: DriverState, obs: Observation, dt: float) -> DriverState:
        s = _evolve(s, pedal=0.0, clutch_pedal=1.0)
        if obs.gear == s.gear and not obs.shifting:
            return self._releasing(_evolve(s, phase=RELEASING, start_off=False), obs, dt)
        return s

    def _stopping(self, s: DriverState, obs: Observation, dt: float) -> DriverState:
        s = _evolve(self._speed_control(_evolve(s, clutch_pedal=1.0), obs, dt), pedal=0.0, clutch_pedal=1.0)
        if obs.vehicle_speed_kmh < AT_REST_KMH:
            return _evolve(s, phase=STANDING, gear=0, clutch_pedal=0.0, brake=self.params.hold_brake)
        reference_kmh, accel_ff = self._reference_kmh(s, obs)
        v = obs.vehicle_speed_kmh
        speeding_up = reference_kmh > v + self.params.start_threshold_kmh
        braking_curve_over = accel_ff >= 0.0 and min(v, reference_kmh) > self.params.stopping_speed_kmh
        if speeding_up or braking_curve_over:  # back into the gear that suits the speed
            return _evolve(s, phase=SHIFTING, gear=self.gear_for_speed(v), last_shift_s=obs.time_s)
        return s

    def _finished(self, s: DriverState, obs: Observation, dt: float) -> DriverState:
        return _evolve(s, gear=0, pedal=0.0, clutch_pedal=0.0, brake=self.params.hold_brake)


def _floats(values) -> list[float]:
    return np.asarray(values, dtype=np.float64).tolist()


def _evolve(state: DriverState, **changes) -> DriverState:
    """`dataclasses.replace` for the driver's state without its per-call field checks (a DriverState has
    no __post_init__, so copying its fields and setting the changed ones gives the same value), about
    three times faster; the driver replaces its state several times per task."""
    unknown = changes.keys() - state.__dict__.keys()
    if unknown:
        raise TypeError(f"DriverState has no fields {sorted(unknown)}")
    evolved = object.__new__(DriverState)
    evolved.__dict__.update(state.__dict__)
    evolved.__dict__.update(changes)
    return evolved


def _fraction(value: float) -> float:
    return min(max(float(value), 0.0), 1.0)
