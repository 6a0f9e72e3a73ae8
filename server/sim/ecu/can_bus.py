"""The FMR <-> PLD engine CAN: frames from truck.dbc, their periods and latencies, and two buses.

Time is the bench's integer base step. A message's period (DBC `GenMsgCycleTime`, ms) must be a whole
number of base steps; its transport latency (`HilTransportLatencyUs`) is rounded up to whole steps, at
least one, so a frame sent in step n is never seen in step n and the order in which the two units run
inside a step does not matter. The in-process bus is the default; `PythonCanBus` carries the same frames
over python-can (its `virtual` interface in-process, or SocketCAN) so either unit can run elsewhere.

The in-process path imports neither cantools nor python-can: cantools pulls in python-can (through
cantools.tester) and python-can pulls in asammdf and pandas, about 90 MB of memory the default bus never
uses. Its message layouts are parsed by cantools once per DBC content and kept in a small JSON file keyed
on the DBC's sha256 beside the numba cache; python-can is imported only where a python-can bus opens.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numba
import numpy as np
from numba import njit

from server.errors import UserInputError

DBC_PATH = Path(__file__).with_name("truck.dbc")
CYCLE_TIME_ATTRIBUTE = "GenMsgCycleTime"
LATENCY_ATTRIBUTE = "HilTransportLatencyUs"
TIMEOUT_ATTRIBUTE = "HilTimeoutMs"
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


@dataclass(frozen=True)
class MessageLayout:
    """One DBC message as the compiled path needs it: id, length, sender, period (ms), transport latency
    (us), its signals in DBC order and the receiver's timeout (ms; 0 where the DBC sets none)."""

    name: str
    frame_id: int
    length: int
    sender: str
    cycle_time_ms: int
    latency_us: int
    signals: tuple[SignalLayout, ...]
    timeout_ms: int = 0

    @classmethod
    def from_record(cls, record: Mapping) -> MessageLayout:
        """The layout from its JSON record (`dataclasses.asdict` of one); TypeError or KeyError if not one."""
        signals = tuple(SignalLayout(**signal) for signal in record["signals"])
        return cls(**{**record, "signals": signals})


def signal_layouts(message) -> tuple[SignalLayout, ...]:
    """A cantools message's signals as layouts; only little-endian unsigned integer signals with a range
    are compiled (what truck.dbc uses), so a DBC with others is refused rather than packed wrongly."""
    layouts = []
    for sig in message.signals:
        if sig.byte_order != "little_endian" or sig.is_signed or sig.is_float:
            raise UserInputError(
                f"CAN signal {message.name}.{sig.name}: only little-endian unsigned integer signals are "
                f"compiled (got {sig.byte_order}, signed={sig.is_signed}, float={sig.is_float})"
            )
        if sig.minimum is None or sig.maximum is None:
            raise UserInputError(f"CAN signal {message.name}.{sig.name}: needs a [minimum|maximum] range")
        layouts.append(SignalLayout(sig.name, sig.start, sig.length, float(sig.scale), float(sig.offset),
                                    float(sig.minimum), float(sig.maximum)))
    return tuple(layouts)


def message_layout(message) -> MessageLayout:
    """A cantools message as a layout; refuses a message without sender, cycle time or latency attribute."""
    attributes = message.dbc.attributes if message.dbc is not None else {}
    if not message.senders:
        raise UserInputError(f"CAN message {message.name}: needs a sending node")
    if message.cycle_time is None:
        raise UserInputError(f"CAN message {message.name}: needs a {CYCLE_TIME_ATTRIBUTE} attribute (ms)")
    if LATENCY_ATTRIBUTE not in attributes:
        raise UserInputError(f"CAN message {message.name}: needs a {LATENCY_ATTRIBUTE} attribute (us)")
    timeout = attributes.get(TIMEOUT_ATTRIBUTE)
    return MessageLayout(message.name, message.frame_id, message.length, message.senders[0],
                         message.cycle_time, attributes[LATENCY_ATTRIBUTE].value, signal_layouts(message),
                         int(timeout.value) if timeout is not None else 0)


def load_cantools_database(dbc_path: Path):
    """The DBC parsed by cantools (imports cantools, and with it python-can)."""
    import cantools

    return cantools.database.load_file(str(dbc_path))


