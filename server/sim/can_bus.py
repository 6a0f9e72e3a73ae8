"""The FMR <-> PLD engine CAN: frames from truck.dbc (cantools), their periods and latencies, and two buses.

Time is the bench's integer base step. A message's period (DBC `GenMsgCycleTime`, ms) must be a whole
number of base steps; its transport latency (`HilTransportLatencyUs`) is rounded up to whole steps, at
least one, so a frame sent in step n is never seen in step n and the order in which the two units run
inside a step does not matter. The in-process bus is the default; `PythonCanBus` carries the same frames
over python-can (its `virtual` interface in-process, or SocketCAN) so either unit can run elsewhere.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import can
import cantools
from cantools.database.errors import EncodeError

from server.errors import UserInputError

DBC_PATH = Path(__file__).with_name("truck.dbc")
LATENCY_ATTRIBUTE = "HilTransportLatencyUs"
PYTHON_CAN_INTERFACES = ("virtual", "socketcan")


@dataclass(frozen=True)
class MessageTiming:
    """When a message is sent and how long it travels, in base steps."""

    name: str
    frame_id: int
    sender: str
    period_steps: int
    latency_steps: int

    def due(self, step: int) -> bool:
        """True in the steps where the sender transmits this message (every `period_steps`, from 0)."""
        return step % self.period_steps == 0


@dataclass(frozen=True, order=True)
class CanFrame:
    """One frame on the bus: sent in `sent_step`, visible to receivers from `deliver_step` on."""

    deliver_step: int
    sequence: int
    frame_id: int
    data: bytes
    sent_step: int


@dataclass(frozen=True)
class SignalLayout:
    """Where one signal sits in its frame (from the DBC, as cantools parsed it)."""

    name: str
    start_bit: int
    length: int
    scale: float
    offset: float
    minimum: float
    maximum: float


def signal_layouts(message) -> tuple[SignalLayout, ...]:
    """A cantools message's signals as layouts; only little-endian unsigned integer signals are
    compiled (what truck.dbc uses), so a DBC with others is refused rather than packed wrongly."""
    layouts = []
    for sig in message.signals:
        if sig.byte_order != "little_endian" or sig.is_signed or sig.is_float:
            raise UserInputError(
                f"CAN signal {message.name}.{sig.name}: only little-endian unsigned integer signals are "
                f"compiled (got {sig.byte_order}, signed={sig.is_signed}, float={sig.is_float})"
            )
        layouts.append(SignalLayout(sig.name, sig.start, sig.length, float(sig.scale), float(sig.offset),
                                    float(sig.minimum), float(sig.maximum)))
    return tuple(layouts)


class TruckCan:
    """Codec for the truck's engine CAN: encode and decode by message name, and the message timing.

    With `compiled=True` (the default) frames are packed and unpacked from the signal layout that
    cantools parsed from truck.dbc, with integer shifts (about ten times faster than cantools' own
    encode, which checks and converts through several layers per call); `compiled=False` uses cantools
    for every frame. Both give the same bytes (tested).
    """

    def __init__(self, dbc_path: Path = DBC_PATH, compiled: bool = True) -> None:
        self.database = cantools.database.load_file(str(dbc_path))
        self.compiled = compiled
        self._by_name = {message.name: message for message in self.database.messages}
        self._signals = {m.name: tuple(signal.name for signal in m.signals) for m in self.database.messages}
        self._layouts = {m.name: signal_layouts(m) for m in self.database.messages}
        # the layouts as plain tuples (name, start bit, mask, scale, offset, min, max), read per frame
        self._packers = {
            name: tuple((sig.name, sig.start_bit, (1 << sig.length) - 1, sig.scale, sig.offset, sig.minimum,
                         sig.maximum) for sig in layouts)
            for name, layouts in self._layouts.items()
        }
        self._unpackers = {
            m.frame_id: (m.name, tuple(entry[:5] for entry in self._packers[m.name]))
            for m in self.database.messages
        }

    @property
    def message_names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    def signal_names(self, message_name: str) -> tuple[str, ...]:
        self._message(message_name)
        return self._signals[message_name]

    def frame_id(self, message_name: str) -> int:
        return self._message(message_name).frame_id

    def encode(self, message_name: str, values: Mapping[str, float]) -> bytes:
        """Pack physical values (every signal of the message, within its DBC range) into the frame's bytes."""
        if self.compiled:
            packer = self._packers.get(message_name)
            if packer is not None and len(values) == len(packer):
                try:
                    return self._pack(message_name, self._by_name[message_name].length, packer, values)
                except KeyError:
                    pass  # a signal is missing: reported below
        message = self._message(message_name)
        expected = self._signals[message_name]
        if len(values) != len(expected) or not all(name in values for name in expected):
            missing = [name for name in expected if name not in values]
            unknown = [name for name in values if name not in expected]
            raise UserInputError(
                f"CAN message {message_name}: missing signals {missing}, unknown signals {unknown}; "
                f"expected exactly {list(expected)}"
            )
        try:
            physical = {name: float(value) for name, value in values.items()}
            return bytes(message.encode(physical, scaling=True, strict=True))
        except EncodeError as exc:
            raise UserInputError(f"CAN message {message_name}: {exc}") from None

    @staticmethod
    def _pack(message_name: str, length: int, packer: tuple, values: Mapping[str, float]) -> bytes:
        word = 0
        for name, start_bit, mask, scale, offset, minimum, maximum in packer:
            value = float(values[name])
            if not minimum <= value <= maximum:
                raise UserInputError(
                    f"CAN message {message_name}: signal {name} must be within "
                    f"[{minimum:g}, {maximum:g}], got {value!r}"
                )
            word |= (round((value - offset) / scale) & mask) << start_bit
        return word.to_bytes(length, "little")

    def decode(self, frame_id: int, data: bytes) -> tuple[str, dict[str, float]]:
        """Unpack a frame into (message name, physical values); enumerations come back as numbers."""
        if self.compiled:
            entry = self._unpackers.get(frame_id)
            if entry is None:
                raise UserInputError(f"CAN frame id {frame_id:#x} is not in {DBC_PATH.name}")
            name, unpacker = entry
            word = int.from_bytes(data, "little")
            return name, {
                signal: ((word >> start_bit) & mask) * scale + offset
                for signal, start_bit, mask, scale, offset in unpacker
            }
        try:
            message = self.database.get_message_by_frame_id(frame_id)
        except KeyError:
            raise UserInputError(f"CAN frame id {frame_id:#x} is not in {DBC_PATH.name}") from None
        decoded = message.decode(bytes(data), decode_choices=False, scaling=True)
        return message.name, {name: float(value) for name, value in decoded.items()}

    def timing(self, step_s: float) -> dict[str, MessageTiming]:
        """Each message's period and latency in base steps of `step_s` seconds."""
        if not (math.isfinite(step_s) and step_s > 0.0):
            raise UserInputError(f"step_s must be a finite number > 0, got {step_s}")
        result = {}
        for message in self.database.messages:
            period_s = message.cycle_time * 1e-3
            period_steps = round(period_s / step_s)
            if period_steps < 1 or abs(period_steps * step_s - period_s) > 1e-9 * period_s:
                raise UserInputError(
                    f"step_s={step_s:g} must divide the period of CAN message {message.name} "
                    f"({message.cycle_time} ms) into whole steps"
                )
            latency_s = message.dbc.attributes[LATENCY_ATTRIBUTE].value * 1e-6
            latency_steps = max(1, math.ceil(latency_s / step_s - 1e-9))
            result[message.name] = MessageTiming(
                message.name, message.frame_id, message.senders[0], period_steps, latency_steps
            )
        return result

    def latency_steps_by_id(self, step_s: float) -> dict[int, int]:
        """Latency in base steps keyed by frame id, as the buses take it."""
        return {timing.frame_id: timing.latency_steps for timing in self.timing(step_s).values()}

    def _message(self, message_name: str):
        try:
            return self._by_name[message_name]
        except KeyError:
            raise UserInputError(
                f"unknown CAN message {message_name!r}; known: {sorted(self._by_name)}"
            ) from None


