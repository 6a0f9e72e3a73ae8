"""What the A2L and the XCP memory image describe: a run's signals, its tunable parameters and the ECU's
calibration curves and maps, taken from a closed loop (in the thread that owns it) as plain values."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from server.sim.loop import tuning
from server.sim.loop.closed_loop import ClosedLoop
from server.sim.scenarios.recording import unit_for_signal
from server.sim.scenarios.signals import signal_description
from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

# signals the ECU computes (FMR, PLD and what the PLD measures); the others are the plant's and the driver's
ECU_SIGNALS = frozenset({
    "engine_speed_measured_rpm", "injection_quantity_mg", "pulse_width_ms", "injectors_active",
    "smoke_limited", "speed_limit_kmh", "cruise_set_kmh", "torque_demand_nm", "engine_brake_request",
    "retarder_request", "limp_home"})


@dataclass(frozen=True)
class Axis:
    """A shared axis of curves and maps (an A2L AXIS_PTS)."""

    name: str
    unit: str
    description: str
    points: np.ndarray


@dataclass(frozen=True)
class Table:
    """A calibration curve (one axis) or map (two, x then y) as the ECU held it when the run began."""

    name: str
    unit: str
    description: str
    axes: tuple[str, ...]
    values: np.ndarray  # shape (len x,) or (len x, len y)


@dataclass(frozen=True)
class EcuDescription:
    """A run's ECU for XCP: the truck, the recorded signals in row order, every catalogue parameter's value
    and the curves and maps when the run began (the reference page), and the firing TDCs of the cylinders."""

    truck: str
    fmr: str  # the run's FMR: builtin, or a unit of its own (process, external) whose parameters it holds
    signals: tuple[str, ...]
    params: dict[str, float]
    axes: tuple[Axis, ...]
    tables: tuple[Table, ...]
    firing_tdc_deg: tuple[float, ...]

    @property
    def name(self) -> str:
        """The A2L's name (GET_ID type 1): one per truck, since the curves' sizes and cylinders follow it, and
        another for a run whose FMR is a unit of its own (it has no FMR parameters)."""
        safe = "".join(c if c.isalnum() else "_" for c in self.truck)
        return f"hilbench_{safe}" + ("" if self.fmr == "builtin" else f"_fmr_{self.fmr}")

    def reference_values(self) -> dict[str, float | list]:
        """The reference page as `tuning.current_values` gives values: parameters, then tables as lists."""
        return dict(self.params) | {t.name: t.values.tolist() for t in self.tables}

    def unit(self, signal: str) -> str:
        return unit_for_signal(signal)

    def signal_text(self, signal: str) -> str:
        return signal_description(signal) or signal.replace("_", " ")


def describe(loop: ClosedLoop) -> EcuDescription:
    """The description of `loop` (call it where the loop may be read: the session thread, or a loop of
    one's own); arrays are copied. The axes and tables are the tuning catalogue's; with the FMR a unit of
    its own, what the bench itself holds: not the FMR's parameters (`tuning.FMR_OWNED`), which it refuses."""
    values = tuning.current_values(loop)
    held = (lambda name: True) if loop.remote is None else (lambda name: name not in tuning.FMR_OWNED)
    return EcuDescription(
        truck=loop.truck.name, fmr=loop.ecu.kind, signals=tuple(loop.names),
        params={p.name: values[p.name] for p in tuning.CATALOGUE if held(p.name)},
        axes=tuple(Axis(a.name, a.unit, a.description, np.array(a.points(loop), dtype=np.float64))
                   for a in tuning.AXES),
        tables=tuple(Table(t.name, t.unit, t.description, tuple(a.name for a in t.axes),
                           np.array(values[t.name], dtype=np.float64))
                     for t in tuning.TABLES if held(t.name)),
        firing_tdc_deg=tuple(float(x) for x in loop.pld.params.firing_tdc_deg))


def description_of_truck(truck: str | None = None) -> EcuDescription:
    """The description of a fresh closed loop of `truck` (default: the preset a run by hand uses), as a run
    of it begins."""
    return describe(ClosedLoop(load_truck(truck or DEFAULT_TRUCK)))
