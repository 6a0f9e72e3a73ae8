"""Recordings of a run: time, named signals with units, and the fault/DTC event list, by file extension.

- `.mf4`: MDF4 through asammdf. One channel group `signals` with `time` (seconds) as the master
  channel and one channel per signal with its unit; one group `events` with the string channels
  `event_kind`, `event_name`, `event_detail` whose timestamps are the event times, so any MDF viewer
  shows the fault switchings and DTCs on the time axis.
- `.csv`: a header line of names (`time_s` first), one row per sample, and nothing else, so that
  `hilbench identify --data`, spreadsheets and pandas read it without options. Units and events do not
  fit a rectangular table; they go in a JSON sidecar `<file>.csv.json` beside it. Without the sidecar
  the units still follow from the names (`unit_for_signal`), only the events are missing.

Every file is written to a temporary name in the same folder and renamed over the target, so an
interrupted write never leaves half a file where a complete recording was.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from server.errors import UserInputError
from server.sim.ecu.faults import DtcRecord, FaultEvent

EXTENSIONS = (".csv", ".mf4")
TIME_NAME = "time_s"
SIGNALS_GROUP = "signals"
EVENTS_GROUP = "events"
EVENT_CHANNELS = ("event_kind", "event_name", "event_detail")
SIDECAR_FORMAT = "hilbench-recording-1"
SIGNAL_NAME = re.compile(r"^[a-z][a-z0-9_]*$")

# Name suffix -> unit; the longest matching suffix wins (`_m_s2` before `_s2`, `_m_s` before `_s`).
SUFFIX_UNITS = {
    "_rpm": "rpm",
    "_nm": "Nm",
    "_kmh": "km/h",
    "_bar": "bar",
    "_mg": "mg",
    "_ms": "ms",
    "_us": "us",
    "_pct": "%",
    "_m": "m",
    "_s": "s",
    "_gph": "g/h",
    "_deg": "deg",
    "_degc": "degC",
    "_kw": "kW",
    "_w": "W",
    "_n": "N",
    "_kg": "kg",
    "_v": "V",
    "_hz": "Hz",
    "_m_s": "m/s",
    "_m_s2": "m/s^2",
    "_rad_s": "rad/s",
    "_kg_m2": "kg m^2",
}
_SUFFIXES_LONGEST_FIRST = sorted(SUFFIX_UNITS, key=len, reverse=True)


def unit_for_signal(name: str) -> str:
    """The unit a signal's name declares by its suffix (`engine_speed_rpm` -> `rpm`); "" for plain
    numbers (`gear`, `pedal`, `smoke_limited`)."""
    for suffix in _SUFFIXES_LONGEST_FIRST:
        if name.endswith(suffix) and len(name) > len(suffix):
            return SUFFIX_UNITS[suffix]
    return ""


@dataclass(frozen=True)
class RecordedEvent:
    """One entry of a recording's event list: a fault switched on/off or a DTC set/cleared."""

    time_s: float
    kind: str  # fault_on, fault_off, dtc_set, dtc_cleared (or another lower_snake_case word)
    name: str  # what it concerns: the fault target (`charge_air_pressure`, `injector_3`) or the DTC code
    detail: str = ""  # free text: the fault kind and value, the DTC's source and check


def events_from_faults(events: Iterable[FaultEvent]) -> list[RecordedEvent]:
    """Relay switchings as recording events."""
    return [
        RecordedEvent(e.time_s, "fault_on" if e.active else "fault_off", e.target, f"{e.kind} {e.value:g}")
        for e in events
    ]


def events_from_dtcs(records: Iterable[DtcRecord]) -> list[RecordedEvent]:
    """DTC occurrences as recording events: one at the set time, one at the clear time if healed."""
    out = []
    for r in records:
        detail = f"{r.source} {r.check}"
        out.append(RecordedEvent(r.set_time_s, "dtc_set", r.code, detail))
        if r.clear_time_s is not None:
            out.append(RecordedEvent(r.clear_time_s, "dtc_cleared", r.code, detail))
    return out


