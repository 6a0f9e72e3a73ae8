"""A run's J1939 vehicle network on a live python-can bus, so other nodes (a diagnostic tester, a logger,
another J1939 stack) share it with the bench.

After each burst of ECU tasks the bench sends the burst's frames (the very frames its bus log gets, in
time order), reads what the other nodes sent meanwhile and answers it (`RequestResponder`), all stamped
with the simulated instant the burst ends; frames an answer schedules later (a BAM's packets 50 ms apart)
go out once the run reaches them. A DM11 calls `on_clear(requester)`, which the caller puts through the
same command path as the cockpit's Clear DTCs. While a run is paused nothing is sent or answered. Sending
is as fast as python-can takes it, in bursts: the frames keep their simulated order, not their spacing.
"""

from __future__ import annotations

from collections.abc import Callable

from server.errors import UserInputError
from server.sim.ecu.boundary import check_multicast_route, udp_group_port
from server.sim.ecu.dm_requests import Frame, RequestResponder
from server.sim.ecu.j1939 import parse_id
from server.sim.ecu.vehicle_network import BusFrames
from server.sim.scenarios.can_log import RunBusLog

MAX_RECEIVED_PER_BURST = 2000  # a node flooding the bus is read on later bursts, never in one go


def open_vehicle_bus(interface: str, channel: str):
    """A python-can bus for the vehicle network (udp_multicast: `GROUP[:PORT]`, its route checked), or a
    UserInputError naming `vehicle_bus` and the cause."""
    import can

    options: dict = {}
    try:
        if interface == "udp_multicast":
            channel, options["port"] = udp_group_port(channel)
            check_multicast_route(channel, options["port"])
        return can.Bus(interface=interface, channel=channel, **options)
    except (UserInputError, can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        reason = str(exc).replace("--can-channel", "vehicle_bus.channel")
        raise UserInputError(f"vehicle_bus: cannot open {interface} channel {channel!r}: {reason}") from None


class LiveVehicleBus:
    """See the module docstring: `exchange(frames, end_s)` after each burst, `figures()`, `close()`."""

    def __init__(self, bus, where: dict, bus_log: RunBusLog, red_stop: Callable[[], bool],
                 records: Callable, on_clear: Callable[[int], None]) -> None:
        import can

        self.bus = bus
        self.where = {"interface": where["interface"], "channel": where["channel"]}
        known = {parse_id(m.can_id).pgn for m in bus_log.network.dbc.layouts.values()}
        self.responder = RequestResponder(bus_log.supplied(), known, records, red_stop, bus_log.dm1)
        self.on_clear = on_clear
        self.pending: list[Frame] = []
        self.sent = 0
        self.send_errors = 0
        self.receive_errors = 0
        self._message, self._can_error = can.Message, can.CanError

    def exchange(self, frames: BusFrames, end_s: float) -> list[Frame]:
        """Send a burst's frames and the answers due by `end_s`; read and answer what came in. Returns
        what the other nodes sent (stamped `end_s`; the bench's own frames a bus gives back left out) and
        the answers sent, in time order."""
        self.responder.note_sent(frames.can_id, frames.data)
        due = [f for f in self.pending if f[0] <= end_s + 1e-9]
        self.pending = [f for f in self.pending if f[0] > end_s + 1e-9]
        out = sorted([*zip(frames.time_s.tolist(), frames.can_id.tolist(),
                           (d.tobytes() for d in frames.data), strict=True), *due], key=lambda f: f[0])
        self._send(out)
        received: list[Frame] = []
        answers: list[Frame] = []
        for _ in range(MAX_RECEIVED_PER_BURST):
            try:
                message = self.bus.recv(timeout=0.0)
            except (self._can_error, OSError):  # a bus fault: counted, the run goes on
                self.receive_errors += 1
                break
            if message is None:
                break
            data = bytes(message.data)
            answer = self.responder.receive(end_s, message.arbitration_id, data, message.is_extended_id,
                                            message.is_remote_frame or message.is_error_frame)
            if not answer.own:
                received.append((end_s, message.arbitration_id, data))
            answers += answer.frames
            if answer.clear_active:
                self.on_clear(answer.requester)
        now = [f for f in answers if f[0] <= end_s + 1e-9]
        self.pending = sorted([*self.pending, *(f for f in answers if f[0] > end_s + 1e-9)],
                              key=lambda f: f[0])
        self._send(now)
        return sorted([*due, *received, *now], key=lambda f: f[0])

    def _send(self, frames: list[Frame]) -> None:
        for _t, can_id, data in frames:
            try:
                self.bus.send(self._message(arbitration_id=can_id, is_extended_id=True, data=data))
                self.sent += 1
            except (self._can_error, OSError):  # a full queue or a bus fault: counted, the run goes on
                self.send_errors += 1

    def figures(self) -> dict:
        """The live bus: where it is, frames sent, send and receive failures, and the responder's account."""
        return {**self.where, "sent": self.sent, "send_errors": self.send_errors,
                "receive_errors": self.receive_errors, **self.responder.figures()}

    def close(self) -> None:
        self.bus.shutdown()

