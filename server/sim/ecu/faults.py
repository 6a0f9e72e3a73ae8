"""Fault relays and the ECU's diagnosis: sensor and injector faults, plausibility checks, DTCs, limp-home.

As on the source's bench (seeds/001, 3.5), relays sit between a sensor and the ECU input: a wire cut
(the input then reads its pull-up or pull-down level), a short to ground or to the 5 V supply, a stuck
signal, an offset and added noise; an injection valve can be switched off. The ECU sees only volts and
ADC codes and diagnoses them as a real one does: range (a healthy sensor stays within 0.25..4.75 V),
rate of change, a frozen code (a live sensor always flickers by an LSB or more), and a cross-check with a
redundant signal where one exists. A detection counts up a debounce counter and health counts it down;
a full counter confirms the DTC, an empty one clears it, and both instants are recorded. While a check
is pending the ECU holds the last plausible value; once confirmed it uses the substitute value and,
for sensors that need it, limp-home.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numba import njit

from server.errors import UserInputError


class SensorFault(IntEnum):
    """What a relay does to a sensor line; `value` is in the sensor's physical unit for OFFSET/NOISE."""

    NONE = 0
    OPEN_CIRCUIT = 1
    SHORT_TO_GROUND = 2
    SHORT_TO_SUPPLY = 3
    STUCK = 4
    OFFSET = 5
    NOISE = 6


FAULT_KIND_NAMES = {kind.name.lower(): kind for kind in SensorFault if kind != SensorFault.NONE}
INJECTOR_OFF = "injector_off"


@njit(cache=True, nogil=True)
def apply_sensor_fault_v(
    clean_v: float,
    kind: int,
    value_v: float,
    stuck_v: float,
    open_circuit_v: float,
    supply_v: float,
    normal_draw: float,
) -> float:
    """The voltage at the ECU pin with the relay in state `kind` (value_v in volts, normal_draw ~ N(0, 1))."""
    if kind == 1:
        return open_circuit_v
    if kind == 2:
        return 0.0
    if kind == 3:
        return supply_v
    if kind == 4:
        return stuck_v
    if kind == 5:
        return clean_v + value_v
    if kind == 6:
        return clean_v + value_v * normal_draw
    return clean_v


class FaultRelays:
    """Run-time fault state as arrays (a snapshot is a copy): one relay per sensor, one switch per valve."""

    def __init__(self, sensor_names: Sequence[str], cylinders: int) -> None:
        self.sensor_names = tuple(sensor_names)
        self.cylinders = cylinders
        n = len(self.sensor_names)
        self.kind = np.zeros(n, dtype=np.int64)
        self.value = np.zeros(n, dtype=np.float64)
        self.stuck_v = np.full(n, np.nan)
        self.injector_enabled = np.ones(cylinders, dtype=np.int64)

    def sensor_index(self, name: str) -> int:
        try:
            return self.sensor_names.index(name)
        except ValueError:
            raise UserInputError(f"unknown sensor {name!r}; known: {list(self.sensor_names)}") from None

    def switch_sensor(self, name: str, kind: SensorFault, value: float = 0.0) -> None:
        """Put a sensor's relay in `kind`; STUCK freezes the voltage of the next sample (NaN until then)."""
        index = self.sensor_index(name)
        if not math.isfinite(value):
            raise UserInputError(f"fault value for {name} must be finite, got {value}")
        if kind == SensorFault.NOISE and value <= 0.0:
            raise UserInputError(f"noise fault on {name} needs a standard deviation > 0, got {value}")
        self.kind[index] = int(kind)
        self.value[index] = value
        self.stuck_v[index] = np.nan

    def switch_injector(self, cylinder: int, enabled: bool) -> None:
        """Switch injection valve `cylinder` (1-based, as on the engine) on or off."""
        if not 1 <= cylinder <= self.cylinders:
            raise UserInputError(f"cylinder must be within [1, {self.cylinders}], got {cylinder}")
        self.injector_enabled[cylinder - 1] = 1 if enabled else 0

    def snapshot(self) -> tuple[np.ndarray, ...]:
        return self.kind.copy(), self.value.copy(), self.stuck_v.copy(), self.injector_enabled.copy()

    def restore(self, snapshot: tuple[np.ndarray, ...]) -> None:
        self.kind[:], self.value[:], self.stuck_v[:], self.injector_enabled[:] = snapshot


