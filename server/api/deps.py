"""What every router needs: the session of the app, the asking client, the control lease, and a command
posted to the session and awaited."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import Depends, HTTPException, Request

from server.api.security import client_name
from server.service.session import Session


def session_of(request: Request) -> Session:
    return request.app.state.session


SessionDep = Annotated[Session, Depends(session_of)]
ClientDep = Annotated[str | None, Depends(client_name)]


async def controlling_client(session: SessionDep, client: ClientDep):
    """The client of a request that changes something: it needs an id of this server and the lease free
    or its own (409 naming the holder otherwise); the lease is its once the request has succeeded (a
    request refused, invalid or of something that does not exist takes nothing), and does not lapse while
    the request is in flight."""
    if client is None:
        raise HTTPException(403, "changing the bench needs a client id: POST /api/clients gives one, sent "
                                 "as X-Client-Id")
    session.lease.check(client)
    with session.lease.acting(client):
        yield client
    session.lease.take(client)


ControlDep = Annotated[str, Depends(controlling_client)]


async def command(session: Session, name: str, body: dict | None, client: str | None, control: bool = True):
    """Post a command to the session thread and wait for its result without blocking the event loop."""
    return await asyncio.wrap_future(session.submit(name, body, client, control))


async def query(session: Session, what: str):
    """A read of the simulation state, answered by the session thread at its next task boundary."""
    return await command(session, "query", {"what": what}, None, control=False)
