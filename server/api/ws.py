"""`/ws`: frames of the subscribed signals at the client's rate, events as they happen, and controls.

Each connection has a sender that wakes at the client's rate (default 50 Hz, 1 to 200) and sends the
newest frame with the events since its last send; a slow client simply gets fewer, newer frames, and no
client can hold the simulation back. A connection is a client of the server's: `?client_id=` an id from
POST /api/clients (then it acts as that client, its lease included), or without it a new client whose id
and name the `hello` gives; an id this server did not issue is closed with 4403. Messages from the client:
`{"subscribe": [...], "rate_hz": n}`, `{"controls": {...}}` (the schema of PUT /api/controls),
`{"command": "pause" | "resume" | "stop" | "reset" | "release"}` and `{"ping": ...}` (the holder's ping
renews its lease: a sign of life); each gets an `ack`, a `pong` or an `error` with the reason. A message
over 64 kB or nested deeper than 16 is answered with an error before it is parsed.
"""

from __future__ import annotations

import asyncio
import json

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from server.api.deps import command
from server.errors import UserInputError
from server.service.errors import Conflict
from server.service.lease import LeaseHeld, LeaseLapsed
from server.service.models import ControlsUpdate
from server.service.session import Session

router = APIRouter()
DEFAULT_RATE_HZ = 50.0
RATE_RANGE_HZ = (1.0, 200.0)
KEEPALIVE_S = 1.0
SIMPLE_COMMANDS = ("pause", "resume", "stop", "reset", "dtcs_clear")
MAX_MESSAGE_CHARS = 65_536
MAX_DEPTH = 16
UNKNOWN_CLIENT_CLOSE = 4403


class Subscription:
    """What one client wants: which signals (None: all), how often."""

    def __init__(self) -> None:
        self.signals: list[str] | None = None
        self.rate_hz = DEFAULT_RATE_HZ

    def change(self, message: dict, known: tuple[str, ...]) -> None:
        if "subscribe" in message:
            wanted = message["subscribe"]
            if not (isinstance(wanted, list) and all(isinstance(n, str) for n in wanted)):
                raise UserInputError("subscribe must be a list of signal names")
            unknown = [n for n in wanted if n not in known]
            if unknown:
                raise UserInputError(f"subscribe: no signal {unknown[0]!r} (GET /api/signals lists them)")
            self.signals = wanted or None
        if "rate_hz" in message:
            rate = message["rate_hz"]
            lo, hi = RATE_RANGE_HZ
            if isinstance(rate, bool) or not isinstance(rate, int | float) or not lo <= rate <= hi:
                raise UserInputError(f"rate_hz must be a number within [{lo:g}, {hi:g}], got {rate!r}")
            self.rate_hz = float(rate)


def frame_message(session: Session, subscription: Subscription, events: list) -> dict:
    frame = session.hub.frame
    values = frame.values if subscription.signals is None else {
        n: frame.values[n] for n in subscription.signals if n in frame.values}
    return {"type": "frame", "seq": frame.seq, "run_id": frame.run_id, "t": frame.time_s, "step": frame.step,
            "status": frame.state.get("status", session.status), "values": values, "state": frame.state,
            "events": [e.as_dict() for e in events]}


@router.websocket("/ws")
async def websocket(socket: WebSocket) -> None:
    session: Session = socket.app.state.session
    secret = socket.query_params.get("client_id")
    await socket.accept()
    own = secret is None  # a client of this connection alone, forgotten when it closes
    if own:
        secret, client = session.lease.register("ws")
    else:
        client = session.lease.name_of(secret)
        if client is None:
            await socket.close(UNKNOWN_CLIENT_CLOSE, "client_id is not an id this server issued (a restarted "
                                                     "server forgets them): POST /api/clients gives one")
            return
    subscription = Subscription()
    await socket.send_json({"type": "hello", "client_id": secret, "name": client,
                            "rate_hz": subscription.rate_hz})
    sender = asyncio.create_task(_send_frames(socket, session, subscription))
    try:
        while True:
            message = await socket.receive()
            if message["type"] == "websocket.disconnect":
                break
            await socket.send_json(await _handle(message.get("text"), session, subscription, client))
    except WebSocketDisconnect:
        pass
    finally:
        sender.cancel()
        if own:
            session.lease.forget(secret)


