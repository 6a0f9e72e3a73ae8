"""Driver profiles (YAML in driver_profiles/), closed loop and open loop, and the runs they make.

A closed-loop profile: truck, cycle, driver, faults, expectations.

    truck: v8_420kw_40t            # preset name or .vecto path (relative to the profile)
    turbo: physical                # or lolimot:PATH (relative to the profile)
    cycle: [[0, 60], [300, 60, -3]] # inline [time_s, speed_kmh(, gradient_pct)] rows, or a .vdri/.csv path
    driver: {cruise_kmh: 60}       # DriverParams settings
    initial: {vehicle_speed_kmh: 60, gear: 10}   # also engine_speed_rpm
    duration_s: 120                # or omit with a cycle: until the cycle ends (bounded)
    seed: 1
    faults:                        # relays switched at exact steps
      - {target: cyl4, kind: injector_off, start_s: 10, end_s: 20}
    record: [turbo_speed_rpm]      # more signals; the issue's list is always recorded
    params: {payload_kg: 10000}    # tuning catalogue values (server.sim.loop.tuning), set at time 0
    expectations:
      - {signal: engine_speed_rpm, window_s: [8, 10], min: 560, max: 640}   # every sample in bounds
      - {check: mean, signal: vehicle_speed_kmh, window_s: [50, 60], min: 58, max: 62}
      - {check: ratio, signal: injection_quantity_mg, window_s: [25, 30], over_window_s: [5, 10],
         min: 1.1, max: 1.2}      # mean over window_s / mean over over_window_s

A profile with a `schedule:` and no `cycle:` is an open-loop profile: truck, road, initial state and an
input schedule for the plant alone (`hilbench run` without the ECU):

    truck: v8_420kw_40t          # optional: preset name or .vecto path (relative to the profile)
    turbo: input                 # optional: input (charge_air_pressure_bar is scheduled, default) or
                                 # physical (the mean-value turbocharger in the plant gives it)
    duration_s: 60
    road: [[0, 0.0], [500, 2.0]] # optional: [distance_m, gradient_pct] points, linear between
    initial: {vehicle_speed_kmh: 30, gear: 6}   # optional; also engine_speed_rpm
    schedule:                    # input changes; each holds until the next change of that input
      - {time_s: 0, injection_quantity_mg: 200, charge_air_pressure_bar: 2.4}
      - {time_s: 20, gear: 7}
      - {time_s: 30, cut_cylinders: [3]}

Every error names the file, the key and what was expected.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from server.errors import UserInputError
from server.paths import PROFILES_DIR, find_yaml
from server.sim.driver.cycles import SpeedCycle, cycle_from_table, load_cycle
from server.sim.driver.model import Driver, DriverParams
from server.sim.ecu.boundary import EcuSpec
from server.sim.ecu.faults import ScheduledFault
from server.sim.identify.surrogate import parse_turbo_setting
from server.sim.loop import tuning
from server.sim.loop.closed_loop import ClosedLoop, ClosedLoopResult
from server.sim.plant.stepper import DEFAULT_STEP_S, SCALAR_INPUTS, Plant, ScheduleEntry
from server.sim.plant.vehicle import GRADIENT_LIMIT_PCT
from server.sim.scenarios.can_log import RunBusLog
from server.sim.scenarios.recorder import RecordingStream
from server.sim.scenarios.recording import events_from_dtcs, events_from_faults
from server.sim.scenarios.trip import TripMeter
from server.sim.scenarios.vehicle_bus import LiveVehicleBus, open_vehicle_bus
from server.sim.trucks.params import Truck
from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

CLOSED_LOOP_KEYS = {"name", "description", "truck", "turbo", "cycle", "driver", "initial", "duration_s",
                    "seed", "faults", "record", "expectations", "bus", "params"}
INITIAL_KEYS = {"vehicle_speed_kmh", "gear", "engine_speed_rpm"}
OPEN_LOOP_KEYS = {"name", "description", "truck", "turbo", "duration_s", "road", "initial", "schedule"}
OPEN_LOOP_TURBO_MODELS = ("input", "physical")
ENTRY_INPUTS = {*SCALAR_INPUTS, "gear", "injection_quantity_mg"}
FAULT_KEYS = {"target", "kind", "start_s", "end_s", "value"}
CHECKS = ("all", "mean", "min", "max", "range", "ratio", "increases")
EXPECTATION_KEYS = {"signal", "check", "window_s", "over_window_s", "min", "max", "note"}
DURATION_MAX_S = 36000.0
YAML_MAX_BYTES = 2**20  # a profile or a campaign: more is no hand-written file
YAML_DEPTH_MAX = 64
# every recording carries these (then cylN_torque_nm and cylN_pulse_width_ms, then `record:` extras)
RECORDED_SIGNALS = (
    "time_s", "engine_speed_rpm", "engine_speed_measured_rpm", "engine_torque_nm", "engine_mean_torque_nm",
    "crank_angle_deg",
    "vehicle_speed_kmh", "distance_m", "road_gradient_pct", "gear", "clutch", "pedal", "brake",
    "driveshaft_torque_nm", "charge_air_pressure_bar", "injection_quantity_mg", "pulse_width_ms",
    "injectors_active", "smoke_limited", "speed_limit_kmh", "cruise_set_kmh", "torque_demand_nm",
    "fuel_rate_gph",
)
CYCLE_END_MARGIN = 1.5  # a cycle run is bounded by 1.5 x the cycle's own time (or 3.6 s per km + 600 s)


@dataclass(frozen=True)
class Expectation:
    """A bound on a signal over a time window, or on a value derived from it (`check`)."""

    signal: str
    check: str
    window_s: tuple[float, float]
    over_window_s: tuple[float, float] | None
    min: float
    max: float
    note: str = ""

    def describe(self) -> str:
        return f"{self.check}({self.signal}, {self.window_s[0]:g}..{self.window_s[1]:g} s)"

    def evaluate(self, time_s: np.ndarray, values: np.ndarray) -> dict:
        """The checked value and whether it lies in [min, max]."""
        a, b = self.window_s
        inside = (time_s >= a - 1e-9) & (time_s <= b + 1e-9)
        if not inside.any():
            return self._result(math.nan, False, "no samples in the window")
        v = values[inside]
        if self.check == "all":
            low, high = float(v.min()), float(v.max())
            ok = bool(low >= self.min and high <= self.max)
            return self._result([low, high], ok, "")
        if self.check == "ratio":
            c, d = self.over_window_s
            base = values[(time_s >= c - 1e-9) & (time_s <= d + 1e-9)]
            if base.size == 0 or base.mean() == 0.0:
                return self._result(math.nan, False, "no samples (or zero mean) in over_window_s")
            value = float(v.mean() / base.mean())
        elif self.check == "increases":
            value = float(np.count_nonzero(np.diff(v) > 0))
        else:
            value = float({"mean": np.mean, "min": np.min, "max": np.max, "range": np.ptp}[self.check](v))
        return self._result(value, bool(self.min <= value <= self.max), "")

    def _result(self, value, ok: bool, message: str) -> dict:
        return {"expectation": self.describe(), "signal": self.signal, "check": self.check,
                "window_s": list(self.window_s), "min": self.min, "max": self.max, "value": value,
                "passed": ok, **({"message": message} if message else {}), **({"note": self.note} if self.note
                                                                               else {})}


@dataclass(frozen=True)
class DriveProfile:
    """A parsed closed-loop profile."""

    path: Path
    truck: str | None
    turbo: str
    cycle: SpeedCycle | None
    driver: DriverParams
    initial: dict
    duration_s: float | None
    seed: int
    bus: str
    faults: tuple[ScheduledFault, ...]
    record: tuple[str, ...]
    expectations: tuple[Expectation, ...]
    params: tuple[tuple[str, float], ...] = ()


class _PlainYamlLoader(yaml.SafeLoader):
    """Safe YAML without aliases and nested at most YAML_DEPTH_MAX deep: a few hundred bytes of nested
    aliases stand for gigabytes once walked (a "billion laughs"), so `*name` is refused where it stands."""

    def __init__(self, stream) -> None:
        super().__init__(stream)
        self.depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(None, None, f"alias *{event.anchor} is not allowed (write the "
                                                          "value out)", event.start_mark)
        if self.depth >= YAML_DEPTH_MAX:
            raise yaml.composer.ComposerError(None, None, f"nested deeper than {YAML_DEPTH_MAX} levels",
                                              self.peek_event().start_mark)
        self.depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1


def parse_yaml(text: str, where: str) -> object:
    """A YAML document (profile, campaign) without aliases, or a UserInputError naming `where` and the
    line."""
    try:
        return yaml.load(text, Loader=_PlainYamlLoader)  # a SafeLoader: plain data only
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise UserInputError(f"{where}: not a YAML document{line}: {getattr(exc, 'problem', exc)}") from None


def read_yaml(path: Path) -> object:
    """The YAML document of a file as `parse_yaml`, refused unread when it has more than YAML_MAX_BYTES."""
    try:
        with path.open("rb") as file:
            size = os.fstat(file.fileno()).st_size
            data = file.read(YAML_MAX_BYTES + 1) if size <= YAML_MAX_BYTES else b""
    except OSError as exc:
        raise UserInputError(f"{path}: cannot read ({exc.strerror})") from None
    if size > YAML_MAX_BYTES or len(data) > YAML_MAX_BYTES:
        told = size if size > YAML_MAX_BYTES else f"more than {YAML_MAX_BYTES}"
        raise UserInputError(f"{path}: {told} bytes; a YAML document may have at most {YAML_MAX_BYTES}")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserInputError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    return parse_yaml(text, str(path))


def is_closed_loop(name_or_path: str) -> bool:
    """True unless the profile is an open-loop one (a `schedule:` and no `cycle:`)."""
    doc = read_yaml(resolve_profile_path(name_or_path))
    return not (isinstance(doc, dict) and "schedule" in doc and "cycle" not in doc)


def _number(where: str, value: object, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not (
            math.isfinite(value) and lo <= value <= hi):
        raise UserInputError(f"{where}: expected a number within [{lo:g}, {hi:g}], got {value!r}")
    return float(value)


def _window(where: str, value: object) -> tuple[float, float]:
    if not (isinstance(value, list) and len(value) == 2):
        raise UserInputError(f"{where}: expected [start_s, end_s], got {value!r}")
    a = _number(f"{where}[0]", value[0], 0.0, DURATION_MAX_S)
    b = _number(f"{where}[1]", value[1], a, DURATION_MAX_S)
    return a, b


def _mapping(where: str, value: object, keys: set[str]) -> dict:
    if not isinstance(value, dict):
        raise UserInputError(f"{where}: expected a mapping with keys {', '.join(sorted(keys))}, "
                             f"got {value!r}")
    unknown = sorted(set(value) - keys)
    if unknown:
        raise UserInputError(f"{where}: unknown key {unknown[0]!r}; keys are {', '.join(sorted(keys))}")
    return value


def resolve_profile_path(name_or_path: str) -> Path:
    """A path as given, or a name in driver_profiles/ (with or without .yaml)."""
    return find_yaml(name_or_path, PROFILES_DIR, "profile")


def load_drive_profile(name_or_path: str) -> DriveProfile:
    """Read and check a closed-loop profile (values against the truck are checked by the loop)."""
    path = resolve_profile_path(name_or_path)
    return parse_drive_profile(read_yaml(path), path)


def parse_drive_profile(doc: object, path: Path) -> DriveProfile:
    """Check a closed-loop profile's document; relative paths in it are relative to `path`'s folder, and
    every message names `path`."""
    doc = _mapping(str(path), doc, CLOSED_LOOP_KEYS)
    where = str(path)
    truck = doc.get("truck")
    if truck is not None:
        if not isinstance(truck, str):
            raise UserInputError(f"{where}: truck: expected a preset name or a .vecto path, got {truck!r}")
        if truck.lower().endswith(".vecto") and not Path(truck).is_absolute():
            truck = str((path.parent / truck).resolve())
    turbo = doc.get("turbo", "physical")
    if not isinstance(turbo, str):
        raise UserInputError(f"{where}: turbo: expected `physical` or `lolimot:PATH`, got {turbo!r}")
    cycle = _cycle(path, doc.get("cycle"))
    driver = DriverParams.from_mapping(doc.get("driver", {}) or {}, f"{where}: driver")
    initial = dict(_mapping(f"{where}: initial", doc.get("initial", {}) or {}, INITIAL_KEYS))
    duration = doc.get("duration_s")
    if duration is not None:
        duration = _number(f"{where}: duration_s", duration, 0.01, DURATION_MAX_S)
    elif cycle is None:
        raise UserInputError(f"{where}: duration_s is missing (seconds > 0; needed without a cycle)")
    seed = doc.get("seed", 1)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 1 <= seed < 2**31 - 1:
        raise UserInputError(f"{where}: seed: expected an integer within [1, {2**31 - 2}], got {seed!r}")
    bus = doc.get("bus", "inprocess")
    if not isinstance(bus, str):
        raise UserInputError(f"{where}: bus: expected inprocess, virtual:CHANNEL or socketcan:CHANNEL")
    record = doc.get("record", []) or []
    if not (isinstance(record, list) and all(isinstance(r, str) for r in record)):
        raise UserInputError(f"{where}: record: expected a list of signal names, got {record!r}")
    return DriveProfile(path, truck, turbo, cycle, driver, initial, duration, seed, bus,
                        _faults(where, doc.get("faults")), tuple(record),
                        parse_expectations(where, doc.get("expectations")), _params(where, doc.get("params")))


def _params(where: str, value: object) -> tuple[tuple[str, float], ...]:
    """The `params:` mapping, each value checked against the tuning catalogue."""
    values = _mapping(f"{where}: params", value or {}, set(tuning.BY_NAME))
    checked = []
    for name, v in values.items():
        try:
            checked.append((name, tuning.check_value(name, v)))
        except UserInputError as exc:
            raise UserInputError(f"{where}: params.{exc}") from None
    return tuple(checked)


def _cycle(path: Path, value: object) -> SpeedCycle | None:
    where = f"{path}: cycle"
    if value is None:
        return None
    if isinstance(value, str):
        file = Path(value)
        if not file.is_absolute():
            file = path.parent / file
        if not file.is_file():
            raise UserInputError(f"{where}: file {file} does not exist (a .vdri or .csv path, relative to "
                                 f"the profile)")
        return load_cycle(file, referenced_by=str(path))
    return cycle_from_table(value, where)


def _faults(where: str, value: object) -> tuple[ScheduledFault, ...]:
    if value is None:
        return ()
    if not isinstance(value, list):
        raise UserInputError(f"{where}: faults: expected a list of {{target, kind, start_s, end_s, value}}")
    faults = []
    for i, item in enumerate(value):
        w = f"{where}: faults[{i}]"
        item = _mapping(w, item, FAULT_KEYS)
        for key in ("target", "kind", "start_s"):
            if key not in item:
                raise UserInputError(f"{w}: {key} is missing")
        if not isinstance(item["target"], str) or not isinstance(item["kind"], str):
            raise UserInputError(f"{w}: target and kind must be names")
        start = _number(f"{w}.start_s", item["start_s"], 0.0, DURATION_MAX_S)
        end = _number(f"{w}.end_s", item["end_s"], start, DURATION_MAX_S) if "end_s" in item else math.inf
        fault_value = _number(f"{w}.value", item.get("value", 0.0), -1e6, 1e6)
        faults.append(ScheduledFault(item["target"], item["kind"], start, end, fault_value))
    return tuple(faults)


def parse_expectations(where: str, value: object) -> tuple[Expectation, ...]:
    """A profile's `expectations:` list, each checked (its signal against the loop's when it runs)."""
    if value is None:
        return ()
    if not isinstance(value, list):
        raise UserInputError(f"{where}: expectations: expected a list of {{signal, window_s, min, max}}")
    out = []
    for i, item in enumerate(value):
        w = f"{where}: expectations[{i}]"
        item = _mapping(w, item, EXPECTATION_KEYS)
        if not isinstance(item.get("signal"), str):
            raise UserInputError(f"{w}.signal: expected a signal name, got {item.get('signal')!r}")
        check = item.get("check", "all")
        if check not in CHECKS:
            raise UserInputError(f"{w}.check: expected one of {', '.join(CHECKS)}, got {check!r}")
        if "window_s" not in item:
            raise UserInputError(f"{w}.window_s is missing ([start_s, end_s])")
        if "min" not in item and "max" not in item:
            raise UserInputError(f"{w}: needs min, max or both")
        lo = _number(f"{w}.min", item["min"], -1e12, 1e12) if "min" in item else -math.inf
        hi = _number(f"{w}.max", item["max"], lo, 1e12) if "max" in item else math.inf
        over = None
        if check == "ratio":
            if "over_window_s" not in item:
                raise UserInputError(f"{w}.over_window_s is missing (the ratio's denominator window)")
            over = _window(f"{w}.over_window_s", item["over_window_s"])
        elif "over_window_s" in item:
            raise UserInputError(f"{w}.over_window_s: only for check: ratio")
        note = item.get("note", "")
        if not isinstance(note, str):
            raise UserInputError(f"{w}.note: expected text")
        out.append(Expectation(item["signal"], check, _window(f"{w}.window_s", item["window_s"]), over,
                               lo, hi, note))
    return tuple(out)


@dataclass(frozen=True)
class OpenLoopProfile:
    """A parsed profile; values are checked against the truck by `apply_initial` and `check_schedule`."""

    path: Path
    truck: str | None
    duration_s: float
    road: tuple[tuple[float, float], ...]
    initial: dict
    schedule: tuple[ScheduleEntry, ...]
    turbo: str = "input"


def load_profile(name_or_path: str) -> OpenLoopProfile:
    """Read and check the structure of an open-loop profile."""
    path = resolve_profile_path(name_or_path)
    doc = _mapping(str(path), read_yaml(path), OPEN_LOOP_KEYS)
    if "duration_s" not in doc:
        raise UserInputError(f"{path}: duration_s is missing (a number of seconds > 0)")
    duration = _number(f"{path}: duration_s", doc["duration_s"], 1e-3, DURATION_MAX_S)
    truck = doc.get("truck")
    if truck is not None:
        if not isinstance(truck, str):
            raise UserInputError(f"{path}: truck: expected a preset name or a .vecto path, got {truck!r}")
        if truck.lower().endswith(".vecto") and not Path(truck).is_absolute():
            truck = str((path.parent / truck).resolve())
    turbo = doc.get("turbo", "input")
    if turbo not in OPEN_LOOP_TURBO_MODELS:
        raise UserInputError(f"{path}: turbo: expected one of {', '.join(OPEN_LOOP_TURBO_MODELS)}, "
                             f"got {turbo!r}")
    schedule = _schedule(path, doc.get("schedule"), duration)
    if turbo == "physical":
        for i, entry in enumerate(schedule):
            if "charge_air_pressure_bar" in entry.inputs:
                raise UserInputError(f"{path}: schedule[{i}].charge_air_pressure_bar: the physical turbo "
                                     "gives the charge-air pressure (remove it, or set turbo: input)")
    return OpenLoopProfile(
        path=path,
        truck=truck,
        duration_s=duration,
        road=_road(path, doc.get("road")),
        initial=_initial(path, doc.get("initial")),
        schedule=schedule,
        turbo=turbo,
    )


def _road(path: Path, road: object) -> tuple[tuple[float, float], ...]:
    if road is None:
        return ()
    if not isinstance(road, list) or not road:
        raise UserInputError(f"{path}: road: expected a list of [distance_m, gradient_pct] points")
    points = []
    for i, point in enumerate(road):
        if not isinstance(point, list | tuple) or len(point) != 2:
            raise UserInputError(f"{path}: road[{i}]: expected [distance_m, gradient_pct], got {point!r}")
        distance = _number(f"{path}: road[{i}] distance_m", point[0], 0.0, 1e7)
        limit = GRADIENT_LIMIT_PCT
        gradient = _number(f"{path}: road[{i}] gradient_pct", point[1], -limit, limit)
        if points and distance <= points[-1][0]:
            raise UserInputError(
                f"{path}: road[{i}] distance_m: expected more than {points[-1][0]:g} (increasing), "
                f"got {distance:g}"
            )
        points.append((distance, gradient))
    return tuple(points)


def _initial(path: Path, initial: object) -> dict:
    if initial is None:
        return {}
    return dict(_mapping(f"{path}: initial", initial, INITIAL_KEYS))


def _schedule(path: Path, schedule: object, duration_s: float) -> tuple[ScheduleEntry, ...]:
    if schedule is None:
        return ()
    if not isinstance(schedule, list):
        raise UserInputError(f"{path}: schedule: expected a list of entries with time_s and inputs")
    entries = []
    last = -math.inf
    allowed = ", ".join(sorted([*ENTRY_INPUTS, "cut_cylinders", "time_s"]))
    for i, entry in enumerate(schedule):
        where = f"{path}: schedule[{i}]"
        if not isinstance(entry, dict) or "time_s" not in entry:
            raise UserInputError(f"{where}: expected a mapping with time_s and inputs ({allowed})")
        time_s = _number(f"{where}.time_s", entry["time_s"], 0.0, duration_s)
        if time_s < last:
            raise UserInputError(
                f"{where}.time_s: expected >= {last:g} (entries in time order), got {time_s:g}"
            )
        last = time_s
        unknown = set(entry) - ENTRY_INPUTS - {"time_s", "cut_cylinders"}
        if unknown:
            raise UserInputError(f"{where}: unknown key {sorted(unknown)[0]!r}; keys are {allowed}")
        cut = entry.get("cut_cylinders", [])
        if not isinstance(cut, list):
            raise UserInputError(f"{where}.cut_cylinders: expected a list of cylinder numbers, got {cut!r}")
        inputs = {k: v for k, v in entry.items() if k in ENTRY_INPUTS}
        entries.append(ScheduleEntry(time_s, inputs, tuple(cut)))
    return tuple(entries)


def apply_initial(profile: OpenLoopProfile, plant: Plant) -> None:
    """Reset the plant to the profile's initial state with its first inputs (those at time 0) and the
    profile's turbo model (a physical turbo settled at those inputs)."""
    first = {}
    for entry in profile.schedule:
        if entry.time_s == 0.0:
            first.update(entry.inputs)
    initial = profile.initial
    plant.set_turbo_model(physical=profile.turbo == "physical")
    try:
        plant.reset(
            engine_speed_rpm=initial.get("engine_speed_rpm"),
            vehicle_speed_kmh=initial.get("vehicle_speed_kmh", 0.0),
            gear=initial.get("gear", 0),
            inputs=first,
        )
    except UserInputError as exc:
        raise UserInputError(f"{profile.path}: initial: {exc}") from None


