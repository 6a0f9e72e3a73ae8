"""Wires the routers, the access guard, the error handlers, the session's lifespan and the cockpit."""

from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from server import __version__
from server.api import (
    campaigns,
    can_log,
    catalog,
    clients,
    compare,
    compare_runs,
    faults,
    health,
    runs,
    sim,
    state,
    tuning,
    vehicle_network,
    ws,
)
from server.api.config import ServiceConfig
from server.api.security import AccessGuard, AllowedHosts, UnknownClient
from server.errors import NotFound, UserInputError, bounded
from server.paths import WEB_DIR, data_dir
from server.service.campaigns import CampaignJobs
from server.service.errors import Conflict
from server.service.lease import LeaseHeld, LeaseLapsed
from server.service.models import ErrorView
from server.service.session import Session
from server.viz.viewers import Viewers, start_viewers
from server.xcp.server import start_xcp

SWAGGER = "/vendor/swagger-ui-dist"
ERROR_RESPONSES = {status: {"model": ErrorView, "description": text} for status, text in (
    (401, "a token is needed"),
    (403, "a foreign Host or Origin, or an X-Client-Id this server did not issue"),
    (404, "no such profile, truck, cycle, run, fault or snapshot"),
    (409, "the command does not fit the state, or another client holds the control lease"),
    (413, "body over 1 MB"), (422, "a value out of range, of the wrong type, or unknown"))}
ROUTERS = (health.router, clients.router, state.router, sim.router, faults.router, tuning.router,
           catalog.router, runs.router, compare.router, compare_runs.router, campaigns.router, can_log.router,
           vehicle_network.router)


def create_app(config: ServiceConfig | None = None, session: Session | None = None,
               viewers: Viewers | None = None) -> FastAPI:
    """The bench app: `/api/...` routes, `/ws`, and the cockpit from web/ at `/`. The session (one per
    app, started and stopped with it) owns the simulation; the viewers beside it (the Rerun stream, its
    sink, and the viser scene) start with it as the config says, unless they come already started."""
    config = config or ServiceConfig(data_dir=data_dir())

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        beside = viewers or start_viewers(config.viz(), config.data_dir / "viewers")
        live = session or Session(config.data_dir, sinks=beside.sinks)
        live.sinks = (*live.sinks, *(sink for sink in beside.sinks if sink not in live.sinks))
        if beside.session is None:
            beside.attach(live)
        app.state.session, app.state.viewers = live, beside
        app.state.campaigns = CampaignJobs(live.registry.data_dir / "campaigns", live.registry, live.hub,
                                           config.can_interfaces)
        app.state.xcp = start_xcp(config, live)  # before the session thread starts
        live.start()
        try:
            yield
        finally:
            app.state.campaigns.shutdown()
            if app.state.xcp is not None:
                app.state.xcp.stop()
            live.shutdown()
            beside.close()

    app = FastAPI(title="hilbench", version=__version__, lifespan=lifespan, docs_url=None, redoc_url=None,
                  description="The live bench: run control, driver's controls, faults, tuning, snapshots, "
                              "recordings and the run registry; frames over the WebSocket /ws.")
    app.state.config = config
    for router in ROUTERS:
        app.include_router(router, prefix="/api", responses=ERROR_RESPONSES)
    app.include_router(ws.router)

    @app.get("/docs", include_in_schema=False)
    def docs():
        """The API page, with Swagger UI from web/vendor (its npm package), not a CDN."""
        return get_swagger_ui_html(openapi_url=app.openapi_url, title="hilbench API",
                                   swagger_js_url=f"{SWAGGER}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{SWAGGER}/swagger-ui.css", swagger_favicon_url="")

    _error_handlers(app)
    app.mount("/", StaticFiles(directory=WEB_DIR, html=True), name="cockpit")
    app.add_middleware(AccessGuard, token=config.token, hosts=AllowedHosts(config.host, config.allowed_hosts),
                       port=config.port)
    return app


def _error_handlers(app: FastAPI) -> None:
    def reply(status: int):
        async def handler(request: Request, exc: Exception) -> JSONResponse:
            return JSONResponse({"detail": bounded(str(exc))}, status_code=status)
        return handler

    app.add_exception_handler(NotFound, reply(404))
    app.add_exception_handler(UserInputError, reply(422))
    app.add_exception_handler(Conflict, reply(409))

    def refusal(status: int):
        async def handler(request: Request, exc: LeaseHeld | LeaseLapsed | UnknownClient) -> JSONResponse:
            """With a `reason` a client can act on (lease_held, lease_lapsed, unknown_client)."""
            return JSONResponse({"detail": str(exc), "reason": exc.reason}, status_code=status)
        return handler

    app.add_exception_handler(LeaseHeld, refusal(409))
    app.add_exception_handler(LeaseLapsed, refusal(409))
    app.add_exception_handler(UnknownClient, refusal(403))

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        """FastAPI's own refusals; a body it cannot parse (not UTF-8, not JSON) is a 422 as bad input is."""
        status = 422 if exc.status_code == 400 else exc.status_code
        detail = f"body: not valid JSON ({exc.detail})" if exc.status_code == 400 else exc.detail
        return JSONResponse({"detail": detail}, status_code=status, headers=getattr(exc, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        """One line naming the field and what is allowed, then pydantic's own list."""
        errors = exc.errors()
        first = errors[0] if errors else {"loc": (), "msg": "invalid request"}
        where = ".".join(str(p) for p in first["loc"] if p != "body") or "body"
        shown = "input" in first and not isinstance(first["input"], dict)
        given = f" (got {first['input']!r})" if shown else ""
        return JSONResponse({"detail": bounded(f"{where}: {first['msg']}{given}"), "errors": _plain(errors)},
                            status_code=422)


def _plain(errors: list) -> list:
    """Pydantic's errors without the exception objects they may carry (not JSON)."""
    return [{k: (str(v) if k == "ctx" else v) for k, v in e.items() if k in ("loc", "msg", "type", "ctx")}
            for e in errors]