@dataclass(frozen=True)
class Recording:
    """A recording read back: time, signals in their recorded order, units and events."""

    path: Path
    time_s: np.ndarray
    signals: dict[str, np.ndarray]
    units: dict[str, str]
    events: tuple[RecordedEvent, ...]


def _extension(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in EXTENSIONS:
        raise UserInputError(
            f"recording {path}: unknown extension {path.suffix or '(none)'!r}; "
            f"allowed: {', '.join(EXTENSIONS)}"
        )
    return suffix


def check_recording_path(path: Path) -> str:
    """The extension of a path a recording may be written to, or a UserInputError naming the path."""
    suffix = _extension(path)
    if path.is_dir():
        raise UserInputError(f"recording {path}: is a directory, expected a file name")
    if not path.parent.is_dir():
        raise UserInputError(f"recording {path}: directory {path.parent} does not exist")
    return suffix


def _check_data(
    path: Path, time_s: np.ndarray, signals: Mapping[str, np.ndarray], events: Sequence[RecordedEvent]
) -> dict[str, np.ndarray]:
    if time_s.ndim != 1 or time_s.size == 0:
        raise UserInputError(
            f"recording {path}: time_s must be a non-empty 1-D array, got shape {time_s.shape}"
        )
    if not np.all(np.isfinite(time_s)):
        raise UserInputError(f"recording {path}: time_s must be finite")
    if time_s.size > 1 and not np.all(np.diff(time_s) > 0.0):
        i = int(np.flatnonzero(np.diff(time_s) <= 0.0)[0]) + 1
        raise UserInputError(
            f"recording {path}: time_s must increase strictly; sample {i} ({time_s[i]:g} s) "
            f"follows {time_s[i - 1]:g} s"
        )
    if not signals:
        raise UserInputError(f"recording {path}: needs at least one signal besides {TIME_NAME}")
    checked = {}
    for name, values in signals.items():
        if not SIGNAL_NAME.match(name) or name == TIME_NAME or name in EVENT_CHANNELS:
            raise UserInputError(
                f"recording {path}: signal name {name!r} must be lower_snake_case and not "
                f"{TIME_NAME} or an event channel"
            )
        array = np.asarray(values)
        if array.shape != time_s.shape or not (np.issubdtype(array.dtype, np.number) or array.dtype == bool):
            raise UserInputError(
                f"recording {path}: signal {name!r} must be numbers of shape {time_s.shape} like time_s, "
                f"got {array.dtype} of shape {array.shape}"
            )
        checked[name] = array.astype(np.int64) if array.dtype == bool else array
    for i, event in enumerate(events):
        if not (math.isfinite(event.time_s) and SIGNAL_NAME.match(event.kind)):
            raise UserInputError(
                f"recording {path}: events[{i}] needs a finite time_s and a lower_snake_case kind, "
                f"got {event!r}"
            )
    return checked


def write_recording(
    path: str | Path,
    time_s: np.ndarray,
    signals: Mapping[str, np.ndarray],
    units: Mapping[str, str] | None = None,
    events: Sequence[RecordedEvent] = (),
) -> Path:
    """Write a recording by extension (.csv or .mf4); units default to `unit_for_signal(name)`.

    Returns the path written. Raises `UserInputError` naming the path for a bad extension or folder,
    and naming the signal for bad data.
    """
    target = Path(path)
    suffix = check_recording_path(target)
    time_array = np.asarray(time_s, dtype=np.float64)
    checked = _check_data(target, time_array, signals, events)
    given = dict(units or {})
    unknown = sorted(set(given) - set(checked) - {TIME_NAME})
    if unknown:
        raise UserInputError(f"recording {target}: units given for {unknown[0]!r}, which is not a signal")
    all_units = {name: given.get(name, unit_for_signal(name)) for name in checked}
    ordered = sorted(events, key=lambda e: e.time_s)
    if suffix == ".csv":
        _write_csv(target, time_array, checked, all_units, ordered)
    else:
        _write_mf4(target, time_array, checked, all_units, ordered)
    return target


def temporary_path(target: Path) -> Path:
    """A hidden name in the target's folder that keeps its extension (asammdf insists on .mf4)."""
    return target.with_name(f".{target.stem}.{os.getpid()}.tmp{target.suffix}")


def replace_file(tmp: Path, target: Path) -> None:
    """Rename a finished temporary file over the target (removing it if that fails)."""
    try:
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise UserInputError(f"recording {target}: cannot write ({exc.strerror})") from None


def cell_text(value: object) -> str:
    """A CSV cell: floats in full precision (repr), anything else as str."""
    return repr(float(value)) if isinstance(value, float) else str(value)


def _write_csv(
    target: Path, time_s: np.ndarray, signals: dict[str, np.ndarray], units: dict[str, str],
    events: list[RecordedEvent],
) -> None:
    columns = [time_s.tolist(), *(values.tolist() for values in signals.values())]
    tmp = temporary_path(target)
    with tmp.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow([TIME_NAME, *signals])
        for row in zip(*columns, strict=True):
            writer.writerow([cell_text(v) for v in row])
    write_sidecar(target, tmp, units, events)


def write_sidecar(target: Path, tmp: Path, units: Mapping[str, str], events: Sequence[RecordedEvent]) -> None:
    """The units-and-events sidecar of a CSV recording; then both files renamed into place."""
    sidecar = sidecar_path(target)
    meta = {
        "format": SIDECAR_FORMAT,
        "units": {TIME_NAME: "s", **units},
        "events": [
            {"time_s": e.time_s, "kind": e.kind, "name": e.name, "detail": e.detail} for e in events
        ],
    }
    tmp_meta = temporary_path(sidecar)
    tmp_meta.write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
    replace_file(tmp, target)
    replace_file(tmp_meta, sidecar)


def sidecar_path(csv_path: Path) -> Path:
    """The JSON file holding a CSV recording's units and events: `<file>.csv.json`."""
    return csv_path.with_name(csv_path.name + ".json")


def _write_mf4(
    target: Path, time_s: np.ndarray, signals: dict[str, np.ndarray], units: dict[str, str],
    events: list[RecordedEvent],
) -> None:
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    channels = [Signal(values, time_s, name=name, unit=units[name]) for name, values in signals.items()]
    mdf.append(channels, acq_name=SIGNALS_GROUP, comment="hilbench recording")
    save_mdf(mdf, target, events)


def save_mdf(mdf, target: Path, events: Sequence[RecordedEvent]) -> None:
    """Add the events to an MDF4 file being written, save it under a temporary name and rename it into
    place. Events go in twice: as the `events` string group (what `read_recording` reads back) and as
    EV blocks, which MDF viewers draw as markers on the time axis (timestamps in ns)."""
    from asammdf import Signal
    from asammdf.blocks import v4_constants as v4c
    from asammdf.blocks.v4_blocks import EventBlock

    if events:
        stamps = np.array([e.time_s for e in events])
        texts = {
            "event_kind": [e.kind for e in events],
            "event_name": [e.name for e in events],
            "event_detail": [e.detail for e in events],
        }
        mdf.append(
            [Signal(np.array([t.encode("utf-8") for t in values]), stamps, name=name, encoding="utf-8")
             for name, values in texts.items()],
            acq_name=EVENTS_GROUP,
            comment="faults, DTCs, shifts, commands, parameter changes, snapshots",
        )
        for event in events:
            block = EventBlock(event_type=v4c.EVENT_TYPE_MARKER, sync_type=v4c.EVENT_SYNC_TYPE_S,
                               range_type=v4c.EVENT_RANGE_TYPE_POINT, cause=v4c.EVENT_CAUSE_TOOL,
                               sync_base=int(round(event.time_s * 1e9)), sync_factor=1e-9)
            block.name = f"{event.kind} {event.name}"
            block.comment = event.detail
            mdf.events.append(block)
    tmp = temporary_path(target)
    try:
        written = Path(mdf.save(tmp, overwrite=True))
    finally:
        mdf.close()
    replace_file(written, target)


def read_recording(path: str | Path) -> Recording:
    """Read a recording written by `write_recording` (or any CSV/MDF4 with a time column/master)."""
    source = Path(path)
    suffix = _extension(source)
    if not source.is_file():
        raise UserInputError(f"recording {source}: no such file")
    return _read_csv(source) if suffix == ".csv" else _read_mf4(source)


def _read_csv(source: Path) -> Recording:
    with source.open(newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    if not rows or rows[0][:1] != [TIME_NAME]:
        raise UserInputError(f"recording {source}: line 1: expected a header line starting with {TIME_NAME}")
    header = [name.strip() for name in rows[0]]
    values = np.empty((len(rows) - 1, len(header)))
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise UserInputError(
                f"recording {source}: line {line}: {len(row)} fields, the header has {len(header)}"
            )
        for column, text in enumerate(row):
            try:
                values[line - 2, column] = float(text)
            except ValueError:
                raise UserInputError(
                    f"recording {source}: line {line}, column {header[column]!r}: not a number: {text!r}"
                ) from None
    if values.shape[0] == 0:
        raise UserInputError(f"recording {source}: no data rows after the header")
    signals = {name: values[:, j] for j, name in enumerate(header) if j > 0}
    units = {name: unit_for_signal(name) for name in signals}
    events: tuple[RecordedEvent, ...] = ()
    sidecar = sidecar_path(source)
    if sidecar.is_file():
        meta_units, events = _read_sidecar(sidecar)
        units.update({name: unit for name, unit in meta_units.items() if name in signals})
    return Recording(source, values[:, 0].copy(), signals, units, events)


def _read_sidecar(sidecar: Path) -> tuple[dict[str, str], tuple[RecordedEvent, ...]]:
    try:
        meta = json.loads(sidecar.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise UserInputError(f"recording {sidecar}: line {exc.lineno}: invalid JSON ({exc.msg})") from None
    if not isinstance(meta, dict) or meta.get("format") != SIDECAR_FORMAT:
        raise UserInputError(f"recording {sidecar}: key 'format' must be {SIDECAR_FORMAT!r}")
    try:
        units = {str(k): str(v) for k, v in meta["units"].items()}
        events = tuple(
            RecordedEvent(float(e["time_s"]), str(e["kind"]), str(e["name"]), str(e.get("detail", "")))
            for e in meta["events"]
        )
    except (KeyError, TypeError, AttributeError, ValueError) as exc:
        raise UserInputError(
            f"recording {sidecar}: keys 'units' (name -> unit) and 'events' (time_s, kind, name, detail) "
            f"expected ({exc!r})"
        ) from None
    return units, events


def _read_mf4(source: Path) -> Recording:
    from asammdf import MDF

    try:
        mdf = MDF(str(source))
    except Exception as exc:  # asammdf raises many kinds for a file that is not MDF
        raise UserInputError(f"recording {source}: not a readable MDF4 file ({exc})") from None
    with mdf:
        time_s: np.ndarray | None = None
        signals: dict[str, np.ndarray] = {}
        units: dict[str, str] = {}
        texts: dict[str, list[str]] = {}
        stamps = np.empty(0)
        for group_index, group in enumerate(mdf.groups):
            is_events = group.channel_group.acq_name == EVENTS_GROUP
            for channel_index, channel in enumerate(group.channels):
                if channel.channel_type in (2, 3):  # master channels (time)
                    continue
                signal = mdf.get(channel.name, group_index, channel_index)
                if is_events:
                    texts[channel.name] = [bytes(v).decode("utf-8") for v in signal.samples]
                    stamps = np.asarray(signal.timestamps, dtype=np.float64)
                    continue
                timestamps = np.asarray(signal.timestamps, dtype=np.float64)
                if time_s is None:
                    time_s = timestamps
                elif not np.array_equal(timestamps, time_s):
                    raise UserInputError(
                        f"recording {source}: channel {channel.name!r} has its own time base; "
                        f"expected one master for all signals"
                    )
                signals[channel.name] = np.asarray(signal.samples)
                units[channel.name] = signal.unit or ""
    if time_s is None:
        raise UserInputError(f"recording {source}: no signal channels")
    events = ()
    if texts:
        kinds, names = texts.get("event_kind", []), texts.get("event_name", [])
        details = texts.get("event_detail", [""] * len(kinds))
        events = tuple(
            RecordedEvent(float(t), k, n, d) for t, k, n, d in zip(stamps, kinds, names, details, strict=True)
        )
    return Recording(source, time_s, signals, units, events)