@dataclass(frozen=True)
class ScheduledFault:
    """A fault from a profile: `target` is a sensor name or `cylN`; on from start_s until end_s."""

    target: str
    kind: str
    start_s: float
    end_s: float = math.inf
    value: float = 0.0


@dataclass(frozen=True)
class FaultEvent:
    """A relay switching, as it goes into the recording."""

    time_s: float
    target: str
    kind: str
    value: float
    active: bool


def check_fault(target: str, kind: str, value: float, relays: FaultRelays, where: str) -> None:
    """Refuse a fault the relays cannot make, naming `where` it came from, the field and what is allowed."""
    if kind == INJECTOR_OFF:
        if not (target.startswith("cyl") and target[3:].isdigit()):
            raise UserInputError(f"{where}: target of injector_off must be cyl1..cyl{relays.cylinders}")
        if not 1 <= int(target[3:]) <= relays.cylinders:
            raise UserInputError(f"{where}: cylinder must be within [1, {relays.cylinders}], got {target}")
    elif kind in FAULT_KIND_NAMES:
        relays.sensor_index(target)
        if not math.isfinite(value):
            raise UserInputError(f"{where}: value must be finite, got {value}")
        if kind == "noise" and value <= 0.0:
            raise UserInputError(f"{where}: noise needs value (standard deviation) > 0, got {value}")
    else:
        allowed = sorted([*FAULT_KIND_NAMES, INJECTOR_OFF])
        raise UserInputError(f"{where}: kind must be one of {allowed}, got {kind!r}")


def switch_fault(
    relays: FaultRelays, time_s: float, target: str, kind: str, value: float = 0.0, active: bool = True
) -> FaultEvent:
    """Switch one fault on or off by name (a profile's schedule or a command at run time); returns the
    switching for the recording. Switching off a sensor fault restores the healthy line."""
    check_fault(target, kind, value, relays, f"fault on {target}")
    if kind == INJECTOR_OFF:
        relays.switch_injector(int(target[3:]), enabled=not active)
    else:
        relays.switch_sensor(
            target, FAULT_KIND_NAMES[kind] if active else SensorFault.NONE, value if active else 0.0
        )
    return FaultEvent(time_s, target, kind, value, active)


class FaultSchedule:
    """Scheduled faults turned into relay switchings at whole base steps."""

    def __init__(self, faults: Sequence[ScheduledFault], relays: FaultRelays, step_s: float) -> None:
        self.step_s = step_s
        self._switchings: list[tuple[int, int, ScheduledFault, bool]] = []
        for number, fault in enumerate(faults):
            where = f"fault {number + 1} ({fault.target})"
            check_fault(fault.target, fault.kind, fault.value, relays, where)
            if not (math.isfinite(fault.start_s) and fault.start_s >= 0.0 and fault.end_s > fault.start_s):
                raise UserInputError(
                    f"{where}: need 0 <= start_s < end_s, got {fault.start_s}..{fault.end_s}"
                )
            self._switchings.append((round(fault.start_s / step_s), number, fault, True))
            if math.isfinite(fault.end_s):
                self._switchings.append((round(fault.end_s / step_s), number, fault, False))
        self._switchings.sort(key=lambda item: (item[0], not item[3], item[1]))

    def next_step(self, step: int) -> int | None:
        """The first step >= `step` at which a relay switches (a chunk of plant steps ends there)."""
        later = [at for at, _, _, _ in self._switchings if at >= step]
        return min(later) if later else None

    def apply(self, step: int, relays: FaultRelays) -> list[FaultEvent]:
        """Switch the relays due at `step`; returns the switchings for the recording."""
        return [
            switch_fault(relays, step * self.step_s, fault.target, fault.kind, fault.value, active)
            for at, _, fault, active in self._switchings
            if at == step
        ]


