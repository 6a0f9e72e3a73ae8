"""Readers for VECTO's data files: CSV curves and maps, drive cycles and the JSON component files.

VECTO (European Commission, EUPL v1.1) writes CSV files with a header row of `name [unit]` or
`<id>` columns, optional `#` comments, UTF-8 with or without a byte order mark (some files are
Windows-1252, e.g. `m/s²` in .vacc headers), and JSON component files starting with a BOM.
Columns are found by their header name, as VECTO does, so their order does not matter.

Every reader returns a frozen structure of float64 numpy arrays with the unit in each name. Bad
input raises `UserInputError` naming the file, the line and the column (or the JSON key).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from server.errors import UserInputError

NO_FILE = "<NOFILE>"


@dataclass(frozen=True)
class Column:
    """One expected CSV column: the field it fills, the header names VECTO accepts, a default if optional."""

    field: str
    names: tuple[str, ...]
    default: float | None = None


@dataclass(frozen=True)
class Table:
    """Numeric CSV content: one float64 array per field and the file line of every row."""

    path: Path
    columns: dict[str, np.ndarray]
    header_names: dict[str, str]
    line_numbers: np.ndarray

    def __getitem__(self, field: str) -> np.ndarray:
        return self.columns[field]


@dataclass(frozen=True)
class FullLoadCurve:
    """.vfld: full-load and drag (motoring) torque over engine speed, and the full-load build-up PT1."""

    path: Path
    engine_speed_rpm: np.ndarray
    full_load_torque_nm: np.ndarray
    drag_torque_nm: np.ndarray
    pt1_time_constant_s: np.ndarray


@dataclass(frozen=True)
class FuelMap:
    """.vmap: fuel consumption at scattered (engine speed, engine torque) points."""

    path: Path
    engine_speed_rpm: np.ndarray
    engine_torque_nm: np.ndarray
    fuel_rate_g_h: np.ndarray


@dataclass(frozen=True)
class TransmissionLossMap:
    """.vtlm: torque loss on a full grid over the input side's speed and torque (loss[speed, torque])."""

    path: Path
    input_speed_rpm: np.ndarray
    input_torque_nm: np.ndarray
    torque_loss_nm: np.ndarray


@dataclass(frozen=True)
class RetarderLossMap:
    """.vrlm: the retarder's drag loss torque over retarder speed (it always brakes, even when off)."""

    path: Path
    retarder_speed_rpm: np.ndarray
    loss_torque_nm: np.ndarray


@dataclass(frozen=True)
class ShiftPolygon:
    """.vgbs: engine speed below which to shift down and above which to shift up, over engine torque."""

    path: Path
    engine_torque_nm: np.ndarray
    downshift_speed_rpm: np.ndarray
    upshift_speed_rpm: np.ndarray


@dataclass(frozen=True)
class AccelerationLimits:
    """.vacc: the driver's largest acceleration and (negative) deceleration over vehicle speed."""

    path: Path
    vehicle_speed_kmh: np.ndarray
    max_acceleration_m_s2: np.ndarray
    max_deceleration_m_s2: np.ndarray


@dataclass(frozen=True)
class Cycle:
    """.vdri distance-based drive cycle: from each distance on, a target speed and road gradient.

    A row with `stop_time_s > 0` is a stop: the truck halts there for that long, then drives on.
    """

    path: Path
    distance_m: np.ndarray
    target_speed_kmh: np.ndarray
    gradient_pct: np.ndarray
    stop_time_s: np.ndarray


@dataclass(frozen=True)
class Whtc:
    """WHTC.csv: the 1 Hz World Harmonized Transient Cycle, speed and torque normalized in percent.

    Motoring points carry `torque_norm_pct = -1` (VECTO's convention: drag torque there).
    """

    path: Path
    time_s: np.ndarray
    engine_speed_norm_pct: np.ndarray
    torque_norm_pct: np.ndarray


def _referrer_note(referenced_by: str | None) -> str:
    return f" (referenced by {referenced_by})" if referenced_by else ""