def check_schedule(profile: OpenLoopProfile, plant: Plant) -> None:
    """Try every schedule entry on the plant (then put its state back), so a bad value is reported with
    its file and key before the run starts."""
    snap = plant.snapshot()
    try:
        for i, entry in enumerate(profile.schedule):
            for key, value in entry.inputs.items():
                try:
                    plant.set_input(key, value)
                except UserInputError as exc:
                    raise UserInputError(f"{profile.path}: schedule[{i}].{key}: {exc}") from None
            try:
                plant.cut_cylinders(list(entry.cut_cylinders))
            except UserInputError as exc:
                raise UserInputError(f"{profile.path}: schedule[{i}].cut_cylinders: {exc}") from None
    finally:
        plant.restore(snap)


def cycle_duration_bound_s(cycle: SpeedCycle) -> float:
    """How long a run following a cycle may take at most: time-based, 1.5 x its time; distance-based,
    its length at a third of its top speed plus ten minutes for stops and start-offs."""
    if not cycle.is_distance_based:
        return min(CYCLE_END_MARGIN * cycle.end, DURATION_MAX_S)
    slow_m_s = max(cycle.max_speed_kmh / 3.6 / 3.0, 1.0)
    return min(cycle.end / slow_m_s + 600.0, DURATION_MAX_S)


