"""Sensors and injection valves between the plant and the ECU.

- Crank (60-2 tooth wheel) and cam signals are read from a table of signal level against crank angle,
  as the source's signal board does (seeds/001, 3.5). The edges that fall inside a step are located on
  the crank angle's cubic Hermite interpolant through its values and rates (the engine speed) at the
  step's start and end (`hermite_crossing_alpha`): exact for a constant acceleration, fourth order in the
  step otherwise, so the tooth times carry no error of the grid the ECU would read as speed ripple.
  Without compensation they are taken on the grid (at the end of the step in which they happened).
- The ECU measures engine speed as a real one does: the time between falling edges, the 18 deg gap of the
  missing teeth found by the period ratio (sync), the speed over the last tooth and over a segment.
- Analog sensors: physical value -> sensor volts (linear 0.5..4.5 V) with seeded noise -> fault relay
  -> ADC code (12 bit over 5 V) -> the value the ECU computes back.
- Injection valves: quantity delivered by a pulse of given width at the pump pressure (orifice flow
  after an opening delay), and its inverse, which the ECU's pulse-width map uses.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from server.errors import UserInputError
from server.sim.ecu.faults import apply_sensor_fault_v
from server.sim.events.blocks import crossing_alpha

CRANK_PERIOD_DEG = 360.0
CAM_PERIOD_DEG = 720.0
MAX_EDGES_PER_STEP = 64


def tooth_wheel_table(teeth: int = 60, missing: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Signal table of a tooth wheel over 360 deg: (angle_deg, level from that angle to the next).

    Tooth k is high over [k * pitch, k * pitch + pitch/2); the last `missing` teeth are absent.
    """
    if not (teeth >= 4 and 1 <= missing < teeth - 2):
        raise UserInputError(
            f"tooth wheel needs teeth >= 4 and 1 <= missing < teeth - 2, got {teeth}-{missing}"
        )
    pitch_deg = CRANK_PERIOD_DEG / teeth
    angles, levels = [], []
    for k in range(teeth - missing):
        angles += [k * pitch_deg, k * pitch_deg + pitch_deg / 2]
        levels += [1, 0]
    return np.array(angles), np.array(levels, dtype=np.int64)


def cam_table(
    marker_start_deg: float = 630.0, marker_width_deg: float = 60.0
) -> tuple[np.ndarray, np.ndarray]:
    """Cam signal over 720 deg: one marker (high) that tells the ECU which revolution it is in.

    The default marker rises at 630 deg, in the second revolution, so the gap that follows starts the first.
    """
    if not (
        marker_start_deg >= 0.0
        and marker_start_deg + marker_width_deg < CAM_PERIOD_DEG
        and marker_width_deg > 0.0
    ):
        raise UserInputError("cam marker must lie inside [0, 720) deg with a width > 0")
    if marker_start_deg == 0.0:
        return np.array([0.0, marker_width_deg]), np.array([1, 0], dtype=np.int64)
    return (
        np.array([0.0, marker_start_deg, marker_start_deg + marker_width_deg]),
        np.array([0, 1, 0], dtype=np.int64),
    )


