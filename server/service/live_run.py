"""One live run inside the session: its loop, recording, command log, faults and the events it makes.

Everything here runs in the session thread. Each burst's rows go to the crash-safe spool (decimated to
the recording rate), to the expectation tracker, to the trip meter (every row) and to the row sinks; the
run's events (faults switched, DTCs set and cleared, shifts, commands, parameter changes, snapshots,
expectation verdicts) go to the recording, the frame hub and the sinks alike.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from server.errors import UserInputError
from server.json_values import json_safe
from server.service.errors import Conflict
from server.service.frames import FrameHub, RowSink
from server.service.specs import NotFound, RunSetup
from server.service.vehicle_monitor import VehicleMonitor
from server.sim.driver.automated import SELECT_DRIVE, SELECT_GEAR
from server.sim.driver.controls import DriverControls
from server.sim.ecu import fmr
from server.sim.ecu.faults import FaultEvent
from server.sim.loop import tuning
from server.sim.loop.closed_loop import ClosedLoop
from server.sim.scenarios.can_log import RunBusLog
from server.sim.scenarios.profiles import ExpectationTracker
from server.sim.scenarios.recorder import RowSpool
from server.sim.scenarios.recording import RecordedEvent, unit_for_signal
from server.sim.scenarios.signals import signal_description
from server.sim.scenarios.trip import TripMeter
from server.sim.scenarios.vehicle_bus import LiveVehicleBus

MAX_BURST_TASKS = 1000
CRUISE_BUTTONS = {"set": fmr.BUTTON_SET, "resume": fmr.BUTTON_RESUME, "plus": fmr.BUTTON_PLUS,
                  "minus": fmr.BUTTON_MINUS, "off": fmr.BUTTON_OFF}
COMMANDS_FILE = "commands.jsonl"
RECORDING_FILE = "recording.mf4"
CAN_LOG_FILE = "can.mf4"  # the run's J1939 vehicle network (ASAM MDF4 bus logging), beside its recording
SUMMARY_SIGNALS = ("vehicle_speed_kmh", "engine_speed_rpm", "distance_m", "gear")


@dataclass
class ActiveFault:
    id: str
    target: str
    kind: str
    value: float
    start_s: float
    source: str  # command or profile


@dataclass
class PersonControls:
    """The cockpit's controls as the person last set them (the gear selector as N, D or a number)."""

    pedal: float = 0.0
    brake: float = 0.0
    gear: str | int = "N"
    clutch: str = "auto"
    clutch_pedal: float = 0.0
    engine_brake_stage: int = 0
    retarder: float = 0.0


