"""Recordings written while a run goes, so memory stays flat however long it runs.

- `RecordingStream` writes rows chunk by chunk straight into the final file: `.csv` (rows appended,
  the units-and-events sidecar at the end) or `.mf4` (asammdf appends the first chunk and extends the
  group with the rest; asammdf keeps the samples in its own temporary file, not in memory). Events
  go into MDF4 twice: as EV blocks, which MDF viewers draw as markers on the time axis, and as the
  `events` string group that `recording.read_recording` reads back.
- `RowSpool` is the crash-safe form for a live session: raw float64 rows appended to a file and flushed
  every simulated second, events as JSON lines, a header with names and units. A process killed with
  SIGKILL loses at most the rows since the last flush; `RowSpool.finish` (or, after a crash,
  `finish_spool`) turns a spool into a recording.

Both write to a hidden temporary name beside the target and rename it over the target at the end.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from server.errors import UserInputError
from server.sim.scenarios.recording import (
    SIGNALS_GROUP,
    TIME_NAME,
    RecordedEvent,
    cell_text,
    check_recording_path,
    save_mdf,
    temporary_path,
    unit_for_signal,
    write_sidecar,
)

SPOOL_ROWS = "rows.f64"
SPOOL_EVENTS = "events.jsonl"
SPOOL_HEADER = "header.json"
SPOOL_FORMAT = "hilbench-spool-1"
READ_CHUNK_ROWS = 20_000  # rows a spool is read back in, when it is finished into a recording


class RecordingStream:
    """A recording written chunk by chunk: `write` rows (time first, then `names[1:]`), `add_events`,
    then `close` (or `abort`). The names, units and comments are fixed at the start."""

    def __init__(self, path: str | Path, names: Sequence[str], units: Mapping[str, str] | None = None,
                 comments: Mapping[str, str] | None = None) -> None:
        self.target = Path(path)
        self.suffix = check_recording_path(self.target)
        if not names or names[0] != TIME_NAME:
            raise UserInputError(f"recording {self.target}: the first column must be {TIME_NAME}")
        self.names = tuple(names)
        given = dict(units or {})
        self.units = {name: given.get(name, unit_for_signal(name)) for name in self.names[1:]}
        self.comments = dict(comments or {})
        self.events: list[RecordedEvent] = []
        self.rows = 0
        self._last_time = -np.inf
        self._tmp = temporary_path(self.target)
        self._csv = None
        self._mdf = None
        if self.suffix == ".csv":
            self._csv = self._tmp.open("w", newline="", encoding="utf-8")
            self._writer = csv.writer(self._csv)
            self._writer.writerow(self.names)
        else:
            from asammdf import MDF

            self._mdf = MDF(version="4.10")

    def write(self, rows: np.ndarray) -> None:
        """Append rows (shape n x len(names)); time must go on increasing."""
        if rows.ndim != 2 or rows.shape[1] != len(self.names):
            raise UserInputError(f"recording {self.target}: rows must have {len(self.names)} columns, "
                                 f"got shape {rows.shape}")
        if rows.shape[0] == 0:
            return
        time_s = rows[:, 0]
        if not (time_s[0] > self._last_time and np.all(np.diff(time_s) > 0.0)):
            raise UserInputError(f"recording {self.target}: time_s must increase strictly "
                                 f"(at {float(time_s[0]):g} s after {self._last_time:g} s)")
        self._last_time = float(time_s[-1])
        if self._csv is not None:
            for row in rows.tolist():
                self._writer.writerow([cell_text(v) for v in row])
        else:
            self._write_mdf(rows)
        self.rows += rows.shape[0]

    def _write_mdf(self, rows: np.ndarray) -> None:
        from asammdf import Signal

        time_s = np.ascontiguousarray(rows[:, 0])
        if self.rows == 0:
            self._mdf.append(
                [Signal(np.ascontiguousarray(rows[:, j]), time_s, name=name, unit=self.units[name],
                        comment=self.comments.get(name, "")) for j, name in enumerate(self.names) if j > 0],
                acq_name=SIGNALS_GROUP, comment="hilbench recording")
        else:
            columns = [(np.ascontiguousarray(rows[:, j]), None) for j in range(1, len(self.names))]
            self._mdf.extend(0, [(time_s, None), *columns])

    def add_events(self, events: Iterable[RecordedEvent]) -> None:
        self.events.extend(events)

    def close(self) -> Path:
        """Finish the file (events included) and put it in place; returns its path."""
        if self.rows == 0:
            self.abort()
            raise UserInputError(f"recording {self.target}: no rows were recorded")
        events = sorted(self.events, key=lambda e: e.time_s)
        if self._csv is not None:
            self._csv.close()
            self._csv = None
            write_sidecar(self.target, self._tmp, self.units, events)
        else:
            mdf, self._mdf = self._mdf, None
            save_mdf(mdf, self.target, events)
        return self.target

    def abort(self) -> None:
        """Drop the unfinished file."""
        if self._csv is not None:
            self._csv.close()
            self._csv = None
        if self._mdf is not None:
            self._mdf.close()
            self._mdf = None
        self._tmp.unlink(missing_ok=True)


class RowSpool:
    """A live run's rows and events on disk as they come (see the module docstring)."""

    def __init__(self, folder: Path, names: Sequence[str], units: Mapping[str, str] | None = None,
                 comments: Mapping[str, str] | None = None, flush_every_s: float = 1.0) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.names = tuple(names)
        header = {"format": SPOOL_FORMAT, "names": list(self.names),
                  "units": {n: (units or {}).get(n, unit_for_signal(n)) for n in self.names[1:]},
                  "comments": dict(comments or {})}
        (folder / SPOOL_HEADER).write_text(json.dumps(header, indent=1) + "\n", encoding="utf-8")
        self._rows = (folder / SPOOL_ROWS).open("ab")
        self._events = (folder / SPOOL_EVENTS).open("a", encoding="utf-8")
        self.flush_every_s = flush_every_s
        self._flushed_at_s = -np.inf
        self.rows = 0

    def append(self, rows: np.ndarray) -> None:
        """Rows in `names` order; flushed to the file once a simulated second has gone by."""
        if rows.shape[0] == 0:
            return
        self._rows.write(np.ascontiguousarray(rows, dtype="<f8").tobytes())
        self.rows += rows.shape[0]
        if rows[-1, 0] - self._flushed_at_s >= self.flush_every_s:
            self.flush()
            self._flushed_at_s = float(rows[-1, 0])

    def add_events(self, events: Iterable[RecordedEvent]) -> None:
        for e in events:
            self._events.write(json.dumps({"time_s": e.time_s, "kind": e.kind, "name": e.name,
                                           "detail": e.detail}) + "\n")

    def flush(self) -> None:
        self._rows.flush()
        self._events.flush()

    def close(self) -> None:
        self._rows.close()
        self._events.close()

    def finish(self, target: Path) -> Path:
        """Close the spool and write it as the recording `target` (.mf4 or .csv); the spool is removed."""
        self.close()
        return finish_spool(self.folder, target)


