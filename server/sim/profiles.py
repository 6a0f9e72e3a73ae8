"""Open-loop driver profiles (YAML in driver_profiles/): truck, road, initial state, input schedule.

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
from dataclasses import dataclass
from pathlib import Path

import yaml

from server.errors import UserInputError
from server.paths import PROFILES_DIR
from server.sim.runner import SCALAR_INPUTS, Plant, ScheduleEntry

TOP_KEYS = {"name", "description", "truck", "turbo", "duration_s", "road", "initial", "schedule"}
TURBO_MODELS = ("input", "physical")
INITIAL_KEYS = {"vehicle_speed_kmh", "gear", "engine_speed_rpm"}
ENTRY_INPUTS = {*SCALAR_INPUTS, "gear", "injection_quantity_mg"}
DURATION_MAX_S = 36000.0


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


def resolve_profile_path(name_or_path: str) -> Path:
    """A path as given, or a name in driver_profiles/ (with or without .yaml)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    for candidate in (PROFILES_DIR / name_or_path, PROFILES_DIR / f"{name_or_path}.yaml"):
        if candidate.is_file():
            return candidate
    available = ", ".join(sorted(p.stem for p in PROFILES_DIR.glob("*.yaml"))) or "none"
    raise UserInputError(
        f"profile {name_or_path!r} not found (as a path or in driver_profiles/: {available})"
    )


def _number(where: str, value: object, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise UserInputError(f"{where}: expected a number within [{lo:g}, {hi:g}], got {value!r}")
    if not lo <= value <= hi:
        raise UserInputError(f"{where}: expected a number within [{lo:g}, {hi:g}], got {value!r}")
    return float(value)


def load_profile(name_or_path: str) -> OpenLoopProfile:
    """Read and check the structure of an open-loop profile."""
    path = resolve_profile_path(name_or_path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark is not None else ""
        raise UserInputError(f"{path}:{line} is not valid YAML ({getattr(exc, 'problem', exc)})") from None
    if not isinstance(doc, dict):
        raise UserInputError(f"{path}: expected a mapping with keys {', '.join(sorted(TOP_KEYS))}")
    unknown = set(doc) - TOP_KEYS
    if unknown:
        keys = ", ".join(sorted(TOP_KEYS))
        raise UserInputError(f"{path}: unknown key {sorted(unknown)[0]!r}; keys are {keys}")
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
    if turbo not in TURBO_MODELS:
        raise UserInputError(f"{path}: turbo: expected one of {', '.join(TURBO_MODELS)}, got {turbo!r}")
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
        gradient = _number(f"{path}: road[{i}] gradient_pct", point[1], -40.0, 40.0)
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
    if not isinstance(initial, dict):
        keys = ", ".join(sorted(INITIAL_KEYS))
        raise UserInputError(f"{path}: initial: expected a mapping with keys {keys}")
    unknown = set(initial) - INITIAL_KEYS
    if unknown:
        raise UserInputError(
            f"{path}: initial: unknown key {sorted(unknown)[0]!r}; keys are {', '.join(sorted(INITIAL_KEYS))}"
        )
    return dict(initial)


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
