"""`POST /api/clients`: an id for a client that wants to control the bench (the control lease is held by
it), issued by the server so that no client can act as another by naming it."""

from __future__ import annotations

from fastapi import APIRouter

from server.api.deps import SessionDep
from server.service.models import ClientRequest, ClientView

router = APIRouter(tags=["clients"])


@router.post("/clients", response_model=ClientView, status_code=201,
             summary="A client id (a secret) and its public name")
def register(session: SessionDep, body: ClientRequest | None = None) -> ClientView:
    """The id is a secret only this client knows: send it as `X-Client-Id` (the WebSocket: `?client_id=`).
    Others see the client by its public name. A restarted server forgets the ids it issued."""
    secret, name = session.lease.register((body or ClientRequest()).label)
    return ClientView(client_id=secret, name=name)
