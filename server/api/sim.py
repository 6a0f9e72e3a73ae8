"""Run control and the driver's controls: start, pause, resume, step, stop, reset, mode; PUT controls."""

from __future__ import annotations

from fastapi import APIRouter, Request

from server.api.deps import ClientDep, ControlDep, SessionDep, command
from server.service.can_access import check_can_interface, check_ecu_request
from server.service.models import ControlsUpdate, ModeRequest, Stamped, StartRequest, StepRequest

router = APIRouter(tags=["run control"])


@router.post("/sim/start", response_model=Stamped, summary="Start a run (finishing the present one)")
async def start(body: StartRequest, session: SessionDep, client: ControlDep, request: Request):
    """A profile, a truck with a VECTO cycle, or with neither the truck at idle driven by hand. Waits for
    the kernels while they compile."""
    allowed = request.app.state.config.can_interfaces
    check_ecu_request(body.model_dump(exclude_unset=True).get("ecu"), allowed)
    if body.vehicle_bus is not None:
        check_can_interface("vehicle_bus.interface", body.vehicle_bus.interface, allowed)
    return await command(session, "start", body.model_dump(exclude_unset=True), client)


@router.post("/sim/pause", response_model=Stamped)
async def pause(session: SessionDep, client: ControlDep):
    return await command(session, "pause", {}, client)


@router.post("/sim/resume", response_model=Stamped)
async def resume(session: SessionDep, client: ControlDep):
    return await command(session, "resume", {}, client)


@router.post("/sim/stop", response_model=Stamped, summary="Stop the run; its recording is finished")
async def stop(session: SessionDep, client: ControlDep):
    return await command(session, "stop", {}, client)


@router.post("/sim/reset", response_model=Stamped, summary="Start the same set-up again from time 0")
async def reset(session: SessionDep, client: ControlDep):
    return await command(session, "reset", {}, client)


@router.post("/sim/step", response_model=Stamped, summary="Advance a paused run by N ECU tasks")
async def step(body: StepRequest, session: SessionDep, client: ControlDep):
    return await command(session, "step", body.model_dump(), client)


@router.post("/sim/mode", response_model=Stamped, summary="Real time at a rate, or as fast as it goes")
async def mode(body: ModeRequest, session: SessionDep, client: ControlDep):
    return await command(session, "mode", body.model_dump(), client)


@router.post("/sim/release", summary="Give up the control lease")
async def release(session: SessionDep, client: ClientDep) -> dict:
    return {"released": client is not None and session.lease.release(client)}


@router.post("/sim/renew", summary="Keep the control lease while doing nothing else (a sign of life)")
async def renew(session: SessionDep, client: ClientDep) -> dict:
    """`renewed` false for a client that does not hold the lease; 409 once if its lease has lapsed."""
    return {"renewed": client is not None and session.lease.renew(client)}


@router.put("/controls", response_model=Stamped, summary="Change some of the driver's controls")
async def controls(body: ControlsUpdate, session: SessionDep,
                   client: ControlDep):
    """A partial update (fields left out keep their value); on a profile run it hands the truck to you."""
    return await command(session, "controls", body.model_dump(exclude_none=True), client)