class ExpectationTracker:
    """Each expectation's samples kept as rows stream by (only those inside its windows), and its verdict
    as soon as the run has passed the end of its windows; the same verdicts as on the whole recording."""

    def __init__(self, expectations: tuple[Expectation, ...], names: tuple[str, ...], where: str) -> None:
        for i, e in enumerate(expectations):
            if e.signal not in names:
                raise UserInputError(f"{where}: expectations[{i}].signal: no signal {e.signal!r} in the "
                                     f"recording; signals are {', '.join(names)}")
        self.expectations = expectations
        self._columns = [names.index(e.signal) for e in expectations]
        self._windows = [(e.window_s, *((e.over_window_s,) if e.over_window_s else ())) for e in expectations]
        self._samples: list[list[np.ndarray]] = [[] for _ in expectations]
        self.verdicts: list[dict | None] = [None] * len(expectations)  # each result, once its windows passed

    def update(self, rows: np.ndarray) -> list[int]:
        """Take rows (time first); returns the indices of the expectations these rows completed."""
        if rows.shape[0] == 0:
            return []
        time_s = rows[:, 0]
        done = []
        for i, column in enumerate(self._columns):
            if self.verdicts[i] is not None:
                continue
            inside = np.zeros(time_s.shape, dtype=bool)
            for a, b in self._windows[i]:
                inside |= (time_s >= a - 1e-9) & (time_s <= b + 1e-9)
            if inside.any():
                self._samples[i].append(rows[inside][:, [0, column]])
            if time_s[-1] > max(b for _, b in self._windows[i]) + 1e-9:
                self._finish(i)
                done.append(i)
        return done

    def _finish(self, i: int) -> dict:
        parts = self._samples[i]
        samples = np.concatenate(parts) if parts else np.zeros((0, 2))
        self.verdicts[i] = self.expectations[i].evaluate(samples[:, 0], samples[:, 1])
        self._samples[i] = []
        return self.verdicts[i]

    def results(self) -> list[dict]:
        """Every expectation's result (those whose windows the run did not reach, on what it did)."""
        return [r if r is not None else self._finish(i) for i, r in enumerate(self.verdicts)]