def table_edges(angle_deg: np.ndarray, level: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The edges of a periodic signal table: (edge angle_deg, level after the edge: 1 rising, 0 falling), in
    the table's order (its angles ascend within the period, as `tooth_wheel_table` and `cam_table` give)."""
    before = np.roll(level, 1)
    changes = level != before
    return angle_deg[changes].astype(np.float64), level[changes].astype(np.int64)


HERMITE_ITERATIONS = 3  # Newton from the linear place: quadratic, 1e-16 of a step after three
SKIP_MARGIN_DEG = 1e-6  # far above the rounding of angles below 1e4 deg (about 1e-12 deg)


@njit(cache=True, nogil=True, _nrt=False, inline="always")
def _place_event(k: int, theta_start_deg: float, end: float, event_angle_deg: np.ndarray, period_deg: float,
                 count: int, out_index: np.ndarray, out_alpha: np.ndarray) -> int:
    """Every pass of event k over (theta_start_deg, end] into the time-ordered out_index and out_alpha
    (after the `count` found before); returns the new count."""
    angle = event_angle_deg[k] + math.ceil((theta_start_deg - event_angle_deg[k]) / period_deg) * period_deg
    if angle <= theta_start_deg:
        angle += period_deg
    while angle <= end and count < out_index.shape[0]:
        alpha = crossing_alpha(theta_start_deg - angle, end - angle)
        position = count
        while position > 0 and out_alpha[position - 1] > alpha:
            out_alpha[position] = out_alpha[position - 1]
            out_index[position] = out_index[position - 1]
            position -= 1
        out_alpha[position] = alpha
        out_index[position] = k
        count += 1
        angle += period_deg
    return count


@njit(cache=True, nogil=True, _nrt=False)
def angle_events_in_step(
    theta_start_deg: float,
    theta_end_deg: float,
    event_angle_deg: np.ndarray,
    period_deg: float,
    compensate: bool,
    out_index: np.ndarray,
    out_alpha: np.ndarray,
) -> int:
    """Events at fixed angles (mod period) passed in this step, in time order; returns how many.

    The step covers crank angles (theta_start_deg, theta_end_deg]; an end below the start means the
    angle wrapped at 720 deg. out_alpha is the place in the step in [0, 1]: located by
    `crossing_alpha` with compensation, 1.0 (the grid) without.
    """
    end = theta_end_deg if theta_end_deg >= theta_start_deg else theta_end_deg + CAM_PERIOD_DEG
    span = end - theta_start_deg
    # a step turns much less than a period: an event whose gap ahead of the start (mod period) is clearly
    # beyond the step's end is skipped without the exact placement (which decides every other one)
    quick = span < period_deg - 2.0 * SKIP_MARGIN_DEG
    start_mod = theta_start_deg % period_deg
    count = 0
    for k in range(event_angle_deg.shape[0]):
        if quick:
            gap = event_angle_deg[k] - start_mod
            if gap < 0.0:
                gap += period_deg
            if span + SKIP_MARGIN_DEG < gap < period_deg - SKIP_MARGIN_DEG:
                continue
        count = _place_event(k, theta_start_deg, end, event_angle_deg, period_deg, count, out_index,
                             out_alpha)
    if not compensate:
        out_alpha[:count] = 1.0
    return count


@njit(cache=True, nogil=True, _nrt=False)
def sorted_angle_events_in_step(
    theta_start_deg: float,
    theta_end_deg: float,
    event_angle_deg: np.ndarray,
    period_deg: float,
    compensate: bool,
    out_index: np.ndarray,
    out_alpha: np.ndarray,
) -> int:
    """`angle_events_in_step` for event angles in ascending order within [0, period_deg) (a signal
    table's edges), the same events in the same order: a bisection finds the first event that is not
    clearly behind the start, and the scan stops at the first one clearly beyond the end (a tooth wheel's
    step passes one or two of its 116 edges)."""
    end = theta_end_deg if theta_end_deg >= theta_start_deg else theta_end_deg + CAM_PERIOD_DEG
    span = end - theta_start_deg
    n = event_angle_deg.shape[0]
    if not span < period_deg - 2.0 * SKIP_MARGIN_DEG:
        return angle_events_in_step(theta_start_deg, theta_end_deg, event_angle_deg, period_deg, compensate,
                                    out_index, out_alpha)
    # the events angle_events_in_step does not skip lie within [start - margin, start + span + margin]
    # (mod period): a circular run from the first event at or after start - margin
    low = theta_start_deg % period_deg - SKIP_MARGIN_DEG
    if low < 0.0:
        low += period_deg
    first, last = 0, n
    while first < last:
        middle = (first + last) // 2
        if event_angle_deg[middle] < low:
            first = middle + 1
        else:
            last = middle
    reach = span + 2.0 * SKIP_MARGIN_DEG
    run = 0  # events in the run
    while run < n:
        k = first + run
        gap = event_angle_deg[k - n if k >= n else k] - low
        if gap < 0.0:
            gap += period_deg
        if gap > reach:
            break
        run += 1
    # in index order, as angle_events_in_step visits them (the part past the wrap first)
    count = 0
    for k in range(first + run - n):
        count = _place_event(k, theta_start_deg, end, event_angle_deg, period_deg, count, out_index,
                             out_alpha)
    for k in range(first, min(first + run, n)):
        count = _place_event(k, theta_start_deg, end, event_angle_deg, period_deg, count, out_index,
                             out_alpha)
    if not compensate:
        out_alpha[:count] = 1.0
    return count


@njit(cache=True, nogil=True)
def hermite_crossing_alpha(
    theta_start_deg: float, theta_end_deg: float, rate_start_deg: float, rate_end_deg: float,
    linear_alpha: float,
) -> float:
    """Place in the step, in [0, 1], where the crank angle passes the angle at `linear_alpha` of the step's
    span, on the cubic Hermite interpolant through the angle and its rate (deg per step) at both ends.

    Newton's method from the linear place; the linear place stands where the cubic is not monotone over the
    step (the engine stopping or turning back), since the cubic's root is then no better defined."""
    span = theta_end_deg - theta_start_deg
    if span <= 0.0 or rate_start_deg <= 0.0 or rate_end_deg <= 0.0:
        return linear_alpha
    if rate_start_deg > 3.0 * span or rate_end_deg > 3.0 * span:  # Fritsch-Carlson: monotone below 3
        return linear_alpha
    target = linear_alpha * span
    c2 = 3.0 * span - 2.0 * rate_start_deg - rate_end_deg
    c3 = rate_start_deg + rate_end_deg - 2.0 * span
    s = linear_alpha
    for _ in range(HERMITE_ITERATIONS):
        value = ((c3 * s + c2) * s + rate_start_deg) * s - target
        slope = (3.0 * c3 * s + 2.0 * c2) * s + rate_start_deg
        if slope <= 0.0:
            return linear_alpha
        s -= value / slope
    if s < 0.0:
        return 0.0
    if s > 1.0:
        return 1.0
    return s


# Tooth speed meter state: float and int slots.
F_LAST_EDGE_S, F_LAST_PERIOD_S, F_TOOTH_SPEED_RPM, F_SEGMENT_SPEED_RPM = 0, 1, 2, 3
METER_RING = 64
F_RING_PERIOD = 4
F_RING_ANGLE = F_RING_PERIOD + METER_RING
METER_FLOATS = F_RING_ANGLE + METER_RING
I_EDGES, I_SYNCED, I_TOOTH, I_RING_POS, I_RING_COUNT, I_SYNC_LOSSES, I_CAM_SEEN, I_REVOLUTION = range(8)
METER_INTS = 8


@dataclass(frozen=True)
class ToothSpeedMeterParams:
    """The ECU's speed measurement: wheel geometry, gap detection ratio and the averaging segment."""

    teeth: int = 60
    missing: int = 2
    gap_ratio: float = 2.0
    segment_deg: float = 90.0
    stall_s: float = 0.25

    def compile(self) -> np.ndarray:
        if not (1.2 <= self.gap_ratio <= self.missing + 0.8):
            raise UserInputError(
                f"gap_ratio must be within [1.2, {self.missing + 0.8}], got {self.gap_ratio}"
            )
        if not (0.0 < self.segment_deg <= 180.0):
            raise UserInputError(f"segment_deg must be within (0, 180], got {self.segment_deg}")
        return np.array(
            [self.teeth, self.missing, self.gap_ratio, self.segment_deg, self.stall_s], dtype=np.float64
        )


def new_meter_state() -> tuple[np.ndarray, np.ndarray]:
    """Fresh meter state (not synchronised): (float array, int array)."""
    meter_f = np.zeros(METER_FLOATS)
    meter_f[F_LAST_EDGE_S] = np.nan
    return meter_f, np.zeros(METER_INTS, dtype=np.int64)


# _nrt=False on the kernels the closed loop calls per step or per crank event: they allocate nothing, so
# they run without numba's reference counting on each array argument and view
@njit(cache=True, nogil=True, _nrt=False)
def tooth_meter_falling_edge(
    params: np.ndarray, meter_f: np.ndarray, meter_i: np.ndarray, t_s: float
) -> None:
    """Take one falling crank edge at time t_s: period, gap detection and sync, tooth and segment speed."""
    teeth = int(params[0])
    missing = int(params[1])
    pitch_deg = CRANK_PERIOD_DEG / teeth
    last = meter_f[F_LAST_EDGE_S]
    meter_f[F_LAST_EDGE_S] = t_s
    meter_i[I_EDGES] += 1
    if math.isnan(last):
        return
    period = t_s - last
    if period <= 0.0:
        return
    angle = pitch_deg
    previous = meter_f[F_LAST_PERIOD_S]
    if previous > 0.0 and period > params[2] * previous:
        angle = pitch_deg * (missing + 1)
        if meter_i[I_SYNCED] == 1 and meter_i[I_TOOTH] != teeth - missing - 1:
            meter_i[I_SYNC_LOSSES] += 1
        meter_i[I_SYNCED] = 1
        meter_i[I_TOOTH] = 0
        meter_i[I_REVOLUTION] = 1 - meter_i[I_REVOLUTION]
    else:
        meter_i[I_TOOTH] += 1
        if meter_i[I_SYNCED] == 1 and meter_i[I_TOOTH] > teeth - missing - 1:
            meter_i[I_SYNC_LOSSES] += 1
            meter_i[I_SYNCED] = 0
    meter_f[F_LAST_PERIOD_S] = period
    position = meter_i[I_RING_POS]
    meter_f[F_RING_PERIOD + position] = period
    meter_f[F_RING_ANGLE + position] = angle
    meter_i[I_RING_POS] = (position + 1) % METER_RING
    meter_i[I_RING_COUNT] = min(meter_i[I_RING_COUNT] + 1, METER_RING)
    meter_f[F_TOOTH_SPEED_RPM] = angle / period / 6.0
    total_angle = 0.0
    total_time = 0.0
    for back in range(meter_i[I_RING_COUNT]):
        slot = (position - back) % METER_RING
        total_angle += meter_f[F_RING_ANGLE + slot]
        total_time += meter_f[F_RING_PERIOD + slot]
        if total_angle >= params[3] - 1e-9:
            break
    meter_f[F_SEGMENT_SPEED_RPM] = total_angle / total_time / 6.0


@njit(cache=True, nogil=True, _nrt=False)
def crank_sensor_step(
    theta_start_deg: float,
    theta_end_deg: float,
    speed_start_rpm: float,
    speed_end_rpm: float,
    step: int,
    step_s: float,
    compensate: bool,
    crank_edge_angle_deg: np.ndarray,
    crank_edge_level: np.ndarray,
    cam_edge_angle_deg: np.ndarray,
    cam_edge_level: np.ndarray,
    params: np.ndarray,
    meter_f: np.ndarray,
    meter_i: np.ndarray,
    scratch_index: np.ndarray,
    scratch_alpha: np.ndarray,
) -> int:
    """One base step (step n covers ((n-1) dt, n dt]) of crank wheel and cam into the ECU's speed meter;
    the engine speeds at the step's ends place its crank edges (`hermite_crossing_alpha`). The edges are
    `table_edges` of the wheel's and the cam's tables: ascending angles within their periods.

    Returns the number of falling crank edges taken. A rising cam edge marks the second revolution.
    With no crank edge for `stall_s` the meter reads 0 and loses sync.
    """
    cams = sorted_angle_events_in_step(
        theta_start_deg,
        theta_end_deg,
        cam_edge_angle_deg,
        CAM_PERIOD_DEG,
        compensate,
        scratch_index,
        scratch_alpha,
    )
    for e in range(cams):
        if cam_edge_level[scratch_index[e]] == 1:
            meter_i[I_CAM_SEEN] = 1
            meter_i[I_REVOLUTION] = 1
    count = sorted_angle_events_in_step(
        theta_start_deg,
        theta_end_deg,
        crank_edge_angle_deg,
        CRANK_PERIOD_DEG,
        compensate,
        scratch_index,
        scratch_alpha,
    )
    falling = 0
    deg_per_step_per_rpm = 6.0 * step_s
    end = theta_end_deg if theta_end_deg >= theta_start_deg else theta_end_deg + CAM_PERIOD_DEG
    for e in range(count):
        if crank_edge_level[scratch_index[e]] == 0:
            alpha = scratch_alpha[e]
            if compensate:
                alpha = hermite_crossing_alpha(theta_start_deg, end, speed_start_rpm * deg_per_step_per_rpm,
                                               speed_end_rpm * deg_per_step_per_rpm, alpha)
            tooth_meter_falling_edge(params, meter_f, meter_i, (step - 1 + alpha) * step_s)
            falling += 1
    last = meter_f[F_LAST_EDGE_S]
    if falling == 0 and not math.isnan(last) and step * step_s - last > params[4]:
        meter_f[F_TOOTH_SPEED_RPM] = 0.0
        meter_f[F_SEGMENT_SPEED_RPM] = 0.0
        meter_f[F_LAST_PERIOD_S] = 0.0
        meter_f[F_LAST_EDGE_S] = np.nan
        meter_i[I_SYNCED] = 0
        meter_i[I_CAM_SEEN] = 0
        meter_i[I_RING_COUNT] = 0
    return falling


@njit(cache=True, nogil=True, _nrt=False)
def crank_sensor_chunk(
    theta_deg: np.ndarray,
    speed_rpm: np.ndarray,
    first_step: int,
    step_s: float,
    compensate: bool,
    crank_edge_angle_deg: np.ndarray,
    crank_edge_level: np.ndarray,
    cam_edge_angle_deg: np.ndarray,
    cam_edge_level: np.ndarray,
    params: np.ndarray,
    meter_f: np.ndarray,
    meter_i: np.ndarray,
    scratch_index: np.ndarray,
    scratch_alpha: np.ndarray,
) -> int:
    """`crank_sensor_step` over a chunk: theta_deg[k] and speed_rpm[k] are the crank angle and engine speed
    at the end of step first_step - 1 + k ([0] at the chunk start), so a plant can record them per step and
    feed the meter after the chunk. Returns the falling crank edges taken."""
    falling = 0
    for k in range(1, theta_deg.shape[0]):
        falling += crank_sensor_step(
            theta_deg[k - 1],
            theta_deg[k],
            speed_rpm[k - 1],
            speed_rpm[k],
            first_step + k - 1,
            step_s,
            compensate,
            crank_edge_angle_deg,
            crank_edge_level,
            cam_edge_angle_deg,
            cam_edge_level,
            params,
            meter_f,
            meter_i,
            scratch_index,
            scratch_alpha,
        )
    return falling


@njit(cache=True, nogil=True)
def meter_crank_angle_deg(params: np.ndarray, meter_i: np.ndarray) -> float:
    """The ECU's crank angle (0..720 deg) at the last falling edge; -1 until wheel sync and cam are seen."""
    if meter_i[I_SYNCED] == 0 or meter_i[I_CAM_SEEN] == 0:
        return -1.0
    pitch_deg = CRANK_PERIOD_DEG / params[0]
    return meter_i[I_REVOLUTION] * CRANK_PERIOD_DEG + meter_i[I_TOOTH] * pitch_deg + pitch_deg / 2.0


# Analog sensors -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AnalogSensorSpec:
    """One analog input: physical range mapped linearly onto v_low..v_high volts, noise, open-wire level."""

    name: str
    low: float
    high: float
    noise_std: float
    open_circuit_v: float
    v_low: float = 0.5
    v_high: float = 4.5

    @property
    def volts_per_unit(self) -> float:
        return (self.v_high - self.v_low) / (self.high - self.low)


DEFAULT_ANALOG_SENSORS: tuple[AnalogSensorSpec, ...] = (
    AnalogSensorSpec("charge_air_pressure_bar", 0.5, 4.0, 0.003, 0.0),
    AnalogSensorSpec("charge_air_temperature_degc", -40.0, 150.0, 0.15, 5.0),
    AnalogSensorSpec("fuel_temperature_degc", -40.0, 150.0, 0.15, 5.0),
    AnalogSensorSpec("coolant_temperature_degc", -40.0, 150.0, 0.15, 5.0),
    AnalogSensorSpec("pedal", 0.0, 1.0, 0.0015, 0.0),
    AnalogSensorSpec("pedal_redundant", 0.0, 1.0, 0.0015, 0.0, v_low=0.25, v_high=2.25),
    AnalogSensorSpec("vehicle_speed_kmh", 0.0, 150.0, 0.05, 0.0),
)
ADC_BITS = 12
ADC_REFERENCE_V = 5.0
SUPPLY_V = 5.0


class AnalogSensors:
    """A set of analog inputs compiled to arrays; `read` samples them all (plant -> faults -> ADC -> ECU)."""

    def __init__(self, specs: Sequence[AnalogSensorSpec] = DEFAULT_ANALOG_SENSORS, seed: int = 1) -> None:
        if not 1 <= seed < 2**31 - 1:
            raise UserInputError(f"seed must be within [1, {2**31 - 2}], got {seed}")
        self.specs = tuple(specs)
        self.names = tuple(spec.name for spec in self.specs)
        self.params = np.array(
            [
                [s.low, s.high, s.v_low, s.v_high, s.noise_std * s.volts_per_unit, s.open_circuit_v]
                for s in self.specs
            ]
        )
        self.rng_state = np.array([seed], dtype=np.int64)
        n = len(self.specs)
        self.voltage_v = np.zeros(n)
        self.code = np.zeros(n, dtype=np.int64)
        self.value = np.zeros(n)

    def read(
        self, physical: np.ndarray, fault_kind: np.ndarray, fault_value: np.ndarray, stuck_v: np.ndarray
    ) -> np.ndarray:
        """Sample every input (physical values in `names` order); returns the values the ECU computes."""
        if physical.shape != (len(self.names),):
            raise UserInputError(
                f"physical sensor values must have shape ({len(self.names)},), got {physical.shape}"
            )
        sample_analog_sensors(
            physical,
            self.params,
            fault_kind,
            fault_value,
            stuck_v,
            self.rng_state,
            ADC_BITS,
            ADC_REFERENCE_V,
            SUPPLY_V,
            self.voltage_v,
            self.code,
            self.value,
        )
        return self.value


@njit(cache=True, nogil=True)
def next_uniform(rng_state: np.ndarray) -> float:
    """Park-Miller minimal standard generator (exact in int64, so numba and Python agree bit for bit)."""
    rng_state[0] = (rng_state[0] * 48271) % 2147483647
    return rng_state[0] / 2147483647.0


@njit(cache=True, nogil=True)
def next_normal(rng_state: np.ndarray) -> float:
    """A standard normal draw by Box-Muller from two uniforms."""
    u1 = next_uniform(rng_state)
    u2 = next_uniform(rng_state)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@njit(cache=True, nogil=True)
def sample_analog_sensors(
    physical: np.ndarray,
    params: np.ndarray,
    fault_kind: np.ndarray,
    fault_value: np.ndarray,
    stuck_v: np.ndarray,
    rng_state: np.ndarray,
    adc_bits: int,
    adc_reference_v: float,
    supply_v: float,
    out_voltage_v: np.ndarray,
    out_code: np.ndarray,
    out_value: np.ndarray,
) -> None:
    """Sensor volts with noise, the fault relay, the ADC and the ECU's conversion back, for every input.

    params[i] = (low, high, v_low, v_high, noise_std_v, open_circuit_v); fault_value in physical units.
    A STUCK relay whose stuck_v is NaN freezes the voltage of this sample.
    """
    full_scale = 2**adc_bits - 1
    for i in range(physical.shape[0]):
        low, high, v_low, v_high, noise_v, open_v = params[i]
        gain = (v_high - v_low) / (high - low)
        clean_v = v_low + (physical[i] - low) * gain + noise_v * next_normal(rng_state)
        if fault_kind[i] == 4 and math.isnan(stuck_v[i]):
            stuck_v[i] = clean_v
        draw = next_normal(rng_state) if fault_kind[i] == 6 else 0.0
        pin_v = apply_sensor_fault_v(
            clean_v, fault_kind[i], fault_value[i] * gain, stuck_v[i], open_v, supply_v, draw
        )
        code = math.floor(pin_v / adc_reference_v * full_scale + 0.5)
        code = min(max(code, 0), full_scale)
        out_code[i] = code
        out_voltage_v[i] = code * adc_reference_v / full_scale
        out_value[i] = low + (out_voltage_v[i] - v_low) / gain


# Injection valves -----------------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def injected_quantity_mg(
    pulse_width_ms: float,
    pressure_bar: float,
    flow_area_mm2: float,
    opening_delay_ms: float,
    fuel_density_kg_m3: float,
) -> float:
    """Fuel delivered by one pulse: orifice flow rho * CdA * sqrt(2 dp / rho) over the open time."""
    open_ms = pulse_width_ms - opening_delay_ms
    if open_ms <= 0.0 or pressure_bar <= 0.0:
        return 0.0
    mass_flow_kg_s = flow_area_mm2 * 1e-6 * math.sqrt(2.0 * fuel_density_kg_m3 * pressure_bar * 1e5)
    return mass_flow_kg_s * open_ms * 1e3


