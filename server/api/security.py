"""Access to the service: the Host and Origin checks, the token (when one is set), the body size limit, and
the client a request comes from.

A pure ASGI middleware guards every HTTP request and WebSocket, reads included, in this order:
- the `Host` header must name this server (127.0.0.1, localhost or [::1] with its port, the `--host` it
  is bound to, or an `--allow-host` of the operator's): a page of another site that rebinds its DNS name
  to 127.0.0.1 is refused (403);
- a request that changes something (POST, PUT, PATCH, DELETE) and every WebSocket must come from the
  cockpit's own origin: a foreign `Origin`, or `Sec-Fetch-Site` other than same-origin or none, is refused
  (403), and so is a form's content type (415), so that no page the operator visits can drive the truck.
  Scripts (httpx, curl) send no `Origin` and pass;
- with a token set, a request needs `Authorization: Bearer TOKEN`, a `token` query parameter (the
  WebSocket, downloads) or the `hilbench_token` cookie that the cockpit page sets when it is opened with
  `?token=`; without it, 401 (a page saying how to give it to a browser), and a WebSocket is accepted and
  closed at once with code 4401 and the reason, which a browser's WebSocket can read;
- bodies over 1 MB are refused before they are read (413).
There is no CORS: the cockpit is served from the same origin.
"""

from __future__ import annotations

import hmac
import html
import json
from urllib.parse import parse_qs, urlsplit

from fastapi import Header, HTTPException, Request

MAX_BODY_BYTES = 1_000_000
TOKEN_COOKIE = "hilbench_token"
CHANGING_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
FORM_TYPES = frozenset({"application/x-www-form-urlencoded", "multipart/form-data", "text/plain"})
SAFE_FETCH_SITES = frozenset({"same-origin", "none"})
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
WILDCARD_HOSTS = frozenset({"0.0.0.0", "::", ""})
DEFAULT_PORTS = {"http": 80, "ws": 80, "https": 443, "wss": 443}
WS_TOKEN_CLOSE = 4401  # the WebSocket's 401


def _cookie(headers: dict[bytes, bytes], name: str) -> str | None:
    for part in headers.get(b"cookie", b"").decode("latin-1").split(";"):
        key, _, value = part.strip().partition("=")
        if key == name:
            return value
    return None


def split_host(value: str, default_port: int) -> tuple[str, int] | None:
    """`name[:port]` or `[v6]:port` as (lower-case name, port); None if it is not one."""
    try:
        parts = urlsplit(f"//{value}")
        return (parts.hostname or "").lower(), parts.port or default_port
    except ValueError:
        return None


class AllowedHosts:
    """The names this server answers to: loopback, the address it is bound to, and the operator's own
    (`NAME` on the port it serves, or `NAME:PORT` as a proxy in front of it shows it)."""

    def __init__(self, bound_host: str = "127.0.0.1", extra: tuple[str, ...] = ()) -> None:
        names = {*LOOPBACK_HOSTS}
        if bound_host.lower() not in WILDCARD_HOSTS:
            names.add(bound_host.strip("[]").lower())
        given = [split_host(e, 0) for e in extra]  # checked by ServiceConfig
        self.any_port = frozenset(names | {name for name, port in given if port == 0})
        self.exact = frozenset((name, port) for name, port in given if port != 0)

    def allows(self, name: str, port: int, served_port: int) -> bool:
        return (name in self.any_port and port == served_port) or (name, port) in self.exact


