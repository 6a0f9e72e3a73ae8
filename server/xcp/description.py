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
    """A calibration curve (one axis) or map (two, x then y) as the ECU holds it; read-only over XCP."""

    name: str
    unit: str
    description: str
    axes: tuple[str, ...]
    values: np.ndarray  # shape (len x,) or (len x, len y)


@dataclass(frozen=True)
class EcuDescription:
    """A run's ECU for XCP: the truck, the recorded signals in row order, every catalogue parameter's value
    when the run began (the reference page), the curves and maps, and the firing TDCs of the cylinders."""

    truck: str
    signals: tuple[str, ...]
    params: dict[str, float]
    axes: tuple[Axis, ...]
    tables: tuple[Table, ...]
    firing_tdc_deg: tuple[float, ...]

    @property
    def name(self) -> str:
        """The A2L's name (GET_ID type 1): one per truck, since the curves' sizes and cylinders follow it."""
        safe = "".join(c if c.isalnum() else "_" for c in self.truck)
        return f"hilbench_{safe}"

    def unit(self, signal: str) -> str:
        return unit_for_signal(signal)

    def signal_text(self, signal: str) -> str:
        return signal_description(signal) or signal.replace("_", " ")


def describe(loop: ClosedLoop) -> EcuDescription:
    """The description of `loop` (call it where the loop may be read: the session thread, or a loop of
    one's own); arrays are copied."""
    pld, fmr = loop.pld.params, loop.fmr.params
    axes = (
        Axis("pld_full_load_speed_axis_rpm", "rpm", "PLD full-load and smoke-limit curves: engine speed",
             pld.full_load_speed_rpm),
        Axis("pld_quantity_axis_mg", "mg", "PLD maps: injection quantity per stroke", pld.quantity_axis_mg),
        Axis("pld_speed_axis_rpm", "rpm", "PLD maps: engine speed", pld.speed_axis_rpm),
        Axis("fmr_pedal_axis", "", "FMR pedal map: accelerator pedal 0..1", fmr.pedal_axis),
        Axis("fmr_speed_axis_rpm", "rpm", "FMR pedal map: engine speed", fmr.speed_axis_rpm),
    )
    curve = ("pld_full_load_speed_axis_rpm",)
    pld_map = ("pld_quantity_axis_mg", "pld_speed_axis_rpm")
    tables = (
        Table("pld_full_load_torque_nm", "Nm", "PLD full-load torque over engine speed", curve,
              pld.full_load_torque_nm),
        Table("pld_smoke_air_fuel_ratio", "", "PLD smoke limit: least air/fuel ratio over engine speed "
              "(scaled by smoke_min_air_fuel_ratio)", curve, smoke_curve(loop)),
        Table("pld_full_load_pt1_s", "s",
              "PLD transient full-load limit: PT1 time constant over engine speed", curve,
              pld.full_load_pt1_s),
        Table("pld_torque_map_nm", "Nm", "PLD torque map: engine torque over quantity and speed", pld_map,
              pld.torque_map_nm),
        Table("pld_soi_map_deg", "deg", "PLD start of injection before firing TDC over quantity and speed",
              pld_map, pld.soi_map_deg),
        Table("fmr_pedal_map_nm", "Nm", "FMR torque demand over pedal and engine speed",
              ("fmr_pedal_axis", "fmr_speed_axis_rpm"), fmr.pedal_map_nm),
    )
    return EcuDescription(
        truck=loop.truck.name, signals=tuple(loop.names), params=tuning.current_values(loop),
        axes=tuple(Axis(a.name, a.unit, a.description, np.array(a.points, dtype=np.float64)) for a in axes),
        tables=tuple(Table(t.name, t.unit, t.description, t.axes, np.array(t.values, dtype=np.float64))
                     for t in tables),
        firing_tdc_deg=tuple(float(x) for x in pld.firing_tdc_deg))


def smoke_curve(loop: ClosedLoop) -> np.ndarray:
    """The smoke limit's curve as the loop's kernels read it now (a copy)."""
    return np.array(loop.pld.params.smoke_air_fuel_ratio, dtype=np.float64)


def description_of_truck(truck: str | None = None) -> EcuDescription:
    """The description of a fresh closed loop of `truck` (default: the preset a run by hand uses), as a run
    of it begins."""
    return describe(ClosedLoop(load_truck(truck or DEFAULT_TRUCK)))
