"""The bench's side of the ECU boundary when the FMR is elsewhere (`process` or `external`).

At each 10 ms ECU task the bench sends the transmission's J1939 frames the FMR reads (`restbus`: ETC2 at its
100 ms, TSC1 every task while the gearbox shifts), its I/O frame (hil_io.dbc: the FMR's analog inputs as
ADC codes after the fault relays, the driver's switches and levers) and the time frame; the PLD's frames
go out as the PLD sends them. In lockstep it then waits for the FMR's frames of that task (its due engine CAN
frames, the measurements its status frame names, the status frame last) and puts the engine frames on the
bench's own bus as sent in that step, so the PLD receives them by the DBC latency exactly as from the
builtin FMR; a frame missing or late is an error naming it and the instant. Free-running it takes
whatever has arrived and counts what is missing. Either way the FMR's measured values become the bench's
image of the FMR (`Fmr.out`), which the plant, the driver and the recording read.

Timing is from the kernel's receive stamps where the interface has them: the frame latency of a task is
the time frame's send to its status frame's arrival less the FMR's hold (the status says how long after
the time frame's arrival it went), i.e. both directions on the bus; input to output adds the hold.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from server.errors import UserInputError
from server.sim.ecu import fmr as fm
from server.sim.ecu.boundary import EcuSpec, open_can_bus
from server.sim.ecu.can_bus import CanBus
from server.sim.ecu.fmr_node import MEASURED_SLOTS
from server.sim.ecu.hil_io import (
    INPUT_AGE_MAX,
    INPUT_AGE_SCALE_S,
    INPUTS,
    MEASUREMENTS,
    RETARDER_LEVER_SCALE,
    STATUS,
    TIME,
    HilIo,
    arrival_time_s,
)
from server.sim.ecu.restbus import TransmissionFrames

UNEXPECTED_IDS_KEPT = 16  # distinct unexpected ids counted one by one; the rest only in the total
LOCKSTEP_TIMEOUT_S = 2.0  # an FMR task's answer later than this (wall clock) is an error in lockstep
START_TIMEOUT_S = 10.0  # the first answer may take this long (an FMR that is still loading)


def percentiles_ms(seconds: list[float]) -> dict:
    """p50, p99 and max of wall-clock durations, in ms (None when there are none)."""
    ms = np.array(seconds) * 1e3
    if not ms.size:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)), "max": float(ms.max())}


@dataclass
class LinkCounts:
    """The link's figures for a run: frames each way, frames missing (lost, late, or a gap in the FMR's
    request counter), frames the bench does not expect (any id but the FMR's and the bench's own: a
    replayed truck log's other traffic), by id (the first UNEXPECTED_IDS_KEPT ids), bus errors, and
    wall-clock timing per task: the frame latency (time frame out and status frame in, both on the bus,
    without the FMR's hold), the FMR's hold (from the time frame's arrival to its status frame), input to
    output (the two together), and the FMR's status period."""

    tasks: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    frames_missing: int = 0
    frames_unexpected: int = 0
    unexpected_ids: dict[str, int] = field(default_factory=dict)  # "0x555", "0x18fef100x" (extended): count
    bus_errors: int = 0
    wait_s: float = 0.0  # wall time spent waiting for the FMR's answers (lockstep)
    frame_latency_s: list[float] = field(default_factory=list)
    fmr_hold_s: list[float] = field(default_factory=list)
    input_to_output_s: list[float] = field(default_factory=list)
    period_s: list[float] = field(default_factory=list)

    def counters(self) -> dict:
        """The counts alone (cheap enough for every live frame): tasks, frames each way, missing,
        unexpected with their ids, bus errors."""
        return {"tasks": self.tasks, "frames_sent": self.frames_sent, "frames_received": self.frames_received,
                "frames_missing": self.frames_missing, "frames_unexpected": self.frames_unexpected,
                "unexpected_ids": dict(self.unexpected_ids), "bus_errors": self.bus_errors}

    def summary(self) -> dict:
        return {"tasks": self.tasks, "frames_sent": self.frames_sent, "frames_received": self.frames_received,
                "frames_missing": self.frames_missing, "frames_unexpected": self.frames_unexpected,
                "unexpected_ids": dict(self.unexpected_ids),
                "bus_errors": self.bus_errors, "wait_s": self.wait_s,
                "frame_latency_ms": percentiles_ms(self.frame_latency_s),
                "fmr_hold_ms": percentiles_ms(self.fmr_hold_s),
                "input_to_output_ms": percentiles_ms(self.input_to_output_s),
                "period_ms": percentiles_ms(self.period_s)}


class RemoteFmr:
    """The FMR over python-can, as the bench sees it: `exchange` at each task, `send` for the PLD's frames."""

    def __init__(self, spec: EcuSpec, image: fm.Fmr, step_s: float, transmission: TransmissionFrames) -> None:
        import can

        if spec.kind == "builtin" or spec.interface is None or spec.channel is None:
            raise UserInputError("a remote FMR needs --ecu process or external with interface and channel")
        self.spec = spec
        self.image = image
        self.codec = image.codec
        self.step_s = step_s
        self.step_us = round(step_s * 1e6)
        self.lockstep = spec.lockstep
        self.hil = HilIo()
        self.transmission = transmission
        self._message = can.Message
        self.bus = open_can_bus(spec.interface, spec.channel)
        self.counts = LinkCounts()
        self._sends = image.sends.tolist()  # (layout row, period steps, latency steps) per FMR frame
        self._engine_names = {int(self.codec.frame_ids[row]): self.codec.messages[row].name
                              for row, _, _ in self._sends}
        self._measurement_slots = {frame_id: MEASURED_SLOTS[signal]
                                   for frame_id, signal in self.hil.measurement_ids.items()}
        self._measurement_names = {self.hil.ids[name]: name for name in MEASUREMENTS}
        self._measurement_bits = {self.hil.ids[name]: 1 << k for k, name in enumerate(MEASUREMENTS)}
        self._measured: dict[int, float] = {}  # out slot -> the FMR's latest measurement of it
        self._status_id = self.hil.ids[STATUS]
        self._inputs_id = self.hil.ids[INPUTS]
        self._time_id = self.hil.ids[TIME]
        self._answered = False
        self._sent_at: dict[int, float] = {}  # bench step -> epoch time its time frame went out
        self._last_status_s: float | None = None
        self._last_counter: int | None = None
        self._pace_origin: tuple[float, int] | None = None  # free-running: (wall time, step) of the start
        self._status_mask = 0  # the measurement frames the latest status frame named
        pld_ids = {m.frame_id for m in self.codec.messages if m.sender == "PLD"}
        self._lengths = {**{m.frame_id: m.length for m in self.codec.messages if m.sender == "FMR"},
                         **{frame_id: 8 for frame_id in (*self._measurement_slots, self._status_id)}}
        self._own = ({(i, False) for i in (*pld_ids, self._inputs_id, self._time_id)}
                     | {(transmission.etc2.can_id, True), (transmission.tsc1.can_id, True)})
        self._can_error = can.CanError

    def _send(self, frame_id: int, data: bytes, extended: bool = False) -> None:
        try:
            self.bus.send(self._message(arbitration_id=frame_id, data=data, is_extended_id=extended))
        except self._can_error as exc:
            self.counts.bus_errors += 1
            if self.lockstep:
                raise UserInputError(f"lockstep: frame {frame_id:#x} could not be sent: {exc}") from None
            return
        self.counts.frames_sent += 1

    def _pace(self, step: int) -> None:
        """Free-running: wait until the wall clock reaches this step's instant (re-synced after a stall)."""
        now = time.perf_counter()
        if self._pace_origin is None:
            self._pace_origin = (now, step)
        origin_s, origin_step = self._pace_origin
        due = origin_s + (step - origin_step) * self.step_s
        if due > now:
            time.sleep(due - now)
        elif now - due > 1.0:
            self._pace_origin = (now, step)

    def send(self, step: int, frame_id: int, data: bytes) -> None:
        """A PLD frame onto the FMR's bus (`CanBus.send`)."""
        self._send(frame_id, data)

    def exchange(self, step: int, codes: np.ndarray, brake_switch: bool, clutch_switch: bool, buttons: int,
                 engine_brake_stage: int, retarder: float, gear: int, selected_gear: int, shifting: bool,
                 local_bus: CanBus) -> None:
        """One task's transmission, I/O and time frames out, then the FMR's frames of the task in (lockstep)
        or what has arrived (free-running) onto `local_bus` and into the image."""
        hil = self.hil
        if not self.lockstep:
            self._pace(step)
        track1, track2, speed = codes.tolist()
        lever = round(min(max(retarder, 0.0), 1.0) / RETARDER_LEVER_SCALE)
        inputs = (track1, track2, speed, int(brake_switch), int(clutch_switch), buttons, engine_brake_stage,
                  lever)
        for frame_id, data in self.transmission.frames(step, gear, selected_gear, shifting):
            self._send(frame_id, data, extended=True)
        self._send(self._inputs_id, hil.pack(INPUTS, inputs))
        self._sent_at[step] = time.time()  # before the send: on one machine it is in the FMR's queue at once
        self._send(self._time_id, hil.pack(TIME, (step, self.step_us, int(self.lockstep))))
        self._sent_at.pop(step - 100 * self.image.task_steps, None)
        self.counts.tasks += 1
        if self.lockstep:
            self._answer_of(step, local_bus)
        else:
            self._drain(step, local_bus)

    def _file(self, message, step: int, local_bus: CanBus, seen: set[int]) -> int | None:
        """File one received frame; returns the step a status frame names (None for other frames)."""
        frame_id = message.arbitration_id
        out = self.image.out
        if message.is_error_frame:
            self.counts.bus_errors += 1
            return None
        if message.is_extended_id or message.is_remote_frame or \
                len(message.data) != self._lengths.get(frame_id, len(message.data)):
            self._unexpected(message)  # J1939 traffic, a request, or one of the FMR's ids at another length
            return None
        if frame_id in self._engine_names:
            self.counts.frames_received += 1
            seen.add(frame_id)
            local_bus.send(step, frame_id, bytes(message.data))
            name, values = self.codec.decode(frame_id, bytes(message.data))
            # the engine CAN's values first (all an FMR without measurement frames gives); the measurement
            # frames of the same task come after them and put in the FMR's full precision
            if name == "FMR_EngineRequest":
                out[fm.O_TORQUE_DEMAND_NM] = values["torque_demand_nm"]
                out[fm.O_ENGINE_BRAKE] = values["engine_brake_request"]
                out[fm.O_RETARDER] = values["retarder_request"]
                out[fm.O_SPEED_REFERENCE_RPM] = values["engine_speed_reference_rpm"]
                out[fm.O_TORQUE_REDUCTION] = values["torque_reduction_request"]
                out[fm.O_VALID] = 1.0
                counter = int(values["request_counter"])
                if self._last_counter is not None:
                    self.counts.frames_missing += (counter - self._last_counter - 1) % 16
                self._last_counter = counter
            elif name == "FMR_VehicleState":
                out[fm.O_VEHICLE_SPEED_KMH] = values["vehicle_speed_kmh"]
                out[fm.O_SPEED_LIMIT_KMH] = values["speed_limit_kmh"]
                out[fm.O_CRUISE_SET_KMH] = values["cruise_set_kmh"]
                out[fm.O_CRUISE_STATE] = values["cruise_state"]
                out[fm.O_LIMP_HOME] = values["limp_home"]
            return None
        slot = self._measurement_slots.get(frame_id)
        if slot is not None:
            self.counts.frames_received += 1
            seen.add(frame_id)
            self._measured[slot] = self.hil.unpack_double(message.data)
            return None
        if frame_id == self._status_id:
            self.counts.frames_received += 1
            answered, cruise_state, speed_limited, limp_home, _, mask, age = self.hil.unpack(frame_id,
                                                                                            message.data)
            for measured_slot, value in self._measured.items():
                out[measured_slot] = value
            out[fm.O_CRUISE_STATE] = cruise_state
            out[fm.O_SPEED_LIMITED] = speed_limited
            out[fm.O_LIMP_HOME] = limp_home
            out[fm.O_VALID] = 1.0
            self._status_mask = mask
            arrived = arrival_time_s(message, time.time())
            if self._last_status_s is not None:
                self.counts.period_s.append(arrived - self._last_status_s)
            self._last_status_s = arrived
            sent = self._sent_at.get(answered)
            if sent is not None:
                hold_s = age * INPUT_AGE_SCALE_S
                self.counts.input_to_output_s.append(arrived - sent)
                self.counts.fmr_hold_s.append(hold_s)
                if age < INPUT_AGE_MAX:  # a saturated hold leaves the frame latency unknown
                    self.counts.frame_latency_s.append(arrived - sent - hold_s)
            return answered
        self._unexpected(message)
        return None

    def _unexpected(self, message) -> None:
        """Count a frame that is neither the FMR's nor the bench's own (multicast loops those back)."""
        key = (message.arbitration_id, bool(message.is_extended_id))
        if key in self._own and not message.is_remote_frame:
            return
        counts = self.counts
        counts.frames_unexpected += 1
        name = f"{key[0]:#x}{'x' if key[1] else ''}{' remote' if message.is_remote_frame else ''}"
        if name in counts.unexpected_ids or len(counts.unexpected_ids) < UNEXPECTED_IDS_KEPT:
            counts.unexpected_ids[name] = counts.unexpected_ids.get(name, 0) + 1

    def _due(self, step: int) -> list[tuple[int, str]]:
        """(frame id, name) of every frame the FMR owes for the task at `step`: its due engine frames and
        the measurement frames its status frame names."""
        due = [(int(self.codec.frame_ids[row]), self.codec.messages[row].name)
               for row, period, _ in self._sends if step % period == 0]
        return due + [(frame_id, name) for frame_id, name in self._measurement_names.items()
                      if self._status_mask & self._measurement_bits[frame_id]]

    def _answer_of(self, step: int, local_bus: CanBus) -> None:
        """Wait for the FMR's frames of the task at `step`, its status frame last; an error naming the
        frame and the instant when one is missing or the status comes late."""
        instant = f"the task at t={step * self.step_s:.3f} s (step {step})"
        limit_s = LOCKSTEP_TIMEOUT_S if self._answered else START_TIMEOUT_S
        start = time.perf_counter()
        seen: set[int] = set()
        while True:
            remaining = limit_s - (time.perf_counter() - start)
            message = self.bus.recv(timeout=max(remaining, 0.0)) if remaining > 0 else None
            if message is None:
                self.counts.frames_missing += 1
                where = f"--can-interface {self.spec.interface} --can-channel {self.spec.channel}"
                if not self._answered:
                    raise UserInputError(f"--ecu {self.spec.kind}: no FMR answered on {where} within "
                                         f"{limit_s:g} s (the bus is silent at start)")
                raise UserInputError(f"lockstep: {STATUS} of {instant} did not come within {limit_s:g} s "
                                     f"on {where}")
            answered = self._file(message, step, local_bus, seen)
            if answered is None:
                continue
            if answered != step:
                raise UserInputError(f"lockstep: {STATUS} of step {answered} came while waiting for "
                                     f"{instant} (a late frame)")
            break
        self.counts.wait_s += time.perf_counter() - start
        missing = [name for frame_id, name in self._due(step) if frame_id not in seen]
        if missing:
            self.counts.frames_missing += len(missing)
            raise UserInputError(f"lockstep: frame {missing[0]} of {instant} was lost "
                                 f"({len(missing)} of the task's frames missing)")
        self._answered = True

    def _drain(self, step: int, local_bus: CanBus) -> None:
        """Free-running: take every frame that has arrived by now."""
        seen: set[int] = set()
        while True:
            try:
                message = self.bus.recv(timeout=0.0)
            except self._can_error:
                self.counts.bus_errors += 1
                continue
            if message is None:
                return
            self._file(message, step, local_bus, seen)

    def silent(self) -> None:
        """The PLD timed out on the FMR's frames: nothing it asked for holds any longer (no engine brake or
        retarder request, no valid decision to record) until its next status frame."""
        out = self.image.out
        out[fm.O_ENGINE_BRAKE] = out[fm.O_RETARDER] = 0.0
        out[fm.O_VALID] = 0.0
        self._last_counter = None
        self._measured.clear()

    def close(self) -> None:
        self.bus.shutdown()


class TeeBus:
    """A `CanBus` that sends to the bench's own bus and to the FMR's (the PLD's frames go to both)."""

    def __init__(self, local: CanBus, remote: RemoteFmr) -> None:
        self.local = local
        self.remote = remote

    def send(self, step: int, frame_id: int, data: bytes) -> None:
        self.local.send(step, frame_id, data)
        self.remote.send(step, frame_id, data)

    def receive(self, step: int):
        return self.local.receive(step)

    def close(self) -> None:
        self.local.close()