def read_spool_header(folder: Path) -> dict:
    try:
        header = json.loads((folder / SPOOL_HEADER).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise UserInputError(f"spool {folder}: no readable {SPOOL_HEADER} ({exc})") from None
    if header.get("format") != SPOOL_FORMAT:
        raise UserInputError(f"spool {folder}: {SPOOL_HEADER} is not a {SPOOL_FORMAT} header")
    return header


def spool_rows(folder: Path) -> np.ndarray:
    """The spool's whole rows, memory-mapped (a torn last row, from a process killed mid-write, is left
    out)."""
    names = read_spool_header(folder)["names"]
    path = folder / SPOOL_ROWS
    count = path.stat().st_size // (8 * len(names)) if path.exists() else 0
    if count == 0:
        return np.zeros((0, len(names)))
    return np.memmap(path, dtype="<f8", mode="r", shape=(count, len(names)))


def spool_events(folder: Path) -> list[RecordedEvent]:
    """The spool's events (a torn last line is left out)."""
    events = []
    path = folder / SPOOL_EVENTS
    if not path.exists():
        return events
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            e = json.loads(line)
            events.append(RecordedEvent(float(e["time_s"]), e["kind"], e["name"], e.get("detail", "")))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            break
    return events


def finish_spool(folder: Path, target: Path) -> Path:
    """Write a spool (a finished run's, or one a killed process left) as a recording, then remove it."""
    header = read_spool_header(folder)
    rows = spool_rows(folder)
    if rows.shape[0] == 0:
        raise UserInputError(f"spool {folder}: holds no rows")
    stream = RecordingStream(target, header["names"], header["units"], header.get("comments"))
    try:
        for start in range(0, rows.shape[0], READ_CHUNK_ROWS):
            stream.write(np.array(rows[start:start + READ_CHUNK_ROWS]))
        stream.add_events(spool_events(folder))
        path = stream.close()
    except BaseException:
        stream.abort()
        raise
    del rows
    for name in (SPOOL_ROWS, SPOOL_EVENTS, SPOOL_HEADER):
        (folder / name).unlink(missing_ok=True)
    if folder.is_dir() and not any(folder.iterdir()):
        os.rmdir(folder)
    return path