class LiveRun:
    """A run being simulated: see the module docstring."""

    def __init__(self, run_id: str, spec: dict, setup: RunSetup, folder: Path, hub: FrameHub,
                 sinks: tuple[RowSink, ...], parent_run: str | None = None,
                 parent_snapshot: str | None = None, command_seq: int = 0,
                 row_listeners: list[Callable[[LiveRun, np.ndarray], None]] | None = None,
                 client_name: Callable[[str], str | None] = lambda client: None,
                 vehicle_bus=None, on_bus_clear: Callable[[int], None] = lambda requester: None) -> None:
        self.id = run_id
        self.spec = spec
        self.setup = setup
        self.loop = setup.loop
        self.folder = folder
        self.hub = hub
        self.sinks = sinks
        self.row_listeners = row_listeners if row_listeners is not None else []  # every row of each burst
        self.client_name = client_name  # a client's public name: its secret id never goes in the log
        self.parent_run = parent_run
        self.parent_snapshot = parent_snapshot
        self.names = self.loop.names
        self.column = {name: i for i, name in enumerate(self.names)}
        self.decimation = 100 // spec["record_hz"]
        self.task_s = self.loop.task_steps * self.loop.step_s
        profile = setup.profile
        self.tracker = (ExpectationTracker(profile.expectations, self.names, str(profile.path))
                        if profile is not None else None)
        self.trip = TripMeter(self.names, self.loop.truck)
        self._start_accounts: dict[str, float] = {}
        self.spool = RowSpool(folder / "spool", self.names,
                              comments={n: signal_description(n) for n in self.names[1:]})
        self.log = (folder / COMMANDS_FILE).open("a", encoding="utf-8")
        self.bus_log = RunBusLog(folder / CAN_LOG_FILE, self.loop.truck, self.names, self.task_s,
                                 dtcs=lambda: self.loop.diagnostics.records,
                                 engine_side=self.loop.ecu.kind == "builtin")
        # the network on a live python-can bus (opened by the session), its DM11s to `on_bus_clear`
        self.vehicle_bus = (LiveVehicleBus(vehicle_bus, spec["vehicle_bus"], self.bus_log,
                                           lambda: self.loop.diagnostics.limp_home,
                                           lambda: self.loop.diagnostics.records, on_bus_clear)
                            if vehicle_bus is not None else None)
        self.vehicle_monitor = VehicleMonitor()  # the cockpit's vehicle-network panel
        self.command_seq = command_seq
        self.person = PersonControls()
        self.faults: dict[str, ActiveFault] = {}
        self.fault_count = 0
        self._faults_seen = 0
        self._dtcs_seen: list[tuple[str, float, float | None]] = []
        self._last_gear = 0
        self._buffer = np.zeros((MAX_BURST_TASKS + 1, len(self.names)))
        self.last_row = np.zeros(len(self.names))
        self.started_step = self.loop.plant.step_count
        for sink in sinks:
            sink.start_run(run_id, self.names, {"source": setup.source, "truck": setup.truck,
                                                "parent_run": parent_run, "spec": spec,
                                                "commands": str(folder / COMMANDS_FILE)})

    # --- rows -------------------------------------------------------------------------------------------
    def begin(self, first_row: np.ndarray | None = None) -> None:
        """The first row (the state the run starts from, or for a branch the row its parent recorded at
        the snapshot) and the events it already carries."""
        self.loop.load_kernels()
        if first_row is None:
            self.loop.first_row(self._buffer[0])
        else:
            self._buffer[0] = first_row
        self._last_gear = int(self._buffer[0, self.column["gear"]])
        # the plant's energy integrals where the run starts, as ClosedLoop.run takes them for `hilbench run`
        self._start_accounts = self.loop.energy_accounts()
        self._take_rows(self._buffer[:1])

    def advance(self, tasks: int) -> tuple[int, str]:
        """Simulate up to `tasks` ECU periods; returns the periods done and the loop's message."""
        tasks = min(tasks, MAX_BURST_TASKS)
        done, message = self.loop.advance_periods(self._buffer, 0, tasks)
        if done:
            self._take_rows(self._buffer[:done])
        return done, message

    def _take_rows(self, rows: np.ndarray) -> None:
        self.last_row = rows[-1].copy()
        task_index = np.rint(rows[:, 0] / self.task_s).astype(np.int64)
        kept = rows[task_index % self.decimation == 0]
        self.spool.append(kept)
        frames = self.bus_log.write(rows)
        self.vehicle_monitor.note(frames.time_s, frames.can_id, frames.data)
        if self.vehicle_bus is not None:
            self.vehicle_monitor.note_frames(self.vehicle_bus.exchange(frames, float(rows[-1, 0])))
        for sink in self.sinks:
            sink.rows(self.id, kept)
        self._shift_events(rows)
        self._fault_events()
        self._dtc_events()
        self.trip.update(rows)
        if self.tracker is not None:
            for index in self.tracker.update(rows):
                result = self.tracker.verdicts[index]
                self.event(float(rows[-1, 0]), "expectation", "passed" if result["passed"] else "failed",
                           result["expectation"])
        for listener in self.row_listeners:
            listener(self, rows)

    def _shift_events(self, rows: np.ndarray) -> None:
        gears = rows[:, self.column["gear"]]
        for i in np.flatnonzero((gears != 0) & (gears != self._last_gear)):
            gear = int(gears[i])
            if gear != self._last_gear:
                self.event(float(rows[i, 0]), "shift", f"{self._last_gear}->{gear}", "gear engaged")
                self._last_gear = gear

    def _fault_events(self) -> None:
        """Relay switchings the loop made (the profile's schedule, or commands): events, active faults."""
        events = self.loop.fault_events
        for e in events[self._faults_seen:]:
            self._note_fault(e, "profile")
        self._faults_seen = len(events)

    def _note_fault(self, e: FaultEvent, source: str) -> ActiveFault | None:
        self.event(e.time_s, "fault_on" if e.active else "fault_off", e.target, f"{e.kind} {e.value:g}")
        if not e.active:
            self.faults.pop(e.target, None)
            return None
        self.fault_count += 1
        fault = ActiveFault(f"f{self.fault_count}", e.target, e.kind, e.value, e.time_s, source)
        self.faults[e.target] = fault
        return fault

    def _dtc_events(self) -> None:
        records = self.loop.diagnostics.records
        seen = self._dtcs_seen
        for i, r in enumerate(records):
            if i >= len(seen):
                self.event(r.set_time_s, "dtc_set", r.code, f"{r.source} {r.check}")
                seen.append((r.code, r.set_time_s, None))
            if r.clear_time_s is not None and seen[i][2] is None:
                self.event(r.clear_time_s, "dtc_cleared", r.code, f"{r.source} {r.check}")
                seen[i] = (r.code, r.set_time_s, r.clear_time_s)

    # --- events and commands ----------------------------------------------------------------------------
    def event(self, time_s: float, kind: str, name: str, detail: str = "") -> None:
        self.spool.add_events([RecordedEvent(time_s, kind, name, detail)])
        event = self.hub.add_event(self.id, time_s, kind, name, detail)
        for sink in self.sinks:
            sink.event(event)

    def log_command(self, client: str, command: str, body: dict) -> dict:
        """Stamp a command with the instant it takes effect and append it to the run's log, naming its
        client by its public name (the log is readable by every client; the secret id only by its holder)."""
        self.command_seq += 1
        entry = {"seq": self.command_seq, "step": self.loop.plant.step_count, "time_s": self.loop.time_s,
                 "client": self.client_name(client) or client, "command": command, "body": body}
        self.log.write(json.dumps(entry) + "\n")
        self.log.flush()
        detail = " ".join(f"{k}={v}" for k, v in body.items())
        self.event(self.loop.time_s, "command", command, detail)
        return entry

    # --- what commands do to the run (the session's and replay's one definition) -------------------------
    TRACE_COMMANDS = ("controls", "fault_add", "fault_remove", "dtcs_clear", "params")

    def apply(self, command: str, body: dict) -> dict:
        """Apply a command that changes the trace and return what it did; the log entry's body is what
        replay passes back here, so a replay makes the same changes at the same steps."""
        if command == "controls":
            return self.apply_controls(body)
        if command == "fault_add":
            return self.apply_fault_add(body["target"], body["kind"], float(body.get("value", 0.0)))
        if command == "fault_remove":
            return self.apply_fault_remove(body["target"])
        if command == "dtcs_clear":
            return self.apply_dtcs_clear()
        if command == "params":
            return self.apply_params(body)
        raise UserInputError(f"unknown command {command!r}; commands are {', '.join(self.TRACE_COMMANDS)}")

    def apply_controls(self, update: dict) -> dict:
        """Merge a partial controls update into the person's controls and hand them to the loop."""
        person = replace(self.person, **{k: v for k, v in update.items() if k != "cruise"})
        controls, selector = person_to_driver(person, update.get("cruise"), self.loop)
        self.loop.set_controls(controls, selector)
        self.person = person
        return {"controls": vars(person)}

    def apply_fault_add(self, target: str, kind: str, value: float) -> dict:
        if target in self.faults:
            f = self.faults[target]
            raise FaultConflict(f"{target} already has fault {f.id} ({f.kind}); delete it first")
        event = self.loop.switch_fault(target, kind, value, True)
        self._faults_seen = len(self.loop.fault_events)
        fault = self._note_fault(event, "command")
        return {"fault": vars(fault)}

    def apply_fault_remove(self, target: str) -> dict:
        fault = self.faults.get(target)
        if fault is None:
            raise NotFound(f"no active fault on {target!r}")
        event = self.loop.switch_fault(target, fault.kind, fault.value, False)
        self._faults_seen = len(self.loop.fault_events)
        self._note_fault(event, "command")
        return {"removed": vars(fault)}

    def apply_dtcs_clear(self) -> dict:
        cleared = self.loop.diagnostics.clear(self.loop.time_s)
        self._dtc_events()
        return {"cleared": [r.code for r in cleared]}

    def apply_params(self, values: dict) -> dict:
        before = tuning.current_values(self.loop)
        applied = tuning.apply_values(self.loop, values)
        self.loop.invalidate_cached_terms()
        for name, value in applied.items():
            self.event(self.loop.time_s, "param", name, tuning.change_text(name, before[name], value))
        return {"params": applied}

    # --- the end ----------------------------------------------------------------------------------------
    def summary(self) -> dict:
        """The figures the registry keeps for this run: the last values, faults, DTCs, each expectation's
        result and the trip summary of `hilbench run --json` (over this run's span: a branch's from its
        snapshot)."""
        row = self.last_row
        results = self.expectation_results()
        accounts = self.loop.energy_accounts(since=self._start_accounts)
        return {
            "time_s": float(row[0]), "steps": self.loop.plant.step_count - self.started_step,
            "final": {name: float(row[self.column[name]]) for name in SUMMARY_SIGNALS},
            "faults": self.fault_count, "dtcs": len(self.loop.diagnostics.records),
            "expectations": [json_safe(r) for r in results],
            "passed": all(r["passed"] for r in results) if results else None,
            "trip": json_safe(self.trip.summary(accounts)),
            **({"vehicle_bus": self.vehicle_bus.figures()} if self.vehicle_bus is not None else {}),
        }

    def expectation_results(self) -> list[dict]:
        return self.tracker.results() if self.tracker is not None else []

    @property
    def spool_bytes(self) -> int:
        """What the run's spool holds on disk, about (its rows)."""
        return self.spool.rows * len(self.names) * 8

    def finish(self) -> Path:
        """Close the log and turn the spool into the run's MDF4 recording."""
        for sink in self.sinks:
            sink.end_run(self.id)
        self.log.close()
        self.bus_log.close()
        if self.vehicle_bus is not None:
            self.vehicle_bus.close()
        return self.spool.finish(self.folder / RECORDING_FILE)

    def abandon(self) -> None:
        """After a write failed: close the log and the spool as far as they go, so what reached the disk
        stays there for a later `finish_spool`."""
        for handle in (self.log, self.spool._rows, self.spool._events):
            with contextlib.suppress(OSError):  # the buffered tail that did not fit: the disk holds the rest
                handle.close()
        with contextlib.suppress(Exception):  # the bus log is a by-product: its file may be cut short
            self.bus_log.abort()
        if self.vehicle_bus is not None:
            self.vehicle_bus.close()