DEBOUNCE_COUNT = 5  # samples of a detection (net of healthy ones) that confirm a DTC

# Check slots per sensor, in the order of the diagnosis arrays.
# (the redundant pedal track runs at half the voltage, 0.25..2.25 V, so its healthy window is 0.1..2.4 V)
CHECKS = ("range_low", "range_high", "rate", "frozen", "cross_check")


@dataclass(frozen=True)
class DiagnosticSpec:
    """How the ECU diagnoses one analog input (codes as SAE J2012: low, high, range/performance)."""

    sensor: str
    code_low: str
    code_high: str
    code_plausibility: str
    max_rate_per_s: float
    substitute: float
    cross_tolerance: float = math.inf
    limp_home: bool = False
    v_min_ok: float = 0.25
    v_max_ok: float = 4.75
    frozen_samples: int = 25


DEFAULT_DIAGNOSTICS: tuple[DiagnosticSpec, ...] = (
    DiagnosticSpec("charge_air_pressure_bar", "P0237", "P0238", "P0236", 20.0, 1.0, 0.3, limp_home=True),
    DiagnosticSpec("charge_air_temperature_degc", "P0112", "P0113", "P0111", 50.0, 40.0),
    DiagnosticSpec("fuel_temperature_degc", "P0182", "P0183", "P0181", 50.0, 40.0),
    DiagnosticSpec("coolant_temperature_degc", "P0117", "P0118", "P0116", 50.0, 80.0),
    DiagnosticSpec("pedal", "P2122", "P2123", "P2138", 20.0, 0.0, 0.08, limp_home=True),
    DiagnosticSpec(
        "pedal_redundant",
        "P2127",
        "P2128",
        "P2138",
        20.0,
        0.0,
        0.08,
        limp_home=True,
        v_min_ok=0.1,
        v_max_ok=2.4,
    ),
    DiagnosticSpec("vehicle_speed_kmh", "P0502", "P0503", "P0501", 100.0, 0.0, limp_home=True),
)


def injector_code(cylinder: int) -> str:
    """SAE J2012 'injector circuit open' code of cylinder 1..8 (P0201..P0208)."""
    return f"P02{cylinder:02d}"


def dtc_number(code: str) -> int:
    """The four digits of a P code read as hex, as the CAN diagnostics frame carries it (P0237 = 0x0237)."""
    return int(code[1:], 16)


@dataclass
class DtcRecord:
    """One DTC occurrence: confirmed at set_time_s, healed at clear_time_s (None while active)."""

    code: str
    source: str
    check: str
    set_time_s: float
    clear_time_s: float | None = None


@njit(cache=True, nogil=True)
def plausibility_step(
    voltage_v: np.ndarray,
    code: np.ndarray,
    value: np.ndarray,
    reference: np.ndarray,
    limits: np.ndarray,
    dt_s: float,
    last_code: np.ndarray,
    same_count: np.ndarray,
    last_value: np.ndarray,
    detected: np.ndarray,
) -> None:
    """Run every check on every input; detected[i, c] = 1 where check c of input i sees a fault.

    limits[i] = (v_min_ok, v_max_ok, max_rate_per_s, cross_tolerance, frozen_samples).
    """
    for i in range(voltage_v.shape[0]):
        low = voltage_v[i] < limits[i, 0]
        high = voltage_v[i] > limits[i, 1]
        detected[i, 0] = 1 if low else 0
        detected[i, 1] = 1 if high else 0
        in_range = not (low or high)
        if code[i] == last_code[i]:
            same_count[i] += 1
        else:
            same_count[i] = 0
        last_code[i] = code[i]
        rate = abs(value[i] - last_value[i]) / dt_s
        detected[i, 2] = 1 if in_range and not math.isnan(last_value[i]) and rate > limits[i, 2] else 0
        detected[i, 3] = 1 if in_range and same_count[i] >= limits[i, 4] else 0
        cross = not math.isnan(reference[i]) and abs(value[i] - reference[i]) > limits[i, 3]
        detected[i, 4] = 1 if in_range and cross else 0
        last_value[i] = value[i]