@njit(cache=True, nogil=True)
def pulse_width_for_quantity_ms(
    quantity_mg: float,
    pressure_bar: float,
    flow_area_mm2: float,
    opening_delay_ms: float,
    fuel_density_kg_m3: float,
) -> float:
    """The pulse width that delivers `quantity_mg` (inverse of `injected_quantity_mg`); 0 for no fuel."""
    if quantity_mg <= 0.0 or pressure_bar <= 0.0:
        return 0.0
    mass_flow_kg_s = flow_area_mm2 * 1e-6 * math.sqrt(2.0 * fuel_density_kg_m3 * pressure_bar * 1e5)
    return opening_delay_ms + quantity_mg * 1e-3 / mass_flow_kg_s


@dataclass(frozen=True)
class InjectionValveParams:
    """The real valves' hydraulics (the ECU's own map may differ by calibration)."""

    flow_area_mm2: float = 0.25
    opening_delay_ms: float = 0.25
    fuel_density_kg_m3: float = 830.0


@njit(cache=True, nogil=True, _nrt=False)
def injection_valves(
    pulse_width_ms: np.ndarray,
    pressure_bar: np.ndarray,
    enabled: np.ndarray,
    flow_area_mm2: float,
    opening_delay_ms: float,
    fuel_density_kg_m3: float,
    out_quantity_mg: np.ndarray,
    out_current_seen: np.ndarray,
) -> None:
    """Per cylinder: quantity injected and whether the ECU sees valve current (none when switched off)."""
    for i in range(pulse_width_ms.shape[0]):
        if enabled[i] == 0:
            out_quantity_mg[i] = 0.0
            out_current_seen[i] = 0
        else:
            out_quantity_mg[i] = injected_quantity_mg(
                pulse_width_ms[i], pressure_bar[i], flow_area_mm2, opening_delay_ms, fuel_density_kg_m3
            )
            out_current_seen[i] = 1 if pulse_width_ms[i] > 0.0 else 0
