"""`GET /api/health`: liveness and version, for scripts, monitors and the cockpit's status line; 503 with
the reason while the session cannot record (a data folder that failed a write) or has stopped."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from server import __version__
from server.api.deps import SessionDep
from server.service.models import Health

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health, responses={503: {"model": Health}})
def health(session: SessionDep):
    problem = session.problem
    if problem is None:
        return Health(status="ok", version=__version__)
    return JSONResponse(Health(status="error", version=__version__, reason=problem).model_dump(),
                        status_code=503)