def check_expectations(expectations: tuple[Expectation, ...], names: tuple[str, ...],
                       data: np.ndarray, where: str) -> list[dict]:
    """Each expectation's result on a recording (columns `names`, time first)."""
    tracker = ExpectationTracker(expectations, names, where)
    tracker.update(data)
    return tracker.results()


@dataclass(frozen=True)
class DriveRun:
    """A closed-loop run of a profile: the result, each expectation's outcome, the trip summary
    (`scenarios.trip`) and how the truck started (its first row's vehicle speed and gear)."""

    profile: DriveProfile
    truck: Truck
    result: ClosedLoopResult
    expectations: list[dict]
    trip: dict
    start: dict
    vehicle_bus: dict | None = None  # the live vehicle bus's figures (`LiveVehicleBus.figures`), if one

    @property
    def passed(self) -> bool:
        return self.result.success and all(e["passed"] for e in self.expectations)


def cycle_start(cycle: SpeedCycle | None, driver: Driver) -> dict:
    """How VECTO starts a distance-based cycle whose first target speed is above zero: rolling at that
    speed in the gear the driver would drive it in on the cycle's first grade (`Driver.gear_for_speed`);
    any other cycle starts at rest ({})."""
    if cycle is None or not cycle.is_distance_based or cycle.is_stop[0] or cycle.target_speed_kmh[0] <= 0.0:
        return {}
    speed_kmh = float(cycle.target_speed_kmh[0])
    gear = driver.gear_for_speed(speed_kmh, float(cycle.gradient_pct[0]))
    return {"vehicle_speed_kmh": speed_kmh, "gear": gear}