@njit(cache=True, nogil=True)
def debounce_step(detected: np.ndarray, counter: np.ndarray, confirmed: np.ndarray, limit: int) -> None:
    """Up/down debounce: a detection counts up, health counts down; full confirms, empty heals."""
    for i in range(detected.shape[0]):
        for k in range(detected.shape[1]):
            if detected[i, k]:
                counter[i, k] = min(counter[i, k] + 1, limit)
            else:
                counter[i, k] = max(counter[i, k] - 1, 0)
            if counter[i, k] == limit:
                confirmed[i, k] = 1
            elif counter[i, k] == 0:
                confirmed[i, k] = 0


@njit(cache=True, nogil=True)
def diagnosis_step(
    detected: np.ndarray,
    counter: np.ndarray,
    confirmed: np.ndarray,
    before: np.ndarray,
    limit: int,
    injector_commanded: np.ndarray,
    injector_current_seen: np.ndarray,
    value: np.ndarray,
    last_good: np.ndarray,
    substitutes: np.ndarray,
    used: np.ndarray,
) -> bool:
    """After `plausibility_step`: the valve checks (commanded but no current; a valve not commanded in this
    sample is not tested, so its debounce holds), the debounce, the last good
    value of each input (held while anything is suspicious) and the values to use (substitutes once
    confirmed). `before` receives the confirmations before this sample; returns True if any changed."""
    n = value.shape[0]
    for c in range(injector_commanded.shape[0]):
        for check in range(detected.shape[1]):
            detected[n + c, check] = 0
        detected[n + c, 0] = 1 if injector_commanded[c] != 0 and injector_current_seen[c] == 0 else 0
    for i in range(confirmed.shape[0]):
        for check in range(confirmed.shape[1]):
            before[i, check] = confirmed[i, check]
    debounce_step(detected[:n], counter[:n], confirmed[:n], limit)
    for c in range(injector_commanded.shape[0]):
        # a valve is tested only while commanded: in fuel cut-off (overrun, a shift) its DTC neither
        # sets nor heals
        if injector_commanded[c] != 0:
            row = n + c
            debounce_step(detected[row : row + 1], counter[row : row + 1], confirmed[row : row + 1], limit)
    changed = False
    for i in range(detected.shape[0]):
        suspicious = False
        any_confirmed = False
        for check in range(detected.shape[1]):
            changed = changed or before[i, check] != confirmed[i, check]
            suspicious = suspicious or detected[i, check] != 0 or confirmed[i, check] != 0
            any_confirmed = any_confirmed or confirmed[i, check] != 0
        if i < n:
            if not suspicious:
                last_good[i] = value[i]
            used[i] = substitutes[i] if any_confirmed else last_good[i]
    return changed


# the diagnosis summary in `Diagnostics.summary`, kept up to date by `dtc_summary_step`
D_LIMP_HOME, D_INJECTOR_MASK, D_ACTIVE_COUNT, D_LATEST_DTC, D_SEQUENCE = range(5)
SUMMARY_SIZE = 5


