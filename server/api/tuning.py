"""On-line parameter tuning and snapshots (restore starts a branch of the run)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path

from server.api.deps import ControlDep, SessionDep, command, query
from server.service.models import (
    AxisView,
    ParamsPatch,
    ParamView,
    SnapshotRequest,
    SnapshotView,
    Stamped,
    TableView,
)
from server.sim.loop.tuning import CATALOGUE, TABLES

router = APIRouter(tags=["tuning and snapshots"])


@router.get("/params", response_model=list[ParamView], summary="What may change while running, and its value")
async def params(session: SessionDep):
    values = await query(session, "params") if session.run is not None else {}
    return [ParamView(name=p.name, group=p.group, unit=p.unit, min=p.min, max=p.max, value=values.get(p.name),
                      description=p.description) for p in CATALOGUE]


@router.get("/params/tables", response_model=list[TableView],
            summary="The ECU's curves and maps, their axes and their values (set them by PATCH /params)")
async def tables(session: SessionDep):
    running = session.run is not None
    values = await query(session, "params") if running else {}
    points = await query(session, "axes") if running else {}
    return [TableView(name=t.name, group=t.group, unit=t.unit, min=t.min, max=t.max, rising=t.rising,
                      axes=[AxisView(name=a.name, unit=a.unit, description=a.description,
                                     points=points.get(a.name)) for a in t.axes],
                      values=values.get(t.name), description=t.description) for t in TABLES]


@router.patch("/params", response_model=Stamped,
              summary="Change parameters and tables (all checked before any is set)")
async def patch_params(body: ParamsPatch, session: SessionDep, client: ControlDep):
    return await command(session, "params", body.model_dump(), client)


@router.post("/snapshots", response_model=Stamped, summary="Snapshot the whole state now")
async def snapshot(session: SessionDep, client: ControlDep, body: SnapshotRequest | None = None):
    """The body may be left out (no label)."""
    return await command(session, "snapshot", (body or SnapshotRequest()).model_dump(), client)


@router.get("/snapshots", response_model=list[SnapshotView])
async def snapshots(session: SessionDep):
    return await query(session, "snapshots")


@router.post("/snapshots/{snapshot_id}/restore", response_model=Stamped,
             summary="Restore a snapshot and continue: a new branch of the run")
async def restore(snapshot_id: Annotated[str, Path(pattern=r"^s[0-9]{1,9}$")], session: SessionDep,
                  client: ControlDep):
    return await command(session, "restore", {"id": snapshot_id}, client)
