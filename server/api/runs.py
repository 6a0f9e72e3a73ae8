"""The run registry: runs with their status and figures, recordings to download, command logs."""

from __future__ import annotations

import asyncio
import json
import pathlib
import shutil
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, HTTPException, Path, Query, Request
from fastapi.responses import FileResponse

from server.api.conversions import Conversions
from server.api.deps import ControlDep, SessionDep
from server.service.models import CommandRecord, EventView, RunPage, RunView
from server.service.registry import RUN_ID, RunRow
from server.sim.scenarios.recording import read_recording

router = APIRouter(tags=["runs"])
RUNS_PAGE = 50  # runs GET /api/runs lists unless `limit` says otherwise
RUNS_PAGE_MAX = 500
RunId = Annotated[str, Path(pattern=RUN_ID.pattern, description="a run id, as GET /api/runs lists them")]


async def conversions_of(request: Request) -> Conversions:
    """The app's conversions (its worker process starts with the first; made here, in the event loop, so
    two first requests share one)."""
    state = request.app.state
    if not hasattr(state, "conversions"):
        state.conversions = Conversions()
        state.conversions.warm()
    return state.conversions


ConversionsDep = Annotated[Conversions, Depends(conversions_of)]


def _view(row: RunRow) -> RunView:
    return RunView(**vars(row))


def _row(session, run_id: str) -> RunRow:
    row = session.registry.get(run_id)
    if row is None:
        raise HTTPException(404, f"no run {run_id!r} in the registry")
    return row


def _recording(session, run_id: str) -> pathlib.Path:
    """The run's finished MDF4 recording, or 409 while it has none."""
    row = _row(session, run_id)
    if row.recording is None:
        raise HTTPException(409, f"run {run_id} has no recording yet (status {row.status}); "
                                 "a running run's recording is written when it ends")
    return session.registry.run_dir(run_id) / "recording.mf4"


@router.get("/runs", response_model=RunPage, summary="The runs, newest first, a page at a time",
            dependencies=[Depends(conversions_of)])  # a client that lists runs may download one next
def runs(session: SessionDep, limit: int = Query(RUNS_PAGE, ge=1, le=RUNS_PAGE_MAX),
         offset: int = Query(0, ge=0, description="runs to skip (the newest first)")) -> RunPage:
    rows, total = session.registry.page(limit, offset)
    return RunPage(total=total, limit=limit, offset=offset, runs=[_view(r) for r in rows])


@router.get("/runs/{run_id}", response_model=RunView)
def run(run_id: RunId, session: SessionDep):
    return _view(_row(session, run_id))


@router.get("/runs/{run_id}/recording", summary="The run's recording as MDF4, CSV or Rerun .rrd",
            response_class=FileResponse,
            responses={200: {"content": {"application/octet-stream": {}, "text/csv": {}}}})
async def recording(run_id: RunId, session: SessionDep, conversions: ConversionsDep,
                    format: Literal["mf4", "csv", "rrd"] = Query("mf4")):  # noqa: A002
    """MDF4 as recorded; CSV and .rrd converted on the first request in a worker process (a request for
    one being made waits for it) and kept beside the recording."""
    mf4 = _recording(session, run_id)
    if format == "mf4":
        return FileResponse(mf4, media_type="application/octet-stream", filename=f"{run_id}.mf4")
    if format == "rrd":
        rrd = await asyncio.wrap_future(conversions.rrd(run_id, mf4))
        return FileResponse(rrd, media_type="application/octet-stream", filename=f"{run_id}.rrd")
    csv = await asyncio.wrap_future(conversions.csv(mf4))
    return FileResponse(csv, media_type="text/csv", filename=f"{run_id}.csv")


@router.get("/runs/{run_id}/events", response_model=list[EventView],
            summary="The recording's events: faults, DTCs, shifts, commands, parameters, snapshots")
def events(run_id: RunId, session: SessionDep):
    """What the cockpit marks on the traces when it replays a finished run."""
    recorded = read_recording(_recording(session, run_id)).events
    return [EventView(time_s=e.time_s, kind=e.kind, name=e.name, detail=e.detail) for e in recorded]


@router.get("/runs/{run_id}/commands", response_model=list[CommandRecord], summary="The stamped command log")
def commands(run_id: RunId, session: SessionDep):
    _row(session, run_id)
    path = session.registry.run_dir(run_id) / "commands.jsonl"
    if not path.exists():
        return []
    lines = path.read_text(encoding="utf-8").splitlines()
    return [CommandRecord(**json.loads(line)) for line in lines if line]


@router.delete("/runs/{run_id}", summary="Delete a finished run and its files")
def delete(run_id: RunId, session: SessionDep, client: ControlDep) -> dict:
    _row(session, run_id)
    live = session.run
    if live is not None and live.id == run_id:
        raise HTTPException(409, f"run {run_id} is running; stop it first")
    shutil.rmtree(session.registry.run_dir(run_id), ignore_errors=True)
    session.registry.delete(run_id)
    return {"deleted": run_id}
