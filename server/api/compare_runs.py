"""`POST /api/compare/runs`: two recorded runs of the registry side by side (server.viz.run_pair): aligned at
their starts, at the snapshot run B was branched from, or by distance driven; the RMS and max difference of
every signal both have, their events' times; sent to Rerun as a recording of its own when the service
streams to Rerun."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException, Request
from pydantic import BaseModel, ConfigDict, Field

from server.api.deps import ControlDep, SessionDep
from server.errors import UserInputError
from server.service.registry import RUN_ID
from server.sim.scenarios.recording import read_recording
from server.viz.recorded import recording_names
from server.viz.run_pair import align, log_pair, pair_figures, pair_recording_id, snapshot_in_a
from server.viz.run_recording import RunRecording

router = APIRouter(tags=["compare"])


class RunPair(BaseModel):
    """Two runs of the registry to compare, A against B (differences are A minus B)."""

    model_config = ConfigDict(extra="forbid")
    run_a: str = Field(pattern=RUN_ID.pattern, description="run A, as GET /api/runs lists it")
    run_b: str = Field(pattern=RUN_ID.pattern, description="run B, as GET /api/runs lists it")
    align: Literal["start", "snapshot", "distance"] = Field(
        "start", description="start: both from their first rows; snapshot: run B is a branch of run A, both "
                             "from the snapshot; distance: run B placed where run A drove as far")
    series: list[str] = Field(
        [], max_length=16, description="signals whose rows of both runs on the pair's axis come back as "
                                       "`series` {a, b, difference: {time_s, values}}: what the cockpit's "
                                       "traces draw")


def _recording(session, run_id: str):
    row = session.registry.get(run_id)
    if row is None:
        raise HTTPException(404, f"no run {run_id!r} in the registry")
    if row.recording is None:
        raise HTTPException(409, f"run {run_id} has no recording yet (status {row.status}); "
                                 "a running run's recording is written when it ends")
    return read_recording(session.registry.run_dir(run_id) / "recording.mf4")


@router.post("/compare/runs", summary="Two recorded runs side by side: their differences and event times")
def compare_runs(pair: RunPair, session: SessionDep, request: Request, client: ControlDep) -> dict:
    a, b = _recording(session, pair.run_a), _recording(session, pair.run_b)
    try:
        snapshot_s = None
        if pair.align == "snapshot":
            row_b = session.registry.get(pair.run_b)
            snapshot_s = snapshot_in_a(a, pair.run_a, pair.run_b, row_b.parent_run, row_b.parent_snapshot)
        alignment = align(a, b, pair.align, snapshot_s)
    except UserInputError as exc:
        raise HTTPException(422, str(exc)) from exc
    figures = pair_figures(a, b, pair.run_a, pair.run_b, alignment)
    if pair.series:
        figures["series"] = alignment.series(a, b, pair.series)
    stream = request.app.state.viewers.stream
    figures["rerun_recording"] = None
    if stream is not None:
        recording_id = pair_recording_id(pair.run_a, pair.run_b, pair.align)
        target = RunRecording(recording_id, recording_names(a), stream.target)
        log_pair(target, a, b, figures, alignment)
        target.close()
        figures["rerun_recording"] = recording_id
    return figures
