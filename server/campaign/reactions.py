"""What the ECU's diagnosis is built to do with each fault a relay can make: the check that confirms it,
that check's DTC, the latest instant it confirms, and whether the ECU then goes to limp-home.

This is the oracle a test campaign judges a run against, read from the same tables the diagnosis runs on
(DEFAULT_DIAGNOSTICS, the sensors' open-wire levels, the task period and the debounce count): a short to
ground reads below the healthy window (range low), a short to the supply above it (range high), an open
wire at its pull-up or pull-down level, a stuck line as a frozen ADC code, a switched-off injection valve
as a commanded pulse without valve current. Offsets and noise trip the range, rate or cross-checks
depending on their size and the operating point, so whoever schedules one says which check should see it.
"""

from __future__ import annotations

from dataclasses import dataclass

from server.errors import UserInputError
from server.sim.ecu.faults import (
    CHECKS,
    DEBOUNCE_COUNT,
    DEFAULT_DIAGNOSTICS,
    FAULT_KIND_NAMES,
    INJECTOR_OFF,
    DiagnosticSpec,
    injector_code,
)
from server.sim.ecu.pld import PldParams
from server.sim.ecu.sensors import DEFAULT_ANALOG_SENSORS

INJECTOR_CHECK = "circuit_open"
NO_DTC = "none"
REACTION_CHECKS = (*CHECKS, INJECTOR_CHECK, NO_DTC)
SLOWEST_RUNNING_SHARE = 0.9  # an injector check waits for the cylinder's next pulse: a cycle at 90 % of idle
# the row a cross-check's DTC is recorded on (EcuCrossChecks compares the pedal with its redundant track
# on the pedal's row), where it is not the input's own
CROSS_CHECK_ROW = {"pedal_redundant": "pedal"}
_SPECS = {spec.sensor: spec for spec in DEFAULT_DIAGNOSTICS}
_OPEN_CIRCUIT_V = {sensor.name: sensor.open_circuit_v for sensor in DEFAULT_ANALOG_SENSORS}


@dataclass(frozen=True)
class FaultReaction:
    """What the ECU should do with one fault: one of `checks` confirms its `codes` entry within `within_s`
    of the fault's start (none of them for `none`), on one of `rows` (the input's own, and the row of a
    cross-check it takes part in), then limp-home or not."""

    target: str
    checks: tuple[str, ...]
    codes: tuple[str, ...]
    rows: tuple[str, ...]
    within_s: float
    limp_home: bool


def default_checks(target: str, kind: str) -> tuple[str, ...] | None:
    """The check a fault of this kind trips by design, or None where that depends on its size and the
    operating point (offset, noise)."""
    if kind == INJECTOR_OFF:
        return (INJECTOR_CHECK,)
    spec = _sensor_spec(target)
    if kind == "short_to_ground":
        return ("range_low",)
    if kind == "short_to_supply":
        return ("range_high",)
    if kind == "open_circuit":
        level_v = _OPEN_CIRCUIT_V[target]
        return ("range_low",) if level_v < spec.v_min_ok else ("range_high",)
    if kind == "stuck":
        return ("frozen",)
    if kind in FAULT_KIND_NAMES:
        return None
    raise UserInputError(f"kind must be one of {sorted([*FAULT_KIND_NAMES, INJECTOR_OFF])}, got {kind!r}")


def confirm_within_s(check: str, target: str, idle_speed_rpm: float) -> float:
    """The latest confirmation of a check after the fault starts: its detection (the next ECU sample; a
    frozen code after `frozen_samples`; a valve at the cylinder's next pulse) then the debounce."""
    task_s = PldParams.task_s
    debounce_s = (DEBOUNCE_COUNT + 1) * task_s
    if check == INJECTOR_CHECK:
        return 120.0 / (SLOWEST_RUNNING_SHARE * idle_speed_rpm) + debounce_s
    if check == "frozen":
        return _sensor_spec(target).frozen_samples * task_s + debounce_s
    return debounce_s


def expected_reaction(target: str, kind: str, checks: tuple[str, ...] | None, idle_speed_rpm: float,
                      within_s: float | None = None) -> FaultReaction:
    """The reaction to a fault: `checks` as given (None: the kind's default), `within_s` as given (None:
    the slowest of those checks' `confirm_within_s`)."""
    checks = checks if checks is not None else default_checks(target, kind)
    if checks is None:
        raise UserInputError(f"{kind} on {target} needs the checks that should see it "
                             f"(one or more of {', '.join(REACTION_CHECKS)}): that depends on its value and "
                             "the operating point")
    unknown = [c for c in checks if c not in REACTION_CHECKS]
    if unknown:
        raise UserInputError(f"check must be one of {', '.join(REACTION_CHECKS)}, got {unknown[0]!r}")
    if NO_DTC in checks:
        if len(checks) > 1:
            raise UserInputError(f"check {NO_DTC!r} cannot be combined with others, got {list(checks)}")
        return FaultReaction(target, (), (), (target, *partners(target)), 0.0, False)
    if kind == INJECTOR_OFF:
        if checks != (INJECTOR_CHECK,):
            raise UserInputError(f"an injector_off fault is seen by the {INJECTOR_CHECK} check only, "
                                 f"got {list(checks)}")
        codes: tuple[str, ...] = (injector_code(int(target[3:])),)
        limp_home = False
    else:
        spec = _sensor_spec(target)
        if INJECTOR_CHECK in checks:
            raise UserInputError(f"the {INJECTOR_CHECK} check is an injection valve's, not {target}'s")
        codes = tuple(_sensor_code(spec, c) for c in checks)
        limp_home = spec.limp_home
    bound = within_s if within_s is not None else max(confirm_within_s(c, target, idle_speed_rpm)
                                                      for c in checks)
    return FaultReaction(target, tuple(checks), codes, (target, *partners(target)), bound, limp_home)


def _sensor_spec(target: str) -> DiagnosticSpec:
    spec = _SPECS.get(target)
    if spec is None:
        raise UserInputError(f"unknown sensor {target!r}; sensors are {', '.join(_SPECS)}")
    return spec


def partners(target: str) -> tuple[str, ...]:
    """The other rows a fault on `target` may set DTCs on (the row of a cross-check it takes part in)."""
    return (CROSS_CHECK_ROW[target],) if target in CROSS_CHECK_ROW else ()


def _sensor_code(spec: DiagnosticSpec, check: str) -> str:
    if check == "range_low":
        return spec.code_low
    if check == "range_high":
        return spec.code_high
    return spec.code_plausibility