def layout_cache_dir() -> Path:
    """Where compiled DBC layouts are kept: the numba cache directory (see server/sim/__init__.py)."""
    return Path(numba.config.CACHE_DIR)


def message_layouts(dbc_path: Path = DBC_PATH, cache_dir: Path | None = None) -> tuple[MessageLayout, ...]:
    """The DBC's message layouts in DBC order: from `<cache_dir>/<stem>-<sha256>.layout.json` when it holds
    this DBC content, else parsed by cantools and written there (a cache that cannot be written is skipped:
    the layouts are the same either way)."""
    try:
        dbc_bytes = Path(dbc_path).read_bytes()
    except OSError as exc:
        raise UserInputError(f"CAN database {dbc_path}: cannot read it ({exc.strerror})") from None
    digest = hashlib.sha256(dbc_bytes).hexdigest()
    directory = layout_cache_dir() if cache_dir is None else Path(cache_dir)
    cache_path = directory / f"{Path(dbc_path).stem}-{digest[:16]}.layout.json"
    try:
        cached = json.loads(cache_path.read_text())
        if cached["dbc_sha256"] == digest:
            return tuple(MessageLayout.from_record(record) for record in cached["messages"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    layouts = tuple(message_layout(message) for message in load_cantools_database(dbc_path).messages)
    record = {"dbc_sha256": digest, "messages": [dataclasses.asdict(layout) for layout in layouts]}
    _write_atomically(cache_path, json.dumps(record))
    return layouts


def _write_atomically(path: Path, text: str) -> None:
    """Write `text` to `path` through a temporary file beside it, so a reader in another process sees the
    old file or the whole new one; if the folder cannot be written, nothing is written."""
    temporary = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile("w", dir=path.parent, suffix=".tmp", delete=False) as handle:
            temporary = Path(handle.name)
            handle.write(text)
        os.replace(temporary, path)
    except OSError:
        if temporary is not None:
            temporary.unlink(missing_ok=True)


# the compiled layout: per message m and signal k, SIG_START/SIG_LENGTH in layout_i[m, k] and
# SIG_SCALE/SIG_OFFSET/SIG_MINIMUM/SIG_MAXIMUM in layout_f[m, k]; signal_count[m] signals are used
SIG_START, SIG_LENGTH = 0, 1
SIG_SCALE, SIG_OFFSET, SIG_MINIMUM, SIG_MAXIMUM = 0, 1, 2, 3


@njit(cache=True, nogil=True)
def round_half_even(x: float) -> float:
    """Python's round() of a float (ties to even), exact for any finite x."""
    low = math.floor(x)
    rest = x - low
    if rest > 0.5 or (rest == 0.5 and low % 2.0 != 0.0):
        return low + 1.0
    return low


@njit(cache=True, nogil=True)
def pack_signals(
    values: np.ndarray, message: int, layout_i: np.ndarray, layout_f: np.ndarray, signal_count: np.ndarray
) -> tuple[np.uint64, int]:
    """The frame word (little-endian, bit 0 of byte 0 first) of `message` with physical `values` in DBC
    signal order; returns (word, -1), or (0, k) for the first signal k outside its DBC range."""
    word = np.uint64(0)
    for k in range(signal_count[message]):
        value = values[k]
        if not layout_f[message, k, SIG_MINIMUM] <= value <= layout_f[message, k, SIG_MAXIMUM]:
            return np.uint64(0), k
        raw = round_half_even((value - layout_f[message, k, SIG_OFFSET]) / layout_f[message, k, SIG_SCALE])
        mask = (np.uint64(1) << np.uint64(layout_i[message, k, SIG_LENGTH])) - np.uint64(1)
        word |= (np.uint64(raw) & mask) << np.uint64(layout_i[message, k, SIG_START])
    return word, -1


@njit(cache=True, nogil=True)
def unpack_signals(
    word: np.uint64, message: int, layout_i: np.ndarray, layout_f: np.ndarray, signal_count: np.ndarray,
    out: np.ndarray,
) -> None:
    """Physical values of `message`'s signals from its frame word into out[:signal_count[message]]."""
    for k in range(signal_count[message]):
        mask = (np.uint64(1) << np.uint64(layout_i[message, k, SIG_LENGTH])) - np.uint64(1)
        raw = (word >> np.uint64(layout_i[message, k, SIG_START])) & mask
        out[k] = float(raw) * layout_f[message, k, SIG_SCALE] + layout_f[message, k, SIG_OFFSET]


class TruckCan:
    """Codec for the truck's engine CAN: encode and decode by message name, and the message timing.

    With `compiled=True` (the default) frames are packed and unpacked from the DBC's message layouts
    (`message_layouts`, cached per DBC content, so cantools is not imported) compiled into `layout_i`,
    `layout_f`, `signal_count` by layout row = message index in the DBC, by the compiled `pack_signals` /
    `unpack_signals`, which the compiled ECU task calls too; `compiled=False` parses the DBC with cantools
    and uses it for every frame. Both give the same bytes (tested).
    """

    def __init__(self, dbc_path: Path = DBC_PATH, compiled: bool = True) -> None:
        self.dbc_path = Path(dbc_path)
        self.compiled = compiled
        if compiled:
            self.messages = message_layouts(self.dbc_path)
        else:
            self.messages = tuple(message_layout(message) for message in self.database.messages)
        messages = self.messages
        if not messages:
            raise UserInputError(f"CAN database {self.dbc_path}: holds no messages")
        self._by_name = {message.name: message for message in messages}
        self._signals = {m.name: tuple(signal.name for signal in m.signals) for m in messages}
        self.index = {m.name: k for k, m in enumerate(messages)}  # message name -> layout row
        self.index_by_id = {m.frame_id: k for k, m in enumerate(messages)}
        self.frame_ids = np.array([m.frame_id for m in messages], dtype=np.int64)
        self.lengths = np.array([m.length for m in messages], dtype=np.int64)
        self.signal_count = np.array([len(m.signals) for m in messages], dtype=np.int64)
        width = int(self.signal_count.max())
        self.layout_i = np.zeros((len(messages), width, 2), dtype=np.int64)
        self.layout_f = np.zeros((len(messages), width, 4))
        for m, message in enumerate(messages):
            for k, sig in enumerate(message.signals):
                self.layout_i[m, k] = (sig.start_bit, sig.length)
                self.layout_f[m, k] = (sig.scale, sig.offset, sig.minimum, sig.maximum)
        self._scratch = np.zeros(width)

    @functools.cached_property
    def database(self):
        """The cantools database of the DBC, parsed on first use (the compiled path never needs it)."""
        return load_cantools_database(self.dbc_path)

    @property
    def message_names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    def signal_names(self, message_name: str) -> tuple[str, ...]:
        self._message(message_name)
        return self._signals[message_name]

    def frame_id(self, message_name: str) -> int:
        return self._message(message_name).frame_id

    def timeout_s(self, message_name: str) -> float:
        """The receiver's timeout of a message (the DBC's HilTimeoutMs), s; 0 where the DBC sets none."""
        return self._message(message_name).timeout_ms / 1000.0

    def encode(self, message_name: str, values: Mapping[str, float]) -> bytes:
        """Pack physical values (every signal of the message, within its DBC range) into the frame's bytes."""
        self._message(message_name)
        expected = self._signals[message_name]
        if len(values) != len(expected) or not all(name in values for name in expected):
            missing = [name for name in expected if name not in values]
            unknown = [name for name in values if name not in expected]
            raise UserInputError(
                f"CAN message {message_name}: missing signals {missing}, unknown signals {unknown}; "
                f"expected exactly {list(expected)}"
            )
        if self.compiled:
            m = self.index[message_name]
            scratch = self._scratch
            for k, name in enumerate(expected):
                scratch[k] = float(values[name])
            return self.pack(m, scratch)
        from cantools.database.errors import EncodeError

        try:
            physical = {name: float(value) for name, value in values.items()}
            return bytes(self.database.get_message_by_name(message_name).encode(physical, scaling=True,
                                                                                 strict=True))
        except EncodeError as exc:
            raise UserInputError(f"CAN message {message_name}: {exc}") from None

    def pack(self, message: int, values: np.ndarray) -> bytes:
        """The bytes of layout row `message` from its values in DBC signal order (the compiled packer)."""
        word, bad = pack_signals(values, message, self.layout_i, self.layout_f, self.signal_count)
        if bad >= 0:
            self.raise_out_of_range(message, bad, float(values[bad]))
        return int(word).to_bytes(int(self.lengths[message]), "little")

    def raise_out_of_range(self, message: int, signal: int, value: float) -> None:
        """The error for a signal value outside its DBC range (what the compiled packer reports)."""
        name = self.messages[message].name
        low, high = self.layout_f[message, signal, SIG_MINIMUM], self.layout_f[message, signal, SIG_MAXIMUM]
        raise UserInputError(
            f"CAN message {name}: signal {self._signals[name][signal]} must be within "
            f"[{low:g}, {high:g}], got {value!r}"
        )

    def decode(self, frame_id: int, data: bytes) -> tuple[str, dict[str, float]]:
        """Unpack a frame into (message name, physical values); enumerations come back as numbers."""
        m = self.index_by_id.get(frame_id)
        if m is None:
            raise UserInputError(f"CAN frame id {frame_id:#x} is not in {self.dbc_path.name}")
        name = self.messages[m].name
        if self.compiled:
            scratch = self._scratch
            unpack_signals(np.uint64(int.from_bytes(data, "little")), m, self.layout_i, self.layout_f,
                           self.signal_count, scratch)
            return name, {signal: float(scratch[k]) for k, signal in enumerate(self._signals[name])}
        message = self.database.get_message_by_frame_id(frame_id)
        decoded = message.decode(bytes(data), decode_choices=False, scaling=True)
        return message.name, {name: float(value) for name, value in decoded.items()}

    def timing(self, step_s: float) -> dict[str, MessageTiming]:
        """Each message's period and latency in base steps of `step_s` seconds."""
        if not (math.isfinite(step_s) and step_s > 0.0):
            raise UserInputError(f"step_s must be a finite number > 0, got {step_s}")
        result = {}
        for message in self.messages:
            period_s = message.cycle_time_ms * 1e-3
            period_steps = round(period_s / step_s)
            if period_steps < 1 or abs(period_steps * step_s - period_s) > 1e-9 * period_s:
                raise UserInputError(
                    f"step_s={step_s:g} must divide the period of CAN message {message.name} "
                    f"({message.cycle_time_ms} ms) into whole steps"
                )
            latency_s = message.latency_us * 1e-6
            latency_steps = max(1, math.ceil(latency_s / step_s - 1e-9))
            result[message.name] = MessageTiming(
                message.name, message.frame_id, message.sender, period_steps, latency_steps
            )
        return result

    def latency_steps_by_id(self, step_s: float) -> dict[int, int]:
        """Latency in base steps keyed by frame id, as the buses take it."""
        return {timing.frame_id: timing.latency_steps for timing in self.timing(step_s).values()}

    def _message(self, message_name: str) -> MessageLayout:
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


# frames in flight as arrays: one row of queue_i (Q_* columns) and one word of queue_w per frame, in send
# order; queue_n = (frames held, next sequence number)
Q_DELIVER, Q_SEQUENCE, Q_FRAME_ID, Q_SENT, Q_LENGTH = range(5)
QUEUE_COLUMNS = 5


@njit(cache=True, nogil=True)
def queue_push(queue_i: np.ndarray, queue_w: np.ndarray, queue_n: np.ndarray, sent_step: int,
               deliver_step: int, frame_id: int, length: int, word: np.uint64) -> bool:
    """Append a frame; False (nothing changed) when the arrays are full."""
    n = queue_n[0]
    if n >= queue_i.shape[0]:
        return False
    queue_i[n, Q_DELIVER] = deliver_step
    queue_i[n, Q_SEQUENCE] = queue_n[1]
    queue_i[n, Q_FRAME_ID] = frame_id
    queue_i[n, Q_SENT] = sent_step
    queue_i[n, Q_LENGTH] = length
    queue_w[n] = word
    queue_n[0] = n + 1
    queue_n[1] += 1
    return True


@njit(cache=True, nogil=True)
def _later(a: np.ndarray, b: np.ndarray) -> bool:
    """Frame row a is delivered after frame row b (by delivery step, then send order)."""
    return a[Q_DELIVER] > b[Q_DELIVER] or (a[Q_DELIVER] == b[Q_DELIVER] and a[Q_SEQUENCE] > b[Q_SEQUENCE])


@njit(cache=True, nogil=True)
def queue_pop_due(queue_i: np.ndarray, queue_w: np.ndarray, queue_n: np.ndarray, step: int,
                  out_i: np.ndarray, out_w: np.ndarray) -> int:
    """Move the frames delivered by `step` into out_i/out_w in (deliver step, send order); returns how many.
    The frames still in flight keep their order."""
    n = queue_n[0]
    count = 0
    kept = 0
    for k in range(n):
        if queue_i[k, Q_DELIVER] <= step and count < out_i.shape[0]:
            position = count
            while position > 0 and _later(out_i[position - 1], queue_i[k]):
                for column in range(QUEUE_COLUMNS):
                    out_i[position, column] = out_i[position - 1, column]
                out_w[position] = out_w[position - 1]
                position -= 1
            for column in range(QUEUE_COLUMNS):
                out_i[position, column] = queue_i[k, column]
            out_w[position] = queue_w[k]
            count += 1
        else:
            for column in range(QUEUE_COLUMNS):
                queue_i[kept, column] = queue_i[k, column]
            queue_w[kept] = queue_w[k]
            kept += 1
    queue_n[0] = kept
    return count


class _DeliveryQueue:
    """Frames waiting for their delivery step, released in (deliver_step, send order), held in arrays
    that the compiled ECU task reads and writes directly."""

    def __init__(self, latency_steps_by_id: Mapping[int, int], capacity: int = 64) -> None:
        for frame_id, latency in latency_steps_by_id.items():
            if latency < 1:
                raise UserInputError(f"latency of CAN frame {frame_id:#x} must be >= 1 step, got {latency}")
        self.latency_steps_by_id = dict(latency_steps_by_id)
        self.queue_i = np.zeros((capacity, QUEUE_COLUMNS), dtype=np.int64)
        self.queue_w = np.zeros(capacity, dtype=np.uint64)
        self.queue_n = np.zeros(2, dtype=np.int64)
        self._out_i = np.zeros_like(self.queue_i)
        self._out_w = np.zeros_like(self.queue_w)

    def latency(self, frame_id: int) -> int:
        try:
            return self.latency_steps_by_id[frame_id]
        except KeyError:
            raise UserInputError(f"CAN frame id {frame_id:#x} has no latency on this bus") from None

    def push(self, sent_step: int, deliver_step: int, frame_id: int, data: bytes) -> None:
        if len(data) > 8:
            raise UserInputError(f"CAN frame {frame_id:#x} carries at most 8 bytes, got {len(data)}")
        word = np.uint64(int.from_bytes(data, "little"))
        if not queue_push(self.queue_i, self.queue_w, self.queue_n, sent_step, deliver_step, frame_id,
                          len(data), word):
            self._grow()
            queue_push(self.queue_i, self.queue_w, self.queue_n, sent_step, deliver_step, frame_id,
                       len(data), word)

    def _grow(self) -> None:
        """Twice the room (frames sent from Python faster than they are received)."""
        self.queue_i = np.concatenate([self.queue_i, np.zeros_like(self.queue_i)])
        self.queue_w = np.concatenate([self.queue_w, np.zeros_like(self.queue_w)])
        self._out_i = np.zeros_like(self.queue_i)
        self._out_w = np.zeros_like(self.queue_w)

    def pop_until(self, step: int) -> list[CanFrame]:
        count = queue_pop_due(self.queue_i, self.queue_w, self.queue_n, step, self._out_i, self._out_w)
        return [
            CanFrame(int(row[Q_DELIVER]), int(row[Q_SEQUENCE]), int(row[Q_FRAME_ID]),
                     int(word).to_bytes(int(row[Q_LENGTH]), "little"), int(row[Q_SENT]))
            for row, word in zip(self._out_i[:count].tolist(), self._out_w[:count].tolist(), strict=True)
        ]

    def snapshot(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = int(self.queue_n[0])
        return self.queue_i[:n].copy(), self.queue_w[:n].copy(), self.queue_n.copy()

    def restore(self, snapshot: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        rows, words, counts = snapshot
        while self.queue_i.shape[0] < rows.shape[0]:
            self._grow()
        self.queue_i[: rows.shape[0]] = rows
        self.queue_w[: rows.shape[0]] = words
        self.queue_n[:] = counts

    def clear(self) -> None:
        self.queue_n[:] = 0


class InProcessBus:
    """Deterministic bus inside the bench: a frame sent in step n arrives in step n + latency."""

    def __init__(self, latency_steps_by_id: Mapping[int, int]) -> None:
        self._queue = _DeliveryQueue(latency_steps_by_id)

    @property
    def queue(self) -> _DeliveryQueue:
        """The frames in flight as arrays (for the compiled ECU task)."""
        return self._queue

    def send(self, step: int, frame_id: int, data: bytes) -> None:
        self._queue.push(step, step + self._queue.latency(frame_id), frame_id, data)

    def receive(self, step: int) -> list[CanFrame]:
        return self._queue.pop_until(step)

    def snapshot(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Frames in flight; `restore` puts them back (part of the bench snapshot)."""
        return self._queue.snapshot()

    def restore(self, snapshot: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        self._queue.restore(snapshot)

    def close(self) -> None:
        self._queue.clear()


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
        import can  # only here: python-can imports asammdf and pandas, which the in-process bus never needs

        self._message_type = can.Message
        try:
            self._bus = can.Bus(interface=interface, channel=channel, receive_own_messages=True, **options)
        except (OSError, can.CanError) as exc:
            raise UserInputError(f"cannot open CAN {interface} channel {channel!r}: {exc}") from None

    def send(self, step: int, frame_id: int, data: bytes) -> None:
        self._queue.latency(frame_id)
        message = self._message_type(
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


@njit(cache=True, nogil=True)
def mailbox_take(frames_i: np.ndarray, frames_w: np.ndarray, count: int, frame_ids: np.ndarray,
                 layout_i: np.ndarray, layout_f: np.ndarray, signal_count: np.ndarray, accepted: np.ndarray,
                 values: np.ndarray, arrived_step: np.ndarray) -> None:
    """Decode the first `count` frames (in delivery order) into a mailbox: the values of each accepted
    message (values[m]) and the step it arrived; frames of other messages are ignored."""
    for f in range(count):
        frame_id = frames_i[f, Q_FRAME_ID]
        for m in range(frame_ids.shape[0]):
            if frame_ids[m] == frame_id and accepted[m] != 0:
                unpack_signals(frames_w[f], m, layout_i, layout_f, signal_count, values[m])
                arrived_step[m] = frames_i[f, Q_DELIVER]


class CanMailbox:
    """A receiver's latest decoded value of each message and the step it arrived (for timeout checks).

    `listen_to` names the sending nodes whose frames it takes (an acceptance filter, as a CAN controller
    has); None takes every frame in the DBC. The values live in arrays (values[m, k] of layout row m,
    arrived_step[m] = -1 until it first arrives) that the compiled ECU task fills directly.
    """

    def __init__(self, codec: TruckCan, listen_to: tuple[str, ...] | None = None) -> None:
        self.codec = codec
        messages = codec.messages
        self.accepted = np.array(
            [1 if listen_to is None or m.sender in listen_to else 0 for m in messages], dtype=np.int64
        )
        self.accepted_ids = frozenset(m.frame_id for m, ok in zip(messages, self.accepted, strict=True) if ok)
        self.value_array = np.zeros((len(messages), codec.layout_i.shape[1]))
        self.arrived = np.full(len(messages), -1, dtype=np.int64)

    def take(self, frames: list[CanFrame]) -> None:
        for frame in frames:
            if frame.frame_id not in self.accepted_ids:
                continue
            name, values = self.codec.decode(frame.frame_id, frame.data)
            m = self.codec.index[name]
            for k, signal in enumerate(self.codec.signal_names(name)):
                self.value_array[m, k] = values[signal]
            self.arrived[m] = frame.deliver_step

    @property
    def values(self) -> dict[str, dict[str, float]]:
        """The latest values of each message that has arrived, by message and signal name."""
        codec = self.codec
        return {
            name: {signal: float(self.value_array[m, k]) for k, signal in enumerate(codec.signal_names(name))}
            for name, m in codec.index.items()
            if self.arrived[m] >= 0
        }

    @property
    def arrived_step(self) -> dict[str, int]:
        return {name: int(self.arrived[m]) for name, m in self.codec.index.items() if self.arrived[m] >= 0}

    def snapshot(self) -> tuple[np.ndarray, np.ndarray]:
        return self.value_array.copy(), self.arrived.copy()

    def restore(self, snapshot: tuple[np.ndarray, np.ndarray]) -> None:
        self.value_array[...], self.arrived[...] = snapshot

    def age_steps(self, message_name: str, step: int) -> int | None:
        """Steps since the message last arrived, None if it never did."""
        m = self.codec.index.get(message_name)
        arrived = -1 if m is None else int(self.arrived[m])
        return None if arrived < 0 else step - arrived
