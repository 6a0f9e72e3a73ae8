"""What every router needs: the session of the app, and a command posted to it and awaited."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import Depends, Request

from server.api.security import client_id
from server.service.session import Session


def session_of(request: Request) -> Session:
    return request.app.state.session


SessionDep = Annotated[Session, Depends(session_of)]
ClientDep = Annotated[str, Depends(client_id)]


async def command(session: Session, name: str, body: dict | None, client: str, control: bool = True):
    """Post a command to the session thread and wait for its result without blocking the event loop."""
    return await asyncio.wrap_future(session.submit(name, body, client, control))


async def query(session: Session, what: str, client: str):
    """A read of the simulation state, answered by the session thread at its next task boundary."""
    return await command(session, "query", {"what": what}, client, control=False)