def read_text(path: str | Path, referenced_by: str | None = None) -> str:
    """A VECTO file's text: UTF-8 with or without BOM, else Windows-1252; missing: UserInputError."""
    file_path = Path(path)
    try:
        raw = file_path.read_bytes()
    except FileNotFoundError:
        problem = "file not found"
    except IsADirectoryError:
        problem = "is a directory, not a file"
    except OSError as exc:
        problem = f"cannot read ({exc.strerror})"
    else:
        problem = ""
    if problem:
        raise UserInputError(f"{file_path}: {problem}{_referrer_note(referenced_by)}")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        return raw.decode("cp1252", errors="replace")


def read_rows(
    path: str | Path, referenced_by: str | None = None
) -> tuple[int, list[str], list[tuple[int, list[str]]]]:
    """The header line number, header cells and (line number, cells) of every data row.

    `#` starts a comment to the end of the line; blank lines are skipped.
    """
    file_path = Path(path)
    text = read_text(file_path, referenced_by)
    header_line = 0
    header: list[str] = []
    rows: list[tuple[int, list[str]]] = []
    for line_number, line in enumerate(text.splitlines(), start=1):
        content = line.split("#", 1)[0].strip()
        if not content:
            continue
        cells = [cell.strip() for cell in content.split(",")]
        if not header:
            header_line, header = line_number, cells
        else:
            rows.append((line_number, cells))
    if not header:
        raise UserInputError(f"{file_path}: empty file, expected a header row{_referrer_note(referenced_by)}")
    return header_line, header, rows


def _header_key(cell: str) -> str:
    """`Mfull [Nm]` -> `mfull`; `<PT1> [s]` -> `<pt1>`: the name without its unit, lower case."""
    return re.sub(r"\[.*?\]", "", cell).strip().lower()


def read_table(
    path: str | Path,
    columns: Sequence[Column],
    referenced_by: str | None = None,
    min_rows: int = 1,
) -> Table:
    """Read the given numeric columns of a VECTO CSV file, found by header name."""
    file_path = Path(path)
    header_line, header, rows = read_rows(file_path, referenced_by)
    keys = [_header_key(cell) for cell in header]
    positions: dict[str, int | None] = {}
    header_names: dict[str, str] = {}
    for column in columns:
        wanted = [name.lower() for name in column.names]
        index = next((i for i, key in enumerate(keys) if key in wanted), None)
        if index is None and column.default is None:
            raise UserInputError(
                f"{file_path}: line {header_line}: no column {column.names[0]!r} in the header "
                f"(found: {', '.join(header)})"
            )
        positions[column.field] = index
        header_names[column.field] = header[index] if index is not None else column.names[0]
    if len(rows) < min_rows:
        raise UserInputError(
            f"{file_path}: needs at least {min_rows} data row{'s' if min_rows > 1 else ''}, found {len(rows)}"
        )
    values = {column.field: np.empty(len(rows)) for column in columns}
    for row_index, (line_number, cells) in enumerate(rows):
        for column in columns:
            index = positions[column.field]
            if index is None:
                values[column.field][row_index] = column.default
                continue
            name = header_names[column.field]
            if index >= len(cells):
                raise UserInputError(
                    f"{file_path}: line {line_number}: column {name!r} is missing "
                    f"(the row has {len(cells)} fields, the header {len(header)})"
                )
            values[column.field][row_index] = _parse_number(cells[index], file_path, line_number, name)
    line_numbers = np.array([line_number for line_number, _ in rows], dtype=np.int64)
    return Table(file_path, values, header_names, line_numbers)


