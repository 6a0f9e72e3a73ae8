"""Speed cycles the driver model follows, distance-based or time-based, as one type.

- Distance-based (VECTO `.vdri`, read by `vecto_formats.read_vdri`): each row's target speed holds from
  its distance to the next row's (VECTO's convention). A row with target speed 0 or a stop time is a
  stop: the truck halts at that distance for the stop time, then drives on at the next row's speed.
- Time-based (a CSV `time_s, speed_kmh[, gradient_pct]` or an inline table in a profile): the target
  speed is linear between rows; standing still is a stretch of speed 0, there are no separate stops.

The gradient is linear between rows in both kinds, as the plant's road is (`vehicle.road_arrays`);
`road_points()` gives the plant that road (for a time-based cycle over the distance the target speed
covers). Beyond the last row the cycle has ended: the target is 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit

from server.errors import UserInputError
from server.sim.plant.tables import interp_held
from server.sim.plant.vehicle import GRADIENT_LIMIT_PCT
from server.sim.trucks.vecto_formats import (
    Column,
    read_rows,
    read_table,
    read_vdri,
    require_at_least,
    require_increasing,
)

DISTANCE_BASED = "distance"
TIME_BASED = "time"
EXTENSIONS = (".vdri", ".csv")
SPEED_LIMIT_KMH = 200.0


@dataclass(frozen=True)
class Stop:
    """A stop of a distance-based cycle: where the truck halts and for how long."""

    index: int  # row of the cycle
    distance_m: float
    stop_time_s: float


@dataclass(frozen=True)
class SpeedCycle:
    """A speed cycle: rows at increasing `position` (distance_m or time_s, per `kind`)."""

    source: str  # file path, or where in a profile the inline table is
    kind: str  # DISTANCE_BASED or TIME_BASED
    position: np.ndarray  # distance_m or time_s of each row, strictly increasing
    target_speed_kmh: np.ndarray  # as given: 0 at a stop row
    gradient_pct: np.ndarray
    stop_time_s: np.ndarray  # > 0 at timed stops of a distance-based cycle, else 0

    is_stop: np.ndarray = field(init=False, repr=False)  # rows where a distance-based cycle halts
    drive_speed_kmh: np.ndarray = field(init=False, repr=False)  # speed to drive at from each row on
    _max_speed_kmh: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        arrays = (self.position, self.target_speed_kmh, self.gradient_pct, self.stop_time_s)
        if len({a.shape for a in arrays}) != 1 or self.position.size < 2:
            raise UserInputError(f"cycle {self.source}: needs at least 2 rows with equal columns")
        if self.kind not in (DISTANCE_BASED, TIME_BASED):
            raise UserInputError(f"cycle {self.source}: kind must be {DISTANCE_BASED!r} or {TIME_BASED!r}")
        stops = np.zeros(self.position.size, dtype=bool)
        if self.kind == DISTANCE_BASED:
            stops = (self.target_speed_kmh == 0.0) | (self.stop_time_s > 0.0)
        # at a stop row one drives away at the speed of the next row that is not a stop (0 if none)
        speed = self.target_speed_kmh.copy()
        following = 0.0
        for i in range(speed.size - 1, -1, -1):
            if stops[i]:
                speed[i] = max(speed[i], following)
            following = speed[i]
        object.__setattr__(self, "is_stop", stops)
        object.__setattr__(self, "drive_speed_kmh", speed)
        object.__setattr__(self, "_max_speed_kmh", float(self.target_speed_kmh.max()))

    @property
    def is_distance_based(self) -> bool:
        return self.kind == DISTANCE_BASED

    @property
    def end(self) -> float:
        """The last row's position: the cycle's length (m) or duration (s)."""
        return float(self.position[-1])

    @property
    def max_speed_kmh(self) -> float:
        return self._max_speed_kmh

    def position_of(self, time_s: float, distance_m: float) -> float:
        """Where in the cycle a truck is: its distance for a distance-based cycle, else the time."""
        return distance_m if self.is_distance_based else time_s

    def finished(self, position: float) -> bool:
        """True from the last row's position on."""
        return position >= self.end

    def target_speed_at(self, position: float) -> float:
        """Target speed, km/h: held per row (distance) or linear (time); 0 once the cycle has ended."""
        return target_at_kmh(position, self.kind == DISTANCE_BASED, self.position, self.drive_speed_kmh,
                             self.target_speed_kmh)

    def gradient_at(self, position: float) -> float:
        """Road gradient, percent, linear between rows and held beyond the ends."""
        return interp_held(position, self.position, self.gradient_pct)

    def next_stop(self, after_m: float) -> Stop | None:
        """The first stop beyond `after_m` (the last stop already served), None when there is none."""
        if not self.is_distance_based:
            return None
        i = next_stop_row(after_m, self.position, self.is_stop)
        return None if i < 0 else Stop(i, float(self.position[i]), float(self.stop_time_s[i]))

    def lookahead_target_kmh(self, position: float, decel_m_s2: float, served_stop_m: float = -math.inf
                             ) -> float:
        """The highest speed now from which braking at `decel_m_s2` meets every lower target ahead.

        Distance-based: min over rows j ahead of sqrt(v_j^2 + 2 a (s_j - s)), with v_j = 0 at every stop
        beyond `served_stop_m` (a stop not yet served but already passed asks for 0 now). Time-based:
        min over rows j ahead of v_j + a (t_j - t). Always at most `target_speed_at(position)`.
        """
        if not (math.isfinite(decel_m_s2) and decel_m_s2 > 0.0):
            raise UserInputError(f"look-ahead deceleration must be > 0 m/s^2, got {decel_m_s2}")
        return lookahead_kmh(position, decel_m_s2, served_stop_m, self.target_speed_at(position),
                             self.lookahead_horizon(decel_m_s2), self.kind == DISTANCE_BASED, self.position,
                             self.drive_speed_kmh, self.target_speed_kmh, self.is_stop)

    def lookahead_horizon(self, decel_m_s2: float) -> float:
        """How far ahead a lower target can matter (m, or s for a time-based cycle): the braking distance
        (or time) from the cycle's top speed at `decel_m_s2`."""
        if self.kind == DISTANCE_BASED:
            return (self.max_speed_kmh / 3.6) ** 2 / (2.0 * decel_m_s2)
        return self.max_speed_kmh / 3.6 / decel_m_s2

    def road_points(self) -> list[tuple[float, float]]:
        """(distance_m, gradient_pct) points of the road for the plant; for a time-based cycle the
        distance is what its target speed covers (standstill rows, which add no distance, are dropped)."""
        if self.is_distance_based:
            return [(float(s), float(g)) for s, g in zip(self.position, self.gradient_pct, strict=True)]
        speed_m_s = self.target_speed_kmh / 3.6
        steps = 0.5 * (speed_m_s[1:] + speed_m_s[:-1]) * np.diff(self.position)
        distance = np.concatenate(([0.0], np.cumsum(steps)))
        points = [(0.0, float(self.gradient_pct[0]))]
        for s, g in zip(distance[1:], self.gradient_pct[1:], strict=True):
            if s > points[-1][0]:
                points.append((float(s), float(g)))
        return points