class AccessGuard:
    """ASGI middleware: Host and Origin checks, the token, the body size limit (see the module)."""

    def __init__(self, app, token: str | None, hosts: AllowedHosts | None = None, port: int = 8000) -> None:
        self.app = app
        self.token = token
        self.hosts = hosts or AllowedHosts()
        self.port = port

    def _served_port(self, scope) -> int:
        server = scope.get("server")
        return int(server[1]) if server and server[1] is not None else self.port

    def _host_refusal(self, scope, headers: dict[bytes, bytes]) -> str | None:
        given = headers.get(b"host", b"").decode("latin-1")
        parsed = split_host(given, DEFAULT_PORTS.get(scope.get("scheme", "http"), 80))
        if parsed is None or not self.hosts.allows(*parsed, self._served_port(scope)):
            return (f"Host {given!r} is not this server's name: open it as http://127.0.0.1:"
                    f"{self._served_port(scope)}/ (or the name `hilbench serve --allow-host` gives)")
        return None

    def _origin_refusal(self, scope, headers: dict[bytes, bytes]) -> str | None:
        """Why a request that changes something (or a WebSocket) is not the cockpit's own, else None."""
        site = headers.get(b"sec-fetch-site", b"").decode("latin-1").lower()
        if site and site not in SAFE_FETCH_SITES:
            return f"a {site} request may not control the bench (Sec-Fetch-Site); use the cockpit's own page"
        origin = headers.get(b"origin")
        if origin is None:
            return None
        text = origin.decode("latin-1")
        parts = urlsplit(text)
        try:
            port = parts.port or DEFAULT_PORTS.get(parts.scheme, 0)
        except ValueError:
            port = 0
        if parts.scheme not in ("http", "https") or not self.hosts.allows(
                (parts.hostname or "").lower(), port, self._served_port(scope)):
            return (f"Origin {text!r} is not the cockpit's: a page of another site may not control the "
                    "bench")
        return None

    def _authorised(self, scope, headers: dict[bytes, bytes]) -> bool:
        if self.token is None:
            return True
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
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        changing = kind == "websocket" or scope.get("method") in CHANGING_METHODS
        refusal = self._host_refusal(scope, headers) or (self._origin_refusal(scope, headers) if changing
                                                         else None)
        if refusal is not None:
            if kind == "websocket":
                return await _refuse_socket(scope, receive, send, refusal)
            return await _reply(send, 403, refusal)
        if not self._authorised(scope, headers):
            if kind == "websocket":
                await receive()
                await send({"type": "websocket.accept"})
                await send({"type": "websocket.close", "code": WS_TOKEN_CLOSE,
                            "reason": "token required: add ?token=TOKEN to the URL"})
                return
            if b"text/html" in headers.get(b"accept", b""):
                return await _token_page(send)
            return await _reply(send, 401, "a token is required: Authorization: Bearer TOKEN, or ?token=")
        if kind == "http":
            if changing and _content_type(headers) in FORM_TYPES:
                return await _reply(send, 415, "a form's content type is refused (pages of other sites post "
                                               "forms): send JSON with Content-Type: application/json")
            length = headers.get(b"content-length")
            if length is not None and length.isdigit() and int(length) > MAX_BODY_BYTES:
                return await _reply(send, 413, f"request body over {MAX_BODY_BYTES} bytes")
            receive = _limited(receive)
            if self.token is not None and b"token=" in scope.get("query_string", b""):
                send = _setting_cookie(send, self.token)
        await self.app(scope, receive, send)


def _content_type(headers: dict[bytes, bytes]) -> str:
    return headers.get(b"content-type", b"").decode("latin-1").split(";")[0].strip().lower()


def _limited(receive):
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


async def _reply(send, status: int, detail: str, kind: str = "http") -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": f"{kind}.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode())]})
    await send({"type": f"{kind}.response.body", "body": body})


async def _refuse_socket(scope, receive, send, refusal: str) -> None:
    """A WebSocket handshake refused with 403 and the reason where the server can send one, else a plain
    refusal (the server answers 403)."""
    await receive()
    if "websocket.http.response" in scope.get("extensions", {}):
        return await _reply(send, 403, refusal, kind="websocket.http")
    await send({"type": "websocket.close", "code": 1008, "reason": refusal[:120]})


TOKEN_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>hilbench: a token is needed</title>
<style>body{{font:16px/1.5 system-ui,sans-serif;max-width:40em;margin:4em auto;padding:0 1em}}
code{{background:#eee;padding:0 .2em}}</style></head>
<body><h1>hilbench: a token is needed</h1>
<p>This bench was started with a token (<code>--token-file</code>, or <code>HILBENCH_TOKEN</code>), and every
request must carry it.</p>
<p>Open the cockpit once as <code>{example}</code>: the page then keeps the token in a cookie of this site
(HttpOnly, SameSite=Strict) and the address bar may drop it.</p>
<p>Scripts send <code>Authorization: Bearer TOKEN</code> (<code>BenchClient(url, token=...)</code>).</p>
</body></html>
"""


async def _token_page(send) -> None:
    body = TOKEN_PAGE.format(example=html.escape("/?token=TOKEN")).encode()
    await send({"type": "http.response.start", "status": 401,
                "headers": [(b"content-type", b"text/html; charset=utf-8"),
                            (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


def client_name(request: Request, x_client_id: str | None = Header(
        None, description="this client's id from POST /api/clients (a secret: it holds the control lease)")
                ) -> str | None:
    """The public name of the client a request comes from (its X-Client-Id, an id this server issued), or
    None for a request without one (it may watch, not control)."""
    if x_client_id is None:
        return None
    name = request.app.state.session.lease.name_of(x_client_id)
    if name is None:
        raise UnknownClient()
    return name


class UnknownClient(Exception):
    """An X-Client-Id this server did not issue (HTTP 403)."""

    reason = "unknown_client"

    def __init__(self) -> None:
        super().__init__("X-Client-Id is not an id this server issued (a restarted server forgets them): "
                         "POST /api/clients gives one")