def _parse_number(text: str, path: Path, line_number: int, name: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise UserInputError(
            f"{path}: line {line_number}: column {name!r} must be a finite number, got {text!r}"
        )
    return value


def require_increasing(table: Table, field: str) -> None:
    """A curve's x column must rise strictly from row to row; else name the line where it does not."""
    values = table[field]
    for i in range(1, len(values)):
        if not values[i] > values[i - 1]:
            raise UserInputError(
                f"{table.path}: line {table.line_numbers[i]}: column {table.header_names[field]!r} must "
                f"increase strictly, got {values[i]:g} after {values[i - 1]:g} "
                f"on line {table.line_numbers[i - 1]}"
            )


def require_at_least(table: Table, field: str, lower_bound: float) -> None:
    """Every value of the column is >= lower_bound; else name the first line where it is not."""
    values = table[field]
    bad = np.flatnonzero(values < lower_bound)
    if bad.size:
        i = int(bad[0])
        raise UserInputError(
            f"{table.path}: line {table.line_numbers[i]}: column {table.header_names[field]!r} must be "
            f">= {lower_bound:g}, got {values[i]:g}"
        )


def read_vfld(path: str | Path, referenced_by: str | None = None) -> FullLoadCurve:
    """Engine full-load curve: speed rising, full-load torque >= 0, drag torque <= 0 (PT1 0 s if absent)."""
    table = read_table(
        path,
        (
            Column("speed", ("n", "engine speed")),
            Column("full", ("Mfull", "full load torque")),
            Column("drag", ("Mdrag", "motoring torque", "drag torque")),
            Column("pt1", ("<PT1>", "PT1"), default=0.0),
        ),
        referenced_by,
        min_rows=2,
    )
    require_increasing(table, "speed")
    require_at_least(table, "speed", 0.0)
    require_at_least(table, "full", 0.0)
    require_at_least(table, "pt1", 0.0)
    positive_drag = np.flatnonzero(table["drag"] > 0.0)
    if positive_drag.size:
        i = int(positive_drag[0])
        raise UserInputError(
            f"{table.path}: line {table.line_numbers[i]}: column {table.header_names['drag']!r} must be <= 0 "
            f"(drag torque is negative), got {table['drag'][i]:g}"
        )
    return FullLoadCurve(table.path, table["speed"], table["full"], table["drag"], table["pt1"])


def read_vmap(path: str | Path, referenced_by: str | None = None) -> FuelMap:
    """Engine fuel map: scattered points, fuel rate >= 0."""
    table = read_table(
        path,
        (
            Column("speed", ("engine speed", "n")),
            Column("torque", ("torque", "T", "engine torque")),
            Column("fuel", ("fuel consumption", "FC")),
        ),
        referenced_by,
        min_rows=3,
    )
    require_at_least(table, "speed", 0.0)
    require_at_least(table, "fuel", 0.0)
    return FuelMap(table.path, table["speed"], table["torque"], table["fuel"])


def read_vtlm(path: str | Path, referenced_by: str | None = None) -> TransmissionLossMap:
    """Gear or axle loss map; the points must fill a full (speed x torque) grid, each point once."""
    table = read_table(
        path,
        (
            Column("speed", ("Input Speed",)),
            Column("torque", ("Input Torque",)),
            Column("loss", ("Torque Loss",)),
        ),
        referenced_by,
        min_rows=4,
    )
    require_at_least(table, "speed", 0.0)
    require_at_least(table, "loss", 0.0)
    speeds = np.unique(table["speed"])
    torques = np.unique(table["torque"])
    loss = np.full((speeds.size, torques.size), np.nan)
    rows_of = np.searchsorted(speeds, table["speed"])
    cols_of = np.searchsorted(torques, table["torque"])
    for i, (r, c) in enumerate(zip(rows_of, cols_of, strict=True)):
        if not np.isnan(loss[r, c]):
            raise UserInputError(
                f"{table.path}: line {table.line_numbers[i]}: point (input speed {speeds[r]:g} rpm, "
                f"input torque {torques[c]:g} Nm) appears twice"
            )
        loss[r, c] = table["loss"][i]
    if speeds.size < 2 or torques.size < 2:
        raise UserInputError(f"{table.path}: needs at least 2 input speeds and 2 input torques")
    missing = np.argwhere(np.isnan(loss))
    if missing.size:
        r, c = missing[0]
        raise UserInputError(
            f"{table.path}: the loss map must be a full grid of input speed x input torque; missing "
            f"{missing.shape[0]} point(s), the first at {speeds[r]:g} rpm, {torques[c]:g} Nm"
        )
    return TransmissionLossMap(table.path, speeds, torques, loss)


def read_vrlm(path: str | Path, referenced_by: str | None = None) -> RetarderLossMap:
    """Retarder loss map: speed rising, loss torque >= 0."""
    table = read_table(
        path,
        (Column("speed", ("Retarder Speed",)), Column("loss", ("Loss Torque", "Torque Loss"))),
        referenced_by,
        min_rows=2,
    )
    require_increasing(table, "speed")
    require_at_least(table, "speed", 0.0)
    require_at_least(table, "loss", 0.0)
    return RetarderLossMap(table.path, table["speed"], table["loss"])


def read_vgbs(path: str | Path, referenced_by: str | None = None) -> ShiftPolygon:
    """Shift polygons: engine torque rising; the downshift line below the upshift line at every point."""
    table = read_table(
        path,
        (
            Column("torque", ("M", "engine torque")),
            Column("down", ("nDown", "downshift rpm")),
            Column("up", ("nUp", "upshift rpm")),
        ),
        referenced_by,
        min_rows=2,
    )
    require_increasing(table, "torque")
    require_at_least(table, "down", 0.0)
    crossed = np.flatnonzero(table["down"] >= table["up"])
    if crossed.size:
        i = int(crossed[0])
        raise UserInputError(
            f"{table.path}: line {table.line_numbers[i]}: column {table.header_names['down']!r} "
            f"({table['down'][i]:g}) must be below column {table.header_names['up']!r} ({table['up'][i]:g})"
        )
    return ShiftPolygon(table.path, table["torque"], table["down"], table["up"])


def read_vacc(path: str | Path, referenced_by: str | None = None) -> AccelerationLimits:
    """Driver acceleration limits: speed rising from >= 0, acceleration > 0, deceleration < 0."""
    table = read_table(
        path,
        (Column("speed", ("v",)), Column("acc", ("acc",)), Column("dec", ("dec",))),
        referenced_by,
        min_rows=2,
    )
    require_increasing(table, "speed")
    require_at_least(table, "speed", 0.0)
    for field, sign_ok, wanted in (("acc", table["acc"] > 0.0, "> 0"), ("dec", table["dec"] < 0.0, "< 0")):
        bad = np.flatnonzero(~sign_ok)
        if bad.size:
            i = int(bad[0])
            raise UserInputError(
                f"{table.path}: line {table.line_numbers[i]}: column {table.header_names[field]!r} must be "
                f"{wanted}, got {table[field][i]:g}"
            )
    return AccelerationLimits(table.path, table["speed"], table["acc"], table["dec"])


def read_vdri(path: str | Path, referenced_by: str | None = None) -> Cycle:
    """Distance-based drive cycle (`<s>`, `<v>`, optional `<grad>`, `<stop>`): distance rising, speed >= 0."""
    header_line, header, _ = read_rows(path, referenced_by)
    keys = {_header_key(cell) for cell in header}
    if "<t>" in keys and "<s>" not in keys:
        raise UserInputError(
            f"{Path(path)}: line {header_line}: a time-based cycle (column '<t>'); the bench reads "
            f"distance-based cycles with columns <s>, <v>, <grad>, <stop>"
        )
    table = read_table(
        path,
        (
            Column("s", ("<s>",)),
            Column("v", ("<v>",)),
            Column("grad", ("<grad>",), default=0.0),
            Column("stop", ("<stop>",)),
        ),
        referenced_by,
        min_rows=2,
    )
    require_increasing(table, "s")
    require_at_least(table, "v", 0.0)
    require_at_least(table, "stop", 0.0)
    return Cycle(table.path, table["s"], table["v"], table["grad"], table["stop"])


def read_whtc(path: str | Path, referenced_by: str | None = None) -> Whtc:
    """The normalized WHTC (declaration_tables/WHTC.csv): time rising, speed within 0..100 %."""
    table = read_table(
        path,
        (
            Column("time", ("time", "<t>", "t")),
            Column("speed", ("n_norm",)),
            Column("torque", ("T_norm",)),
        ),
        referenced_by,
        min_rows=2,
    )
    require_increasing(table, "time")
    require_at_least(table, "speed", 0.0)
    require_at_least(table, "torque", -1.0)
    return Whtc(table.path, table["time"], table["speed"], table["torque"])


@dataclass(frozen=True)
class JsonFile:
    """A VECTO JSON component file (`{"Header": ..., "Body": ...}`), or an object inside it, with typed
    getters whose errors name the file and the full key (`Body.AxleConfig.Axles[1].RRCISO`)."""

    path: Path
    body: dict[str, Any]
    prefix: str = "Body"

    def key_name(self, key: str) -> str:
        """The full dotted name of a key, as error messages show it."""
        return f"{self.prefix}.{key}"

    def _lookup(self, key: str) -> Any:
        node: Any = self.body
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                raise UserInputError(f"{self.path}: key '{self.key_name(key)}' is missing")
            node = node[part]
        return node

    def has(self, key: str) -> bool:
        """True when the dotted key exists."""
        node: Any = self.body
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                return False
            node = node[part]
        return True

    def number(self, key: str, lower_bound: float | None = None, upper_bound: float | None = None) -> float:
        """A finite number at the key, within the bounds if given."""
        value = self._lookup(key)
        name = self.key_name(key)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise UserInputError(f"{self.path}: key '{name}' must be a finite number, got {value!r}")
        too_low = lower_bound is not None and value < lower_bound
        too_high = upper_bound is not None and value > upper_bound
        if too_low or too_high:
            allowed = _describe_bounds(lower_bound, upper_bound)
            raise UserInputError(f"{self.path}: key '{name}' must be {allowed}, got {value:g}")
        return float(value)

    def text(self, key: str) -> str:
        """A string at the key."""
        value = self._lookup(key)
        if not isinstance(value, str):
            raise UserInputError(f"{self.path}: key '{self.key_name(key)}' must be a string, got {value!r}")
        return value

    def flag(self, key: str) -> bool:
        """A boolean at the key."""
        value = self._lookup(key)
        if not isinstance(value, bool):
            raise UserInputError(
                f"{self.path}: key '{self.key_name(key)}' must be true or false, got {value!r}"
            )
        return value

    def items(self, key: str, min_count: int = 0) -> list[JsonFile]:
        """The list of objects at the key, each wrapped so its errors name `key[i]`."""
        value = self._lookup(key)
        if not isinstance(value, list) or not all(isinstance(item, dict) for item in value):
            raise UserInputError(f"{self.path}: key '{self.key_name(key)}' must be a list of objects")
        if len(value) < min_count:
            raise UserInputError(
                f"{self.path}: key '{self.key_name(key)}' needs at least {min_count} entries, "
                f"found {len(value)}"
            )
        return [JsonFile(self.path, item, f"{self.key_name(key)}[{i}]") for i, item in enumerate(value)]

    def strings(self, key: str) -> list[str]:
        """The list of strings at the key."""
        value = self._lookup(key)
        if not isinstance(value, list) or not all(isinstance(item, str) for item in value):
            raise UserInputError(f"{self.path}: key '{self.key_name(key)}' must be a list of strings")
        return list(value)

    def file(self, key: str) -> Path | None:
        """The file the key names, relative to this file's folder; None for `<NOFILE>`, `-` or empty."""
        name = self.text(key).strip()
        if not name or name.upper() == NO_FILE or name == "-":
            return None
        return self.path.parent / name.replace("\\", "/")

    def where(self, key: str) -> str:
        """`FILE key 'Body.KEY'`: how a referenced file's error names its referrer."""
        return f"{self.path} key '{self.key_name(key)}'"


def _describe_bounds(lower_bound: float | None, upper_bound: float | None) -> str:
    if lower_bound is not None and upper_bound is not None:
        return f"within [{lower_bound:g}, {upper_bound:g}]"
    if lower_bound is not None:
        return f">= {lower_bound:g}"
    return f"<= {upper_bound:g}"


def read_json(path: str | Path, referenced_by: str | None = None) -> JsonFile:
    """A VECTO JSON file's Body; a syntax error names the line and column."""
    file_path = Path(path)
    text = read_text(file_path, referenced_by)
    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UserInputError(
            f"{file_path}: line {exc.lineno}, column {exc.colno}: invalid JSON ({exc.msg})"
        ) from None
    if not isinstance(document, dict) or not isinstance(document.get("Body"), dict):
        raise UserInputError(f"{file_path}: expected a JSON object with a 'Body' object (a VECTO file)")
    return JsonFile(file_path, document["Body"])
