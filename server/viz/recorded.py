"""Runs that are over, into Rerun: a recording's signals and events, a window's twin and reference
computed here and now, and `hilbench compare PROFILE`'s three runs (for `hilbench rerun [--reference]`,
`hilbench compare ... --rrd` and `GET /api/runs/{id}/recording?format=rrd`)."""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from server.service.window import WindowComparison
from server.sim.reference import compare
from server.sim.reference.compare import ComparedRuns
from server.sim.scenarios.recording import Recording, read_recording
from server.viz import blueprint as bp
from server.viz.rerun_file import seconds_to_ns
from server.viz.run_recording import RerunTarget, RunRecording

ROWS_PER_BATCH = 20_000
WINDOW_CHUNK_S = 1.0


def recording_names(recording: Recording) -> tuple[str, ...]:
    return ("time_s", *recording.signals)


def log_recording(target: RunRecording, recording: Recording) -> None:
    """Every row of a recording under /sim and its events as text."""
    data = np.column_stack([recording.time_s, *recording.signals.values()])
    for first in range(0, data.shape[0], ROWS_PER_BATCH):
        target.rows(data[first:first + ROWS_PER_BATCH])
    for event in recording.events:
        target.event(event)


def recording_rrd(run_id: str, mf4: Path) -> Path:
    """The run's MDF4 recording as `recording.rrd` beside it (signals, events, the blueprint), written on
    the first request."""
    rrd = mf4.with_suffix(".rrd")
    if not rrd.exists():
        recording = read_recording(mf4)
        partial = f".{rrd.name}.{uuid.uuid4().hex}"  # renamed once whole: a second request waits for none
        target = RunRecording(run_id, recording_names(recording), RerunTarget(save_dir=mf4.parent), partial)
        log_recording(target, recording)
        target.close()
        os.replace(mf4.parent / partial, rrd)
    return rrd


def log_comparison(target: RunRecording, runs: ComparedRuns) -> None:
    """`hilbench compare PROFILE`'s three runs: the reference, the compensated run (as /sim) and the
    uncompensated one, each fixed-step run's errors on the reference's samples, and the cycle-mean torques
    over the reference's cycles."""
    reference = runs.reference
    ref_run = reference.run
    target.rows(ref_run.data, bp.REFERENCE)
    times = seconds_to_ns(ref_run.column("time_s"))
    for fixed, run, error in ((runs.compensated, bp.SIM, bp.ERROR),
                              (runs.uncompensated, bp.UNCOMPENSATED, bp.UNCOMPENSATED_ERROR)):
        target.rows(fixed.run.data, run)
        rows = compare.aligned_rows(ref_run.column("time_s"), fixed.run.column("time_s"), fixed.run.step_s)
        target.send(error, times, {name: fixed.run.column(name)[rows] - ref_run.column(name)
                                   for name in target.compared if name in ref_run.names})
        end_s, ref_means, run_means = compare.cycle_mean_torques(reference, fixed)
        cycle_ns = seconds_to_ns(end_s)
        target.send(run, cycle_ns, {bp.CYCLE_MEAN_TORQUE: run_means})
        target.send(error, cycle_ns, {bp.CYCLE_MEAN_TORQUE: run_means - ref_means})
    end_s, ref_means, _ = compare.cycle_mean_torques(reference, runs.compensated)
    target.send(bp.REFERENCE, seconds_to_ns(end_s), {bp.CYCLE_MEAN_TORQUE: ref_means})


def log_window(target: RunRecording, window: WindowComparison, end_step: int, commands: Sequence[dict],
               compare: bool, progress: Callable[[float], None] | None = None) -> dict:
    """Run a window to end_step, logging its reference and errors as it goes; returns its figures (also
    logged as text)."""
    loop = window.twin.loop
    chunk_steps = max(1, round(WINDOW_CHUNK_S / loop.step_s / loop.task_steps)) * loop.task_steps
    while window.step < end_step and not window.failure:
        before = window.step
        chunk = window.advance(min(window.step + chunk_steps, end_step), commands)
        target.window_chunk(chunk, compare)
        if window.step == before:
            break  # less than a task left
        if progress is not None:
            progress(window.step * loop.step_s)
    figures = window.figures()
    target.figures(figures, compare)
    return figures
