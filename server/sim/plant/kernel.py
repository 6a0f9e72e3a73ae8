"""The plant: state layout, the continuous right-hand side, the mode logic and the compiled chunk kernel.

Model apart from state: `compile_truck(truck, road)` turns a frozen `Truck` into `PlantTables` (a named
tuple of numpy arrays, built once); the state is three arrays, `x` (float64, continuous states and
energy accumulators), `modes` (int64: step counter, gear, clutch and motion modes, latch flags) and
`z` (float64: latched per-cylinder indicated torque, shift-end place). `advance_chunk` moves them N
steps with the inputs `u` held (`advance_crank_chunk` too, for the closed loop: per step only the crank
angle and engine speed); its scratch (`work_array`) is allocated once per plant, so the kernel allocates
nothing and runs without numba's reference counting.

One definition of each equation:
- `plant_derivatives(x, modes, u, engine_torque_nm, held, ep, dp, vp, gear_ratio, dx, aux)` is the
  dynamics of every mode, given the crankshaft torque and the slowly varying terms `held_terms(...)`
  (gradient forces, engine-brake, loss and retarder torques). The fixed-step kernel integrates it with
  RK4 over a step, holding the engine torque at its exact step mean and the held terms fixed (at the
  step start without compensation, at the step's middle with it); the variable-step reference
  evaluates `crank_torque_nm` and `held_terms` at every right-hand-side call.
- Second order (compensated): the step mean is the work over the angle the crank will turn in the
  step, theta1 - theta0 = omega0 h + a h^2 / 2, with friction and the oscillating masses at the
  mid-step speed omega0 + a h / 2; a, the step's mean acceleration, is extrapolated from the last two
  steps' (2 a_last - a_earlier, stored in z). Integrating over omega0 h instead loses (or counts twice)
  the work over a h^2 / 2 every step, which correlates with the torque ripple and drifts the crank phase.
  The held terms are taken at the step's middle, 1.5 H(x0) - 0.5 H(x_-1) from this and the last step
  start (stored in z), when the last step had no transition and the same gear and inputs; held at the
  step start, the loss torques lag the shaft-torque ripple by h / 2. Both cost no extra evaluation; both
  errors were first order.
- The transitions are separate functions: `clutch_event_g`, `motion_event_g` (zero-crossing
  functions, falling through zero), `apply_clutch_event`, `apply_motion_event`, `start_gear_change`,
  `end_shift`, `check_mode_holds` (lock and rest holding checked at the step start).

Compensation (`compensate=True`): a step is integrated in a trial; when a crossing or the shift end
falls inside it, its place alpha is found with `events.crossing_alpha` (or exactly from the integer
shift schedule), the step is redone up to the event, the transition applied, and the rest of the step
integrated in the new mode. The 720 deg crank-angle wrap subtracts 720 deg (reset integrator,
compensated); stroke boundaries and the quantity latch at firing TDC are located inside the step by
the work integral (engine.py). Conventional (`compensate=False`): every transition happens at the grid
point after it, the crank angle resets to 0, the cylinder torque is sampled at the grid angle.

Inlining: the helpers of a step are compiled with `forceinline=True` (LLVM's alwaysinline), so LLVM puts
each into its callers, as numba's own `inline="always"` did on numba's IR, but numba types and lowers each
once instead of once per call site and level (which made the two chunk kernels take three minutes to
compile). Every kernel a step calls says whether it is inlined: a kernel that does not say inherits its
caller's setting when numba compiles it for that caller, so the machine code would depend on which kernel
numba met first. `plant_step` itself is inlined on numba's IR into the two chunk kernels, and
`advance_crank_chunk` into `periods.plant_until`: one level each (neither calls an `inline="always"`
kernel), so no compiled unit of their own holds the whole step for LLVM to optimize once more in every
kernel above it. A counter that starts at 0 and goes into a kernel starts as `np.int64(0)`: numba types a
plain 0 as a literal first and would compile that kernel once more for it.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from server.sim.events.blocks import crossed, crossing_alpha
from server.sim.plant import drivetrain as dt
from server.sim.plant import engine as en
from server.sim.plant import turbo as tb
from server.sim.plant import vehicle as vh
from server.sim.trucks.params import Truck

FOUR_PI = 4.0 * math.pi
TWO_PI = 2.0 * math.pi
RPM_PER_RAD_S = 30.0 / math.pi
FUEL_GRID_POINTS = 41
MAX_EVENTS_PER_STEP = 4

# --- continuous state x -------------------------------------------------------------------------
X_CRANK_ANGLE_RAD = 0  # theta in [0, 4 pi): firing cycle position
X_ENGINE_SPEED_RAD_S = 1
X_GEARBOX_INPUT_SPEED_RAD_S = 2
X_SHAFT_TWIST_RAD = 3  # wheel-side twist of the elastic shaft
X_VEHICLE_SPEED_M_S = 4
X_DISTANCE_M = 5
X_ALTITUDE_M = 6
# turbocharger block [X_TURBO_START, X_TURBO_END): the mean-value turbo's states in turbo.py's order;
# integrated with the rest when modes[M_TURBO_MODEL] is TURBO_PHYSICAL, else the pressure is the input
X_TURBO_START = 7
X_TURBO_SHAFT_SPEED_RAD_S = X_TURBO_START + tb.OMEGA
X_CHARGE_AIR_PRESSURE_PA = X_TURBO_START + tb.P2
X_TURBO_EXHAUST_FUEL_KG_S = X_TURBO_START + tb.EXHAUST_FUEL  # fuel flow whose energy reached the turbine
X_TURBO_END = X_TURBO_START + tb.STATE_SIZE
# energy accumulators, J (integrated with the states, for the energy balance)
X_ENGINE_WORK_J = 10  # crankshaft work (indicated minus friction)
X_ENGINE_BRAKE_WORK_J = 11
X_CLUTCH_LOSS_J = 12
X_DRIVELINE_LOSS_J = 13  # gear and axle losses
X_SHAFT_DAMPING_J = 14
X_RETARDER_WORK_J = 15  # retarder braking and drag
X_SERVICE_BRAKE_WORK_J = 16
X_ROLLING_WORK_J = 17
X_AERO_WORK_J = 18
X_EVENT_LOSS_J = 19  # energy changed by instantaneous transitions (synchronizer, lock merge, stop)
X_FUEL_G = 20
X_SIZE = 21

# --- discrete modes (int64) --------------------------------------------------------------------
M_STEP = 0  # step counter n; t = n * step_s
M_GEAR = 1  # engaged gear, 0 = neutral (also during a shift)
M_SHIFT_TARGET = 2  # gear being shifted to, -1 when not shifting
M_SHIFT_END_STEP = 3  # the step (index n) inside which the shift ends
M_CLUTCH = 4  # 0 locked, +1 slipping with the engine faster, -1 slower
M_MOTION = 5  # +1 forward, 0 at rest, -1 backward
M_CRANK_EVENTS = 6  # firing-TDC events so far
M_HELD_GEAR = 7  # gear + 1 of the held terms stored in z at the last step start; 0: none to extrapolate from
M_TURBO_MODEL = 8  # TURBO_INPUT: charge-air pressure from u; TURBO_PHYSICAL: the mean-value turbo in x
M_FIRED_BASE = 9  # + cylinder index: quantity latched in this cycle
M_FIXED_SIZE = 9
TURBO_INPUT = 0
TURBO_PHYSICAL = 1

# --- discrete floats z -------------------------------------------------------------------------
Z_SHIFT_END_ALPHA = 0  # place of the shift end inside its step, (0, 1]
Z_LAST_ACCEL_RAD_S2 = 1  # mean engine acceleration over the last step (speed change / step)
Z_EARLIER_ACCEL_RAD_S2 = 2  # the same over the step before it
Z_HELD_ENGINE_BRAKE = 3  # the inputs the stored held terms were computed with
Z_HELD_RETARDER = 4
Z_HELD_SPEED_HOLD_RPM = 5
Z_HELD_BASE = 6  # + H_* index: the held terms at the last step start
Z_INDICATED_TORQUE_BASE = 14  # + cylinder index: latched M_ind, Nm
Z_FIXED_SIZE = 14

# --- inputs u (held over a chunk) ----------------------------------------------------------------
U_CLUTCH = 0  # 0 open .. 1 engaged
U_BRAKE = 1  # service brake 0..1
U_RETARDER = 2  # retarder 0..1
U_ENGINE_BRAKE = 3  # engine brake 0..1
U_CHARGE_AIR_PRESSURE_BAR = 4  # absolute; imposed only with modes[M_TURBO_MODEL] == TURBO_INPUT
U_GEAR = 5  # requested gear 0..N (a change starts a shift)
U_ENGINE_SPEED_HOLD_RPM = 6  # > 0: engine held at this speed, as on a dynamometer; 0: free
U_QUANTITY_BASE = 7  # + cylinder index: injection quantity, mg per stroke
U_FIXED_SIZE = 7

# --- aux: intermediate values of one derivative evaluation --------------------------------------
A_ENGINE_TORQUE_NM = 0
A_ENGINE_BRAKE_TORQUE_NM = 1
A_CLUTCH_TORQUE_NM = 2
A_SHAFT_TORQUE_NM = 3
A_RETARDER_TORQUE_NM = 4
A_GRADIENT_PCT = 5
A_WHEEL_DRIVE_FORCE_N = 6  # from the drive chain, less climbing force
A_HOLDING_FORCE_N = 7  # rolling plus service brake magnitude available to hold the truck
A_CLUTCH_CAPACITY_NM = 8
A_SIZE = 9

# --- slowly varying terms, held over a step in the kernel ---------------------------------------------------
H_GRADIENT_PCT = 0
H_SIN_SLOPE = 1
H_CLIMBING_FORCE_N = 2
H_ROLLING_FORCE_N = 3
H_ENGINE_BRAKE_NM = 4
H_GEAR_LOSS_NM = 5
H_AXLE_LOSS_NM = 6
H_RETARDER_NM = 7
H_SIZE = 8

# the turbocharger's parameters (turbo.TurboParams.compile()) follow the engine's in PlantTables.ep
EP_TURBO_BASE = en.EP_SIZE

WORK_ROWS = 16
W_HELD_KEY = 10  # work row: the inputs (K_*) of the held terms a recorded row left in the held-terms row
# work rows 11-14: each cylinder's `engine.cylinder_start_terms` at the step start, which a trial torque
# pass leaves for the step's own; row 15 [0]: 1 while they hold this step start's
W_START_TERMS = 11
W_START_TERMS_VALID = 15

# --- the held-terms key: every input held_terms reads, as stored with the values it computed ----------
K_VALID = 0  # 1 while the held-terms row holds held_terms at these inputs
K_DISTANCE_M = 1
K_ENGINE_SPEED_RAD_S = 2
K_GEARBOX_INPUT_SPEED_RAD_S = 3
K_VEHICLE_SPEED_M_S = 4
K_SHAFT_TWIST_RAD = 5
K_GEAR = 6
K_ENGINE_BRAKE = 7
K_RETARDER = 8
K_SIZE = 9

SIGNALS_FIXED = (
    "time_s", "engine_speed_rpm", "engine_torque_nm", "crank_angle_deg", "vehicle_speed_kmh", "distance_m",
    "road_gradient_pct", "gear", "clutch", "clutch_locked", "driveshaft_torque_nm", "fuel_rate_gph",
    "charge_air_pressure_bar", "gearbox_input_speed_rpm", "brake", "retarder_torque_nm",
    "engine_brake_torque_nm", "injection_quantity_mg", "engine_mean_torque_nm",
)

PlantTables = namedtuple(
    "PlantTables",
    [
        "ep", "dp", "vp", "cylinder_offset_rad", "cylinder_offset_sin", "cylinder_offset_cos",
        "friction_speed_rad_s", "friction_torque_nm",
        "engine_brake_speed_rad_s", "engine_brake_torque_nm", "gear_ratio", "loss_grids", "loss_axes",
        "retarder_loss_speed_rad_s", "retarder_loss_torque_nm", "road_distance_m", "road_gradient_pct",
        "fuel_grid", "fuel_axes",
    ],
)


def signal_names(cylinders: int) -> tuple[str, ...]:
    """Recorded columns in order: the fixed signals, then cyl1_torque_nm .. cylN_torque_nm."""
    return SIGNALS_FIXED + tuple(f"cyl{i + 1}_torque_nm" for i in range(cylinders))


def compile_truck(truck: Truck, road: list[tuple[float, float]] | None = None) -> PlantTables:
    """Flat arrays for the kernels, built once per truck and road."""
    engine = truck.engine
    rad = math.pi / 30.0
    curves = engine.curves
    grids, axes = dt.loss_tables(truck)
    road_s, road_g = vh.road_arrays(road)
    fuel = engine.fuel_map
    fuel_grid, fuel_axes = en.resample_scattered(
        np.asarray(fuel.speed_rpm) * rad, np.asarray(fuel.torque_nm), np.asarray(fuel.fuel_rate_gph),
        FUEL_GRID_POINTS,
    )
    retarder = truck.retarder
    offsets = en.cylinder_offsets_rad(engine)
    return PlantTables(
        ep=np.concatenate([en.engine_params(engine), tb.turbo_params_for(engine).compile()]),
        dp=dt.drivetrain_params(truck),
        vp=vh.vehicle_params(truck),
        cylinder_offset_rad=offsets,
        cylinder_offset_sin=np.sin(offsets),
        cylinder_offset_cos=np.cos(offsets),
        friction_speed_rad_s=np.asarray(curves.speed_rpm) * rad,
        friction_torque_nm=-np.asarray(curves.drag_torque_nm, dtype=np.float64),
        engine_brake_speed_rad_s=np.asarray(engine.engine_brake_speed_rpm) * rad,
        engine_brake_torque_nm=np.asarray(engine.engine_brake_torque_nm, dtype=np.float64),
        gear_ratio=dt.gear_table(truck),
        loss_grids=grids,
        loss_axes=axes,
        retarder_loss_speed_rad_s=np.asarray(retarder.loss_speed_rpm) * rad,
        retarder_loss_torque_nm=np.asarray(retarder.loss_torque_nm, dtype=np.float64),
        road_distance_m=road_s,
        road_gradient_pct=road_g,
        fuel_grid=fuel_grid,
        fuel_axes=fuel_axes,
    )


def state_sizes(cylinders: int) -> tuple[int, int, int, int]:
    """Lengths of (x, modes, z, u) for an engine with this many cylinders."""
    return X_SIZE, M_FIXED_SIZE + cylinders, Z_FIXED_SIZE + cylinders, U_FIXED_SIZE + cylinders


# --- the continuous dynamics ---------------------------------------------------------------------


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def held_terms(x, modes, u, t, held):
    """The slowly varying terms at the state x (indices H_*): gradient and the forces that follow from
    it, and the magnitudes of the engine-brake, gear-loss, axle-loss and retarder torques. The kernel
    holds them over a step (their table lookups are the costly part of the right-hand side); the
    reference evaluates them at every right-hand-side call."""
    dp = t.dp
    vp = t.vp
    grade = vh.road_gradient_pct(x[X_DISTANCE_M], t.road_distance_m, t.road_gradient_pct) + vp[
        vh.VP_GRADIENT_OFFSET_PCT]
    sin_slope, cos_slope = vh.slope_sin_cos(grade)
    held[H_GRADIENT_PCT] = grade
    held[H_SIN_SLOPE] = sin_slope
    held[H_CLIMBING_FORCE_N] = vh.climbing_force_n(sin_slope, vp)
    held[H_ROLLING_FORCE_N] = vh.rolling_force_n(cos_slope, vp)
    we = x[X_ENGINE_SPEED_RAD_S]
    held[H_ENGINE_BRAKE_NM] = u[U_ENGINE_BRAKE] * en.interp1(we, t.engine_brake_speed_rad_s,
                                                             t.engine_brake_torque_nm)
    gear = modes[M_GEAR]
    axle_ratio = dp[dt.DP_AXLE_RATIO]
    wheel_speed = x[X_VEHICLE_SPEED_M_S] * vp[vh.VP_INV_DYNAMIC_RADIUS_PER_M]
    if gear > 0:
        wg = x[X_GEARBOX_INPUT_SPEED_RAD_S]
        inverse_ratio = t.gear_ratio[gear, dt.GEAR_INV_RATIO]
        w_out = wg * inverse_ratio
        twist_rate = wg * t.gear_ratio[gear, dt.GEAR_INV_TOTAL_RATIO] - wheel_speed
        k = dp[dt.DP_SHAFT_STIFFNESS_NM_RAD]
        shaft = k * x[X_SHAFT_TWIST_RAD] + dp[dt.DP_SHAFT_DAMPING_NMS_RAD] * twist_rate
    else:
        w_out = wheel_speed * axle_ratio
        shaft = 0.0
    w_ret = abs(w_out) * dp[dt.DP_RETARDER_RATIO]
    drag = en.interp1(w_ret, t.retarder_loss_speed_rad_s, t.retarder_loss_torque_nm)
    retarder = dt.retarder_torque_nm(u[U_RETARDER], abs(w_out), dp) + drag * dp[dt.DP_RETARDER_RATIO]
    held[H_RETARDER_NM] = retarder
    axle_loss = dt.input_loss_torque_nm(0, w_out, shaft / axle_ratio, t.loss_grids, t.loss_axes)
    held[H_AXLE_LOSS_NM] = axle_loss
    if gear > 0:
        back = shaft / axle_ratio + (axle_loss + retarder) * dt.saturation(w_out)
        held[H_GEAR_LOSS_NM] = dt.input_loss_torque_nm(gear, wg, back * inverse_ratio, t.loss_grids,
                                                       t.loss_axes)
    else:
        held[H_GEAR_LOSS_NM] = 0.0


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def _store_held_key(x, modes, u, key):
    """Remember the inputs of the held terms just computed (see `_held_key_matches`)."""
    key[K_VALID] = 1.0
    key[K_DISTANCE_M] = x[X_DISTANCE_M]
    key[K_ENGINE_SPEED_RAD_S] = x[X_ENGINE_SPEED_RAD_S]
    key[K_GEARBOX_INPUT_SPEED_RAD_S] = x[X_GEARBOX_INPUT_SPEED_RAD_S]
    key[K_VEHICLE_SPEED_M_S] = x[X_VEHICLE_SPEED_M_S]
    key[K_SHAFT_TWIST_RAD] = x[X_SHAFT_TWIST_RAD]
    key[K_GEAR] = modes[M_GEAR]
    key[K_ENGINE_BRAKE] = u[U_ENGINE_BRAKE]
    key[K_RETARDER] = u[U_RETARDER]


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def _held_key_matches(x, modes, u, key):
    """True when the held-terms row holds held_terms at exactly these inputs (a recorded row computed
    them at the state the next step starts from), so the step need not compute them again."""
    return (key[K_VALID] == 1.0 and key[K_DISTANCE_M] == x[X_DISTANCE_M]
            and key[K_ENGINE_SPEED_RAD_S] == x[X_ENGINE_SPEED_RAD_S]
            and key[K_GEARBOX_INPUT_SPEED_RAD_S] == x[X_GEARBOX_INPUT_SPEED_RAD_S]
            and key[K_VEHICLE_SPEED_M_S] == x[X_VEHICLE_SPEED_M_S]
            and key[K_SHAFT_TWIST_RAD] == x[X_SHAFT_TWIST_RAD] and key[K_GEAR] == modes[M_GEAR]
            and key[K_ENGINE_BRAKE] == u[U_ENGINE_BRAKE] and key[K_RETARDER] == u[U_RETARDER])


@njit(cache=True, nogil=True, _nrt=False, forceinline=False)
def plant_derivatives(x, modes, u, engine_torque_nm, held, ep, dp, vp, gear_ratio, dx, aux):
    """dx/dt of every state in the current modes: `_rhs`, which the RK4 stages inline."""
    _rhs(x, modes, u, engine_torque_nm, held, ep, dp, vp, gear_ratio, dx, aux, True)


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def plant_aux(x, modes, u, engine_torque_nm, held, ep, dp, vp, gear_ratio, dx, aux):
    """The intermediate torques and forces of `plant_derivatives` into aux, without the turbocharger's
    derivatives (which no aux value needs; dx's turbo entries are left as they are): for recorded rows."""
    _rhs(x, modes, u, engine_torque_nm, held, ep, dp, vp, gear_ratio, dx, aux, False)


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def _rhs(x, modes, u, engine_torque_nm, held, ep, dp, vp, gear_ratio, dx, aux, with_turbo):
    """dx/dt of every state in the current modes, with the crankshaft torque given (step mean in the
    kernel, pointwise in the reference) and the slowly varying terms `held` (from `held_terms`);
    intermediate torques and forces go to aux. Parameters: PlantTables' ep, dp, vp and gear_ratio (the
    gear table: each gear's ratio and its reciprocals, columns drivetrain.GEAR_*).
    Without `with_turbo` the turbocharger block of dx is not written."""
    we = x[X_ENGINE_SPEED_RAD_S]
    wg = x[X_GEARBOX_INPUT_SPEED_RAD_S]
    v = x[X_VEHICLE_SPEED_M_S]
    gear = modes[M_GEAR]
    motion = float(modes[M_MOTION])
    inverse_radius = vp[vh.VP_INV_DYNAMIC_RADIUS_PER_M]
    axle_ratio = dp[dt.DP_AXLE_RATIO]
    k = dp[dt.DP_SHAFT_STIFFNESS_NM_RAD]
    c = dp[dt.DP_SHAFT_DAMPING_NMS_RAD]

    grade = held[H_GRADIENT_PCT]
    engine_brake = held[H_ENGINE_BRAKE_NM] * dt.saturation(we)
    f_climb = held[H_CLIMBING_FORCE_N]
    f_roll_mag = held[H_ROLLING_FORCE_N]
    f_brake_mag = vh.brake_force_n(u[U_BRAKE], vp)
    f_aero = vh.aero_force_n(v, vp)
    wheel_speed = v * inverse_radius

    if gear > 0:
        inverse_ratio = gear_ratio[gear, dt.GEAR_INV_RATIO]
        inverse_total_ratio = gear_ratio[gear, dt.GEAR_INV_TOTAL_RATIO]
        w_out = wg * inverse_ratio
        twist_rate = wg * inverse_total_ratio - wheel_speed
        shaft = k * x[X_SHAFT_TWIST_RAD] + c * twist_rate
        gear_loss = held[H_GEAR_LOSS_NM] * dt.saturation(wg)
        axle_loss = held[H_AXLE_LOSS_NM] * dt.saturation(w_out)
        retarder = held[H_RETARDER_NM] * dt.saturation(w_out)
        gearbox_load = shaft * inverse_total_ratio + gear_loss + (axle_loss + retarder) * inverse_ratio
        wheel_drive = shaft * inverse_radius
        dx[X_SHAFT_TWIST_RAD] = twist_rate
        driveline_power = gear_loss * wg + axle_loss * w_out
        damping_power = c * twist_rate * twist_rate
    else:
        w_out = wheel_speed * axle_ratio
        shaft = 0.0
        axle_loss = held[H_AXLE_LOSS_NM] * dt.saturation(w_out)
        retarder = held[H_RETARDER_NM] * dt.saturation(w_out)
        gearbox_load = 0.0
        wheel_drive = -(axle_loss + retarder) * axle_ratio * inverse_radius
        dx[X_SHAFT_TWIST_RAD] = 0.0
        driveline_power = axle_loss * w_out
        damping_power = 0.0

    f_roll = f_roll_mag * motion
    f_brake = f_brake_mag * motion
    if modes[M_MOTION] == 0:
        dv = 0.0
    else:
        dv = (wheel_drive - f_climb - f_roll - f_aero - f_brake) * vp[vh.VP_INV_EQUIVALENT_MASS_PER_KG]

    shifting = modes[M_SHIFT_TARGET] >= 0
    capacity = dt.clutch_capacity_nm(u[U_CLUTCH], shifting, dp)
    speed_held = u[U_ENGINE_SPEED_HOLD_RPM] > 0.0
    if modes[M_CLUTCH] == 0:
        acc = (0.0 if speed_held
               else (engine_torque_nm - engine_brake - gearbox_load) * dp[dt.DP_INV_LOCKED_INERTIA])
        clutch = engine_torque_nm - engine_brake - ep[en.EP_INERTIA_KG_M2] * acc
        dwe = acc
        dwg = acc
        clutch_power = 0.0
    else:
        clutch = modes[M_CLUTCH] * capacity
        dwe = 0.0 if speed_held else (engine_torque_nm - engine_brake - clutch) * ep[en.EP_INV_INERTIA]
        dwg = (clutch - gearbox_load) * dp[dt.DP_INV_GEARBOX_INERTIA]
        clutch_power = clutch * (we - wg)

    dx[X_CRANK_ANGLE_RAD] = we
    dx[X_ENGINE_SPEED_RAD_S] = dwe
    dx[X_GEARBOX_INPUT_SPEED_RAD_S] = dwg
    dx[X_VEHICLE_SPEED_M_S] = dv
    dx[X_DISTANCE_M] = v
    dx[X_ALTITUDE_M] = v * held[H_SIN_SLOPE]
    if with_turbo:
        if modes[M_TURBO_MODEL] == TURBO_PHYSICAL:
            n_cyl = u.shape[0] - U_FIXED_SIZE
            quantity = 0.0
            for i in range(n_cyl):
                quantity += u[U_QUANTITY_BASE + i]
            tb.turbo_derivatives(x[X_TURBO_START:X_TURBO_END], quantity / n_cyl, we * RPM_PER_RAD_S,
                                 ep[EP_TURBO_BASE:], dx[X_TURBO_START:X_TURBO_END])
        else:
            for i in range(X_TURBO_START, X_TURBO_END):
                dx[i] = 0.0
    dx[X_ENGINE_WORK_J] = engine_torque_nm * we
    dx[X_ENGINE_BRAKE_WORK_J] = engine_brake * we
    dx[X_CLUTCH_LOSS_J] = clutch_power
    dx[X_DRIVELINE_LOSS_J] = driveline_power
    dx[X_SHAFT_DAMPING_J] = damping_power
    dx[X_RETARDER_WORK_J] = retarder * w_out
    dx[X_SERVICE_BRAKE_WORK_J] = f_brake * v
    dx[X_ROLLING_WORK_J] = f_roll * v
    dx[X_AERO_WORK_J] = f_aero * v
    dx[X_EVENT_LOSS_J] = 0.0
    dx[X_FUEL_G] = 0.0

    aux[A_ENGINE_TORQUE_NM] = engine_torque_nm
    aux[A_ENGINE_BRAKE_TORQUE_NM] = engine_brake
    aux[A_CLUTCH_TORQUE_NM] = clutch
    aux[A_SHAFT_TORQUE_NM] = shaft
    aux[A_RETARDER_TORQUE_NM] = retarder
    aux[A_GRADIENT_PCT] = grade
    aux[A_WHEEL_DRIVE_FORCE_N] = wheel_drive - f_climb
    aux[A_HOLDING_FORCE_N] = f_roll_mag + f_brake_mag
    aux[A_CLUTCH_CAPACITY_NM] = capacity


@njit(cache=True, nogil=True, _nrt=False)
def crank_torque_nm(x, modes, z, u, t, cylinder_torque):
    """Instantaneous crankshaft torque (sum of cylinder torques less friction) at the state x; each
    cylinder's torque goes to cylinder_torque. The pointwise form the reference integrates."""
    ep = t.ep
    theta = x[X_CRANK_ANGLE_RAD]
    we = x[X_ENGINE_SPEED_RAD_S]
    n_cyl = t.cylinder_offset_rad.shape[0]
    # friction opposes rotation and vanishes at standstill (the drag curve holds its first value below idle)
    friction = en.interp1(we, t.friction_speed_rad_s, t.friction_torque_nm) * dt.saturation(we) / n_cyl
    total = 0.0
    for i in range(n_cyl):
        phi = (theta - t.cylinder_offset_rad[i]) % FOUR_PI
        m_ind = z[Z_INDICATED_TORQUE_BASE + i]
        torque = en.cylinder_torque_nm(phi, we, m_ind, x[X_CHARGE_AIR_PRESSURE_PA], friction, ep)
        cylinder_torque[i] = torque
        total += torque
    return total


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def _log_crank_event(modes, step, cylinder, alpha, events, n_events):
    modes[M_CRANK_EVENTS] += 1
    if n_events < events.shape[0]:
        events[n_events, 0] = step
        events[n_events, 1] = cylinder
        events[n_events, 2] = alpha
    return n_events + 1


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def step_engine_torque_nm(x, modes, z, u, t, step_s, compensate, accel, commit, cylinder_torque, start_terms,
                          events, n_events):
    """Crankshaft torque applied over the coming step, and the quantity latch at each firing TDC.

    Compensated: exact work over [theta, theta + omega h + a h^2 / 2] per cylinder divided by the angle,
    for the engine acceleration `accel` over the step (friction and oscillating masses at the mid-step
    speed); a firing TDC inside that span latches its quantity at its exact crossing, and only with
    `commit` (a trial pass uses the latched value without keeping it). Conventional: pointwise torque at
    the grid angle and speed, latch at the grid point after TDC. `start_terms` is work rows
    W_START_TERMS..W_START_TERMS_VALID: a compensated pass without `commit` leaves there the work integrals'
    terms of the start angle, and the committed pass that follows from the same state takes them (the
    same values, computed once). Returns (torque, crank events logged)."""
    ep = t.ep
    theta = x[X_CRANK_ANGLE_RAD]
    we = x[X_ENGINE_SPEED_RAD_S]
    pressure = x[X_CHARGE_AIR_PRESSURE_PA]
    n_cyl = t.cylinder_offset_rad.shape[0]
    if compensate:
        dtheta = (we + 0.5 * accel * step_s) * step_s
        w_torque = we + 0.5 * accel * step_s
    else:
        dtheta = we * step_s
        w_torque = we
    # friction opposes rotation and vanishes at standstill (the drag curve holds its first value below idle)
    friction = (en.interp1(w_torque, t.friction_speed_rad_s, t.friction_torque_nm) * dt.saturation(w_torque)
                / n_cyl)
    step = modes[M_STEP]
    exact = compensate and dtheta > 1e-9
    inverse_dtheta = 1.0 / dtheta if exact else 0.0
    sin_start = math.sin(theta)
    cos_start = math.cos(theta)
    sin_end = math.sin(theta + dtheta)
    cos_end = math.cos(theta + dtheta)
    valid = start_terms[W_START_TERMS_VALID - W_START_TERMS]
    reuse = commit and valid[0] == 1.0
    valid[0] = 1.0 if exact and not commit else 0.0
    levers = start_terms[0]
    volumes = start_terms[1]
    powers = start_terms[2]
    effective = start_terms[3]
    total = 0.0
    for i in range(n_cyl):
        phi = theta - t.cylinder_offset_rad[i]
        if phi < 0.0:
            phi += FOUR_PI
        fired = M_FIRED_BASE + i
        quantity = u[U_QUANTITY_BASE + i]
        if phi < math.pi:
            modes[fired] = 0
        if exact:
            indicated = z[Z_INDICATED_TORQUE_BASE + i]
            if modes[fired] == 0 and phi < TWO_PI <= phi + dtheta:
                indicated = en.indicated_torque_from_quantity_nm(quantity, ep)
                if commit:
                    z[Z_INDICATED_TORQUE_BASE + i] = indicated
                    modes[fired] = 1
                    n_events = _log_crank_event(modes, step, i, (TWO_PI - phi) / dtheta, events, n_events)
            so = t.cylinder_offset_sin[i]
            co = t.cylinder_offset_cos[i]
            if not reuse:
                levers[i], volumes[i], powers[i], effective[i] = en.cylinder_start_terms(
                    phi, sin_start * co - cos_start * so, cos_start * co + sin_start * so, indicated, ep)
            work = en.cylinder_work_from_start_j(
                phi, dtheta, levers[i], volumes[i], powers[i], effective[i], sin_end * co - cos_end * so,
                cos_end * co + sin_end * so, w_torque, indicated, pressure, friction, ep,
            )
            torque = work * inverse_dtheta
        else:
            if modes[fired] == 0 and en.stroke_index(phi) == 2:
                z[Z_INDICATED_TORQUE_BASE + i] = en.indicated_torque_from_quantity_nm(quantity, ep)
                modes[fired] = 1
                n_events = _log_crank_event(modes, step, i, 0.0, events, n_events)
            torque = en.cylinder_torque_nm(phi, we, z[Z_INDICATED_TORQUE_BASE + i], pressure, friction, ep)
        cylinder_torque[i] = torque
        total += torque
    return total, n_events


# --- mode logic ---------------------------------------------------------------------------------


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def clutch_event_g(x, modes, aux):
    """Zero-crossing function of the clutch lock: slip speed times slip direction (falls through 0);
    +1 (no event) while locked or when the clutch cannot transmit torque."""
    if modes[M_CLUTCH] == 0 or aux[A_CLUTCH_CAPACITY_NM] <= 0.0:
        return 1.0
    return modes[M_CLUTCH] * (x[X_ENGINE_SPEED_RAD_S] - x[X_GEARBOX_INPUT_SPEED_RAD_S])


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def motion_event_g(x, modes):
    """Zero-crossing function of coming to rest: speed times motion direction (falls through 0)."""
    if modes[M_MOTION] == 0:
        return 1.0
    return modes[M_MOTION] * x[X_VEHICLE_SPEED_M_S]


@njit(cache=True, nogil=True, _nrt=False, forceinline=False)
def _merge_speeds(x, t):
    """Lock: engine and gearbox input take their common speed (angular momentum kept); the kinetic
    energy lost goes to the event account."""
    je = t.ep[en.EP_INERTIA_KG_M2]
    jg = t.dp[dt.DP_GEARBOX_INERTIA_KG_M2]
    we = x[X_ENGINE_SPEED_RAD_S]
    wg = x[X_GEARBOX_INPUT_SPEED_RAD_S]
    common = (je * we + jg * wg) / (je + jg)
    x[X_EVENT_LOSS_J] += 0.5 * (je * we * we + jg * wg * wg) - 0.5 * (je + jg) * common * common
    x[X_ENGINE_SPEED_RAD_S] = common
    x[X_GEARBOX_INPUT_SPEED_RAD_S] = common


@njit(cache=True, nogil=True, _nrt=False, forceinline=False)
def apply_clutch_event(x, modes, u, t, engine_torque_nm, held, dx, aux):
    """Slip speed reached zero: lock when the clutch can hold the torque, else slip the other way."""
    _merge_speeds(x, t)
    modes[M_CLUTCH] = 0
    plant_derivatives(x, modes, u, engine_torque_nm, held, t.ep, t.dp, t.vp, t.gear_ratio, dx, aux)
    if abs(aux[A_CLUTCH_TORQUE_NM]) > aux[A_CLUTCH_CAPACITY_NM]:
        modes[M_CLUTCH] = 1 if aux[A_CLUTCH_TORQUE_NM] > 0.0 else -1


@njit(cache=True, nogil=True, _nrt=False, forceinline=False)
def apply_motion_event(x, modes, u, t, engine_torque_nm, held, dx, aux):
    """Speed reached zero: stay at rest when brake and rolling resistance hold the truck, else roll on
    the other way."""
    v = x[X_VEHICLE_SPEED_M_S]
    x[X_EVENT_LOSS_J] += 0.5 * t.vp[vh.VP_EQUIVALENT_MASS_KG] * v * v
    x[X_VEHICLE_SPEED_M_S] = 0.0
    modes[M_MOTION] = 0
    plant_derivatives(x, modes, u, engine_torque_nm, held, t.ep, t.dp, t.vp, t.gear_ratio, dx, aux)
    drive = aux[A_WHEEL_DRIVE_FORCE_N]
    if abs(drive) > aux[A_HOLDING_FORCE_N]:
        modes[M_MOTION] = 1 if drive > 0.0 else -1


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def check_mode_holds(x, modes, aux):
    """At the step start: a locked clutch slips when the torque exceeds its capacity (or a shift opens
    it), an open clutch's slip direction follows the speeds, as does a slipping one's whose sides have
    passed each other without a lock event, a truck at rest moves when the drive force exceeds what
    holds it. Returns True when a mode changed."""
    changed = False
    clutch = aux[A_CLUTCH_TORQUE_NM]
    capacity = aux[A_CLUTCH_CAPACITY_NM]
    slip = x[X_ENGINE_SPEED_RAD_S] - x[X_GEARBOX_INPUT_SPEED_RAD_S]
    if modes[M_CLUTCH] == 0 and (abs(clutch) > capacity or modes[M_SHIFT_TARGET] >= 0):
        modes[M_CLUTCH] = 1 if (clutch > 0.0 or (clutch == 0.0 and slip >= 0.0)) else -1
        changed = True
    elif modes[M_CLUTCH] != 0 and (capacity <= 0.0 or modes[M_CLUTCH] * slip < 0.0):
        # an open clutch has no lock event to correct its slip direction, and neither has a clutch whose
        # lock could not hold (it slips on from equal speeds, so its slip never falls through zero) when a
        # torque pulse turns the sides the other way: take the direction from the speeds, so the friction
        # pulls the two sides together, not apart
        direction = 1 if slip >= 0.0 else -1
        if direction != modes[M_CLUTCH]:
            modes[M_CLUTCH] = direction
            changed = True
    if modes[M_MOTION] == 0:
        drive = aux[A_WHEEL_DRIVE_FORCE_N]
        if abs(drive) > aux[A_HOLDING_FORCE_N]:
            modes[M_MOTION] = 1 if drive > 0.0 else -1
            changed = True
    return changed


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def start_gear_change(x, modes, z, requested, step_s, t):
    """A new gear request at the step start: leave the gear (the shaft twist relaxes, its energy goes
    to the event account) and schedule the end of the shift after the shift time."""
    if requested == modes[M_GEAR] and modes[M_SHIFT_TARGET] < 0:
        return
    if requested == modes[M_SHIFT_TARGET]:
        return
    k = t.dp[dt.DP_SHAFT_STIFFNESS_NM_RAD]
    twist = x[X_SHAFT_TWIST_RAD]
    x[X_EVENT_LOSS_J] += 0.5 * k * twist * twist
    x[X_SHAFT_TWIST_RAD] = 0.0
    modes[M_GEAR] = 0
    if requested == 0:
        modes[M_SHIFT_TARGET] = -1
        return
    shift_steps = t.dp[dt.DP_SHIFT_TIME_S] / step_s
    whole = math.ceil(shift_steps - 1e-9)
    if whole < 1:
        whole = 1
    modes[M_SHIFT_TARGET] = requested
    modes[M_SHIFT_END_STEP] = modes[M_STEP] + whole - 1
    z[Z_SHIFT_END_ALPHA] = min(max(shift_steps - (whole - 1), 1e-12), 1.0)


@njit(cache=True, nogil=True, _nrt=False, forceinline=False)
def end_shift(x, modes, t):
    """Engage the target gear: the synchronizer brings the gearbox input to the output speed (its
    energy goes to the event account); the clutch then slips until it locks."""
    gear = modes[M_SHIFT_TARGET]
    jg = t.dp[dt.DP_GEARBOX_INERTIA_KG_M2]
    total_ratio = t.gear_ratio[gear, dt.GEAR_RATIO] * t.dp[dt.DP_AXLE_RATIO]
    old = x[X_GEARBOX_INPUT_SPEED_RAD_S]
    new = x[X_VEHICLE_SPEED_M_S] / t.vp[vh.VP_DYNAMIC_RADIUS_M] * total_ratio
    x[X_EVENT_LOSS_J] += 0.5 * jg * (old * old - new * new)
    x[X_GEARBOX_INPUT_SPEED_RAD_S] = new
    x[X_SHAFT_TWIST_RAD] = 0.0
    modes[M_GEAR] = gear
    modes[M_SHIFT_TARGET] = -1
    modes[M_CLUTCH] = 1 if x[X_ENGINE_SPEED_RAD_S] >= new else -1


# --- integration --------------------------------------------------------------------------------


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def _held_at_mid_step(modes, z, u, held):
    """Replace the step-start held terms by their extrapolation to the step's middle (when the values
    stored at the last step start came from the same gear and inputs with no transition since) and
    store the step-start values for the next step."""
    valid = (modes[M_HELD_GEAR] == modes[M_GEAR] + 1 and z[Z_HELD_ENGINE_BRAKE] == u[U_ENGINE_BRAKE]
             and z[Z_HELD_RETARDER] == u[U_RETARDER]
             and z[Z_HELD_SPEED_HOLD_RPM] == u[U_ENGINE_SPEED_HOLD_RPM])
    for j in range(H_SIZE):
        start = held[j]
        if valid:
            held[j] = 1.5 * start - 0.5 * z[Z_HELD_BASE + j]
        z[Z_HELD_BASE + j] = start
    modes[M_HELD_GEAR] = modes[M_GEAR] + 1
    z[Z_HELD_ENGINE_BRAKE] = u[U_ENGINE_BRAKE]
    z[Z_HELD_RETARDER] = u[U_RETARDER]
    z[Z_HELD_SPEED_HOLD_RPM] = u[U_ENGINE_SPEED_HOLD_RPM]


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def rk4_step(x, modes, u, engine_torque_nm, held, ep, dp, vp, gear_ratio, h, out, k1, k2, k3, k4, tmp, aux):
    """Classical Runge-Kutta step of length h in fixed modes, from x into out (k1 must hold f(x))."""
    n = x.shape[0]
    for i in range(n):
        tmp[i] = x[i] + 0.5 * h * k1[i]
    _rhs(tmp, modes, u, engine_torque_nm, held, ep, dp, vp, gear_ratio, k2, aux, True)
    for i in range(n):
        tmp[i] = x[i] + 0.5 * h * k2[i]
    _rhs(tmp, modes, u, engine_torque_nm, held, ep, dp, vp, gear_ratio, k3, aux, True)
    for i in range(n):
        tmp[i] = x[i] + h * k3[i]
    _rhs(tmp, modes, u, engine_torque_nm, held, ep, dp, vp, gear_ratio, k4, aux, True)
    for i in range(n):
        out[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def _copy_into(target, source):
    """target[:] = source element by element (no temporary, so it needs no allocation)."""
    for i in range(target.shape[0]):
        target[i] = source[i]


@njit(cache=True, nogil=True, _nrt=False, forceinline=False)
def _apply_event(kind, x, modes, u, t, torque, held, dx, aux):
    """Apply transition kind (1 clutch lock, 2 coming to rest, 3 shift end) at the state x."""
    if kind == 1:
        apply_clutch_event(x, modes, u, t, torque, held, dx, aux)
    elif kind == 2:
        apply_motion_event(x, modes, u, t, torque, held, dx, aux)
    else:
        end_shift(x, modes, t)


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def apply_held_inputs(x, modes, u):
    """What every step start imposes on the state from the inputs: the charge-air pressure input (when
    the turbo is input-driven) and, on the dynamometer (engine_speed_hold_rpm > 0), the held engine
    speed. The reference calls it after every input change and transition (between those the inputs
    cannot change)."""
    if modes[M_TURBO_MODEL] == TURBO_INPUT:
        x[X_CHARGE_AIR_PRESSURE_PA] = u[U_CHARGE_AIR_PRESSURE_BAR] * en.PA_PER_BAR
    hold_rpm = u[U_ENGINE_SPEED_HOLD_RPM]
    if hold_rpm > 0.0:
        x[X_ENGINE_SPEED_RAD_S] = hold_rpm / RPM_PER_RAD_S
        if modes[M_CLUTCH] == 0:
            x[X_GEARBOX_INPUT_SPEED_RAD_S] = x[X_ENGINE_SPEED_RAD_S]


@njit(cache=True, nogil=True, _nrt=False, inline="always")
def plant_step(x, modes, z, u, t, step_s, compensate, scratch, aux, held, held_key, cylinder_torque, events,
               n_events):
    """Advance the whole plant by one base step with its events; returns the crank events logged. The
    held terms at the step start are computed unless `held_key` says `held` already holds them."""
    k1 = scratch[0]
    k2 = scratch[1]
    k3 = scratch[2]
    k4 = scratch[3]
    tmp = scratch[4]
    trial = scratch[5]
    start_terms = scratch[W_START_TERMS:W_START_TERMS_VALID + 1]
    apply_held_inputs(x, modes, u)
    start_gear_change(x, modes, z, int(u[U_GEAR]), step_s, t)
    speed_start = x[X_ENGINE_SPEED_RAD_S]

    if not _held_key_matches(x, modes, u, held_key):
        held_terms(x, modes, u, t, held)
    held_key[K_VALID] = 0.0  # the row is extrapolated below and holds other values after the step
    if compensate:
        _held_at_mid_step(modes, z, u, held)
    ep = t.ep
    dp = t.dp
    vp = t.vp
    gear_ratio = t.gear_ratio
    accel = 0.0
    if compensate:
        # the crank travel of the step needs the step's own acceleration: a trial torque with the one
        # extrapolated from the last two steps gives it (the right-hand side's at the step start), and the
        # torque over the step is taken again with it. With the extrapolation alone the travel, and the work
        # divided by it, would lag behind every combustion pulse (at 500 us in the full-power closed loop
        # 9 rpm RMS against the reference over 100 s instead of 0.2 rpm).
        trial_torque, _ = step_engine_torque_nm(x, modes, z, u, t, step_s, compensate,
                                                2.0 * z[Z_LAST_ACCEL_RAD_S2] - z[Z_EARLIER_ACCEL_RAD_S2],
                                                False, cylinder_torque, start_terms, events, n_events)
        _rhs(x, modes, u, trial_torque, held, ep, dp, vp, gear_ratio, k1, aux, False)  # no turbo needed
        accel = k1[X_ENGINE_SPEED_RAD_S]
    torque, n_events = step_engine_torque_nm(x, modes, z, u, t, step_s, compensate, accel, True,
                                             cylinder_torque, start_terms, events, n_events)
    _rhs(x, modes, u, torque, held, ep, dp, vp, gear_ratio, k1, aux, True)
    smooth = True  # no transition in this step: the next step may extrapolate the held terms
    if check_mode_holds(x, modes, aux):
        smooth = False
        plant_derivatives(x, modes, u, torque, held, ep, dp, vp, gear_ratio, k1, aux)

    shift_here = modes[M_SHIFT_TARGET] >= 0 and modes[M_SHIFT_END_STEP] == modes[M_STEP]
    locked_here = False  # a clutch lock merged the speeds: the step's speed change is no acceleration
    done = 0.0  # fraction of the step already integrated
    pending = np.int64(0)  # compensated: the event the next RK4 call ends at (0: a trial of the rest)
    fraction = 1.0  # share of the rest of the step the next RK4 call covers
    for _ in range(2 * MAX_EVENTS_PER_STEP + 1):
        remaining = 1.0 - done
        h = fraction * remaining * step_s
        rk4_step(x, modes, u, torque, held, ep, dp, vp, gear_ratio, h, trial, k1, k2, k3, k4, tmp, aux)
        if pending != 0:
            _copy_into(x, trial)
            _apply_event(pending, x, modes, u, t, torque, held, k1, aux)
            shift_here = shift_here and pending != 3
            locked_here = locked_here or pending == 1
            done += fraction * remaining
            pending = 0
            fraction = 1.0
            if done >= 1.0 - 1e-12:
                break
            plant_derivatives(x, modes, u, torque, held, ep, dp, vp, gear_ratio, k1, aux)
            continue
        g_clutch_0 = clutch_event_g(x, modes, aux)
        g_motion_0 = motion_event_g(x, modes)
        # aux holds the last stage; the capacity does not change within the step
        g_clutch_1 = clutch_event_g(trial, modes, aux)
        g_motion_1 = motion_event_g(trial, modes)
        # a falling crossing: from g > 0 to g <= 0, or from exactly 0 (speeds just merged and the clutch
        # or the truck broke away at the step start) to g < 0, where the slip or motion developed against
        # the direction it was given: unnoticed, it would grow in the wrong direction for good
        clutch_crossed = g_clutch_1 < 0.0 and g_clutch_0 == 0.0 or crossed(g_clutch_0, g_clutch_1, 2)
        motion_crossed = g_motion_1 < 0.0 and g_motion_0 == 0.0 or crossed(g_motion_0, g_motion_1, 2)
        clutch_crossed = clutch_crossed and g_clutch_1 <= 0.0
        motion_crossed = motion_crossed and g_motion_1 <= 0.0
        kind = np.int64(0)
        alpha = 2.0
        if clutch_crossed:
            kind = 1
            alpha = crossing_alpha(g_clutch_0, g_clutch_1)
        if motion_crossed:
            a = crossing_alpha(g_motion_0, g_motion_1)
            if a < alpha:
                kind = 2
                alpha = a
        if shift_here:
            a = (z[Z_SHIFT_END_ALPHA] - done) / remaining
            if a <= alpha:
                kind = 3
                alpha = max(a, 0.0)
        if kind == 0:
            _copy_into(x, trial)
            break
        smooth = False
        if not compensate:
            # conventional: every transition detected in the step happens at its end, on the grid
            _copy_into(x, trial)
            if clutch_crossed:
                apply_clutch_event(x, modes, u, t, torque, held, k1, aux)
                locked_here = True
            if motion_crossed:
                apply_motion_event(x, modes, u, t, torque, held, k1, aux)
            if shift_here:
                end_shift(x, modes, t)
                shift_here = False
            break
        if alpha > 0.0:
            pending = kind
            fraction = alpha
            continue
        _apply_event(kind, x, modes, u, t, torque, held, k1, aux)
        shift_here = shift_here and kind != 3
        locked_here = locked_here or kind == 1
        plant_derivatives(x, modes, u, torque, held, ep, dp, vp, gear_ratio, k1, aux)
    else:
        # more transitions in one step than the loop takes: the rest of the step in the last mode
        if done < 1.0 - 1e-12:
            rk4_step(x, modes, u, torque, held, ep, dp, vp, gear_ratio, (1.0 - done) * step_s, trial, k1, k2,
                     k3, k4, tmp, aux)
            _copy_into(x, trial)
    if shift_here:
        end_shift(x, modes, t)
        smooth = False
    if not smooth:
        modes[M_HELD_GEAR] = 0

    theta = x[X_CRANK_ANGLE_RAD]
    if theta >= FOUR_PI:
        x[X_CRANK_ANGLE_RAD] = theta - FOUR_PI if compensate else 0.0
    elif theta < 0.0:
        x[X_CRANK_ANGLE_RAD] = theta + FOUR_PI
    x[X_FUEL_G] += fuel_rate_gph(x, z, t) * step_s / 3600.0
    # the extrapolation restarts from zero after a speed merge
    accel = 0.0 if locked_here else (x[X_ENGINE_SPEED_RAD_S] - speed_start) / step_s
    z[Z_EARLIER_ACCEL_RAD_S2] = accel if locked_here else z[Z_LAST_ACCEL_RAD_S2]
    z[Z_LAST_ACCEL_RAD_S2] = accel
    modes[M_STEP] += 1
    return n_events


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def mean_engine_torque_nm(x, z, t):
    """The engine's cycle-mean torque (recorded as engine_mean_torque_nm; VECTO's engine torque): the
    cylinders' latched indicated torques less the friction (the drag curve, fading out at standstill as
    in the crank torque); engine_torque_nm is the crank's, pulses and all."""
    we = x[X_ENGINE_SPEED_RAD_S]
    n_cyl = t.cylinder_offset_rad.shape[0]
    indicated = 0.0
    for i in range(n_cyl):
        indicated += z[Z_INDICATED_TORQUE_BASE + i]
    return indicated - en.interp1(we, t.friction_speed_rad_s, t.friction_torque_nm) * dt.saturation(we)


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def fuel_rate_gph(x, z, t):
    """Fuel flow from the fuel map at the engine speed and the mean torque of the latched quantities."""
    we = x[X_ENGINE_SPEED_RAD_S]
    n_cyl = t.cylinder_offset_rad.shape[0]
    indicated = 0.0
    for i in range(n_cyl):
        indicated += z[Z_INDICATED_TORQUE_BASE + i]
    if indicated <= 0.0 or we <= 0.0:
        return 0.0
    mean = indicated - en.interp1(we, t.friction_speed_rad_s, t.friction_torque_nm)
    return max(en.grid_lookup(we, mean, t.fuel_grid, t.fuel_axes), 0.0)


@njit(cache=True, nogil=True, _nrt=False)
def record_row(x, modes, z, u, t, step_s, torque, cylinder_torque, aux, row):
    """One output row (columns as signal_names) from the state and the last step's torques."""
    n_cyl = t.cylinder_offset_rad.shape[0]
    quantity = 0.0
    for i in range(n_cyl):
        quantity += u[U_QUANTITY_BASE + i]
    row[0] = modes[M_STEP] * step_s
    row[1] = x[X_ENGINE_SPEED_RAD_S] * RPM_PER_RAD_S
    row[2] = torque
    row[3] = math.degrees(x[X_CRANK_ANGLE_RAD])
    row[4] = x[X_VEHICLE_SPEED_M_S] * 3.6
    row[5] = x[X_DISTANCE_M]
    row[6] = aux[A_GRADIENT_PCT]
    row[7] = modes[M_GEAR]
    row[8] = u[U_CLUTCH]
    row[9] = 1.0 if modes[M_CLUTCH] == 0 else 0.0
    row[10] = aux[A_SHAFT_TORQUE_NM]
    row[11] = fuel_rate_gph(x, z, t)
    row[12] = x[X_CHARGE_AIR_PRESSURE_PA] / en.PA_PER_BAR
    row[13] = x[X_GEARBOX_INPUT_SPEED_RAD_S] * RPM_PER_RAD_S
    row[14] = u[U_BRAKE]
    row[15] = aux[A_RETARDER_TORQUE_NM]
    row[16] = aux[A_ENGINE_BRAKE_TORQUE_NM]
    row[17] = quantity / n_cyl
    row[18] = mean_engine_torque_nm(x, z, t)
    for i in range(n_cyl):
        row[19 + i] = cylinder_torque[i]


def work_array(cylinders: int) -> np.ndarray:
    """The kernel's scratch, allocated once per plant: rows 0-5 Runge-Kutta stages and trial, 6 a
    derivative, 7 aux, 8 held terms, 9 cylinder torques, 10 the held terms' key (see `_record_step`),
    11-15 the cylinders' terms at the step start (see `step_engine_torque_nm`)."""
    return np.zeros((WORK_ROWS, max(X_SIZE, A_SIZE, H_SIZE, K_SIZE, cylinders)))


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def _record_step(x, modes, z, u, t, step_s, work, row):
    """The row of the step just done into row: the held terms at the state reached (kept, with their key,
    for the next step's start), the aux values at them and `record_row`."""
    cylinder_torque = work[9]
    torque = 0.0
    for i in range(t.cylinder_offset_rad.shape[0]):
        torque += cylinder_torque[i]
    held = work[8]
    held_terms(x, modes, u, t, held)
    _store_held_key(x, modes, u, work[W_HELD_KEY])
    aux = work[7]
    plant_aux(x, modes, u, torque, held, t.ep, t.dp, t.vp, t.gear_ratio, work[6], aux)
    record_row(x, modes, z, u, t, step_s, torque, cylinder_torque, aux, row)


# _nrt=False: the chunk allocates nothing (its scratch comes in), so it runs without numba's reference
# counting, whose atomic increments on every array view and table access were half of the step time.
@njit(cache=True, nogil=True, _nrt=False)
def advance_chunk(x, modes, z, u, t, n_steps, step_s, compensate, out, out_row, decimation, events,
                  stop_on_crank_event, work):
    """Advance n_steps base steps with the inputs u held. After every step whose counter is a multiple
    of decimation a row goes to out[out_row + k] (while out has room). Firing-TDC crank events go to
    events (rows: step, cylinder index, alpha in the step). With stop_on_crank_event the chunk ends
    after the first step that logged one. `work` is `work_array(cylinders)`. Returns (steps done,
    rows written, crank events)."""
    rows = 0
    n_events = np.int64(0)
    steps = 0
    for _ in range(n_steps):
        before = n_events
        n_events = plant_step(x, modes, z, u, t, step_s, compensate, work, work[7], work[8], work[W_HELD_KEY],
                              work[9], events, n_events)
        steps += 1
        if modes[M_STEP] % decimation == 0 and out_row + rows < out.shape[0]:
            _record_step(x, modes, z, u, t, step_s, work, out[out_row + rows])
            rows += 1
        if stop_on_crank_event and n_events > before:
            break
    return steps, rows, n_events


@njit(cache=True, nogil=True, _nrt=False, inline="always")
def advance_crank_chunk(x, modes, z, u, t, n_steps, step_s, compensate, angles_deg, speeds_rpm, out,
                        end_rows, events, work):
    """`advance_chunk` of n_steps for a closed loop that reads only the crank angle and the engine speed
    of each step: they go to angles_deg[k + 1] and speeds_rpm[k + 1] (the values of the row step k would
    record), and with `end_rows` the whole rows of the first and the last step to out[0] and
    out[n_steps - 1] (out has room for n_steps rows), which the loop reads after its last sub-chunk of an
    ECU period. The run is the same bit for bit as recording every row: a step computes the held terms a
    skipped row would have left it. Returns the crank events logged."""
    n_events = np.int64(0)
    last = n_steps - 1
    for k in range(n_steps):
        n_events = plant_step(x, modes, z, u, t, step_s, compensate, work, work[7], work[8], work[W_HELD_KEY],
                              work[9], events, n_events)
        angles_deg[k + 1] = math.degrees(x[X_CRANK_ANGLE_RAD])
        speeds_rpm[k + 1] = x[X_ENGINE_SPEED_RAD_S] * RPM_PER_RAD_S
        if end_rows and (k == 0 or k == last):
            _record_step(x, modes, z, u, t, step_s, work, out[k])
    return n_events