@njit(cache=True, nogil=True)
def dtc_summary_step(before: np.ndarray, confirmed: np.ndarray, set_order: np.ndarray,
                     limp_home_rows: np.ndarray, dtc_numbers: np.ndarray, summary: np.ndarray) -> None:
    """After a change of the confirmations: number the new ones in row-major order (the order their DTC
    records are made), and recompute limp-home, the injector mask, the active DTC count and the latest
    active DTC's number (0 when none is active)."""
    rows, checks = confirmed.shape
    n = limp_home_rows.shape[0]
    for i in range(rows):
        for c in range(checks):
            if confirmed[i, c] != 0 and before[i, c] == 0:
                summary[D_SEQUENCE] += 1
                set_order[i, c] = summary[D_SEQUENCE]
            elif confirmed[i, c] == 0 and before[i, c] != 0:
                set_order[i, c] = 0
    limp_home = 0
    mask = 0
    count = 0
    latest = 0
    latest_order = 0
    for i in range(rows):
        for c in range(checks):
            if confirmed[i, c] != 0 and i < n and limp_home_rows[i] != 0:
                limp_home = 1
            if set_order[i, c] > 0:
                count += 1
                if set_order[i, c] > latest_order:
                    latest_order = set_order[i, c]
                    latest = dtc_numbers[i, c]
        if i >= n and confirmed[i, 0] != 0:
            mask += 1 << (i - n)
    summary[D_LIMP_HOME] = limp_home
    summary[D_INJECTOR_MASK] = mask
    summary[D_ACTIVE_COUNT] = count
    summary[D_LATEST_DTC] = latest


@njit(cache=True, nogil=True)
def diagnose(
    voltage_v: np.ndarray,
    code: np.ndarray,
    value: np.ndarray,
    reference: np.ndarray,
    limits: np.ndarray,
    dt_s: float,
    last_code: np.ndarray,
    same_count: np.ndarray,
    last_value: np.ndarray,
    detected: np.ndarray,
    counter: np.ndarray,
    confirmed: np.ndarray,
    before: np.ndarray,
    debounce_count: int,
    injector_commanded: np.ndarray,
    injector_current_seen: np.ndarray,
    last_good: np.ndarray,
    substitutes: np.ndarray,
    used: np.ndarray,
    set_order: np.ndarray,
    limp_home_rows: np.ndarray,
    dtc_numbers: np.ndarray,
    summary: np.ndarray,
) -> bool:
    """One sample of the whole diagnosis: `plausibility_step`, `diagnosis_step` and, when a confirmation
    changed (returns True; `before` holds the confirmations before), `dtc_summary_step`."""
    n = value.shape[0]
    plausibility_step(voltage_v, code, value, reference, limits, dt_s, last_code, same_count, last_value,
                      detected[:n])
    changed = diagnosis_step(detected, counter, confirmed, before, debounce_count, injector_commanded,
                             injector_current_seen, value, last_good, substitutes, used)
    if changed:
        dtc_summary_step(before, confirmed, set_order, limp_home_rows, dtc_numbers, summary)
    return changed


