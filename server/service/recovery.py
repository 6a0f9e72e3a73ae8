"""A run's spool left behind (by a killed server, or by a data folder that failed a write) finished into
its recording, with the registry figures the spool itself gives; and what the runs' files weigh.

A killed run's summary cannot be what the session would have written: the expectations' verdicts and the
trip's energy accounts lived in the dead process. What the spool holds is: the span (its first and last
row), the last values, how many faults were switched on and DTCs set (its events), so `hilbench compare`,
`replay` and the cockpit see the run as long as it was recorded.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from server.errors import UserInputError
from server.service.live_run import RECORDING_FILE, SUMMARY_SIGNALS
from server.service.registry import RunRegistry, RunRow
from server.sim.scenarios.recorder import finish_spool, read_spool_header, spool_events, spool_rows

log = logging.getLogger("hilbench.session")
SPOOL_DIR = "spool"
NO_TRIP = ("the trip summary needs the plant's energy integrals, which died with the server; the other "
           "figures are the recording's")


def spool_summary(folder: Path, step_s: float) -> tuple[float, dict] | None:
    """(duration_s, summary) of a spool's rows and events, or None for a spool without rows."""
    names = read_spool_header(folder)["names"]
    rows = spool_rows(folder)
    if rows.shape[0] == 0:
        return None
    first, last = float(rows[0, 0]), float(rows[-1, 0])
    column = {name: i for i, name in enumerate(names)}
    events = spool_events(folder)
    summary = {
        "time_s": last, "steps": int(round((last - first) / step_s)),
        "final": {name: float(rows[-1, column[name]]) for name in SUMMARY_SIGNALS if name in column},
        "faults": sum(e.kind == "fault_on" for e in events), "dtcs": sum(e.kind == "dtc_set" for e in events),
        "expectations": [], "passed": None, "trip": None, "note": NO_TRIP,
    }
    return last - first, summary


def finish_kept_spool(registry: RunRegistry, row: RunRow, summary: bool = True) -> dict:
    """The registry fields of a run whose spool was left: its recording once finished (None when the spool
    holds nothing), with `summary` its duration and figures from the spool."""
    folder = registry.run_dir(row.id)
    spool, target = folder / SPOOL_DIR, folder / RECORDING_FILE
    fields: dict = {"recording": str(target) if target.is_file() else None}
    if not spool.is_dir():
        return fields
    try:
        figures = spool_summary(spool, row.spec.get("step_us", 500) * 1e-6)
        if summary and figures is not None:
            fields["duration_s"], fields["summary"] = figures
        fields["recording"] = str(finish_spool(spool, target))
    except UserInputError as exc:
        log.warning("run %s: spool not finished: %s", row.id, exc)
    return fields


def folder_bytes(folder: Path) -> int:
    """The size of every file under `folder` (0 when it is not there)."""
    total = 0
    for root, _, files in os.walk(folder):
        for name in files:
            try:
                total += os.lstat(os.path.join(root, name)).st_size
            except FileNotFoundError:
                continue  # removed meanwhile (a run deleted, a temporary file renamed)
    return total
