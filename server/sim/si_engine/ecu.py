"""The V-6's ECU: a discrete-time controller, compiled, called every TASK_S with its own task rates.

Every 10 ms task: the driver's throttle demand (pedal, rate limited, closing slower: a dashpot), the
air-flow estimate (the MAF less the manifold's filling from the rise of MAP, or the speed-density
substitute from MAP and speed once the MAF is diagnosed out of range), closed-loop fuelling on the
switching oxygen sensor, the spark map, EGR scheduling, the MAF range check. Every 2nd task (20 ms):
idle-speed control, through the throttle (PI) and the spark (P, the fast path). Every 10th task (100 ms):
the oxygen sensor's monitors.

Closed-loop fuelling is the classic jump-and-ramp PI on a switching sensor: while the sensor reads rich the
fuel trim ramps down, while lean it ramps up, and at each switch it jumps back by FUEL_JUMP; with the
induction-to-exhaust delay and the sensor's lag this is a limit cycle of the AFR around stoichiometry.
Diagnostic trouble codes (DTC_*, latched for the run): P0131 oxygen sensor stuck lean (no rich reading
for O2_STUCK_S in closed loop), P0132 stuck rich, P0133 slow response (fewer than O2_SLOW_MIN_SWITCHES
switches in an O2_SLOW_WINDOW_S window in closed loop, off idle, above O2_SLOW_MIN_RPM), P0102 / P0103
MAF circuit low / high (MAF_DEBOUNCE_TASKS readings out of range). Any oxygen-sensor DTC turns the
fuelling open loop (trim 0); a MAF DTC substitutes the speed-density estimate and closes the EGR valve.
Calibration values are the bench's own.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from server.sim.si_engine import model as md
from server.sim.si_engine import params as pm
from server.sim.si_engine import sensors as sn

TASK_S = 0.01
IDLE_EVERY_TASKS = 2
DIAGNOSIS_EVERY_TASKS = 10

PEDAL_IDLE = 0.02
THROTTLE_PER_PEDAL_DEG = 25.0
THROTTLE_RATE_DEG_S = 60.0
DASHPOT_RATE_DEG_S = 12.0  # tip-out: the demand closes this slowly (a dashpot), so idle is caught
IDLE_TARGET_RPM = 900.0
ISC_KP_DEG_PER_RPM = 0.005
ISC_KI_DEG_PER_RPM_S = 0.01
ISC_RANGE_DEG = (0.0, 8.0)
SPARK_IDLE_DEG = 15.0
SPARK_ISC_DEG_PER_RPM = 0.03
SPARK_RANGE_DEG = (0.0, 40.0)
KNOCK_RETARD_DEG_PER_G = 60.0  # retard from MBT above KNOCK_CHARGE_G of air charge
KNOCK_CHARGE_G = 0.18
CLOSED_LOOP_AFTER_S = 2.0
FUEL_JUMP = 0.015
O2_HYSTERESIS_V = 0.06  # twice the sensor's noise amplitude
FUEL_RAMP_PER_S = 0.08
TRIM_LIMIT = 0.25
EGR_MAX = 0.5
O2_STUCK_S = 4.0
O2_SLOW_WINDOW_S = 10.0  # the slow-response monitor counts switches over windows this long, off idle
O2_SLOW_MIN_SWITCHES = 60  # fewer in a window: slow (healthy above 1500 rpm: 100 to 150, slow: about 40)
O2_SLOW_MIN_RPM = 1500.0  # the monitor runs in closed loop off idle above this speed (the cycle's rate
                          # follows the induction-to-exhaust delay, so with the speed)
MANIFOLD_GAIN_BAR_PER_G = 0.41328  # the ECU's copy of RT/V_m, for the MAF's manifold-filling correction
MAF_LOW_V = 0.25
MAF_HIGH_V = 4.75
MAF_DEBOUNCE_TASKS = 5

E_TIME_S = 0
E_THROTTLE_DEMAND_DEG = 1
E_ISC_DEG = 2
E_TRIM = 3
E_O2_RICH = 4
E_WINDOW_START_S = 5  # the slow-response monitor's window
E_WINDOW_SWITCHES = 6
E_SWITCHES = 7
E_LAST_RICH_S = 8
E_LAST_LEAN_S = 9
E_MAF_LOW_COUNT = 10
E_MAF_HIGH_COUNT = 11
E_CLOSED_LOOP = 12
E_AIR_FLOW_EST_G_S = 13
E_SPARK_DEG = 14
E_FUEL_G = 15
E_THROTTLE_CMD_DEG = 16
E_EGR_CMD = 17
E_IDLE = 18
E_O2_V = 19
E_MAF_V = 20
E_TASKS = 21
E_SPARK_ISC_DEG = 22
E_MAP_PREV_BAR = 23
E_DTC_BASE = 24
DTC_P0131, DTC_P0132, DTC_P0133, DTC_P0102, DTC_P0103 = 0, 1, 2, 3, 4
DTC_CODES = ("P0131", "P0132", "P0133", "P0102", "P0103")
E_SIZE = E_DTC_BASE + len(DTC_CODES)

SPARK_SPEEDS_RPM = np.array([600.0, 1000.0, 1500.0, 2000.0, 3000.0, 4000.0, 5000.0, 6000.0])
SPARK_CHARGES_G = np.array([0.02, 0.06, 0.10, 0.14, 0.18, 0.22, 0.26, 0.30])


def spark_map() -> np.ndarray:
    """The spark map over (speed, air charge): MBT of the torque regression, retarded at high charge for
    knock, limited to SPARK_RANGE_DEG."""
    table = np.empty((SPARK_SPEEDS_RPM.size, SPARK_CHARGES_G.size))
    for i, rpm in enumerate(SPARK_SPEEDS_RPM):
        for j, charge in enumerate(SPARK_CHARGES_G):
            mbt = md.mbt_spark_deg(charge, rpm / md.RPM_PER_RAD_S)
            retard = KNOCK_RETARD_DEG_PER_G * max(charge - KNOCK_CHARGE_G, 0.0)
            table[i, j] = min(max(mbt - retard, SPARK_RANGE_DEG[0]), SPARK_RANGE_DEG[1])
    return table


def new_state() -> np.ndarray:
    """The ECU's state at power-on."""
    e = np.zeros(E_SIZE)
    e[E_O2_RICH] = -1.0  # no reading yet
    return e