@njit(cache=True, nogil=True, _nrt=False)
def target_at_kmh(position: float, distance_based: bool, positions: np.ndarray, drive_speed_kmh: np.ndarray,
                  target_speed_kmh: np.ndarray) -> float:
    """`SpeedCycle.target_speed_at` on the cycle's rows (compiled: the driver's task asks for it)."""
    if position >= positions[positions.shape[0] - 1]:  # the cycle has ended
        return 0.0
    if distance_based:
        return drive_speed_kmh[max(np.searchsorted(positions, position, side="right") - 1, 0)]
    return interp_held(position, positions, target_speed_kmh)


@njit(cache=True, nogil=True, _nrt=False)
def next_stop_row(after_m: float, positions: np.ndarray, is_stop: np.ndarray) -> int:
    """The row of the first stop beyond `after_m`, -1 when there is none."""
    for i in range(positions.shape[0]):
        if is_stop[i] and positions[i] > after_m:
            return i
    return -1


@njit(cache=True, nogil=True, _nrt=False)
def lookahead_kmh(position: float, decel_m_s2: float, served_stop_m: float, target_kmh: float,
                   horizon: float, distance_based: bool, positions: np.ndarray, drive_speed_kmh: np.ndarray,
                   target_speed_kmh: np.ndarray, is_stop: np.ndarray) -> float:
    """`SpeedCycle.lookahead_target_kmh` over the rows within `horizon` ahead (compiled: the driver's task
    asks for it, and a distance-based cycle has dozens of rows in the horizon)."""
    first = np.searchsorted(positions, position, side="right")
    last = np.searchsorted(positions, position + horizon + 1.0, side="right")
    lowest = target_kmh
    if distance_based:
        for j in range(first):
            if is_stop[j] and positions[j] > served_stop_m:  # a stop passed but not served
                return 0.0
        for j in range(first, last):
            pending = is_stop[j] and positions[j] > served_stop_m
            speed_m_s = (0.0 if pending else drive_speed_kmh[j]) / 3.6
            allowed = math.sqrt(speed_m_s * speed_m_s + 2.0 * decel_m_s2 * (positions[j] - position)) * 3.6
            lowest = min(lowest, allowed)
    else:
        for j in range(first, last):
            lowest = min(lowest, target_speed_kmh[j] + decel_m_s2 * 3.6 * (positions[j] - position))
    return lowest


