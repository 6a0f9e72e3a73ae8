"""A run's J1939 vehicle network as a bus log: `GET /api/runs/{id}/can?format=mf4|blf|asc`.

The session logs the bus of every run beside its recording (`can.mf4`, ASAM MDF4 bus logging); a `.blf`
or `.asc` is written from it on the first request, in the conversions' worker (server.api.conversions: off
the session's way, one at a time per file), and kept beside it.
"""

from __future__ import annotations

import asyncio
from typing import Literal

from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import FileResponse

from server.api.deps import SessionDep
from server.api.runs import ConversionsDep, RunId
from server.service.live_run import CAN_LOG_FILE

router = APIRouter(tags=["runs"])


@router.get("/runs/{run_id}/can", summary="The run's J1939 vehicle network as a bus log (MDF4, BLF or ASC)",
            response_class=FileResponse,
            responses={200: {"content": {"application/octet-stream": {}, "text/plain": {}}}})
async def can_log(run_id: RunId, session: SessionDep, conversions: ConversionsDep,
            format: Literal["mf4", "blf", "asc"] = Query("mf4", description="mf4 (ASAM MDF4 bus logging, "
                                                                            "asammdf's extract_bus_logging "
                                                                            "decodes it), blf or asc")):
    row = session.registry.get(run_id)
    if row is None:
        raise HTTPException(404, f"no run {run_id!r} in the registry")
    mf4 = session.registry.run_dir(run_id) / CAN_LOG_FILE
    if row.recording is None or not mf4.is_file():
        raise HTTPException(409, f"run {run_id} has no bus log yet (status {row.status}); it is written "
                                 f"when the run ends")
    if format == "mf4":
        return FileResponse(mf4, media_type="application/octet-stream", filename=f"{run_id}-can.mf4")
    converted = await asyncio.wrap_future(conversions.bus_log(mf4, f".{format}"))
    media = "text/plain" if format == "asc" else "application/octet-stream"
    return FileResponse(converted, media_type=media, filename=f"{run_id}-can.{format}")
