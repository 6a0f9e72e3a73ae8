"""Fault relays and injection valves switched at run time, and the ECU's DTCs (as a tester reads them)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path

from server.api.deps import ControlDep, SessionDep, command, query
from server.service.models import DtcList, DtcView, FaultCatalogue, FaultRequest, FaultView, Stamped
from server.sim.ecu.faults import FAULT_KIND_NAMES, INJECTOR_OFF
from server.sim.ecu.sensors import DEFAULT_ANALOG_SENSORS

router = APIRouter(tags=["faults and DTCs"])
VALUE_KINDS = ["offset", "noise"]


@router.get("/faults", response_model=FaultCatalogue, summary="What can be switched, and what is")
async def faults(session: SessionDep):
    active = await query(session, "faults") if session.run is not None else []
    cylinders = session.run.loop.cylinders if session.run is not None else 8
    return FaultCatalogue(sensors=[s.name for s in DEFAULT_ANALOG_SENSORS],
                          kinds=[*FAULT_KIND_NAMES, INJECTOR_OFF], kinds_with_value=VALUE_KINDS,
                          cylinders=cylinders, active=[FaultView(**f) for f in active])


@router.post("/faults", response_model=Stamped, summary="Switch a fault on (a sensor relay, or cylN off)")
async def add_fault(body: FaultRequest, session: SessionDep, client: ControlDep):
    return await command(session, "fault_add", body.model_dump(), client)


@router.delete("/faults/{fault_id}", response_model=Stamped, summary="Switch a fault off")
async def remove_fault(fault_id: Annotated[str, Path(pattern=r"^f[0-9]{1,9}$")], session: SessionDep,
                       client: ControlDep):
    return await command(session, "fault_remove", {"id": fault_id}, client)


@router.get("/dtcs", response_model=DtcList, summary="Active DTCs and the whole history of the run")
async def dtcs(session: SessionDep):
    records = await query(session, "dtcs") if session.run is not None else []
    views = [DtcView(**r) for r in records]
    return DtcList(active=[v for v in views if v.clear_time_s is None], history=views)


@router.post("/dtcs/clear", response_model=Stamped, summary="Clear the DTCs as a diagnostic tester does")
async def clear_dtcs(session: SessionDep, client: ControlDep):
    """A fault still present is detected again and sets its DTC again once debounced."""
    return await command(session, "dtcs_clear", {}, client)