def _check_values(where: str, speed: np.ndarray, gradient: np.ndarray, line_of: Callable[[int, str], str]
                  ) -> None:
    """Speeds within 0..200 km/h and gradients within the plant road's limit, naming the line of the first
    bad row."""
    for values, name, lo, hi in ((speed, "speed", 0.0, SPEED_LIMIT_KMH),
                                 (gradient, "gradient", -GRADIENT_LIMIT_PCT, GRADIENT_LIMIT_PCT)):
        bad = np.flatnonzero((values < lo) | (values > hi))
        if bad.size:
            i = int(bad[0])
            raise UserInputError(
                f"{where}{line_of(i, name)} must be within [{lo:g}, {hi:g}], got {values[i]:g}"
            )


def cycle_from_vdri(path: str | Path, referenced_by: str | None = None) -> SpeedCycle:
    """A distance-based cycle from a VECTO .vdri file."""
    cycle = read_vdri(path, referenced_by)
    _, _, rows = read_rows(cycle.path, referenced_by)
    names = {"speed": "<v>", "gradient": "<grad>"}
    _check_values(f"{cycle.path}: ", cycle.target_speed_kmh, cycle.gradient_pct,
                  lambda i, name: f"line {rows[i][0]}: column {names[name]!r}")
    return SpeedCycle(str(cycle.path), DISTANCE_BASED, cycle.distance_m, cycle.target_speed_kmh,
                      cycle.gradient_pct, cycle.stop_time_s)


def cycle_from_csv(path: str | Path, referenced_by: str | None = None) -> SpeedCycle:
    """A time-based cycle from a CSV file with a header `time_s, speed_kmh[, gradient_pct]`."""
    table = read_table(
        path,
        (Column("time", ("time_s",)), Column("speed", ("speed_kmh",)),
         Column("gradient", ("gradient_pct",), default=0.0)),
        referenced_by,
        min_rows=2,
    )
    require_increasing(table, "time")
    require_at_least(table, "time", 0.0)
    _check_values(f"{table.path}: ", table["speed"], table["gradient"],
                  lambda i, name: f"line {table.line_numbers[i]}: column {table.header_names[name]!r}")
    zeros = np.zeros(table["time"].size)
    return SpeedCycle(str(table.path), TIME_BASED, table["time"], table["speed"], table["gradient"], zeros)


def cycle_from_table(rows: object, where: str) -> SpeedCycle:
    """A time-based cycle from an inline profile table: rows [time_s, speed_kmh] or
    [time_s, speed_kmh, gradient_pct]; errors name `where` and the row."""
    if not isinstance(rows, list) or len(rows) < 2:
        raise UserInputError(
            f"{where}: expected a list of at least 2 rows "
            f"[time_s, speed_kmh] or [time_s, speed_kmh, gradient_pct]"
        )
    values = np.zeros((len(rows), 3))
    for i, row in enumerate(rows):
        ok = isinstance(row, list | tuple) and len(row) in (2, 3) and all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in row)
        if not ok:
            raise UserInputError(
                f"{where}[{i}]: expected [time_s, speed_kmh] or [time_s, speed_kmh, gradient_pct] "
                f"as finite numbers, got {row!r}"
            )
        values[i, : len(row)] = row
        if i and values[i, 0] <= values[i - 1, 0]:
            raise UserInputError(
                f"{where}[{i}]: time_s must increase strictly, "
                f"got {values[i, 0]:g} after {values[i - 1, 0]:g}"
            )
    if values[0, 0] < 0.0:
        raise UserInputError(f"{where}[0]: time_s must be >= 0, got {values[0, 0]:g}")
    columns = {"speed": "speed_kmh", "gradient": "gradient_pct"}
    _check_values(f"{where}", values[:, 1], values[:, 2],
                  lambda i, name: f"[{i}] {columns[name]}")
    return SpeedCycle(where, TIME_BASED, values[:, 0].copy(), values[:, 1].copy(), values[:, 2].copy(),
                      np.zeros(len(rows)))


def load_cycle(path: str | Path, referenced_by: str | None = None) -> SpeedCycle:
    """A cycle file by extension: `.vdri` (distance-based, VECTO) or `.csv` (time-based)."""
    file_path = Path(path)
    suffix = file_path.suffix.lower()
    if suffix == ".vdri":
        return cycle_from_vdri(file_path, referenced_by)
    if suffix == ".csv":
        return cycle_from_csv(file_path, referenced_by)
    note = f" (referenced by {referenced_by})" if referenced_by else ""
    raise UserInputError(
        f"cycle {file_path}{note}: unknown extension {file_path.suffix or '(none)'!r}; "
        f"allowed: {', '.join(EXTENSIONS)}"
    )

