"""The run registry: one SQLite database in the data folder, one row per run.

A row is written when a run starts (status `running`) and updated when it ends (`finished`, `branched`
when a restore started a branch from it, `interrupted` when the server died and the next start finished
its recording, `error` when the data folder could not be written: `summary.error` says why). Each run
keeps its folder `runs/<id>/` with the stamped command log and, once finished, its MDF4 recording. Every
call opens its own connection, so the session thread and request threads can use the registry at once.
"""

from __future__ import annotations

import hashlib
import json
import re
import sqlite3
from contextlib import closing
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from server.errors import UserInputError

RUN_ID = re.compile(r"^r[0-9]{8}-[0-9]{6}-[0-9a-f]{6}$")
SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY,
    source TEXT NOT NULL,
    truck TEXT NOT NULL,
    spec TEXT NOT NULL,
    spec_hash TEXT NOT NULL,
    started_at TEXT NOT NULL,
    duration_s REAL NOT NULL DEFAULT 0,
    status TEXT NOT NULL,
    summary TEXT NOT NULL DEFAULT '{}',
    recording TEXT,
    parent_run TEXT,
    parent_snapshot TEXT
)
"""
COLUMNS = ("id", "source", "truck", "spec", "spec_hash", "started_at", "duration_s", "status", "summary",
           "recording", "parent_run", "parent_snapshot")


@dataclass(frozen=True)
class RunRow:
    id: str
    source: str
    truck: str
    spec: dict
    spec_hash: str
    started_at: str
    duration_s: float
    status: str
    summary: dict
    recording: str | None
    parent_run: str | None
    parent_snapshot: str | None


def spec_hash(spec: dict) -> str:
    """A short hash of a run's specification (sorted JSON), to find runs of the same set-up."""
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


def new_run_id(now: datetime | None = None, salt: str = "") -> str:
    """`rYYYYMMDD-HHMMSS-xxxxxx`: sortable by start, unique by its random tail."""
    import secrets

    now = now or datetime.now(UTC)
    tail = hashlib.sha256(f"{salt}{secrets.token_hex(8)}".encode()).hexdigest()[:6]
    return f"r{now:%Y%m%d-%H%M%S}-{tail}"


def check_run_id(run_id: str) -> str:
    """A run id as the registry makes them, or a UserInputError (ids are also folder names)."""
    if not RUN_ID.match(run_id):
        raise UserInputError(f"run id must look like r20261216-143000-0a1b2c, got {run_id!r}")
    return run_id


class RunRegistry:
    """The runs of this data folder (`HILBENCH_DATA_DIR`)."""

    def __init__(self, data_dir: Path) -> None:
        self.data_dir = data_dir
        self.runs_dir = data_dir / "runs"
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        self.path = data_dir / "registry.sqlite"
        with closing(self._connect()) as db, db:
            db.execute("PRAGMA journal_mode=WAL")
            db.execute(SCHEMA)
        # held open for the registry's life: a connection that opens while no other is open rebuilds the
        # WAL index (it writes), which a full disk refuses, and then every read would fail with it
        self._anchor = self._connect()
        self._anchor.execute("SELECT COUNT(*) FROM runs").fetchone()  # a connection maps the index lazily

    def _connect(self) -> sqlite3.Connection:
        return sqlite3.connect(self.path, timeout=10.0)

    def run_dir(self, run_id: str) -> Path:
        return self.runs_dir / check_run_id(run_id)

    def add(self, run_id: str, source: str, truck: str, spec: dict, parent_run: str | None = None,
            parent_snapshot: str | None = None) -> RunRow:
        started = datetime.now(UTC).isoformat(timespec="milliseconds")
        row = RunRow(run_id, source, truck, spec, spec_hash(spec), started, 0.0, "running", {}, None,
                     parent_run, parent_snapshot)
        with closing(self._connect()) as db, db:
            db.execute(f"INSERT INTO runs ({', '.join(COLUMNS)}) VALUES ({', '.join('?' * len(COLUMNS))})",
                       self._values(row))
        return row

    def update(self, run_id: str, **fields) -> None:
        """Set some columns of a run (spec and summary as dicts)."""
        unknown = set(fields) - set(COLUMNS)
        if unknown:
            raise ValueError(f"unknown registry columns {sorted(unknown)}")
        values = [json.dumps(v) if k in ("spec", "summary") else v for k, v in fields.items()]
        with closing(self._connect()) as db, db:
            db.execute(f"UPDATE runs SET {', '.join(f'{k} = ?' for k in fields)} WHERE id = ?",
                       [*values, run_id])

    def get(self, run_id: str) -> RunRow | None:
        with closing(self._connect()) as db:
            found = db.execute(f"SELECT {', '.join(COLUMNS)} FROM runs WHERE id = ?", (run_id,)).fetchone()
        return self._row(found) if found else None

    def list(self) -> list[RunRow]:
        """Every run, newest first."""
        return self.page(limit=-1)[0]

    def page(self, limit: int, offset: int = 0) -> tuple[list[RunRow], int]:
        """`limit` runs (all for -1), newest first, after the first `offset`; and how many there are."""
        with closing(self._connect()) as db:
            total = db.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
            rows = db.execute(f"SELECT {', '.join(COLUMNS)} FROM runs ORDER BY started_at DESC, id DESC "
                              "LIMIT ? OFFSET ?", (limit, offset))
            return [self._row(r) for r in rows.fetchall()], total

    def with_status(self, status: str) -> list[RunRow]:
        with closing(self._connect()) as db:
            rows = db.execute(f"SELECT {', '.join(COLUMNS)} FROM runs WHERE status = ? "
                              "ORDER BY started_at DESC, id DESC", (status,))
            return [self._row(r) for r in rows.fetchall()]

    def delete(self, run_id: str) -> None:
        with closing(self._connect()) as db, db:
            db.execute("DELETE FROM runs WHERE id = ?", (run_id,))

    @staticmethod
    def _values(row: RunRow) -> list:
        return [json.dumps(getattr(row, c)) if c in ("spec", "summary") else getattr(row, c) for c in COLUMNS]

    @staticmethod
    def _row(values) -> RunRow:
        fields = dict(zip(COLUMNS, values, strict=True))
        fields["spec"] = json.loads(fields["spec"])
        fields["summary"] = json.loads(fields["summary"])
        return RunRow(**fields)