def build_loop(profile: DriveProfile, *, truck: str | Truck | None = None, step_s: float = DEFAULT_STEP_S,
               compensate: bool = True, plant_factory: Callable[..., Plant] = Plant,
               from_rest: bool = False, ecu: EcuSpec | None = None) -> ClosedLoop:
    """The closed loop of a profile (truck overridable: a name, a job path or a Truck), reset to its
    initial state: the profile's `initial:`, else the cycle's start (`cycle_start`, at rest with
    `from_rest`); plant_factory as ClosedLoop's (the fixed-step Plant, or another integration of the
    same plant); `ecu` which FMR it talks to (builtin by default)."""
    where = str(profile.path)
    truck_model = truck if isinstance(truck, Truck) else load_truck(truck or profile.truck or DEFAULT_TRUCK)
    turbo = parse_turbo_setting(profile.turbo, profile.path.parent)
    loop = ClosedLoop(truck_model, profile.cycle, driver_params=profile.driver, step_s=step_s,
                      compensate=compensate, bus=profile.bus, turbo=turbo, faults=profile.faults,
                      seed=profile.seed, plant_factory=plant_factory, ecu=ecu)
    try:  # a loop refused here ends its FMR process and bus too
        initial = profile.initial or ({} if from_rest else cycle_start(profile.cycle, loop.driver))
        try:
            loop.reset(**initial)
        except UserInputError as exc:
            raise UserInputError(f"{where}: initial: {exc}") from None
        tuning.apply_values(loop, dict(profile.params))
        missing = [name for name in profile.record if name not in loop.names]
        if missing:
            raise UserInputError(f"{where}: record: no signal {missing[0]!r}; "
                                 f"signals are {', '.join(loop.names)}")
    except BaseException:
        loop.close()
        raise
    return loop


