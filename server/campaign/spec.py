"""Campaign files (campaigns/*.yaml): a base, a matrix of variations, extra cases, expectations, a report.

    name: fault_matrix              # optional (default: the file's name)
    description: every sensor relay kind and every injector off, at idle and at full power
    base:                           # a driver profile and/or driver-profile keys that override its own
      profile: full_power_acceleration_40t   # a name in driver_profiles/ or a path (relative to this file)
      duration_s: 12
    matrix:                         # every combination of the axes given
      operating_points:             # named variants of the base (driver-profile keys, `profile:` too)
        idle: {profile: null, truck: v8_420kw_40t, initial: {gear: 0}, duration_s: 6}
      trucks: [v8_420kw_40t, vecto:truck_40t_declaration/40t_Long_Haul_Truck.vecto]
      params: {payload_kg: [10000, 25400]}   # the tuning catalogue (server.sim.loop.tuning)
      faults:                       # families, each target x kind x start_s x value; `none`: no fault
        - none
        - {target: sensors, kind: [short_to_ground, short_to_supply], start_s: 4}
        - {target: pedal, kind: offset, value: -0.2, start_s: 4, expect: [range_low, cross_check]}
      step_s: [0.0005, 0.001]
      compensation: [true, false]
      seeds: [1, 2]
    cases:                          # more runs: the base (or one operating point) with these changes
      - {name: two valves off, operating_point: idle,
         faults: [{target: [cyl1, cyl5], kind: injector_off, start_s: 4}]}   # both at once
    expectations:                   # for every run, besides its profile's own
      - {signal: engine_speed_rpm, check: min, after_fault_s: [0, end], min: 400, note: keeps running}
      - {dtc: expected}             # each fault's DTC within its confirmation time, no other input's DTC
      - {limp_home: expected}       # limp-home from that DTC on where the input calls for it, never otherwise
    report: {plot: [engine_speed_rpm, vehicle_speed_kmh], rows: fault, columns: operating_point}

Targets `sensors` and `injectors` stand for every analog input and every cylinder of the run's truck. A
fault's `expect` names the checks that should confirm it (server.campaign.reactions; by default the
one its kind trips by design; offsets and noise must say) and `within_s` overrides the time they have.
`truck:` and `cycle:` take `vecto:PATH` for a file under HILBENCH_VECTO_DIR. Every error names the file,
the key and what is allowed.

A campaign file that `hilbench campaign` runs (the operator's own) reads paths relative to itself. A campaign
the service runs (`Confined`: posted, named or resumed) reads only what a start request may: profiles by name
in driver_profiles/, trucks (`vecto:PATH` or PATH.vecto) and cycles (`vecto:PATH` or PATH) under the VECTO
folder, LOLIMOT turbo models (`lolimot:NAME.npz`) in the service's models folder.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

from server.campaign.reactions import REACTION_CHECKS, expected_reaction
from server.errors import NotFound, UserInputError
from server.paths import CAMPAIGNS_DIR, PROFILES_DIR, confined_file, find_yaml, vecto_dir
from server.sim.ecu.faults import FAULT_KIND_NAMES, INJECTOR_OFF
from server.sim.ecu.sensors import DEFAULT_ANALOG_SENSORS
from server.sim.loop import tuning
from server.sim.scenarios import profiles
from server.sim.scenarios.profiles import CLOSED_LOOP_KEYS, DURATION_MAX_S

CAMPAIGN_KEYS = {"name", "description", "base", "matrix", "cases", "expectations", "report"}
PROFILE_KEYS = CLOSED_LOOP_KEYS - {"name", "description"}
BASE_KEYS = PROFILE_KEYS | {"profile"}
CASE_KEYS = BASE_KEYS | {"name", "operating_point", "step_s", "compensation"}
MATRIX_KEYS = ("operating_points", "trucks", "params", "faults", "step_s", "compensation", "seeds")
FAMILY_KEYS = {"target", "kind", "start_s", "value", "duration_s", "expect", "within_s"}
SIGNAL_EXPECTATION_KEYS = profiles.EXPECTATION_KEYS | {"after_fault_s"}
REPORT_KEYS = {"plot", "rows", "columns"}
SENSORS = tuple(sensor.name for sensor in DEFAULT_ANALOG_SENSORS)
ALL_SENSORS, ALL_INJECTORS, NO_FAULT = "sensors", "injectors", "none"
MAX_CYLINDERS = 16
STEP_RANGE_S = (50e-6, 2e-3)  # as `hilbench run --step`
SEED_MAX = 2**31 - 2
DEFAULT_PLOT = ("engine_speed_rpm", "vehicle_speed_kmh")
VECTO_PREFIX = "vecto:"
LOLIMOT_PREFIX = "lolimot:"
CYCLE_SUFFIXES = (".vdri", ".csv")
PLACEHOLDER_EXPECTATION = {"signal": "time_s", "window_s": [0, 0], "min": 0}  # stands in for dtc, limp_home
NOMINAL_IDLE_RPM = 560.0  # only to check a family's `expect` as it is read; runs use their truck's idle


@dataclass(frozen=True)
class CampaignFault:
    """A fault the campaign puts on a run (besides its profile's own) and which checks should confirm it."""

    target: str
    kind: str
    start_s: float
    value: float = 0.0
    duration_s: float | None = None
    checks: tuple[str, ...] | None = None
    within_s: float | None = None
    from_group: bool = False  # its target came from `injectors`: left out where the truck lacks the cylinder

    def profile_entry(self) -> dict:
        """The fault as a driver profile's `faults:` entry."""
        entry = {"target": self.target, "kind": self.kind, "start_s": self.start_s, "value": self.value}
        if self.duration_s is not None:
            entry["end_s"] = self.start_s + self.duration_s
        return entry


@dataclass(frozen=True)
class Variation:
    """One value of an axis, or one case: its labels in the results, the driver profile it starts from
    (`profile`, False: keep the one before), the profile keys it sets, its faults and its run options."""

    labels: tuple[tuple[str, object], ...]
    profile: Path | None | bool = False
    overrides: dict = field(default_factory=dict)
    faults: tuple[CampaignFault, ...] = ()
    step_s: float | None = None
    compensation: bool | None = None


@dataclass(frozen=True)
class CampaignExpectation:
    """An expectation for every run: `kind` signal (a profile expectation, its window absolute or after the
    first fault's start), dtc or limp_home (each fault's expected reaction)."""

    label: str
    kind: str
    item: dict = field(default_factory=dict)
    after_fault_s: tuple[float, float] | None = None


@dataclass(frozen=True)
class Confined:
    """Where a campaign the service runs may read files (see the module's docstring); `models` holds the
    LOLIMOT turbo models."""

    models: Path

    def file(self, field: str, text: str) -> Path:
        """A truck, cycle or turbo model (`field`) inside its folder, or NotFound."""
        if field == "turbo":
            return confined_file(field, text, self.models, (".npz",), "the models folder")
        suffixes = (".vecto",) if field == "truck" else CYCLE_SUFFIXES
        return confined_file(field, text.removeprefix(VECTO_PREFIX), vecto_dir(), suffixes,
                             "the VECTO folder")

    @staticmethod
    def profile(name: str) -> Path:
        """A driver profile by name (with or without .yaml) in driver_profiles/, or NotFound listing the
        closed-loop ones."""
        try:
            return confined_file("profile", name, PROFILES_DIR, (".yaml",), "the profiles folder")
        except NotFound as exc:
            names = sorted(p.stem for p in PROFILES_DIR.glob("*.yaml") if profiles.is_closed_loop(str(p)))
            raise NotFound(f"{exc}; profiles are {', '.join(names)}") from None


@dataclass(frozen=True)
class CampaignSpec:
    """A parsed campaign file; `runs.expand_runs` turns it into runs."""

    path: Path
    name: str
    description: str
    base: Variation
    axes: tuple[tuple[str, tuple[Variation, ...]], ...]
    cases: tuple[Variation, ...]
    expectations: tuple[CampaignExpectation, ...]
    plot: tuple[str, ...]
    rows: str | None
    columns: str | None


def resolve_campaign_path(name_or_path: str) -> Path:
    """A path as given, or a name in campaigns/ (with or without .yaml)."""
    return find_yaml(name_or_path, CAMPAIGNS_DIR, "campaign")


def load_campaign(name_or_path: str, confined: Confined | None = None) -> CampaignSpec:
    """Read and check a campaign file."""
    path = resolve_campaign_path(name_or_path)
    return parse_campaign(profiles.read_yaml(path), path, confined)


def parse_campaign(doc: object, path: Path, confined: Confined | None = None) -> CampaignSpec:
    """Check a campaign document; its paths are relative to `path`'s folder, or kept to their folders when
    `confined`; every message names `path` and the key."""
    reader = _Reader(path, confined)
    doc = reader.mapping("", doc, CAMPAIGN_KEYS)
    name = doc.get("name", path.stem)
    description = doc.get("description", "")
    if not isinstance(name, str) or not name.strip():
        raise reader.error("name", f"expected a name, got {name!r}")
    if not isinstance(description, str):
        raise reader.error("description", "expected text")
    base = reader.variation("base", doc.get("base") or {}, BASE_KEYS, ())
    matrix = reader.mapping("matrix", doc.get("matrix") or {}, set(MATRIX_KEYS))
    axes = reader.axes(matrix)
    operating_points = {dict(v.labels)["operating_point"]: v
                        for name, variations in axes if name == "operating_point" for v in variations}
    cases = reader.cases(doc.get("cases"), operating_points)
    if not axes and not cases:
        raise reader.error("matrix", f"empty: give at least one axis ({', '.join(MATRIX_KEYS)}) or a case "
                                     "under cases:")
    report = reader.mapping("report", doc.get("report") or {}, REPORT_KEYS)
    plot = report.get("plot", list(DEFAULT_PLOT))
    if not (isinstance(plot, list) and plot and all(isinstance(s, str) for s in plot)):
        raise reader.error("report.plot", f"expected a list of signal names, got {plot!r}")
    axis_names = [k for k, _ in axes] + (["case"] if cases else [])
    for key in ("rows", "columns"):
        if key in report and report[key] not in axis_names:
            raise reader.error(f"report.{key}", f"expected one of the campaign's axes "
                                                f"({', '.join(axis_names)}), got {report[key]!r}")
    return CampaignSpec(path, name, description, base, axes, cases,
                        reader.expectations(doc.get("expectations")), tuple(plot), report.get("rows"),
                        report.get("columns"))


class _Reader:
    """The checks of one campaign file, each error naming the file and the key."""

    def __init__(self, path: Path, confined: Confined | None) -> None:
        self.path = path
        self.folder = path.resolve().parent
        self.confined = confined

    def error(self, key: str, message: str) -> UserInputError:
        return UserInputError(f"{self.path}: {key}: {message}" if key else f"{self.path}: {message}")

    def mapping(self, key: str, value: object, keys: set[str]) -> dict:
        if not isinstance(value, dict):
            raise self.error(key, f"expected a mapping with keys {', '.join(sorted(keys))}, got {value!r}")
        unknown = sorted(set(value) - keys, key=str)
        if unknown:
            raise self.error(key, f"unknown key {unknown[0]!r}; keys are {', '.join(sorted(keys))}")
        return value

    def listed(self, key: str, value: object) -> list:
        """A non-empty list (a single value counts as a list of one)."""
        items = value if isinstance(value, list) else [value]
        if not items:
            raise self.error(key, "empty list: give at least one value")
        return items

    def number(self, key: str, value: object, lo: float, hi: float) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not (
                math.isfinite(value) and lo <= value <= hi):
            raise self.error(key, f"expected a number within [{lo:g}, {hi:g}], got {value!r}")
        return float(value)

    def path_value(self, key: str, field: str, text: str) -> str:
        """A truck, cycle or turbo model (`field`) path as an absolute path: kept to its folder when
        confined, else relative to this file (`vecto:` under HILBENCH_VECTO_DIR)."""
        if self.confined is not None:
            try:
                return str(self.confined.file(field, text))
            except UserInputError as exc:
                raise self.error(key, str(exc)) from None
        if text.startswith(VECTO_PREFIX):
            return str(vecto_dir() / text[len(VECTO_PREFIX):])
        path = Path(text)
        return str(path if path.is_absolute() else (self.folder / path).resolve())

    def overrides(self, value: dict, key_of: Callable[[str], str]) -> dict:
        """Driver-profile keys with their paths made absolute (`key_of(field)` names each in messages)."""
        return absolute_paths(value, lambda field, text: self.path_value(key_of(field), field, text))

    def profile_ref(self, key: str, value: object) -> Path | None:
        if value is None:
            return None
        if not isinstance(value, str):
            raise self.error(key, f"expected a driver profile name or path, got {value!r}")
        try:
            if self.confined is not None:
                return self.confined.profile(value)
            beside = self.folder / value
            return beside if beside.is_file() else profiles.resolve_profile_path(value).resolve()
        except UserInputError as exc:
            raise self.error(key, str(exc)) from None

    def variation(self, key: str, value: object, keys: set[str], labels: tuple) -> Variation:
        item = self.mapping(key, value, keys)
        overrides = {k: v for k, v in item.items() if k in PROFILE_KEYS and k != "faults"}
        listed = item.get("faults") or []
        if not isinstance(listed, list):
            raise self.error(f"{key}.faults", f"expected a list of faults, got {listed!r}")
        faults = tuple(f for i, one in enumerate(listed) for f in self.family(f"{key}.faults[{i}]", one))
        return Variation(labels, self.profile_ref(f"{key}.profile", item["profile"]) if "profile" in item
                         else False, self.overrides(overrides, lambda field: f"{key}.{field}"), faults,
                         self.step(f"{key}.step_s", item["step_s"]) if "step_s" in item else None,
                         self.flag(f"{key}.compensation", item["compensation"]) if "compensation" in item
                         else None)

    def step(self, key: str, value: object) -> float:
        return self.number(key, value, *STEP_RANGE_S)

    def flag(self, key: str, value: object) -> bool:
        if not isinstance(value, bool):
            raise self.error(key, f"expected true or false, got {value!r}")
        return value

    def axes(self, matrix: dict) -> tuple[tuple[str, tuple[Variation, ...]], ...]:
        axes = []
        if "operating_points" in matrix:
            points = matrix["operating_points"]
            if not isinstance(points, dict) or not points:
                raise self.error("matrix.operating_points", f"expected a mapping of names to driver-profile "
                                                            f"keys, got {points!r}")
            axes.append(("operating_point", tuple(
                self.variation(f"matrix.operating_points.{name}", item or {}, BASE_KEYS,
                               (("operating_point", str(name)),)) for name, item in points.items())))
        if "trucks" in matrix:
            trucks = self.listed("matrix.trucks", matrix["trucks"])
            for i, truck in enumerate(trucks):
                if not isinstance(truck, str):
                    raise self.error(f"matrix.trucks[{i}]", f"expected a preset name or a .vecto path, "
                                                             f"got {truck!r}")
            axes.append(("truck", tuple(
                Variation((("truck", t),), overrides=self.overrides({"truck": t},
                                                                    lambda _, i=i: f"matrix.trucks[{i}]"))
                for i, t in enumerate(trucks))))
        if "params" in matrix:
            params = self.mapping("matrix.params", matrix["params"], set(tuning.BY_NAME))
            if not params:
                raise self.error("matrix.params", f"empty: give lists of values of "
                                                  f"{', '.join(tuning.BY_NAME)}")
            for name, values in params.items():
                checked = []
                for i, value in enumerate(self.listed(f"matrix.params.{name}", values)):
                    try:
                        checked.append(tuning.check_value(name, value))
                    except UserInputError as exc:
                        raise self.error(f"matrix.params.{name}[{i}]", str(exc)) from None
                axes.append((name, tuple(Variation(((name, v),), overrides={"params": {name: v}})
                                         for v in checked)))
        if "faults" in matrix:
            variations = []
            for i, item in enumerate(self.listed("matrix.faults", matrix["faults"])):
                if item == NO_FAULT:
                    variations.append(Variation((("fault", NO_FAULT),)))
                    continue
                variations += [Variation((("fault", fault),), faults=(fault,))
                               for fault in self.family(f"matrix.faults[{i}]", item)]
            axes.append(("fault", tuple(variations)))
        if "step_s" in matrix:
            axes.append(("step_s", tuple(Variation((("step_s", s),), step_s=s) for s in (
                self.step(f"matrix.step_s[{i}]", v)
                for i, v in enumerate(self.listed("matrix.step_s", matrix["step_s"]))))))
        if "compensation" in matrix:
            axes.append(("compensation", tuple(Variation((("compensation", c),), compensation=c) for c in (
                self.flag(f"matrix.compensation[{i}]", v)
                for i, v in enumerate(self.listed("matrix.compensation", matrix["compensation"]))))))
        if "seeds" in matrix:
            seeds = []
            for i, seed in enumerate(self.listed("matrix.seeds", matrix["seeds"])):
                if isinstance(seed, bool) or not isinstance(seed, int) or not 1 <= seed <= SEED_MAX:
                    raise self.error(f"matrix.seeds[{i}]", f"expected an integer within [1, {SEED_MAX}], "
                                                            f"got {seed!r}")
                seeds.append(seed)
            axes.append(("seed", tuple(Variation((("seed", s),), overrides={"seed": s}) for s in seeds)))
        return tuple(axes)

    def family(self, key: str, item: object) -> list[CampaignFault]:
        """A fault family: every target x kind x start_s x value."""
        item = self.mapping(key, item, FAMILY_KEYS)
        for required in ("target", "kind", "start_s"):
            if required not in item:
                raise self.error(key, f"{required} is missing")
        targets = self.listed(f"{key}.target", item["target"])
        kinds = self.listed(f"{key}.kind", item["kind"])
        starts = [self.number(f"{key}.start_s[{i}]", v, 0.0, DURATION_MAX_S)
                  for i, v in enumerate(self.listed(f"{key}.start_s", item["start_s"]))]
        values = [self.number(f"{key}.value[{i}]", v, -1e6, 1e6)
                  for i, v in enumerate(self.listed(f"{key}.value", item.get("value", 0.0)))]
        duration = self.number(f"{key}.duration_s", item["duration_s"], 1e-3, DURATION_MAX_S) \
            if "duration_s" in item else None
        within = self.number(f"{key}.within_s", item["within_s"], 1e-3, DURATION_MAX_S) \
            if "within_s" in item else None
        checks = None
        if "expect" in item:
            checks = tuple(self.listed(f"{key}.expect", item["expect"]))
            bad = [c for c in checks if c not in REACTION_CHECKS]
            if bad:
                raise self.error(f"{key}.expect", f"expected one or more of {', '.join(REACTION_CHECKS)}, "
                                                  f"got {bad[0]!r}")
        faults = []
        for target in targets:
            for name, from_group in self.targets(f"{key}.target", target):
                for kind in kinds:
                    self.check_kind(f"{key}.kind", name, kind)
                    try:
                        expected_reaction(name, kind, checks, NOMINAL_IDLE_RPM, within)
                    except UserInputError as exc:
                        raise self.error(f"{key}.expect", str(exc)) from None
                    faults += [CampaignFault(name, kind, start, value, duration, checks, within, from_group)
                               for start in starts for value in values]
        return faults

    def targets(self, key: str, target: object) -> list[tuple[str, bool]]:
        """A target's names: a sensor, cylN, or every sensor or cylinder."""
        if target == ALL_SENSORS:
            return [(name, False) for name in SENSORS]
        if target == ALL_INJECTORS:
            return [(f"cyl{i}", True) for i in range(1, MAX_CYLINDERS + 1)]
        if isinstance(target, str) and (target in SENSORS or (
                target.startswith("cyl") and target[3:].isdigit() and 1 <= int(target[3:]) <= MAX_CYLINDERS)):
            return [(target, False)]
        raise self.error(key, f"expected a sensor ({', '.join(SENSORS)}), cyl1..cyl{MAX_CYLINDERS}, "
                              f"{ALL_SENSORS} or {ALL_INJECTORS}, got {target!r}")

    def check_kind(self, key: str, target: str, kind: object) -> None:
        allowed = sorted([*FAULT_KIND_NAMES, INJECTOR_OFF])
        if kind not in allowed:
            raise self.error(key, f"expected one of {', '.join(allowed)}, got {kind!r}")
        if (kind == INJECTOR_OFF) != target.startswith("cyl"):
            what = "a cylinder (cylN, injectors)" if kind == INJECTOR_OFF else "a sensor"
            raise self.error(key, f"{kind} needs {what} as target, got {target!r}")

    def cases(self, value: object, operating_points: dict[str, Variation]) -> tuple[Variation, ...]:
        if value is None:
            return ()
        if not isinstance(value, list) or not value:
            raise self.error("cases", "expected a list of runs (driver-profile keys, faults, "
                                      "operating_point)")
        cases = []
        for i, item in enumerate(value):
            key = f"cases[{i}]"
            if not isinstance(item, dict):
                raise self.error(key, f"expected a mapping, got {item!r}")
            name = item.get("name", f"case {i + 1}")
            point = item.get("operating_point")
            if point is not None and point not in operating_points:
                raise self.error(f"{key}.operating_point", f"expected one of matrix.operating_points "
                                                            f"({', '.join(operating_points) or 'none'}), "
                                                            f"got {point!r}")
            labels = (("case", str(name)),) + ((("operating_point", point),) if point else ())
            own = {k: v for k, v in item.items() if k not in ("name", "operating_point")}
            case = self.variation(key, own, CASE_KEYS - {"name", "operating_point"}, labels)
            cases.append((operating_points[point], case) if point else (case,))
        return tuple(chain(parts) for parts in cases)

    def expectations(self, value: object) -> tuple[CampaignExpectation, ...]:
        if value is None:
            return ()
        if not isinstance(value, list):
            raise self.error("expectations", "expected a list of expectations")
        out, signal_items = [], []
        for i, item in enumerate(value):
            key = f"expectations[{i}]"
            if isinstance(item, dict) and ("dtc" in item or "limp_home" in item):
                kind = "dtc" if "dtc" in item else "limp_home"
                self.mapping(key, item, {kind, "note"})
                if item[kind] != "expected":
                    raise self.error(f"{key}.{kind}", f"expected `expected` (each fault's reaction), "
                                                      f"got {item[kind]!r}")
                out.append(CampaignExpectation(f"{kind} expected", kind))
                signal_items.append(PLACEHOLDER_EXPECTATION)
                continue
            item = dict(self.mapping(key, item, SIGNAL_EXPECTATION_KEYS))
            after = None
            if "after_fault_s" in item:
                if "window_s" in item:
                    raise self.error(key, "give window_s or after_fault_s, not both")
                after = self.after_fault(f"{key}.after_fault_s", item.pop("after_fault_s"))
                item["window_s"] = [0.0, after[1] - after[0]]  # checked as a window here, placed per run
            out.append(CampaignExpectation("", "signal", item, after))
            signal_items.append(item)
        # checked as one profile list, so each message names this file and the item's own index
        parsed = profiles.parse_expectations(str(self.path), signal_items)
        return tuple(e if e.kind != "signal" else replace(e, label=_label(p, e.after_fault_s))
                     for e, p in zip(out, parsed, strict=True))

    def after_fault(self, key: str, value: object) -> tuple[float, float]:
        if not (isinstance(value, list) and len(value) == 2):
            raise self.error(key, f"expected [start_s, end_s] after the fault starts (end_s may be `end`), "
                                  f"got {value!r}")
        start = self.number(f"{key}[0]", value[0], 0.0, DURATION_MAX_S)
        end = DURATION_MAX_S if value[1] == "end" else self.number(f"{key}[1]", value[1], start,
                                                                   DURATION_MAX_S)
        return start, end


def _label(expectation: profiles.Expectation, after_fault_s: tuple[float, float] | None) -> str:
    """A campaign expectation's name in the results: as a profile's, its window counted from the fault."""
    if after_fault_s is None:
        return expectation.describe()
    start, end = after_fault_s
    return (f"{expectation.check}({expectation.signal}, fault+{start:g}.."
            f"{'end' if end >= DURATION_MAX_S else f'{end:g}'} s)")


def chain(parts: tuple[Variation, ...]) -> Variation:
    """Several variations applied in order, as one."""
    out = parts[0]
    for part in parts[1:]:
        out = combine(out, part)
    return out


def combine(first: Variation, then: Variation) -> Variation:
    """`first`, then `then` on top: its profile, keys, run options replace; labels and faults add up;
    `params` merge."""
    overrides = dict(first.overrides)
    for key, value in then.overrides.items():
        overrides[key] = {**overrides.get(key, {}), **value} if key == "params" else value
    return Variation(first.labels + then.labels, then.profile if then.profile is not False else first.profile,
                     overrides, first.faults + then.faults,
                     then.step_s if then.step_s is not None else first.step_s,
                     then.compensation if then.compensation is not None else first.compensation)


def absolute_paths(doc: dict, resolve: Callable[[str, str], str]) -> dict:
    """A driver-profile document with its truck (.vecto), cycle (file) and turbo (lolimot:PATH) paths
    passed through `resolve(field, path)`."""
    out = dict(doc)
    truck = out.get("truck")
    if isinstance(truck, str) and (truck.lower().endswith(".vecto") or truck.startswith(VECTO_PREFIX)):
        out["truck"] = resolve("truck", truck)
    if isinstance(out.get("cycle"), str):
        out["cycle"] = resolve("cycle", out["cycle"])
    turbo = out.get("turbo")
    if isinstance(turbo, str) and turbo.startswith(LOLIMOT_PREFIX):
        out["turbo"] = LOLIMOT_PREFIX + resolve("turbo", turbo[len(LOLIMOT_PREFIX):])
    return out
