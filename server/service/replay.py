"""Replay: a recorded run rerun from its command log as fast as it goes, and compared with its recording.

The log holds every command that changed the trace with the step it took effect at; the spec holds what
the run was built from. A branch starts from a snapshot taken in its parent run: replay reruns the parent
(recursively) up to that snapshot's command, then the branch's own commands. The replayed recording is
compared with the stored one signal by signal, bit for bit, so a session driven by hand becomes a
regression test.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from server.errors import UserInputError
from server.service.frames import FrameHub
from server.service.live_run import COMMANDS_FILE, LiveRun
from server.service.registry import RunRegistry, RunRow, check_run_id
from server.service.specs import NotFound, build_run
from server.sim.scenarios.recorder import RecordingStream
from server.sim.scenarios.recording import read_recording

CHUNK_TASKS = 1000


@dataclass(frozen=True)
class ReplayResult:
    run_id: str
    identical: bool
    signals: int
    rows: int
    simulated_s: float
    commands: int
    first_difference: dict | None
    recording: str | None

    def as_dict(self) -> dict:
        return dict(vars(self))


def read_log(registry: RunRegistry, run_id: str) -> list[dict]:
    path = registry.run_dir(run_id) / COMMANDS_FILE
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def _chain(registry: RunRegistry, run_id: str) -> list[RunRow]:
    """The run and the runs its snapshots came from, the origin first."""
    row = registry.get(check_run_id(run_id))
    if row is None:
        raise NotFound(f"no run {run_id!r} in the registry at {registry.path}")
    chain = [row]
    while chain[-1].parent_run is not None:
        parent = registry.get(chain[-1].parent_run)
        if parent is None:
            raise NotFound(f"run {chain[-1].id} branched from run {chain[-1].parent_run}, which is not in "
                           "the registry any more")
        chain.append(parent)
    return chain[::-1]


def _advance_to(run: LiveRun, step: int) -> None:
    loop = run.loop
    while loop.plant.step_count < step:
        tasks = (step - loop.plant.step_count) // loop.task_steps
        done, message = run.advance(min(max(tasks, 1), CHUNK_TASKS))
        if message != "ok" or done == 0:
            return


def rerun_chain(registry: RunRegistry, run_id: str, folder: Path, stop_step: int | None = None
                ) -> tuple[LiveRun, int]:
    """Rerun `run_id` from its log (after the runs it branched from, up to their snapshots) in `folder`, to
    `stop_step` (its commands before that step applied) or, by default, to where the run ended (its commands
    at that step and after change nothing it recorded). Returns
    the run, still open at that step, and the number of commands applied."""
    chain = _chain(registry, run_id)
    target = chain[-1]
    setup = build_run(target.spec)
    hub = FrameHub()
    previous = None
    commands = 0
    if stop_step is None:  # where the recording ends: a killed run's log may go on past its last row
        stop_step = round(target.summary.get("time_s", 0.0) / setup.loop.step_s)
    for i, row in enumerate(chain):
        run = LiveRun(row.id, row.spec, setup, folder / str(i), hub, (), row.parent_run, row.parent_snapshot)
        if previous is not None:
            run.person, run.faults = previous.person, previous.faults
            run.fault_count = previous.fault_count
            run.tracker, run._dtcs_seen = previous.tracker, previous._dtcs_seen
            run._faults_seen = len(setup.loop.fault_events)
        run.begin(None if previous is None else previous.last_row)
        stop_at = chain[i + 1].parent_snapshot if i + 1 < len(chain) else None
        for entry in read_log(registry, row.id):
            if stop_at is None and entry["step"] >= stop_step:
                break
            _advance_to(run, entry["step"])
            if entry["command"] == "snapshot" and entry["body"].get("id") == stop_at:
                break
            if entry["command"] in LiveRun.TRACE_COMMANDS:
                run.apply(entry["command"], entry["body"])
                commands += 1
        if stop_at is not None:
            run.log.close()
            run.spool.close()
            previous = run
    _advance_to(run, stop_step)
    return run, commands


def replay_run(registry: RunRegistry, run_id: str, out: str | None = None) -> ReplayResult:
    """Rerun `run_id` from its log and compare it with its recording (see the module docstring)."""
    target = _chain(registry, run_id)[-1]
    if target.recording is None or not Path(target.recording).is_file():
        raise UserInputError(f"run {run_id} has no finished recording to compare with "
                             f"(status {target.status})")
    with tempfile.TemporaryDirectory(prefix="hilbench-replay-") as tmp:
        run, commands = rerun_chain(registry, run_id, Path(tmp))
        replayed = read_recording(run.finish())
        result = _compare(target, read_recording(target.recording), replayed, commands)
        if out is not None:
            _write(out, replayed)
            result = ReplayResult(**{**result.as_dict(), "recording": out})
    return result


def _compare(row: RunRow, stored, replayed, commands: int) -> ReplayResult:
    first = None
    if not np.array_equal(stored.time_s, replayed.time_s):
        n = min(stored.time_s.size, replayed.time_s.size)
        bad = np.flatnonzero(stored.time_s[:n] != replayed.time_s[:n])
        first = {"signal": "time_s", "rows": [int(stored.time_s.size), int(replayed.time_s.size)],
                 "time_s": float(stored.time_s[bad[0]]) if bad.size else None}
    else:
        for name, values in stored.signals.items():
            other = replayed.signals.get(name)
            if other is None or values.tobytes() != other.tobytes():
                comparable = other is not None and other.shape == values.shape
                i = int(np.flatnonzero(values != other)[0]) if comparable else 0
                first = {"signal": name, "time_s": float(stored.time_s[i]), "stored": float(values[i]),
                         "replayed": None if other is None else float(other[i])}
                break
    return ReplayResult(row.id, first is None, len(stored.signals), int(stored.time_s.size),
                        float(stored.time_s[-1]), commands, first, None)


def _write(out: str, recording) -> None:
    stream = RecordingStream(out, ["time_s", *recording.signals], recording.units)
    stream.write(np.column_stack([recording.time_s, *recording.signals.values()]))
    stream.add_events(recording.events)
    stream.close()