class Diagnostics:
    """The ECU's diagnosis of its analog inputs and injection valves, run every ECU task period.

    `update` takes what the ECU read (volts, ADC codes, physical values), a cross-check reference per
    input (NaN where none is available at this moment) and, per valve, whether a pulse was commanded
    and whether the valve current was seen. It returns the values the ECU functions should use.
    """

    def __init__(
        self,
        sensor_names: Sequence[str],
        cylinders: int,
        task_s: float,
        specs: Sequence[DiagnosticSpec] = DEFAULT_DIAGNOSTICS,
        debounce_count: int = DEBOUNCE_COUNT,
    ) -> None:
        by_name = {spec.sensor: spec for spec in specs}
        missing = [name for name in sensor_names if name not in by_name]
        if missing:
            raise UserInputError(f"no diagnostic spec for sensors {missing}")
        if debounce_count < 1:
            raise UserInputError(f"debounce_count must be >= 1, got {debounce_count}")
        self.specs = tuple(by_name[name] for name in sensor_names)
        self.cylinders = cylinders
        self.task_s = task_s
        self.debounce_count = debounce_count
        self.limits = np.array(
            [
                [s.v_min_ok, s.v_max_ok, s.max_rate_per_s, s.cross_tolerance, s.frozen_samples]
                for s in self.specs
            ]
        )
        n = len(self.specs)
        self.last_code = np.full(n, -1, dtype=np.int64)
        self.same_count = np.zeros(n, dtype=np.int64)
        self.last_value = np.full(n, np.nan)
        self.last_good = np.array([s.substitute for s in self.specs])
        self.detected = np.zeros((n + cylinders, len(CHECKS)), dtype=np.int64)
        self.counter = np.zeros_like(self.detected)
        self.confirmed = np.zeros_like(self.detected)
        self.records: list[DtcRecord] = []
        self._open: dict[tuple[int, int], DtcRecord] = {}
        self.limp_home_rows = np.array([1 if spec.limp_home else 0 for spec in self.specs], dtype=np.int64)
        self.substitutes = np.array([spec.substitute for spec in self.specs])
        self.dtc_numbers = np.array(
            [[dtc_number(self._code(row, check)[0]) for check in range(len(CHECKS))]
             for row in range(n + cylinders)], dtype=np.int64)
        self.before = np.zeros_like(self.confirmed)
        self.set_order = np.zeros_like(self.confirmed)
        self.summary = np.zeros(SUMMARY_SIZE, dtype=np.int64)
        self.used = np.zeros(n)
        self._refresh_active()

    def _code(self, row: int, check: int) -> tuple[str, str, str]:
        if row >= len(self.specs):
            cylinder = row - len(self.specs) + 1
            return injector_code(cylinder), f"cyl{cylinder}", "circuit_open"
        spec = self.specs[row]
        code = (spec.code_low, spec.code_high)[check] if check < 2 else spec.code_plausibility
        return code, spec.sensor, CHECKS[check]

    def update(
        self,
        step: int,
        step_s: float,
        voltage_v: np.ndarray,
        code: np.ndarray,
        value: np.ndarray,
        reference: np.ndarray,
        injector_commanded: np.ndarray,
        injector_current_seen: np.ndarray,
    ) -> np.ndarray:
        """Diagnose one sample; returns the values to use (held while pending, substitutes once confirmed)."""
        changed = diagnose(voltage_v, code, value, reference, self.limits, self.task_s, self.last_code,
                           self.same_count, self.last_value, self.detected, self.counter, self.confirmed,
                           self.before, self.debounce_count, injector_commanded, injector_current_seen,
                           self.last_good, self.substitutes, self.used, self.set_order, self.limp_home_rows,
                           self.dtc_numbers, self.summary)
        if changed:
            self.record_changes(step * step_s)
        return self.used.copy()

    def record_changes(self, time_s: float) -> None:
        """The DTC records of a sample whose confirmations changed (`before` holds the earlier ones)."""
        before = self.before
        for row, check in zip(*np.nonzero(before != self.confirmed), strict=True):
            key = (int(row), int(check))
            if self.confirmed[row, check]:
                code, source, check_name = self._code(*key)
                record = DtcRecord(code, source, check_name, time_s)
                self.records.append(record)
                self._open[key] = record
            else:
                self._open.pop(key).clear_time_s = time_s
        self._refresh_active()

    def set_link_fault(self, code: str, source: str, check: str, time_s: float, active: bool) -> None:
        """Set (or heal) a DTC that a task's own logic detects rather than the sensor diagnosis, such as a
        lost CAN partner; it counts among the active DTCs and goes into the records like the others."""
        key = ("link", code)
        if active and key not in self._open:
            record = DtcRecord(code, source, check, time_s)
            self.records.append(record)
            self._open[key] = record
        elif not active and key in self._open:
            self._open.pop(key).clear_time_s = time_s
        self._refresh_active()

    def clear(self, time_s: float) -> list[DtcRecord]:
        """Clear every DTC as a diagnostic tester does: confirmations and debounce counters to zero,
        active records closed at time_s (returned). A fault still present is detected again and its DTC
        set again once debounced."""
        cleared = self.active
        for record in cleared:
            record.clear_time_s = time_s
        self._open.clear()
        for array in (self.counter, self.confirmed, self.before, self.set_order, self.detected):
            array[...] = 0
        self.summary[[D_LIMP_HOME, D_INJECTOR_MASK, D_ACTIVE_COUNT, D_LATEST_DTC]] = 0
        self._refresh_active()
        return cleared

    def _refresh_active(self) -> None:
        """The active DTCs, recomputed only when a confirmation changed (read every ECU task)."""
        self._active = [record for record in self.records if record.clear_time_s is None]

    @property
    def active(self) -> list[DtcRecord]:
        """DTCs confirmed and not yet healed, in the order they were set."""
        return list(self._active)

    @property
    def limp_home(self) -> bool:
        """True while a confirmed DTC is on an input whose loss puts the ECU in limp-home."""
        return bool(self.summary[D_LIMP_HOME])

    @property
    def injector_fault_mask(self) -> int:
        """Bit i set while the circuit-open DTC of cylinder i + 1 is confirmed."""
        return int(self.summary[D_INJECTOR_MASK])

    def _state_arrays(self) -> tuple[np.ndarray, ...]:
        return (self.last_code, self.same_count, self.last_value, self.last_good, self.counter,
                self.confirmed, self.set_order, self.summary)

    def snapshot(self) -> tuple:
        """A copy of the diagnosis state and DTC history; `restore` puts it back."""
        arrays = self._state_arrays()
        open_keys = {key: self.records.index(record) for key, record in self._open.items()}
        records = [DtcRecord(r.code, r.source, r.check, r.set_time_s, r.clear_time_s) for r in self.records]
        return tuple(a.copy() for a in arrays), records, open_keys

    def restore(self, snapshot: tuple) -> None:
        arrays, records, open_keys = snapshot
        for target, source in zip(self._state_arrays(), arrays, strict=True):
            target[...] = source
        self.records = [DtcRecord(r.code, r.source, r.check, r.set_time_s, r.clear_time_s) for r in records]
        self._open = {key: self.records[index] for key, index in open_keys.items()}
        self._refresh_active()