def nested_deeper(text: str, limit: int) -> bool:
    """Whether JSON text nests arrays and objects deeper than `limit` (strings skipped), without parsing it:
    the parser recurses, and a message 5000 deep would exhaust the stack."""
    depth, in_string, escaped = 0, False, False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            if depth > limit:
                return True
        elif ch in "]}":
            depth -= 1
    return False


def _parse(text: str | None) -> dict:
    if text is None:
        raise UserInputError("a message is JSON text, not binary")
    if len(text) > MAX_MESSAGE_CHARS:
        raise UserInputError(f"a message is at most {MAX_MESSAGE_CHARS} characters, got {len(text)}")
    if nested_deeper(text, MAX_DEPTH):
        raise UserInputError(f"a message nests at most {MAX_DEPTH} levels of arrays and objects")
    message = json.loads(text)
    if not isinstance(message, dict):
        raise UserInputError("a message must be a JSON object")
    return message


async def _handle(text: str | None, session: Session, subscription: Subscription, client: str) -> dict:
    try:
        message = _parse(text)
        if "subscribe" in message or "rate_hz" in message:
            subscription.change(message, session.run.names if session.run else session.signal_names)
            return {"type": "ack", "subscribe": subscription.signals, "rate_hz": subscription.rate_hz}
        if "controls" in message:
            body = ControlsUpdate.model_validate(message["controls"]).model_dump(exclude_none=True)
            return {"type": "ack", "result": await command(session, "controls", body, client)}
        if "command" in message:
            name = message["command"]
            if name == "release":
                return {"type": "ack", "result": {"released": session.lease.release(client)}}
            if name not in SIMPLE_COMMANDS:
                raise UserInputError(f"command must be one of {', '.join(SIMPLE_COMMANDS)} or release, "
                                     f"got {name!r}")
            return {"type": "ack", "result": await command(session, name, {}, client)}
        if "ping" in message:
            return {"type": "pong", "ping": message["ping"], "lease": session.lease.renew(client)}
        raise UserInputError("a message has subscribe/rate_hz, controls, command or ping")
    except json.JSONDecodeError as exc:
        return {"type": "error", "status": 422, "message": f"not JSON: {exc.msg}"}
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        return {"type": "error", "status": 422, "message": f"{where}: {first['msg']}"}
    except (LeaseHeld, LeaseLapsed) as exc:
        return {"type": "error", "status": 409, "reason": exc.reason, "message": str(exc)}
    except Conflict as exc:
        return {"type": "error", "status": 409, "message": str(exc)}
    except UserInputError as exc:
        return {"type": "error", "status": 422, "message": str(exc)}


async def _send_frames(socket: WebSocket, session: Session, subscription: Subscription) -> None:
    loop = asyncio.get_running_loop()
    cursor = session.hub.last_event_seq
    last_seq, last_sent = -1, 0.0
    due = loop.time()
    try:
        while True:
            due += 1.0 / subscription.rate_hz
            now = loop.time()
            if due < now:  # fell behind (a slow client): take up the rate from now, drop what was missed
                due = now + 1.0 / subscription.rate_hz
            await asyncio.sleep(due - now)
            events = session.hub.events_after(cursor)
            frame = session.hub.frame
            if frame.seq == last_seq and not events and loop.time() - last_sent < KEEPALIVE_S:
                continue
            if events:
                cursor = events[-1].seq
            await socket.send_json(frame_message(session, subscription, events))
            last_seq, last_sent = frame.seq, loop.time()
    except (WebSocketDisconnect, RuntimeError, asyncio.CancelledError):
        return