@njit(cache=True, nogil=True)
def _interp_index(value: float, axis) -> tuple[int, float]:
    n = axis.shape[0]
    if value <= axis[0]:
        return 0, 0.0
    if value >= axis[n - 1]:
        return n - 2, 1.0
    i = 0
    while axis[i + 1] < value:
        i += 1
    return i, (value - axis[i]) / (axis[i + 1] - axis[i])


@njit(cache=True, nogil=True)
def map_lookup(table, speeds, charges, rpm: float, charge: float) -> float:
    """Bilinear lookup, clamped at the axes' ends."""
    i, a = _interp_index(rpm, speeds)
    j, b = _interp_index(charge, charges)
    low = table[i, j] * (1.0 - b) + table[i, j + 1] * b
    high = table[i + 1, j] * (1.0 - b) + table[i + 1, j + 1] * b
    return low * (1.0 - a) + high * a


@njit(cache=True, nogil=True)
def _set_dtc(e, code: int) -> None:
    e[E_DTC_BASE + code] = 1.0


@njit(cache=True, nogil=True)
def dtc_mask(e) -> int:
    """The latched DTCs as a bit mask, bit i for DTC_CODES[i]."""
    mask = 0
    for i in range(len(DTC_CODES)):
        if e[E_DTC_BASE + i] > 0.5:
            mask |= 1 << i
    return mask


@njit(cache=True, nogil=True)
def _o2_faulted(e) -> bool:
    return e[E_DTC_BASE + DTC_P0131] + e[E_DTC_BASE + DTC_P0132] + e[E_DTC_BASE + DTC_P0133] > 0.5


@njit(cache=True, nogil=True)
def _maf_faulted(e) -> bool:
    return e[E_DTC_BASE + DTC_P0102] + e[E_DTC_BASE + DTC_P0103] > 0.5


