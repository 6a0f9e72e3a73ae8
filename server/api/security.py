"""Access to the service: the token (when one is set), the body size limit, the client id.

A pure ASGI middleware guards every HTTP request and WebSocket, reads included: with a token set, a
request needs `Authorization: Bearer TOKEN`, a `token` query parameter (the WebSocket, downloads) or the
`hilbench_token` cookie that the cockpit page sets when it is opened with `?token=`. Bodies over 1 MB are
refused before they are read. There is no CORS: the cockpit is served from the same origin.
"""

from __future__ import annotations

import hmac
import json
import re
from urllib.parse import parse_qs

from fastapi import Header, HTTPException

from server.service.lease import ANONYMOUS

MAX_BODY_BYTES = 1_000_000
TOKEN_COOKIE = "hilbench_token"
CLIENT_ID = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


def _cookie(headers: dict[bytes, bytes], name: str) -> str | None:
    for part in headers.get(b"cookie", b"").decode("latin-1").split(";"):
        key, _, value = part.strip().partition("=")
        if key == name:
            return value
    return None


class AccessGuard:
    """ASGI middleware: token check and body size limit."""

    def __init__(self, app, token: str | None) -> None:
        self.app = app
        self.token = token

    def _authorised(self, scope) -> bool:
        if self.token is None:
            return True
        headers = dict(scope.get("headers") or [])
        given = []
        auth = headers.get(b"authorization", b"").decode("latin-1")
        if auth.lower().startswith("bearer "):
            given.append(auth[7:].strip())
        query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
        given += query.get("token", [])
        cookie = _cookie(headers, TOKEN_COOKIE)
        if cookie:
            given.append(cookie)
        return any(hmac.compare_digest(g.encode(), self.token.encode()) for g in given)

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        if not self._authorised(scope):
            if scope["type"] == "websocket":
                await receive()
                await send({"type": "websocket.close", "code": 4401, "reason": "token required"})
                return
            return await _reply(send, 401, "a token is required: Authorization: Bearer TOKEN, or ?token=")
        if scope["type"] == "http":
            headers = dict(scope.get("headers") or [])
            length = headers.get(b"content-length")
            if length is not None and length.isdigit() and int(length) > MAX_BODY_BYTES:
                return await _reply(send, 413, f"request body over {MAX_BODY_BYTES} bytes")
            receive = _limited(receive, send)
        if scope["type"] == "http" and self.token is not None and b"token=" in scope.get("query_string", b""):
            send = _setting_cookie(send, self.token)
        await self.app(scope, receive, send)


def _limited(receive, send):
    seen = 0

    async def limited_receive():
        nonlocal seen
        message = await receive()
        if message["type"] == "http.request":
            seen += len(message.get("body", b""))
            if seen > MAX_BODY_BYTES:
                raise HTTPException(413, f"request body over {MAX_BODY_BYTES} bytes")
        return message

    return limited_receive


def _setting_cookie(send, token: str):
    async def send_with_cookie(message):
        if message["type"] == "http.response.start":
            cookie = f"{TOKEN_COOKIE}={token}; Path=/; HttpOnly; SameSite=Strict"
            message = {**message, "headers": [*message.get("headers", []), (b"set-cookie", cookie.encode())]}
        await send(message)

    return send_with_cookie


async def _reply(send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


def client_id(x_client_id: str | None = Header(None, description="who is asking (the control lease)")) -> str:
    """The client a request comes from: its X-Client-Id header, or the anonymous client."""
    if x_client_id is None:
        return ANONYMOUS
    if not CLIENT_ID.match(x_client_id):
        raise HTTPException(422, "X-Client-Id must be 1 to 64 of A-Z a-z 0-9 _ . -")
    return x_client_id
