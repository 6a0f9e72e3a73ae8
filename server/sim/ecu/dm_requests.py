"""The bench's nodes on a live J1939 vehicle network answering requests (J1939-21, PGN 59904), and its
account of the frames it did not expect.

A request names a PGN and goes to one address or to global. The engine (address 0, with the bench's own
FMR) answers DM1 and DM2 (one frame, or a BAM to global for more than 8 bytes: the connection mode
RTS/CTS is not implemented), clears the previously active DTCs on DM3 and asks for the active ones to be
cleared on DM11 (`Answer.clear_active`: the caller puts it through the same command path as the
cockpit's Clear DTCs); each bench node answers a request for a message it sends with its latest frame.
A request to one address gets a positive acknowledgement (PGN 59392) for DM3 and DM11 and a negative one
for a PGN the node does not supply; a request to global is never acknowledged (J1939-21).

Every frame that is not one of those is counted by kind (`UNEXPECTED_KINDS`), the last few kept for
display, and otherwise ignored: nothing a frame holds makes the bench fail.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from server.sim.ecu.dm import (
    ACK_NEGATIVE,
    ACK_POSITIVE,
    BAM_PACKET_INTERVAL_S,
    PGN_ACKNOWLEDGEMENT,
    PGN_DM1,
    PGN_DM2,
    PGN_DM3,
    PGN_DM11,
    PGN_REQUEST,
    PGN_TP_CM,
    PGN_TP_DT,
    Dm1Sender,
    acknowledgement_frame,
    active_dtcs,
    broadcast_frames,
    dm1_payload,
    dm2_payload,
    previously_active_dtcs,
)
from server.sim.ecu.j1939 import ADDRESS_ENGINE, GLOBAL_ADDRESS, parse_id

PGN_ADDRESS_CLAIMED = 60928  # J1939-81 network management: every node claims its address
PROTOCOL_PGNS = (PGN_REQUEST, PGN_ACKNOWLEDGEMENT, PGN_TP_CM, PGN_TP_DT, PGN_ADDRESS_CLAIMED)
ENGINE_DMS = (PGN_DM1, PGN_DM2, PGN_DM3, PGN_DM11)
REQUEST_BYTES = 3
FRAME_BYTES = 8
UNEXPECTED_KINDS = (
    "standard_id",  # an 11-bit identifier: not J1939
    "remote_or_error",  # a remote or error frame
    "wrong_length",  # a request of fewer than 3 bytes, or a J1939 message of other than 8
    "unknown_pgn",  # a PGN neither the vehicle DBC nor J1939-21/-81 define for this network
    "unsupported_request",  # a request for a PGN no bench node supplies (to one address: NACKed)
)
RECENT_UNEXPECTED = 20

Frame = tuple[float, int, bytes]


@dataclass
class Answer:
    """What one received frame asks of the bench: frames to send (simulated time, id, data) and whether
    the active DTCs are to be cleared (a DM11, from `requester`); `own`: the frame was the bench's own."""

    frames: list[Frame] = field(default_factory=list)
    clear_active: bool = False
    requester: int | None = None
    own: bool = False


