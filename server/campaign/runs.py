"""A campaign's runs: every combination of its axes and every case, each a complete driver-profile document
(what `hilbench run` reads) with its step, compensation and DTC expectation, identified by a hash of all of
that and of the files it reads (truck, cycle, turbo model), so a rerun knows what it has already done."""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from server.campaign.reactions import FaultReaction, expected_reaction
from server.campaign.spec import (
    SENSORS,
    CampaignFault,
    CampaignSpec,
    Variation,
    absolute_paths,
    chain,
    combine,
)
from server.errors import UserInputError
from server.sim.ecu.faults import FaultRelays, check_fault
from server.sim.ecu.frames import task_steps
from server.sim.ecu.pld import PldParams
from server.sim.loop.closed_loop import loop_signal_names
from server.sim.plant.stepper import DEFAULT_STEP_S
from server.sim.scenarios import profiles
from server.sim.scenarios.profiles import DURATION_MAX_S
from server.sim.trucks.params import Truck
from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

HASH_CHARS = 16


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: its labels (axis -> value; `faults` the campaign's faults on it), the driver
    profile it is, how it is stepped, the DTC expectation (None when the campaign asks none) and the names of
    its expectations in order."""

    hash: str
    labels: dict
    profile: dict
    step_s: float
    compensation: bool
    dtc: dict | None
    expectation_labels: tuple[str, ...]

    def spec(self) -> dict:
        """Everything that decides the run's results (what the hash covers, with the files it reads)."""
        return {"profile": self.profile, "step_s": self.step_s, "compensation": self.compensation,
                "dtc": self.dtc}

    def command(self, profile_path: Path) -> str:
        """The `hilbench run` that makes this run on its own from its profile file."""
        options = f" --step {self.step_s!r}" + ("" if self.compensation else " --no-compensation")
        return f"hilbench run {profile_path}{options} --json"


def expand_runs(spec: CampaignSpec) -> list[RunSpec]:
    """Every run of the campaign, each once (a case that repeats a matrix run is that run); combinations a
    truck cannot make (`injectors` beyond its cylinders) are left out. Checks every run before any runs."""
    variations = []
    if spec.axes:
        variations += [chain((spec.base, *combo))
                       for combo in itertools.product(*(values for _, values in spec.axes))]
    variations += [combine(spec.base, case) for case in spec.cases]
    runs: dict[str, RunSpec] = {}
    sources = _Sources()
    for variation in variations:
        run = compose_run(spec, variation, sources)
        if run is not None and run.hash not in runs:
            runs[run.hash] = run
    if not runs:
        raise UserInputError(f"{spec.path}: matrix: no run left (every combination was left out)")
    return list(runs.values())


def compose_run(spec: CampaignSpec, variation: Variation, sources: _Sources) -> RunSpec | None:
    """The run one combination makes, checked (None when its truck lacks a grouped fault's cylinder)."""
    where = f"{spec.path}: run {describe_labels(variation.labels)}"
    doc = sources.profile_doc(variation.profile) if variation.profile else {}
    for key, value in variation.overrides.items():
        doc[key] = {**(doc.get(key) or {}), **value} if key == "params" else value
    doc["truck"] = doc.get("truck") or DEFAULT_TRUCK
    try:
        truck = sources.truck(doc["truck"])
    except UserInputError as exc:
        raise UserInputError(f"{where}: {exc}") from None
    cylinders = truck.engine.cylinders
    if any(f.from_group and int(f.target[3:]) > cylinders for f in variation.faults):
        return None
    relays = FaultRelays(SENSORS, cylinders)
    duration = doc.get("duration_s")
    for fault in variation.faults:
        check_fault(fault.target, fault.kind, fault.value, relays, f"{where}: fault on {fault.target}")
        if isinstance(duration, int | float) and fault.start_s >= duration:
            raise UserInputError(f"{where}: fault on {fault.target}: start_s {fault.start_s:g} is not before "
                                 f"the run's end (duration_s {duration:g})")
    idle_rpm = float((doc.get("params") or {}).get("idle_speed_rpm", truck.engine.idle_speed_rpm))
    reactions = [expected_reaction(f.target, f.kind, f.checks, idle_rpm, f.within_s)
                 for f in variation.faults]
    own = list(doc.get("expectations") or [])
    added, labels = _campaign_expectations(spec, variation.faults, reactions)
    doc["faults"] = [*(doc.get("faults") or []), *(f.profile_entry() for f in variation.faults)]
    doc["expectations"] = own + added
    parsed = profiles.parse_drive_profile(doc, Path(where))
    signals = loop_signal_names(cylinders)
    expected = [e.signal for e in parsed.expectations]
    for key, wanted in (("report.plot", spec.plot), ("expectations", expected)):
        missing = [name for name in wanted if name not in signals]
        if missing:
            raise UserInputError(f"{where}: {key}: no signal {missing[0]!r}; signals are "
                                 f"{', '.join(signals)}")
    step_s = variation.step_s if variation.step_s is not None else DEFAULT_STEP_S
    try:
        task_steps(PldParams.task_s, step_s, "step_s (the ECU task period)")
    except UserInputError as exc:
        raise UserInputError(f"{where}: {exc}") from None
    dtc = None
    if any(e.kind == "dtc" for e in spec.expectations):
        dtc = {"faults": [_reaction_entry(f, r) for f, r in zip(variation.faults, reactions, strict=True)],
               "ignore_sources": sorted({f.target for f in parsed.faults}
                                        - {f.target for f in variation.faults})}
    compensation = variation.compensation if variation.compensation is not None else True
    run_labels = {"truck": doc["truck"], "seed": parsed.seed, "step_s": step_s, "compensation": compensation,
                  "faults": variation.faults, **dict(variation.labels)}
    names = tuple(e.describe() for e in parsed.expectations[:len(own)]) + labels
    spec_dict = {"profile": doc, "step_s": step_s, "compensation": compensation, "dtc": dtc}
    return RunSpec(run_hash(spec_dict, sources.digest), run_labels, doc, step_s, compensation, dtc,
                   names + (("dtc expected",) if dtc is not None else ()))


def _campaign_expectations(spec: CampaignSpec, faults: tuple[CampaignFault, ...],
                           reactions: list[FaultReaction]) -> tuple[list[dict], tuple[str, ...]]:
    """The campaign's signal and limp-home expectations as this run's profile expectations, with names."""
    first = min((f.start_s for f in faults), default=None)
    items, labels = [], []
    for e in spec.expectations:
        if e.kind == "signal":
            if e.after_fault_s is None:
                items.append(dict(e.item))
            elif first is not None:
                a, b = e.after_fault_s
                items.append({**e.item, "window_s": [first + a, min(first + b, DURATION_MAX_S)]})
            else:
                continue  # after_fault_s: no fault, nothing to check
        elif e.kind == "limp_home":
            items.append(_limp_home_item(faults, reactions))
        else:
            continue
        labels.append(e.label)
    return items, tuple(labels)


def _limp_home_item(faults: tuple[CampaignFault, ...], reactions: list[FaultReaction]) -> dict:
    """Limp-home by one ECU task after the first limp-home fault's latest confirmation; never without one."""
    limp = [(f, r) for f, r in zip(faults, reactions, strict=True) if r.limp_home]
    if not limp:
        return {"signal": "limp_home", "check": "max", "window_s": [0.0, DURATION_MAX_S], "max": 0,
                "note": "no fault calls for limp-home"}
    fault, reaction = min(limp, key=lambda pair: pair[0].start_s + pair[1].within_s)
    return {"signal": "limp_home", "check": "max",
            "window_s": [fault.start_s, fault.start_s + reaction.within_s + PldParams.task_s], "min": 1,
            "note": f"limp-home once {fault.target}'s DTC is confirmed"}


def _reaction_entry(fault: CampaignFault, reaction: FaultReaction) -> dict:
    return {"target": fault.target, "kind": fault.kind, "start_s": fault.start_s, "rows": list(reaction.rows),
            "checks": list(reaction.checks), "codes": list(reaction.codes), "within_s": reaction.within_s}


def describe_labels(labels) -> str:
    """A run's labels in one line: `operating_point=idle, fault=pedal short_to_ground @4 s` (its faults
    as `faults=` where no fault axis names them)."""
    labels = dict(labels)
    faults = labels.pop("faults", ())
    if "fault" not in labels and faults:
        labels["faults"] = " + ".join(fault_label(f) for f in faults)
    return ", ".join(f"{k}={fault_label(v)}" for k, v in labels.items())


def fault_label(fault: CampaignFault | str, start: bool = True, value: bool = True) -> str:
    """`target kind`, with its value and start where asked (and the value not 0)."""
    if not isinstance(fault, CampaignFault):
        return str(fault)
    text = f"{fault.target} {fault.kind}"
    if value and fault.value != 0.0:
        text += f" {fault.value:g}"
    if start:
        text += f" @{fault.start_s:g} s"
    return text


class _Sources:
    """What one expansion reads (driver profiles, trucks, file digests), each read once."""

    def __init__(self) -> None:
        self._profiles: dict[Path, str] = {}
        self._trucks: dict[str, Truck] = {}
        self._digests: dict[Path, bytes] = {}

    def profile_doc(self, path: Path) -> dict:
        """A driver profile's document without its name and description, its paths made absolute (a copy
        the run may change)."""
        if path not in self._profiles:
            doc = profiles.read_yaml(path)
            if not isinstance(doc, dict):
                raise UserInputError(f"{path}: expected a mapping of driver-profile keys, got {doc!r}")
            folder = path.resolve().parent
            doc = {k: v for k, v in doc.items() if k not in ("name", "description")}
            self._profiles[path] = json.dumps(absolute_paths(
                doc, lambda _, text: str(Path(text) if Path(text).is_absolute() else folder / text)))
        return json.loads(self._profiles[path])

    def truck(self, name_or_path: str) -> Truck:
        if name_or_path not in self._trucks:
            self._trucks[name_or_path] = load_truck(name_or_path)
        return self._trucks[name_or_path]

    def digest(self, path: Path) -> bytes:
        if path not in self._digests:
            self._digests[path] = hashlib.sha256(path.read_bytes()).digest()
        return self._digests[path]


def run_hash(spec: dict, digest: Callable[[Path], bytes]) -> str:
    """The run's identity: its specification as canonical JSON and the contents of the files it reads."""
    text = json.dumps(spec, sort_keys=True, separators=(",", ":"), allow_nan=False)
    hashed = hashlib.sha256(text.encode())
    for path in referenced_files(spec["profile"]):
        hashed.update(str(path).encode())
        hashed.update(digest(path))
    return hashed.hexdigest()[:HASH_CHARS]


def referenced_files(doc: dict) -> list[Path]:
    """The files a run reads besides its document: a VECTO job's folder, a cycle file, a turbo model."""
    files = []
    truck = doc.get("truck", "")
    if truck.lower().endswith(".vecto"):
        files += sorted(p for p in Path(truck).parent.iterdir() if p.is_file())
    if isinstance(doc.get("cycle"), str):
        files.append(Path(doc["cycle"]))
    turbo = doc.get("turbo", "")
    if isinstance(turbo, str) and turbo.startswith("lolimot:"):
        files.append(Path(turbo[len("lolimot:"):]))
    return [p for p in files if p.is_file()]