class CanBus(Protocol):
    """What both units need from a bus: send a frame in a step, receive what has arrived by a step."""

    def send(self, step: int, frame_id: int, data: bytes) -> None: ...

    def receive(self, step: int) -> list[CanFrame]: ...

    def close(self) -> None: ...


class _DeliveryQueue:
    """Frames waiting for their delivery step, released in (deliver_step, send order)."""

    def __init__(self, latency_steps_by_id: Mapping[int, int]) -> None:
        for frame_id, latency in latency_steps_by_id.items():
            if latency < 1:
                raise UserInputError(f"latency of CAN frame {frame_id:#x} must be >= 1 step, got {latency}")
        self.latency_steps_by_id = dict(latency_steps_by_id)
        self._pending: list[CanFrame] = []
        self._sequence = 0

    def latency(self, frame_id: int) -> int:
        try:
            return self.latency_steps_by_id[frame_id]
        except KeyError:
            raise UserInputError(f"CAN frame id {frame_id:#x} has no latency on this bus") from None

    def push(self, sent_step: int, deliver_step: int, frame_id: int, data: bytes) -> None:
        frame = CanFrame(deliver_step, self._sequence, frame_id, bytes(data), sent_step)
        heapq.heappush(self._pending, frame)
        self._sequence += 1

    def pop_until(self, step: int) -> list[CanFrame]:
        arrived = []
        while self._pending and self._pending[0].deliver_step <= step:
            arrived.append(heapq.heappop(self._pending))
        return arrived

    def snapshot(self) -> tuple[tuple[CanFrame, ...], int]:
        return tuple(sorted(self._pending)), self._sequence

    def restore(self, snapshot: tuple[tuple[CanFrame, ...], int]) -> None:
        frames, self._sequence = snapshot
        self._pending = list(frames)
        heapq.heapify(self._pending)