def run_drive_profile(profile: DriveProfile, *, truck: str | Truck | None = None,
                      step_s: float = DEFAULT_STEP_S, compensate: bool = True,
                      duration_s: float | None = None, plant_factory: Callable[..., Plant] = Plant,
                      keep_rows: bool = True, out: str | None = None, from_rest: bool = False,
                      on_rows: Callable[[tuple[str, ...], np.ndarray], None] | None = None,
                      ecu: EcuSpec | None = None, can_log: str | None = None,
                      vehicle_bus: tuple[str, str] | None = None) -> DriveRun:
    """Run a profile to its duration (or, following a cycle without one, until the cycle ends, bounded)
    and check its expectations and sum up its trip. With `out` the recording is written as the run goes
    (`recorded_columns`, faults and DTCs as events); without `keep_rows` the result keeps only the last
    row, so a run of any length takes the same memory; `from_rest` as `build_loop`. `on_rows(names,
    rows)` sees every row (all the loop's columns) in chunks, in time order; `ecu` as `build_loop` (an FMR
    process it starts ends with the run); `can_log` a bus log of the run's J1939 vehicle network
    (`can_log.RunBusLog`); `vehicle_bus` (interface, channel) that network on a live python-can bus as the
    rows come (`vehicle_bus.LiveVehicleBus`, needs `keep_rows` False: a DM11 clears the DTCs at the burst's
    end), its figures in the run's `vehicle_bus`."""
    if vehicle_bus is not None and keep_rows:
        raise UserInputError("a live vehicle bus sends the rows as they come: run it without keep_rows")
    bus = None if vehicle_bus is None else open_vehicle_bus(*vehicle_bus)  # refused before the run
    try:
        loop = build_loop(profile, truck=truck, step_s=step_s, compensate=compensate,
                          plant_factory=plant_factory, from_rest=from_rest, ecu=ecu)
    except BaseException:
        if bus is not None:
            bus.shutdown()
        raise
    duration = duration_s if duration_s is not None else profile.duration_s
    until_cycle_end = duration is None
    if until_cycle_end:
        duration = cycle_duration_bound_s(profile.cycle)
    tracker = ExpectationTracker(profile.expectations, loop.names, str(profile.path))
    meter = TripMeter(loop.names, loop.truck)
    columns = recorded_columns(loop.names, profile.record, loop.cylinders)
    stream = RecordingStream(out, [loop.names[i] for i in columns]) if out is not None else None
    bus_log = None if can_log is None and bus is None else RunBusLog(
        can_log, loop.truck, loop.names, loop.task_steps * loop.step_s, dtcs=lambda: loop.diagnostics.records,
        engine_side=loop.ecu.kind == "builtin")
    live = None if bus is None else LiveVehicleBus(
        bus, {"interface": vehicle_bus[0], "channel": vehicle_bus[1]}, bus_log,
        lambda: loop.diagnostics.limp_home, lambda: loop.diagnostics.records,
        lambda requester: loop.diagnostics.clear(loop.time_s))

    def take(rows: np.ndarray) -> None:
        tracker.update(rows)
        meter.update(rows)
        if on_rows is not None:
            on_rows(loop.names, rows)
        if stream is not None:
            stream.write(rows[:, columns])
        if bus_log is not None:
            frames = bus_log.write(rows)
            if live is not None:
                live.exchange(frames, float(rows[-1, 0]))

    try:
        result = loop.run(duration, stop_when_cycle_ends=until_cycle_end, on_rows=None if keep_rows else take)
        if keep_rows:
            take(result.data)
        if stream is not None:
            stream.add_events([*events_from_faults(result.fault_events), *events_from_dtcs(result.dtcs)])
            stream.close()
        if bus_log is not None:
            bus_log.close()
    except BaseException:
        if stream is not None:
            stream.abort()
        if bus_log is not None:
            bus_log.abort()
        raise
    finally:
        loop.close()
        if live is not None:
            live.close()
    return DriveRun(profile, loop.truck, result, tracker.results(), meter.summary(result.accounts),
                    meter.start, live.figures() if live is not None else None)


