"""`GET /api/health`: liveness and version, for scripts and the cockpit's status line."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel

from server import __version__

router = APIRouter(tags=["health"])


class Health(BaseModel):
    status: str
    version: str


@router.get("/health", response_model=Health)
def health() -> Health:
    return Health(status="ok", version=__version__)
