"""`POST /api/compare/runs`: two recorded runs of the registry side by side (server.viz.run_pair): aligned at
their starts, the RMS and max difference of every signal both have, their events' times; sent to Rerun as a
recording of its own when the service streams to Rerun."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request
from pydantic import BaseModel, ConfigDict, Field

from server.api.deps import ControlDep, SessionDep
from server.service.registry import RUN_ID
from server.sim.scenarios.recording import read_recording
from server.viz.recorded import recording_names
from server.viz.run_pair import log_pair, pair_figures
from server.viz.run_recording import RunRecording

router = APIRouter(tags=["compare"])


class RunPair(BaseModel):
    """Two runs of the registry to compare, A against B (differences are A minus B)."""

    model_config = ConfigDict(extra="forbid")
    run_a: str = Field(pattern=RUN_ID.pattern, description="run A, as GET /api/runs lists it")
    run_b: str = Field(pattern=RUN_ID.pattern, description="run B, as GET /api/runs lists it")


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
    figures = pair_figures(a, b, pair.run_a, pair.run_b)
    stream = request.app.state.viewers.stream
    figures["rerun_recording"] = None
    if stream is not None:
        recording_id = f"{pair.run_a}-vs-{pair.run_b}"
        target = RunRecording(recording_id, recording_names(a), stream.target)
        log_pair(target, a, b, figures)
        target.close()
        figures["rerun_recording"] = recording_id
    return figures
