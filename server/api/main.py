"""Wires the routers and the static cockpit into one FastAPI app."""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from server import __version__
from server.api import health
from server.paths import WEB_DIR


def create_app() -> FastAPI:
    """The bench app: `/api/...` routes, and the cockpit from web/ at `/`."""
    app = FastAPI(title="hilbench", version=__version__)
    app.include_router(health.router, prefix="/api")
    app.mount("/", StaticFiles(directory=WEB_DIR, html=True), name="cockpit")
    return app