def cross_check_references(names: Sequence[str], known: Mapping[str, float]) -> np.ndarray:
    """The reference array for `Diagnostics.update`: the given values by sensor name, NaN elsewhere."""
    unknown = [name for name in known if name not in names]
    if unknown:
        raise UserInputError(f"cross-check references for unknown sensors {unknown}")
    return np.array([known.get(name, np.nan) for name in names])


class EcuCrossChecks:
    """The cross-checks an ECU has: pedal track 1 against track 2 always; charge-air pressure against the
    ambient pressure sensor while the engine runs at low load (idle, overrun), where there is no boost.
    The sensor positions are looked up once, as the ECU task runs it every 10 ms."""

    def __init__(self, names: Sequence[str]) -> None:
        names = list(names)
        self.size = len(names)
        both_pedals = "pedal" in names and "pedal_redundant" in names
        self._pedal = names.index("pedal") if both_pedals else -1
        self._pedal_redundant = names.index("pedal_redundant") if both_pedals else -1
        charge_air = "charge_air_pressure_bar"
        self._charge_air = names.index(charge_air) if charge_air in names else -1
        # (pedal, redundant pedal, charge-air pressure) positions, -1 where absent, for compiled tasks
        self.indices = np.array([self._pedal, self._pedal_redundant, self._charge_air], dtype=np.int64)

    def references(self, values: np.ndarray, ambient_pressure_bar: float, low_load: bool) -> np.ndarray:
        """The reference array for `Diagnostics.update` (NaN where there is nothing to compare with)."""
        reference = np.full(self.size, np.nan)
        if self._pedal >= 0:
            reference[self._pedal] = float(values[self._pedal_redundant])
        if low_load and self._charge_air >= 0:
            reference[self._charge_air] = ambient_pressure_bar
        return reference


def ecu_cross_checks(
    names: Sequence[str], values: np.ndarray, ambient_pressure_bar: float, low_load: bool
) -> np.ndarray:
    """`EcuCrossChecks(names).references(...)` in one call."""
    return EcuCrossChecks(names).references(values, ambient_pressure_bar, low_load)