@njit(cache=True, nogil=True)
def _fuel_trim(e, o2_v: float, t: float) -> None:
    """Jump-and-ramp PI on the switching sensor, and the switch timing the monitors use. The sensor reads
    rich above the threshold plus O2_HYSTERESIS_V and lean below it less that: its noise cannot chatter."""
    rich = e[E_O2_RICH]
    if rich < 0.0:
        rich = 1.0 if o2_v > sn.O2_THRESHOLD_V else 0.0
    elif o2_v > sn.O2_THRESHOLD_V + O2_HYSTERESIS_V:
        rich = 1.0
    elif o2_v < sn.O2_THRESHOLD_V - O2_HYSTERESIS_V:
        rich = 0.0
    if rich > 0.5:
        e[E_LAST_RICH_S] = t
    else:
        e[E_LAST_LEAN_S] = t
    switched = e[E_O2_RICH] >= 0.0 and rich != e[E_O2_RICH]
    if switched:
        e[E_SWITCHES] += 1.0
        e[E_WINDOW_SWITCHES] += 1.0
    e[E_O2_RICH] = rich
    closed = t >= CLOSED_LOOP_AFTER_S and not _o2_faulted(e)
    e[E_CLOSED_LOOP] = 1.0 if closed else 0.0
    if not closed:
        e[E_TRIM] = 0.0
        return
    trim = e[E_TRIM]
    if switched:
        trim += -FUEL_JUMP if rich > 0.5 else FUEL_JUMP
    else:
        trim += (-FUEL_RAMP_PER_S if rich > 0.5 else FUEL_RAMP_PER_S) * TASK_S
    e[E_TRIM] = min(max(trim, -TRIM_LIMIT), TRIM_LIMIT)


@njit(cache=True, nogil=True)
def _o2_monitors(e, t: float, rpm: float) -> None:
    """Stuck lean, stuck rich: in closed loop; slow response: in closed loop, off idle, above
    O2_SLOW_MIN_RPM, where its window restarts whenever those do not hold (every 100 ms)."""
    if e[E_CLOSED_LOOP] < 0.5 or e[E_IDLE] > 0.5 or rpm < O2_SLOW_MIN_RPM:
        e[E_WINDOW_START_S] = t
        e[E_WINDOW_SWITCHES] = 0.0
    if e[E_CLOSED_LOOP] < 0.5:
        return
    since = t - CLOSED_LOOP_AFTER_S
    if since >= O2_STUCK_S and t - e[E_LAST_RICH_S] >= O2_STUCK_S:
        _set_dtc(e, DTC_P0131)
    elif since >= O2_STUCK_S and t - e[E_LAST_LEAN_S] >= O2_STUCK_S:
        _set_dtc(e, DTC_P0132)
    elif t - e[E_WINDOW_START_S] >= O2_SLOW_WINDOW_S - 1e-9:
        if e[E_WINDOW_SWITCHES] < O2_SLOW_MIN_SWITCHES:
            _set_dtc(e, DTC_P0133)
        e[E_WINDOW_START_S] = t
        e[E_WINDOW_SWITCHES] = 0.0


@njit(cache=True, nogil=True)
def _maf_check(e, maf_v: float) -> None:
    """Out-of-range MAF readings, debounced."""
    e[E_MAF_LOW_COUNT] = e[E_MAF_LOW_COUNT] + 1.0 if maf_v < MAF_LOW_V else 0.0
    e[E_MAF_HIGH_COUNT] = e[E_MAF_HIGH_COUNT] + 1.0 if maf_v > MAF_HIGH_V else 0.0
    if e[E_MAF_LOW_COUNT] >= MAF_DEBOUNCE_TASKS:
        _set_dtc(e, DTC_P0102)
    if e[E_MAF_HIGH_COUNT] >= MAF_DEBOUNCE_TASKS:
        _set_dtc(e, DTC_P0103)