class InProcessBus:
    """Deterministic bus inside the bench: a frame sent in step n arrives in step n + latency."""

    def __init__(self, latency_steps_by_id: Mapping[int, int]) -> None:
        self._queue = _DeliveryQueue(latency_steps_by_id)

    def send(self, step: int, frame_id: int, data: bytes) -> None:
        self._queue.push(step, step + self._queue.latency(frame_id), frame_id, data)

    def receive(self, step: int) -> list[CanFrame]:
        return self._queue.pop_until(step)

    def snapshot(self) -> tuple[tuple[CanFrame, ...], int]:
        """Frames in flight; `restore` puts them back (part of the bench snapshot)."""
        return self._queue.snapshot()

    def restore(self, snapshot: tuple[tuple[CanFrame, ...], int]) -> None:
        self._queue.restore(snapshot)

    def close(self) -> None:
        self._queue.restore(((), 0))


class PythonCanBus:
    """The same frames over python-can: `virtual` (in-process, latency as the DBC says) or SocketCAN.

    On the virtual interface the bench time of sending rides in the frame timestamp, so delivery is
    deterministic and equal to `InProcessBus`. On SocketCAN the wire sets the latency: a frame is
    delivered in the step in which it is read.
    """

    def __init__(
        self, interface: str, channel: str, step_s: float, latency_steps_by_id: Mapping[int, int]
    ) -> None:
        if interface not in PYTHON_CAN_INTERFACES:
            allowed = list(PYTHON_CAN_INTERFACES)
            raise UserInputError(f"CAN interface must be one of {allowed}, got {interface!r}")
        if not channel:
            raise UserInputError("CAN channel must be a non-empty name, e.g. 'vcan0'")
        self.interface = interface
        self.step_s = step_s
        self._queue = _DeliveryQueue(latency_steps_by_id)
        options = {"preserve_timestamps": True} if interface == "virtual" else {}
        try:
            self._bus = can.Bus(interface=interface, channel=channel, receive_own_messages=True, **options)
        except (OSError, can.CanError) as exc:
            raise UserInputError(f"cannot open CAN {interface} channel {channel!r}: {exc}") from None

    def send(self, step: int, frame_id: int, data: bytes) -> None:
        self._queue.latency(frame_id)
        message = can.Message(
            arbitration_id=frame_id, data=data, is_extended_id=False, timestamp=step * self.step_s
        )
        self._bus.send(message)

    def receive(self, step: int) -> list[CanFrame]:
        while (message := self._bus.recv(timeout=0.0)) is not None:
            if message.arbitration_id not in self._queue.latency_steps_by_id:
                continue
            if self.interface == "virtual":
                sent_step = round(message.timestamp / self.step_s)
                deliver_step = sent_step + self._queue.latency(message.arbitration_id)
            else:
                sent_step = deliver_step = step
            self._queue.push(sent_step, deliver_step, message.arbitration_id, bytes(message.data))
        return self._queue.pop_until(step)

    def close(self) -> None:
        self._bus.shutdown()


def open_bus(name: str, step_s: float, codec: TruckCan) -> CanBus:
    """A bus by name: `inprocess` (default), `virtual:CHANNEL` or `socketcan:CHANNEL`."""
    latency = codec.latency_steps_by_id(step_s)
    if name == "inprocess":
        return InProcessBus(latency)
    interface, _, channel = name.partition(":")
    if interface in PYTHON_CAN_INTERFACES and channel:
        return PythonCanBus(interface, channel, step_s, latency)
    raise UserInputError(
        f"CAN bus must be 'inprocess', 'virtual:CHANNEL' or 'socketcan:CHANNEL', got {name!r}"
    )


class CanMailbox:
    """A receiver's latest decoded value of each message and the step it arrived (for timeout checks).

    `listen_to` names the sending nodes whose frames it takes (an acceptance filter, as a CAN controller
    has); None takes every frame in the DBC.
    """

    def __init__(self, codec: TruckCan, listen_to: tuple[str, ...] | None = None) -> None:
        self.codec = codec
        self.accepted_ids = frozenset(
            message.frame_id
            for message in codec.database.messages
            if listen_to is None or message.senders[0] in listen_to
        )
        self.values: dict[str, dict[str, float]] = {}
        self.arrived_step: dict[str, int] = {}

    def take(self, frames: list[CanFrame]) -> None:
        for frame in frames:
            if frame.frame_id not in self.accepted_ids:
                continue
            name, values = self.codec.decode(frame.frame_id, frame.data)
            self.values[name] = values
            self.arrived_step[name] = frame.deliver_step

    def snapshot(self) -> tuple[dict[str, dict[str, float]], dict[str, int]]:
        return {name: dict(values) for name, values in self.values.items()}, dict(self.arrived_step)

    def restore(self, snapshot: tuple[dict[str, dict[str, float]], dict[str, int]]) -> None:
        values, arrived = snapshot
        self.values = {name: dict(v) for name, v in values.items()}
        self.arrived_step = dict(arrived)

    def age_steps(self, message_name: str, step: int) -> int | None:
        """Steps since the message last arrived, None if it never did."""
        arrived = self.arrived_step.get(message_name)
        return None if arrived is None else step - arrived
