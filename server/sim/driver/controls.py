"""What a driver operates: the one command type shared by the driver model, the cockpit and the API.

The closed loop reads a `DriverControls` at each driver/ECU task; the driver model writes one from an
`Observation` of what a driver sees. Both are plain frozen values so a run stays reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from server.errors import UserInputError
from server.sim.ecu.fmr import BUTTON_MINUS, BUTTON_OFF, BUTTON_PLUS, BUTTON_RESUME, BUTTON_SET

# Cruise-control buttons are the FMR's bit flags, pressed since the previous task.
CRUISE_BUTTONS_MASK = BUTTON_SET | BUTTON_RESUME | BUTTON_PLUS | BUTTON_MINUS | BUTTON_OFF


def _check_fraction(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and 0.0 <= value <= 1.0):
        raise UserInputError(f"{name} must be within [0, 1], got {value!r}")


@dataclass(frozen=True)
class DriverControls:
    """The cockpit's levers and pedals, each as a fraction of travel unless said otherwise."""

    pedal: float = 0.0  # accelerator pedal 0..1
    brake: float = 0.0  # service brake pedal 0..1
    clutch_pedal: float = 0.0  # 0 released (clutch engaged) .. 1 pressed (disengaged)
    gear: int = 0  # requested gear, 0 neutral, 1..number of gears
    cruise_buttons: int = 0  # ecu.BUTTON_* bits pressed since the previous task
    engine_brake_stage: int = 0  # engine brake lever, 0 off .. the truck's number of stages
    retarder: float = 0.0  # retarder lever 0..1

    def validate(self, gears: int, engine_brake_stages: int) -> DriverControls:
        """Raise a `UserInputError` naming the field and range when a value is out of bounds."""
        for name in ("pedal", "brake", "clutch_pedal", "retarder"):
            _check_fraction(name, getattr(self, name))
        if not (isinstance(self.gear, int) and 0 <= self.gear <= gears):
            raise UserInputError(f"gear must be an integer within [0, {gears}], got {self.gear!r}")
        buttons = self.cruise_buttons
        if not (isinstance(buttons, int) and 0 <= buttons <= CRUISE_BUTTONS_MASK):
            raise UserInputError(
                f"cruise_buttons must be a bit mask within [0, {CRUISE_BUTTONS_MASK}], got {buttons!r}"
            )
        stages = self.engine_brake_stage
        if not (isinstance(stages, int) and 0 <= stages <= engine_brake_stages):
            raise UserInputError(
                f"engine_brake_stage must be an integer within [0, {engine_brake_stages}], got {stages!r}"
            )
        return self


@dataclass(frozen=True)
class Observation:
    """What a driver sees of the truck at a task instant (true values, not the ECU's readings)."""

    time_s: float
    distance_m: float
    vehicle_speed_kmh: float
    vehicle_acceleration_m_s2: float
    engine_speed_rpm: float
    gear: int  # engaged gear, 0 in neutral or while shifting
    shifting: bool
    clutch_locked: bool
    road_gradient_pct: float
    cruise_set_kmh: float  # 0 when cruise control is off