class FaultConflict(Conflict):
    """A fault on a target that has one."""


def person_to_driver(person: PersonControls, cruise: str | None, loop: ClosedLoop
                     ) -> tuple[DriverControls, int | None]:
    """The driver's controls and gear selector for the person's controls, checked against the truck."""
    gears = len(loop.truck.gearbox.gears)
    stages = loop.driver.engine_brake_stages
    gear = person.gear
    number_ok = isinstance(gear, int) and not isinstance(gear, bool) and 0 <= gear <= gears
    if not (gear in ("N", "D") or number_ok):
        raise UserInputError(f"gear must be N, D or within [0, {gears}] for truck {loop.truck.name}, "
                             f"got {gear!r}")
    if not 0 <= person.engine_brake_stage <= stages:
        raise UserInputError(f"engine_brake_stage must be within [0, {stages}] for truck {loop.truck.name}, "
                             f"got {person.engine_brake_stage}")
    if person.clutch == "pedal" and gear == "D":
        raise UserInputError("gear D needs clutch auto (the automated gearbox works the clutch); "
                             "with clutch pedal choose N or a gear")
    number = 0 if gear in ("N", "D") else gear
    selector = None if person.clutch == "pedal" else (SELECT_DRIVE if gear == "D" else SELECT_GEAR)
    controls = DriverControls(pedal=person.pedal, brake=person.brake,
                              clutch_pedal=person.clutch_pedal if selector is None else 0.0, gear=number,
                              cruise_buttons=CRUISE_BUTTONS[cruise] if cruise else 0,
                              engine_brake_stage=person.engine_brake_stage, retarder=person.retarder)
    return controls, selector


def signal_units(names: tuple[str, ...]) -> dict[str, str]:
    return {name: unit_for_signal(name) for name in names}