def cycle_profile(cycle_path: str, driver: dict | None = None) -> DriveProfile:
    """The profile `hilbench run --truck T --cycle PATH` runs: the driver follows that cycle to its end."""
    path = Path(cycle_path)
    if not path.is_file():
        raise UserInputError(f"--cycle: file {path} does not exist (a .vdri or .csv cycle)")
    return DriveProfile(path, None, "physical", load_cycle(path), DriverParams.from_mapping(driver or {}),
                        {}, None, 1, "inprocess", (), (), ())


def recorded_columns(names: tuple[str, ...], extra: tuple[str, ...], cylinders: int) -> list[int]:
    """Column indices of what a recording keeps: the issue's signals, per-cylinder torque and pulse
    width, then the profile's `record:` extras."""
    wanted = [*RECORDED_SIGNALS, *(f"cyl{i + 1}_torque_nm" for i in range(cylinders)),
              *(f"cyl{i + 1}_pulse_width_ms" for i in range(cylinders))]
    wanted += [name for name in extra if name not in wanted]
    return [names.index(name) for name in wanted]


def write_loop_recording(path: str, result: ClosedLoopResult, record: tuple[str, ...]) -> None:
    """A finished closed-loop run to a recording (.csv with its units sidecar, or .mf4): the recorded
    columns (`recorded_columns`, with the profile's `record:` extras) and the faults and DTCs as events."""
    names = result.names
    cylinders = sum(1 for n in names if n.startswith("cyl") and n.endswith("_pulse_width_ms"))
    columns = recorded_columns(names, record, cylinders)
    stream = RecordingStream(path, [names[i] for i in columns])
    stream.write(result.data[:, columns])
    stream.add_events([*events_from_faults(result.fault_events), *events_from_dtcs(result.dtcs)])
    stream.close()