class RequestResponder:
    """See the module docstring. `supplied` maps each bench node's address to the PGNs it sends and their
    identifiers; `diagnostics` says whether the engine's DMs are the bench's to answer (its own FMR)."""

    def __init__(self, supplied: dict[int, dict[int, int]], known_pgns: set[int],
                 records: Callable[[], Sequence], red_stop: Callable[[], bool],
                 dm1: Dm1Sender | None) -> None:
        self.supplied = supplied
        self.known_pgns = known_pgns | set(PROTOCOL_PGNS) | set(ENGINE_DMS)
        self.records = records
        self.red_stop = red_stop
        self.dm1 = dm1
        self.own_ids: set[int] = {can_id for pgns in supplied.values() for can_id in pgns.values()}
        self.last_data: dict[int, bytes] = {}
        self.previous_cleared_s = -np.inf  # the last DM3's instant
        self.counts = {"received": 0, "requests": 0, "answers": 0, "acks": 0, "nacks": 0, "dm3": 0, "dm11": 0,
                       "own": 0}
        self.unexpected = dict.fromkeys(UNEXPECTED_KINDS, 0)
        self.recent: deque[dict] = deque(maxlen=RECENT_UNEXPECTED)
        self.sources_seen: set[int] = set()

    def note_sent(self, can_ids: np.ndarray, data: np.ndarray) -> None:
        """The bench's frames as they went out: the latest of each message answers a request for it."""
        for can_id, payload in zip(can_ids.tolist(), data, strict=True):
            self.last_data[can_id] = payload.tobytes()

    def receive(self, time_s: float, can_id: int, data: bytes, extended: bool = True,
                remote_or_error: bool = False) -> Answer:
        """The answer to one frame received at `time_s` (the simulated instant the bench sees it)."""
        self.counts["received"] += 1
        if remote_or_error:
            return self._unexpected("remote_or_error", time_s, can_id, data)
        if not extended:
            return self._unexpected("standard_id", time_s, can_id, data)
        j = parse_id(can_id)
        if j.source in self.supplied and (can_id in self.own_ids or j.pgn in ENGINE_DMS + PROTOCOL_PGNS):
            self.counts["own"] += 1  # a bus that gives a sender its own frames back (udp_multicast)
            return Answer(own=True)
        self.sources_seen.add(j.source)
        if j.pgn not in self.known_pgns:
            return self._unexpected("unknown_pgn", time_s, can_id, data)
        if j.pgn == PGN_REQUEST:
            if len(data) < REQUEST_BYTES:
                return self._unexpected("wrong_length", time_s, can_id, data)
            return self._request(time_s, j.source, j.destination, data[0] | data[1] << 8 | data[2] << 16)
        if len(data) != FRAME_BYTES:
            return self._unexpected("wrong_length", time_s, can_id, data)
        return Answer()

    def _request(self, time_s: float, requester: int, destination: int, pgn: int) -> Answer:
        self.counts["requests"] += 1
        answer = Answer()
        nodes = list(self.supplied) if destination == GLOBAL_ADDRESS else [destination]
        answered = False
        for node in nodes:
            if node not in self.supplied:
                continue  # a request to a node that is not the bench's
            engine_dm = node == ADDRESS_ENGINE and self.dm1 is not None and pgn in ENGINE_DMS
            if engine_dm:
                answered = True
                self._engine_dm(time_s, requester, destination, pgn, answer)
            elif pgn in self.supplied[node] and self.supplied[node][pgn] in self.last_data:
                answered = True
                can_id = self.supplied[node][pgn]
                answer.frames.append((time_s, can_id, self.last_data[can_id]))
                self.counts["answers"] += 1
            elif destination != GLOBAL_ADDRESS:
                answer.frames.append(acknowledgement_frame(time_s, ACK_NEGATIVE, pgn, requester, node))
                self.counts["nacks"] += 1
        if not answered and (destination == GLOBAL_ADDRESS or destination in self.supplied):
            self._note("unsupported_request", time_s, request_note(pgn, requester, destination))
        return answer

    def _engine_dm(self, time_s: float, requester: int, destination: int, pgn: int, answer: Answer) -> None:
        """DM1 and DM2 sent; DM3 and DM11 done and, to one address, acknowledged."""
        records = self.records()
        if pgn in (PGN_DM1, PGN_DM2):
            payload = (dm1_payload(active_dtcs(records, time_s), self.red_stop()) if pgn == PGN_DM1
                       else dm2_payload(previously_active_dtcs(records, time_s, self.previous_cleared_s)))
            answer.frames += self._broadcast(time_s, pgn, payload)
            self.counts["answers"] += 1
            return
        if pgn == PGN_DM3:
            self.previous_cleared_s = time_s
            self.counts["dm3"] += 1
        else:
            answer.clear_active, answer.requester = True, requester
            self.counts["dm11"] += 1
        if destination != GLOBAL_ADDRESS:
            answer.frames.append(acknowledgement_frame(time_s, ACK_POSITIVE, pgn, requester, ADDRESS_ENGINE))
            self.counts["acks"] += 1

    def _broadcast(self, time_s: float, pgn: int, payload: bytes) -> list[Frame]:
        """One frame, or a BAM that waits for the engine's DM1 BAM to end and holds the next one back
        (one BAM at a time from a node, J1939-21)."""
        if len(payload) <= FRAME_BYTES:
            return broadcast_frames(time_s, pgn, payload, ADDRESS_ENGINE)
        start_s = max(time_s, self.dm1.busy_until_s)
        frames = broadcast_frames(start_s, pgn, payload, ADDRESS_ENGINE)
        self.dm1.busy_until_s = frames[-1][0] + BAM_PACKET_INTERVAL_S
        return frames

    def _unexpected(self, kind: str, time_s: float, can_id: int, data: bytes) -> Answer:
        self._note(kind, time_s, {"id": f"0x{can_id:X}", "bytes": len(data), "data": bytes(data).hex()})
        return Answer()

    def _note(self, kind: str, time_s: float, detail: dict) -> None:
        self.unexpected[kind] += 1
        self.recent.append({"time_s": time_s, "kind": kind, **detail})

    def figures(self) -> dict:
        """Counts of what came in and what the bench answered, the unexpected frames by kind and the last
        few of them, and the source addresses seen."""
        return {**self.counts, "unexpected": dict(self.unexpected), "unexpected_total": sum(
            self.unexpected.values()), "recent_unexpected": list(self.recent),
            "sources_seen": sorted(self.sources_seen)}


def request_note(pgn: int, requester: int, destination: int) -> dict:
    """What the unexpected-frame list shows of a request for an unsupported PGN."""
    return {"pgn": pgn, "requester": requester, "destination": destination}
