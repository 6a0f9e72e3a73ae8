"""`GET /api/state`: the newest frame and the session's figures, without disturbing the session."""

from __future__ import annotations

from fastapi import APIRouter

from server.api.deps import ClientDep, SessionDep
from server.service.models import State
from server.service.session import Session

router = APIRouter(tags=["state"])

NO_LAMPS = {"dtc": False, "limp_home": False, "smoke_limit": False, "speed_limit": False, "cruise": False}


def state_view(session: Session, client: str | None = None) -> State:
    """The state as the last published frame has it, with the live timing, compile and lease figures (the
    holder's public name, and whether it is the asking client)."""
    frame = session.hub.frame
    extra = frame.state
    pacer = session.pacer
    holder, expires = session.lease.view()
    compiling = session.status == "compiling"
    c = session.compile
    status = session.status if frame.run_id is None or compiling else extra.get("status", session.status)
    return State(
        status=status,
        compile={"done": c.done, "total": c.total, "current": c.current, "seconds": c.seconds} if compiling or
        c.seconds else None,
        run_id=frame.run_id, branch_of=extra.get("branch_of"), source=extra.get("source"),
        truck=extra.get("truck"), time_s=frame.time_s, step=frame.step, mode=extra.get("mode"),
        rate=extra.get("rate"), gear=int(frame.values.get("gear", 0)), selector=extra.get("selector", "N"),
        controls=extra.get("controls"),
        values=frame.values, lamps=extra.get("lamps", NO_LAMPS), driver=extra.get("driver", ""),
        ecu=extra.get("ecu"), ecu_link=extra.get("ecu_link"), vehicle_bus=extra.get("vehicle_bus"),
        cycle=extra.get("cycle"), expectations=extra.get("expectations", []),
        timing={"real_time_factor": pacer.achieved_rate() if frame.run_id else None,
                "target_rate": pacer.rate if extra.get("mode") == "realtime" else None,
                "lateness_ms": pacer.lateness_ms(), "overruns": pacer.overruns, "stalls": pacer.stalls,
                "bursts": pacer.bursts, "wall_time_s": pacer.wall_time_s},
        lease={"holder": holder, "expires_in_s": expires, "yours": holder is not None and holder == client},
        viewers=session.viewers,
        error=session.problem,
    )


@router.get("/state", response_model=State, summary="Time, mode, every signal's newest value, lamps, timing")
def state(session: SessionDep, client: ClientDep) -> State:
    """A read: it does not renew the asking client's lease."""
    return state_view(session, client)
