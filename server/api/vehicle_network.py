"""`GET /api/vehicle-network`: the live run's J1939 vehicle network decoded, for the cockpit's panel."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from pydantic import Field

from server.api.deps import SessionDep, query
from server.service.models import View
from server.service.vehicle_monitor import filtered

router = APIRouter(tags=["catalogue"])


class SignalValue(View):
    name: str
    value: float | None = Field(description="None: not available (all its bits 1s, J1939-71)")
    unit: str


class DtcView(View):
    spn: int
    fmi: int
    occurrences: int
    text: str = Field(description="the SPN's part and what the FMI says")


class GroupView(View):
    """One parameter group as last seen on the network, from one source to one destination."""

    name: str = Field(description="the vehicle DBC's message name, a J1939-21/-73/-81 group's, or unknown")
    id: str = Field(description="29-bit identifier, hexadecimal")
    pgn: int
    priority: int
    source: int
    source_name: str
    destination: int = Field(description="255: global (a PDU2 group, or a PDU1 group to all)")
    destination_name: str
    count: int
    rate_hz: float | None = Field(description="frames per simulated second since the first (None: one)")
    last_s: float = Field(description="simulated time of the last frame")
    data: str = Field(description="its last data, hexadecimal (a BAM's reassembled payload)")
    signals: list[SignalValue] = Field(description="the last data decoded with the vehicle DBC's units")
    dtcs: list[DtcView] | None = Field(description="a DM1's or DM2's DTCs (None: not a DM)")


@router.get("/vehicle-network", response_model=list[GroupView],
            summary="The J1939 vehicle network of the live run, decoded")
async def vehicle_network(session: SessionDep, source: Annotated[int | None, Query(
        ge=0, le=255, description="one source address")] = None, pgn: Annotated[int | None, Query(
        ge=0, le=262143, description="one PGN")] = None):
    """Each group seen (the bench's frames; on a live bus also the other nodes' and the bench's answers):
    name, PGN, source and destination, rate, its signals with units, a DM's DTCs as SPN/FMI with text;
    none while no run is live."""
    rows = await query(session, "vehicle_network") if session.run is not None else []
    return filtered(rows, source, pgn)
