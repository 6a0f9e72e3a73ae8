"""`POST /api/compare`: a window of a run against the variable-step reference, from the run's own state at
the window's start with its stamped commands, in a process of its own; the figures come back, and with
the Rerun stream on, the window's reference and errors stream under /compare as it goes."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Request
from pydantic import BaseModel, ConfigDict, Field

from server.api.deps import ControlDep, SessionDep
from server.service.errors import Conflict
from server.service.registry import RUN_ID
from server.service.window import DEFAULT_WINDOW_S, WindowPlan, plan_live_window, plan_recorded_window
from server.sim.reference.plant import CLOSED_LOOP_RTOL
from server.viz.reference_process import ReferenceProcess, WindowJob

router = APIRouter(tags=["compare"])
POLL_S = 0.2


class CompareRequest(BaseModel):
    """Strict: a number is a JSON number (neither "0.5" nor true)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    run_id: Annotated[str | None, Field(pattern=RUN_ID.pattern, description=(
        "a finished run of the registry; default the session's present run"))] = None
    start_s: float | None = Field(None, ge=0.0, le=36000.0, description=(
        f"window start, s of simulated time; default {DEFAULT_WINDOW_S:g} s before its end"))
    end_s: float | None = Field(None, gt=0.0, le=36000.0, description=(
        "window end, s; default now (the present run) or the run's end"))


class ErrorFigure(BaseModel):
    rms: float
    max: float
    count: int | None = Field(None, description="events of the fixed-step run (event times only)")
    reference_count: int | None = Field(None, description="events of the reference (event times only)")


class CompareResult(BaseModel):
    run_id: str
    start_s: float = Field(description="the window's start: errors count from here")
    end_s: float
    from_s: float = Field(description="where both runs started: the snapshot at or before start_s")
    simulated_s: float
    compensation: bool
    rtol: float
    method: str
    success: bool
    message: str
    wall_time_s: dict[str, float]
    real_time_factor: dict[str, float]
    errors: dict[str, ErrorFigure] = Field(description=(
        "RMS and max error against the reference per signal (engine_torque_nm: cycle means), and of the "
        "event times (firing TDCs, shift starts and ends, clutch locks)"))


@router.post("/compare", response_model=CompareResult,
             summary=f"A window (default the last {DEFAULT_WINDOW_S:g} s) against the reference")
async def compare(body: CompareRequest, session: SessionDep, request: Request, client: ControlDep):
    """Reruns the window from the run's state at its start (the session's latest snapshot at or before
    start_s, or the run rerun from its log) twice, with the run's stamped commands and faults at their
    instants: at the run's fixed step (the run itself, bit for bit) and with the variable-step reference.
    Returns `hilbench compare`'s figures over [start_s, end_s]. At most 300 s long; one at a time; it
    needs the control lease (it loads the machine the live run shares)."""
    state = request.app.state
    if getattr(state, "compare_running", False):
        raise Conflict("a compare window is running; wait for its figures")
    state.compare_running = True
    try:
        if body.run_id is None or (session.run is not None and session.run.id == body.run_id):
            plan = await asyncio.to_thread(plan_live_window, session, body.start_s, body.end_s)
        else:
            plan = await asyncio.to_thread(plan_recorded_window, session.registry, body.run_id, body.start_s,
                                           body.end_s)
        kind, value = await _run(plan, state.viewers.stream)
    finally:
        state.compare_running = False
    if kind == "failed":
        raise Conflict(f"the compare window failed: {value}")
    return value


async def _run(plan: WindowPlan, stream) -> tuple[str, object]:
    """The window's reference process to its end: its figures (or why it failed)."""
    process = ReferenceProcess(WindowJob(plan.start, CLOSED_LOOP_RTOL, plan.report_from_s, plan.end_step,
                                         plan.commands))
    try:
        if stream is not None:
            loop = asyncio.get_running_loop()
            done: asyncio.Future = loop.create_future()

            def finished(kind: str, value: object) -> None:
                loop.call_soon_threadsafe(lambda: done.done() or done.set_result((kind, value)))

            stream.compare(plan.run_id, plan.names, plan.step_s, process, finished)
            return await done
        while True:
            for kind, value in process.messages():
                if kind in ("figures", "failed"):
                    return kind, value
            await asyncio.sleep(POLL_S)
    finally:
        process.stop()
