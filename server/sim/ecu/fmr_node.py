"""The bench's FMR as a virtual ECU on a python-can bus (`hilbench ecu fmr`): the other side of the
boundary, with nothing but CAN frames in and out.

Every 10 ms task it reads the latest bench I/O frame (hil_io.dbc), converts its analog inputs as its ADC
does, diagnoses them (its own DTCs and limp-home: pedal tracks and vehicle speed), runs the FMR task on them,
on the PLD's latest engine frame (truck.dbc) and on the transmission's J1939 frames (j1939_vehicle.dbc:
ETC2's current gear, TSC1's override while it keeps coming: in lockstep the TSC1 of this task, free-running
one no older than three TSC1 periods), sends its due engine CAN frames and the measurement
frames whose value changed (or are due for their 100 ms refresh), the status frame last, naming them.
In lockstep a task runs at each HIL_Time frame, on the step it names, so the run is the builtin one bit
for bit (the PLD's frames are delivered by the DBC latency from the step they were sent in);
free-running it runs on its own 10 ms clock and takes frames as they come.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from server.errors import UserInputError
from server.sim.ecu import can_bus as cb
from server.sim.ecu import faults as ft
from server.sim.ecu import fmr as fm
from server.sim.ecu import sensors as sn
from server.sim.ecu.hil_io import (
    FMR_ANALOG_SENSORS,
    INPUT_AGE_MAX,
    INPUT_AGE_SCALE_S,
    INPUTS,
    MEASUREMENT_REFRESH_TASKS,
    MEASUREMENTS,
    STATUS,
    TIME,
    HilIo,
    adc_voltage_v,
    arrival_time_s,
)
from server.sim.ecu.restbus import ETC2, TSC1, TSC1_TIMEOUT_PERIODS, TransmissionReader

PEDAL, PEDAL_REDUNDANT, VEHICLE_SPEED = range(3)
MEASURED_SLOTS = {"torque_demand_nm": fm.O_TORQUE_DEMAND_NM, "engine_brake_request": fm.O_ENGINE_BRAKE,
                  "retarder_request": fm.O_RETARDER, "cruise_set_kmh": fm.O_CRUISE_SET_KMH,
                  "speed_limit_kmh": fm.O_SPEED_LIMIT_KMH}


@dataclass
class NodeCounts:
    """What the node saw: tasks run, frames in, frames of unknown ids ignored, tasks under a TSC1 override."""

    tasks: int = 0
    frames_in: int = 0
    ignored: int = 0
    last_step: int = -1
    overridden: int = 0


class PythonCanSender:
    """A `CanBus` for `Fmr.transmit`: each frame straight onto the python-can bus."""

    def __init__(self, bus, message_type) -> None:
        self._bus = bus
        self._message = message_type

    def send(self, step: int, frame_id: int, data: bytes) -> None:
        self._bus.send(self._message(arbitration_id=frame_id, data=data, is_extended_id=False))


class FmrNode:
    """The vehicle unit with its own ADC, diagnosis and CAN mailboxes, driven by frames."""

    def __init__(self, params: fm.FmrParams, bus, lockstep: bool) -> None:
        import can

        self.params = params
        self.bus = bus
        self.lockstep = lockstep
        self.codec = cb.TruckCan()
        self.hil = HilIo()
        self._message = can.Message
        self.sender = PythonCanSender(bus, can.Message)
        specs = {spec.name: spec for spec in sn.DEFAULT_ANALOG_SENSORS}
        self.specs = tuple(specs[name] for name in FMR_ANALOG_SENSORS)
        self.diagnostics = ft.Diagnostics(FMR_ANALOG_SENSORS, 0, params.task_s)
        self.cross_checks = ft.EcuCrossChecks(FMR_ANALOG_SENSORS)
        self.code = np.zeros(len(self.specs), dtype=np.int64)
        self.voltage_v = np.zeros(len(self.specs))
        self.value = np.zeros(len(self.specs))
        self.brake_switch = 0
        self.engine_brake_lever = 0
        self.buttons = 0  # pressed since the last task (or'ed over the frames in between)
        self.time_arrived_s = 0.0  # when the latest time frame arrived (epoch s)
        # per measurement frame: the bytes last sent (None: never) and the tasks since
        self._measured: list[bytes | None] = [None] * len(MEASUREMENTS)
        self._measured_age = [0] * len(MEASUREMENTS)
        self._measurement_frames = tuple((self.hil.ids[name], MEASURED_SLOTS[signal])
                                         for name, signal in MEASUREMENTS.items())
        self.step_us = 0
        self.fmr: fm.Fmr | None = None
        self.queue: cb._DeliveryQueue | None = None
        self.time_step = 0  # the bench step of the latest time frame (lockstep: the task to run)
        self.counts = NodeCounts()
        self._engine_state_row = self.codec.index["PLD_EngineState"]
        self._time_id = self.hil.ids[TIME]
        self._inputs_id = self.hil.ids[INPUTS]
        self._status_id = self.hil.ids[STATUS]
        self.transmission = TransmissionReader()
        self.gear = fm.GEAR_UNKNOWN  # the latest ETC2's current gear
        self.override = (fm.TSC1_NO_OVERRIDE, 0.0)  # the latest TSC1's (mode, torque %)
        self.override_task = -1  # the task count when it came (lockstep: fresh for the next task only)
        self.override_arrived_s = 0.0  # when it came (monotonic s; free-running: held three TSC1 periods)
        self._tsc1_timeout_s = TSC1_TIMEOUT_PERIODS * self.transmission.tsc1_cycle_s

    def build(self, step_us: int) -> None:
        """The FMR for a bench base step of `step_us` microseconds (its timing is in whole base steps)."""
        step_s = step_us * 1e-6
        self.fmr = fm.Fmr(self.params, self.codec, step_s)
        self.queue = cb._DeliveryQueue(self.codec.latency_steps_by_id(step_s))
        self.step_us = step_us

    def take(self, message) -> bool:
        """File one received frame; True when it is a time frame (lockstep: run the task it names)."""
        frame_id = message.arbitration_id
        self.counts.frames_in += 1
        if message.is_extended_id:
            self._take_j1939(frame_id, bytes(message.data))
            return False
        if frame_id == self._time_id:
            step, step_us, _ = self.hil.unpack(frame_id, message.data)
            if step_us != self.step_us:
                self.build(step_us)
            self.time_step = step
            self.time_arrived_s = arrival_time_s(message, time.time())
            return True
        if frame_id == self._inputs_id:
            track1, track2, speed, brake, _, buttons, lever, _ = self.hil.unpack(frame_id, message.data)
            self.code[:] = (track1, track2, speed)
            self.brake_switch = brake
            self.engine_brake_lever = lever
            self.buttons |= buttons
        elif self.queue is not None and frame_id in self.fmr.mailbox.accepted_ids:
            # a PLD frame: in lockstep sent in the bench step of the latest time frame and delivered by its
            # DBC latency; free-running the wire set its latency, so it is due at once
            sent = self.time_step if self.lockstep else 0
            deliver = sent + self.queue.latency(frame_id) if self.lockstep else 0
            self.queue.push(sent, deliver, frame_id, bytes(message.data))
        else:
            self.counts.ignored += 1
        return False

    def _take_j1939(self, frame_id: int, data: bytes) -> None:
        """ETC2's current gear and TSC1's override, at any priority; any other J1939 frame is ignored
        (counted)."""
        reader = self.transmission
        message = reader.message(frame_id)
        if message == ETC2:
            gear = reader.gear(data)
            self.gear = fm.GEAR_UNKNOWN if gear is None else gear
        elif message == TSC1:
            self.override = reader.override(data)
            self.override_task = self.counts.tasks
            self.override_arrived_s = time.monotonic()
        else:
            self.counts.ignored += 1

    def _override_now(self) -> tuple[int, float]:
        """The TSC1 override this task obeys: the latest one while TSC1 keeps coming, else none."""
        fresh = (self.override_task == self.counts.tasks if self.lockstep
                 else time.monotonic() - self.override_arrived_s <= self._tsc1_timeout_s)
        return self.override if fresh and self.override_task >= 0 else (fm.TSC1_NO_OVERRIDE, 0.0)

    def _read_inputs(self) -> np.ndarray:
        """ADC codes to volts and physical values, then the diagnosis: the values to use."""
        for k, spec in enumerate(self.specs):
            gain = (spec.v_high - spec.v_low) / (spec.high - spec.low)
            self.voltage_v[k] = adc_voltage_v(int(self.code[k]))
            self.value[k] = spec.low + (self.voltage_v[k] - spec.v_low) / gain
        reference = self.cross_checks.references(self.value, 1.0, False)
        none = np.zeros(0, dtype=np.int64)
        return self.diagnostics.update(self.time_step, self.step_us * 1e-6, self.voltage_v, self.code,
                                       self.value, reference, none, none)

    def task(self, step: int) -> None:
        """One FMR task at step `step` (lockstep: the bench's; free-running: its own count): inputs,
        diagnosis, the FMR, its frames, the status frame last with the bench step of the inputs it used."""
        fmr = self.fmr
        fmr.mailbox.take(self.queue.pop_until(step))
        used = self._read_inputs()
        limp_home = self.diagnostics.limp_home
        engine_rpm = engine_nm = 0.0  # the PLD's engine frame (its first two signals), as the builtin task
        if fmr.mailbox.arrived[self._engine_state_row] >= 0:
            engine_rpm, engine_nm = fmr.mailbox.value_array[self._engine_state_row, :2].tolist()
        stage = min(self.engine_brake_lever, self.params.engine_brake_stages)
        override_mode, override_pct = self._override_now()
        self.counts.overridden += override_mode != fm.TSC1_NO_OVERRIDE
        inputs = fm.FmrInputs(
            pedal=float(used[PEDAL]), brake=1.0 if self.brake_switch else 0.0,
            vehicle_speed_kmh=float(used[VEHICLE_SPEED]), engine_speed_rpm=engine_rpm,
            engine_torque_nm=engine_nm, cruise_buttons=self.buttons,
            engine_brake_stage=stage, limp_home=limp_home, gear=self.gear,
            override_mode=override_mode, override_torque_pct=override_pct)
        self.buttons = 0
        fmr.state_i[fm.F_GEAR] = self.gear
        fmr.task(inputs)
        active = self.diagnostics.active
        fmr.set_diagnostics(len(active), ft.dtc_number(active[-1].code) if active else 0, limp_home)
        fmr.transmit(step, self.sender)
        out = fmr.out
        mask = 0
        for k, (frame_id, slot) in enumerate(self._measurement_frames):
            data = self.hil.pack_double(float(out[slot]))
            if data != self._measured[k] or self._measured_age[k] >= MEASUREMENT_REFRESH_TASKS - 1:
                self._send(frame_id, data)
                self._measured[k], self._measured_age[k] = data, 0
                mask |= 1 << k
            else:
                self._measured_age[k] += 1
        age = min(round((time.time() - self.time_arrived_s) / INPUT_AGE_SCALE_S), INPUT_AGE_MAX)
        self._send(self._status_id, self.hil.pack(STATUS, (
            self.time_step, int(out[fm.O_CRUISE_STATE]), int(out[fm.O_SPEED_LIMITED]),
            int(out[fm.O_LIMP_HOME]), min(len(active), 255), mask, max(age, 0))))
        self.counts.tasks += 1
        self.counts.last_step = step

    def _send(self, frame_id: int, data: bytes) -> None:
        self.bus.send(self._message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def warm_up(self) -> None:
        """Load every kernel a task calls (on throw-away state), so the first task answers in time."""
        fmr = fm.Fmr(self.params, self.codec, self.step_us * 1e-6)
        fmr.task(fm.FmrInputs(pedal=0.0, brake=0.0, vehicle_speed_kmh=0.0, engine_speed_rpm=0.0))
        diagnostics = ft.Diagnostics(FMR_ANALOG_SENSORS, 0, self.params.task_s)
        none = np.zeros(0, dtype=np.int64)
        zeros = np.zeros(len(self.specs))
        diagnostics.update(0, 1e-3, zeros, self.code.copy(), zeros, zeros + np.nan, none, none)

    def run(self, stop_after_s: float | None = None) -> NodeCounts:
        """Serve the bus until `stop_after_s` wall seconds have passed (None: until stopped)."""
        start = time.monotonic()
        next_task = None  # free-running: from the first time frame on, every task_s of the wall clock
        own_step = 0
        task_s = self.params.task_s
        while stop_after_s is None or time.monotonic() - start < stop_after_s:
            timeout = 0.1 if self.lockstep or next_task is None else max(next_task - time.monotonic(), 0.0)
            message = self.bus.recv(timeout=timeout)
            now = time.monotonic()
            if message is not None and self.take(message):
                if self.lockstep:
                    self.task(self.time_step)
                elif next_task is None:
                    next_task = now
            if not self.lockstep and next_task is not None and now >= next_task:
                own_step += self.fmr.task_steps
                self.task(own_step)
                next_task += task_s
                if now - next_task > 1.0:  # stalled: re-sync instead of racing
                    next_task = now + task_s
        return self.counts


def load_calibration(path: str) -> fm.FmrParams:
    """FmrParams from the .npz file `save_calibration` wrote."""
    try:
        with np.load(path) as data:
            values = {name: data[name] for name in data.files}
    except (OSError, ValueError) as exc:
        raise UserInputError(f"--calibration {path}: cannot read it ({exc})") from None
    fields = {name: (values[name] if values[name].ndim else values[name].item()) for name in values}
    try:
        return fm.FmrParams(**fields)
    except TypeError as exc:
        raise UserInputError(f"--calibration {path}: not an FMR calibration ({exc})") from None


def save_calibration(params: fm.FmrParams, path: str) -> None:
    """The FMR's calibration as a .npz file (what `hilbench ecu fmr --calibration` loads)."""
    import dataclasses

    np.savez(path, **{f.name: np.asarray(getattr(params, f.name)) for f in dataclasses.fields(params)})