@njit(cache=True, nogil=True)
def ecu_task(e, s, pedal: float, spark_table, spark_speeds, spark_charges, u) -> None:
    """One 10 ms task: sensor readings s (sensors.S_*) and the pedal in, actuator commands into u."""
    t = e[E_TIME_S]
    k = int(e[E_TASKS])
    speed = max(s[sn.S_SPEED_RAD_S], 1.0)
    rpm = speed * md.RPM_PER_RAD_S
    e[E_O2_V] = s[sn.S_O2_V]
    e[E_MAF_V] = s[sn.S_MAF_V]

    # driver's throttle demand, rate limited
    target = min(max(pedal, 0.0), 1.0) * THROTTLE_PER_PEDAL_DEG
    demand = e[E_THROTTLE_DEMAND_DEG]
    demand += min(max(target - demand, -DASHPOT_RATE_DEG_S * TASK_S), THROTTLE_RATE_DEG_S * TASK_S)
    e[E_THROTTLE_DEMAND_DEG] = demand
    idle = pedal < PEDAL_IDLE
    e[E_IDLE] = 1.0 if idle else 0.0

    # idle-speed control (20 ms): PI on the throttle, P on the spark; frozen off idle
    if k % IDLE_EVERY_TASKS == 0:
        if idle:
            error = IDLE_TARGET_RPM - rpm
            dt = TASK_S * IDLE_EVERY_TASKS
            e[E_ISC_DEG] = min(max(e[E_ISC_DEG] + ISC_KI_DEG_PER_RPM_S * error * dt, ISC_RANGE_DEG[0]),
                               ISC_RANGE_DEG[1])
            e[E_SPARK_ISC_DEG] = SPARK_ISC_DEG_PER_RPM * error
        else:
            e[E_SPARK_ISC_DEG] = 0.0
    isc_p = ISC_KP_DEG_PER_RPM * (IDLE_TARGET_RPM - rpm) if idle else 0.0
    throttle = min(max(demand + e[E_ISC_DEG] + isc_p, 0.0), THROTTLE_PER_PEDAL_DEG)

    # air-flow estimate: MAF, or the speed-density substitute after a MAF DTC
    _maf_check(e, s[sn.S_MAF_V])
    if _maf_faulted(e):
        air = md.pumping_flow_g_s(speed, s[sn.S_MAP_BAR])
    else:  # the MAF's flow less what fills the manifold (its pressure's rise over the task)
        rise = 0.0 if k == 0 else s[sn.S_MAP_BAR] - e[E_MAP_PREV_BAR]
        filling = rise / (MANIFOLD_GAIN_BAR_PER_G * TASK_S)
        air = max((s[sn.S_MAF_V] - sn.MAF_V_OFFSET) / sn.MAF_V_PER_G_S - filling, 0.0)
    e[E_MAP_PREV_BAR] = s[sn.S_MAP_BAR]
    e[E_AIR_FLOW_EST_G_S] = air
    cylinder_air = air * md.FOUR_PI / (pm.CYLINDERS * speed)  # g per cylinder per cycle

    _fuel_trim(e, s[sn.S_O2_V], t)
    fuel = cylinder_air / pm.STOICHIOMETRIC_AFR * (1.0 + e[E_TRIM])

    # spark: the map at the regression's air charge (1.5 x the cylinder's air), idle's own base
    if idle:
        spark = SPARK_IDLE_DEG + e[E_SPARK_ISC_DEG]
    else:
        spark = map_lookup(spark_table, spark_speeds, spark_charges, rpm, cylinder_air / md.FRESH_SHARE)
    spark = min(max(spark, SPARK_RANGE_DEG[0]), SPARK_RANGE_DEG[1])

    # EGR schedule: none at idle, at low speed, near full load, or without a MAF
    egr = 0.0
    if not idle and not _maf_faulted(e):
        egr = EGR_MAX * min(max((rpm - 1200.0) / 800.0, 0.0), 1.0) * min(
            max((0.85 - s[sn.S_MAP_BAR]) / 0.3, 0.0), 1.0)

    if k % DIAGNOSIS_EVERY_TASKS == 0:
        _o2_monitors(e, t, rpm)

    e[E_THROTTLE_CMD_DEG] = throttle
    e[E_FUEL_G] = fuel
    e[E_SPARK_DEG] = spark
    e[E_EGR_CMD] = egr
    u[md.U_THROTTLE_CMD_DEG] = throttle
    u[md.U_FUEL_G] = fuel
    u[md.U_SPARK_DEG] = spark
    u[md.U_EGR_CMD] = egr
    e[E_TASKS] = k + 1.0
    e[E_TIME_S] = (k + 1) * TASK_S


def dtc_codes(mask: int) -> list[str]:
    """The DTC codes of a mask."""
    return [code for i, code in enumerate(DTC_CODES) if mask & (1 << i)]


