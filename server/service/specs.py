"""What a run starts from: a driver profile, a truck with a VECTO cycle, or a truck at idle driven by hand.

Names from requests are resolved inside their folders only (profiles in driver_profiles/, VECTO jobs
and cycles under the VECTO folder); a name that leads outside, or to nothing, is refused naming the
field and what exists. The same spec builds the same loop, for the live session and for replay.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import yaml

from server.errors import UserInputError
from server.paths import PROFILES_DIR, vecto_dir
from server.sim.ecu.boundary import EcuSpec
from server.sim.loop.closed_loop import ClosedLoop
from server.sim.plant.stepper import Plant
from server.sim.scenarios import profiles
from server.sim.scenarios.profiles import DriveProfile
from server.sim.trucks.presets import DEFAULT_TRUCK, PRESETS, load_truck


class NotFound(UserInputError):
    """A named thing that does not exist (HTTP 404)."""


@dataclass(frozen=True)
class RunSetup:
    """A built loop and what it came from."""

    loop: ClosedLoop
    source: str  # manual, profile:NAME or cycle:PATH
    truck: str
    profile: DriveProfile | None
    duration_s: float | None  # the profile's (or the cycle's bound); None when driven by hand


def profile_names() -> list[str]:
    """The closed-loop profiles in driver_profiles/ (open-loop ones drive the plant alone)."""
    return sorted(p.stem for p in PROFILES_DIR.glob("*.yaml") if profiles.is_closed_loop(str(p)))


def profile_path(name: str) -> Path:
    names = profile_names()
    if name not in names:
        raise NotFound(f"profile {name!r} not found; profiles are {', '.join(names)}")
    return PROFILES_DIR / f"{name}.yaml"


def profile_summary(name: str) -> dict:
    """Name, description, truck, duration and cycle of a profile, from its YAML."""
    doc = yaml.safe_load(profile_path(name).read_text(encoding="utf-8")) or {}
    cycle = doc.get("cycle")
    return {"name": name, "description": " ".join(str(doc.get("description", "")).split()),
            "truck": doc.get("truck"), "duration_s": doc.get("duration_s"),
            "cycle": cycle if isinstance(cycle, str) else ("inline" if cycle is not None else None)}


def _inside_vecto(field: str, relative: str, suffixes: tuple[str, ...]) -> Path:
    base = vecto_dir().resolve()
    path = (base / relative).resolve()
    if not path.is_relative_to(base) or path.suffix.lower() not in suffixes or not path.is_file():
        raise NotFound(f"{field} {relative!r} is not a {' or '.join(suffixes)} file under the VECTO folder "
                       f"{base} (see GET /api/trucks and /api/cycles)")
    return path


def vecto_jobs() -> list[str]:
    base = vecto_dir()
    return sorted(str(p.relative_to(base)) for p in base.glob("*/*.vecto")) if base.is_dir() else []


def vecto_cycles() -> list[str]:
    base = vecto_dir()
    if not base.is_dir():
        return []
    return sorted(str(p.relative_to(base)) for p in base.glob("cycles_*/*") if p.suffix in (".vdri", ".csv"))


def truck_argument(name: str | None) -> str | None:
    """A preset name as it is, a VECTO job as its absolute path (checked to lie in the VECTO folder)."""
    if name is None or name in PRESETS:
        return name
    if name.lower().endswith(".vecto"):
        return str(_inside_vecto("truck", name, (".vecto",)))
    raise NotFound(f"truck {name!r} not found; presets are {', '.join(sorted(PRESETS))}, or a .vecto job "
                   f"under the VECTO folder: {', '.join(vecto_jobs()) or 'none found'}")


def build_run(spec: dict, plant_factory: Callable[..., Plant] = Plant) -> RunSetup:
    """The loop of a start request's fields (profile, truck, cycle, step_us, compensation, seed), reset;
    plant_factory as ClosedLoop's (the variable-step reference's plant reruns a run as its reference).
    A campaign's run in the registry is refused: it is a driver profile of its own, not a start request."""
    if "campaign" in spec:
        raise UserInputError(f"a run of campaign {spec['campaign']} is not a live set-up (no replay, compare "
                             f"or restart from the service); make it again with {spec['command']}")
    step_s = spec["step_us"] * 1e-6
    compensate = spec["compensation"]
    # the variable-step reference reruns a run with the bench's own FMR (a lockstep run equals it)
    ecu = EcuSpec(**spec["ecu"]) if spec.get("ecu") and plant_factory is Plant else None
    truck = truck_argument(spec.get("truck"))
    if spec.get("profile") is not None:
        if spec.get("cycle") is not None:
            raise UserInputError("start takes a profile or a cycle, not both")
        profile = profiles.load_drive_profile(str(profile_path(spec["profile"])))
        loop = profiles.build_loop(profile, truck=truck, step_s=step_s, compensate=compensate,
                                   plant_factory=plant_factory, ecu=ecu)
        duration = profile.duration_s or profiles.cycle_duration_bound_s(profile.cycle)
        return RunSetup(loop, f"profile:{spec['profile']}", loop.truck.name, profile, duration)
    if spec.get("cycle") is not None:
        cycle_file = _inside_vecto("cycle", spec["cycle"], (".vdri", ".csv"))
        profile = profiles.cycle_profile(str(cycle_file))
        loop = profiles.build_loop(profile, truck=truck, step_s=step_s, compensate=compensate,
                                   plant_factory=plant_factory, ecu=ecu)
        return RunSetup(loop, f"cycle:{spec['cycle']}", loop.truck.name, profile,
                        profiles.cycle_duration_bound_s(profile.cycle))
    loop = ClosedLoop(load_truck(truck or DEFAULT_TRUCK), step_s=step_s, compensate=compensate,
                      seed=spec["seed"], plant_factory=plant_factory, ecu=ecu)
    return RunSetup(loop, "manual", loop.truck.name, None, None)
