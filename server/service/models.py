"""The service's commands and views as pydantic models: one schema for REST, the WebSocket and the client.

Commands are strict (no type coercion, no unknown fields) and carry their bounds, so a bad value is
refused before it reaches the session with a message naming the field and its range. Limits that depend
on the truck (its number of gears, of engine-brake stages) are checked by the session.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from server.sim.loop import tuning

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,99}$"
PATH_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.\- /]{0,299}$"
MAX_TABLE_POINTS = 256  # a curve's points, a map's rows or columns (the ECU's tables have a few tens)
MAX_WHOLE = 10**15  # an integer beyond this is out of every numeric field's range (and a float's digits)
RECORD_HZ = (100, 50, 25, 20, 10, 5, 1)  # whole numbers of 10 ms ECU tasks per sample
Mode = Literal["realtime", "fast", "paused"]
CruiseButton = Literal["set", "resume", "plus", "minus", "off"]


class Command(BaseModel):
    """A request's body: strict types, no unknown fields."""

    model_config = ConfigDict(extra="forbid", strict=True)


class EcuRequest(Command):
    """Which FMR a run talks to, as `hilbench run --ecu`: builtin, the bench's FMR in a process of its own,
    or an external one; a request may open only the interfaces the operator allows
    (`hilbench serve --can-interfaces`)."""

    kind: Literal["builtin", "process", "external"] = "builtin"
    interface: Annotated[str, Field(pattern=r"^[a-z][a-z0-9_]{0,31}$", description=(
        "python-can interface to the FMR (process: default udp_multicast), one the operator allows "
        "(hilbench serve --can-interfaces)"))] | None = None
    channel: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.:\-]{0,99}$", description=(
        "its channel (udp_multicast: GROUP[:PORT]; default: one of the run's own)"))] | None = None
    lockstep: bool = Field(False, description="a time frame per task, the FMR's answer awaited")


class VehicleBusRequest(Command):
    """The python-can bus a run puts its J1939 vehicle network on, for other nodes to share (a diagnostic
    tester's requests answered, DM11 clearing the DTCs); one the operator allows."""

    interface: Annotated[str, Field(pattern=r"^[a-z][a-z0-9_]{0,31}$", description=(
        "python-can interface, one the operator allows (hilbench serve --can-interfaces)"))]
    channel: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.:\-]{0,99}$", description=(
        "its channel (virtual: a name; udp_multicast: GROUP[:PORT])"))]


class StartRequest(Command):
    """Start a run: a driver profile, a truck with a VECTO cycle, or (neither) the truck at idle by hand."""

    profile: Annotated[str, Field(pattern=NAME_PATTERN, description=(
        "a profile in driver_profiles/"))] | None = None
    truck: Annotated[str, Field(pattern=PATH_PATTERN, description=(
        "a preset name, or a .vecto job relative to the VECTO folder"))] | None = None
    cycle: Annotated[str, Field(pattern=PATH_PATTERN, description=(
        "a .vdri or .csv cycle relative to the VECTO folder"))] | None = None
    mode: Mode = "realtime"
    rate: float = Field(1.0, ge=0.05, le=20.0, description="real-time factor in realtime mode (1: real time)")
    step_us: int = Field(500, ge=50, le=2000, description="fixed base step, microseconds")
    compensation: bool = Field(True, description="events located inside the step (false: on the grid)")
    seed: int = Field(1, ge=1, le=2**31 - 2, description="sensor noise seed")
    record_hz: int = Field(100, description=f"recording rate, one of {', '.join(map(str, RECORD_HZ))} Hz")
    ecu: EcuRequest = Field(default_factory=EcuRequest, description="the FMR under test")
    vehicle_bus: VehicleBusRequest | None = Field(None, description=(
        "the J1939 vehicle network on a live bus (default: none, the bus log only)"))

    @field_validator("record_hz")
    @classmethod
    def _record_rate(cls, value: int) -> int:
        if value not in RECORD_HZ:
            raise ValueError(f"record_hz must be one of {', '.join(map(str, RECORD_HZ))}, got {value}")
        return value


class ModeRequest(Command):
    mode: Literal["realtime", "fast"]
    rate: float | None = Field(None, ge=0.05, le=20.0, description="real-time factor (realtime mode)")


class StepRequest(Command):
    tasks: int = Field(1, ge=1, le=10_000, description="ECU tasks of 10 ms to advance while paused")


class ControlsUpdate(Command):
    """A partial update of the cockpit's controls; a field left out keeps its value."""

    pedal: float | None = Field(None, ge=0.0, le=1.0, description="accelerator pedal 0..1")
    brake: float | None = Field(None, ge=0.0, le=1.0, description="service brake pedal 0..1")
    gear: Literal["N", "D"] | Annotated[int, Field(ge=0, le=24)] | None = Field(
        None, description="N, D (automated gearbox) or a gear 1..n (0 is N)")
    clutch: Literal["auto", "pedal"] | None = Field(
        None, description="auto: the gearbox works the clutch; pedal: clutch_pedal does")
    clutch_pedal: float | None = Field(None, ge=0.0, le=1.0,
                                       description="0 released .. 1 pressed (with clutch: pedal)")
    cruise: CruiseButton | None = Field(None, description="a cruise control button, pressed once")
    engine_brake_stage: int | None = Field(None, ge=0, le=8, description="engine brake lever stage")
    retarder: float | None = Field(None, ge=0.0, le=1.0, description="retarder lever 0..1")


class FaultRequest(Command):
    target: str = Field(pattern=r"^[a-z][a-z0-9_]{0,63}$", description="a sensor name or cylN")
    kind: str = Field(pattern=r"^[a-z_]{1,32}$", description="a relay kind, or injector_off")
    value: float = Field(0.0, ge=-1e6, le=1e6, description="offset or noise in the sensor's unit")


TableRow = Annotated[list[float], Field(max_length=MAX_TABLE_POINTS)]
TableValue = TableRow | Annotated[list[TableRow], Field(max_length=MAX_TABLE_POINTS)]  # a curve or a map


class ParamsPatch(Command):
    values: dict[Annotated[str, Field(pattern=r"^[a-z][a-z0-9_]{0,63}$")],
                 float | int | TableValue] = Field(
        description="parameter name -> new value, or table name -> its whole curve (a list) or map (a list "
                    "of rows along its first axis); all are checked before any is set")

    @field_validator("values")
    @classmethod
    def _within_ranges(cls, values: dict[str, float | int]) -> dict[str, float | int]:
        """An integer too long for a float is out of every parameter's range (the session checks the rest:
        names and ranges)."""
        for name, value in values.items():
            param = tuning.BY_NAME.get(name)
            if param is not None and isinstance(value, int) and abs(value) > MAX_WHOLE:
                raise ValueError(f"{name} must be a number within [{param.min:g}, {param.max:g}] "
                                 f"{param.unit}, got an integer of {len(str(abs(value)))} digits")
        return values


class SnapshotRequest(Command):
    label: str = Field("", max_length=100, description="free text shown in the list")


# --- views --------------------------------------------------------------------------------------------


class View(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ErrorView(View):
    detail: str = Field(description="what was wrong: the field and what is allowed, or what refused")
    errors: list[dict] | None = Field(None, description="every problem found, for a 422 from validation")
    reason: str | None = Field(None, description=(
        "for the lease's refusals: lease_held, lease_lapsed (yours lapsed; the next command takes it again) "
        "or unknown_client (get an id from POST /api/clients)"))


class Health(View):
    status: Literal["ok", "error"]
    version: str
    reason: str | None = Field(None, description="with status error: why (the server answers 503)")


class CompileProgress(View):
    done: int
    total: int
    current: str
    seconds: float


class Timing(View):
    real_time_factor: float | None = Field(description="simulated over wall time in the last seconds")
    target_rate: float | None
    lateness_ms: dict[str, float] = Field(description="p50, p95, p99 and max of each burst's lateness")
    overruns: int = Field(description="bursts finished later than one ECU task period (real time)")
    stalls: int = Field(description="times the session fell so far behind that it re-synchronised")
    bursts: int
    wall_time_s: float


class Lamps(View):
    dtc: bool
    limp_home: bool
    smoke_limit: bool
    speed_limit: bool
    cruise: bool
    ecu_silent: bool = Field(False, description="the PLD lost the FMR's frames (U1001; an FMR elsewhere)")


class LeaseView(View):
    holder: str | None = Field(description="the public name of the client in control (never its id)")
    expires_in_s: float | None = Field(description="seconds until it lapses unless its holder acts again")
    yours: bool = Field(description="the asking client (its X-Client-Id) holds it")


class ClientRequest(Command):
    label: str = Field("client", pattern=r"^[a-z][a-z0-9]{0,19}$",
                       description="the first part of the client's public name (cockpit, script...)")


class ClientView(View):
    client_id: str = Field(description="a secret: send it as X-Client-Id (or the WebSocket's ?client_id=)")
    name: str = Field(description="its public name, as /api/state names the lease's holder")


class CycleProgress(View):
    kind: str = Field(description="time or distance")
    position: float = Field(description="s or m along the cycle")
    end: float
    target_speed_kmh: float
    phase: str


class ExpectationView(View):
    expectation: str
    passed: bool | None = Field(description="None until its window has passed")
    value: float | list[float] | None
    min: float | None
    max: float | None
    note: str = ""


class Viewers(View):
    """Where the viewers beside the service are (None where one is not running)."""

    rerun: str | None = Field(None, description="Rerun's web viewer, connected to the live stream")
    rerun_grpc: str | None = Field(None, description="Rerun's gRPC server, for a native viewer")
    viser: str | None = Field(None, description="the viser 3D scene of the truck and its crank train")


class PersonControlsView(View):
    """The driver's controls as the person last set them (what the cockpit's levers show)."""

    pedal: float
    brake: float
    gear: str | int = Field(description="the selector: N, D or a gear number")
    clutch: str = Field(description="auto or pedal")
    clutch_pedal: float
    engine_brake_stage: int
    retarder: float


class State(View):
    status: Literal["compiling", "idle", "running", "paused"]
    compile: CompileProgress | None
    run_id: str | None
    branch_of: str | None = Field(description="the run this run's snapshot came from, for a branch")
    source: str | None
    truck: str | None
    time_s: float
    step: int
    mode: Mode | None
    rate: float | None
    gear: int
    selector: str
    controls: PersonControlsView | None = Field(
        description="the person's controls (their last setting; a driver model drives until one takes over)")
    values: dict[str, float]
    lamps: Lamps
    ecu: EcuRequest | None = Field(None, description="the run's FMR (kind, interface, channel, lockstep)")
    ecu_link: dict | None = Field(None, description=(
        "the link to an FMR elsewhere so far: tasks, frames each way, missing, unexpected (count and the "
        "count per id) and bus errors; None with the builtin FMR"))
    vehicle_bus: dict | None = Field(None, description=(
        "the live vehicle bus: frames sent, requests answered, frames it did not expect (by kind, the last "
        "few), the source addresses seen; None without one"))
    driver: str
    cycle: CycleProgress | None
    expectations: list[ExpectationView]
    timing: Timing
    lease: LeaseView
    viewers: Viewers
    error: str | None = Field(None, description=(
        "what keeps the session from recording: a data folder that failed a write (until a run starts "
        "again), or why the session stopped"))


class Stamped(View):
    """What a command did and when it took effect."""

    run_id: str | None
    time_s: float
    step: int
    result: dict = Field(default_factory=dict)


class EventView(View):
    time_s: float
    kind: str
    name: str
    detail: str = ""


class FaultView(View):
    id: str
    target: str
    kind: str
    value: float
    start_s: float
    source: str = Field(description="command or profile")


class FaultCatalogue(View):
    sensors: list[str]
    kinds: list[str]
    kinds_with_value: list[str]
    cylinders: int
    active: list[FaultView]


class DtcView(View):
    code: str
    source: str
    check: str
    set_time_s: float
    clear_time_s: float | None


class DtcList(View):
    active: list[DtcView]
    history: list[DtcView]


class ParamView(View):
    name: str
    group: str
    unit: str
    min: float
    max: float
    value: float | None
    description: str


class AxisView(View):
    name: str
    unit: str
    description: str
    points: list[float] | None = Field(description="the axis of the present run's truck (None: no run)")


class TableView(View):
    name: str
    group: str
    unit: str
    min: float = Field(description="every value's least")
    max: float = Field(description="every value's greatest")
    rising: str = Field(description="'strictly' or 'not falling' along the first axis, or '' (no rule)")
    axes: list[AxisView]
    values: list[float] | list[list[float]] | None = Field(
        description="the curve, or the map as rows along its first axis (None: no run)")
    description: str


class SnapshotView(View):
    id: str
    run_id: str
    time_s: float
    step: int
    label: str


class SignalView(View):
    name: str
    unit: str
    description: str


class ProfileView(View):
    name: str
    description: str
    truck: str | None
    duration_s: float | None
    cycle: str | None


class TruckView(View):
    name: str
    source: str
    gears: int
    engine_brake_stages: int
    mass_kg: float


class CanMessageView(View):
    name: str
    frame_id: int
    sender: str
    period_ms: int
    rate_hz: float
    last_arrival_s: float | None
    signals: dict[str, float]


class RunView(View):
    id: str
    source: str
    truck: str
    spec: dict
    spec_hash: str
    started_at: str
    duration_s: float
    status: str
    summary: dict
    recording: str | None
    parent_run: str | None
    parent_snapshot: str | None


class RunPage(View):
    """A page of the run registry, newest first."""

    total: int = Field(description="runs in the registry")
    limit: int
    offset: int
    runs: list[RunView]


class CommandRecord(View):
    seq: int
    step: int
    time_s: float
    client: str
    command: str
    body: dict


# --- campaigns ----------------------------------------------------------------------------------------


class CampaignRequest(Command):
    """A test campaign to run beside the live session: a file of campaigns/ by name, or its YAML."""

    name: Annotated[str, Field(pattern=NAME_PATTERN, description=(
        "a campaign in campaigns/ (without .yaml)"))] | None = None
    yaml: Annotated[str, Field(max_length=200_000, description=(
        "a campaign document (server/campaign/spec.py); its messages name `yaml` and the key"))] | None = None
    workers: int = Field(1, ge=1, description="Dask worker processes, at most the CPU count (1 leaves the "
                                              "live session a core on two)")
    record: bool = Field(False, description="keep each run's recording (then in the run registry too)")


class CampaignResumeRequest(Command):
    """What a resumed campaign runs on; each field defaults to the campaign's own."""

    workers: int | None = Field(None, ge=1, description="Dask worker processes, at most the CPU count")
    record: bool | None = Field(None, description="keep each run's recording (runs made without one are made "
                                                  "again)")


class CampaignProgressView(View):
    phase: str = Field(description="starting, running, writing, done or stopped")
    done: int = Field(description="runs finished")
    failed: int = Field(description="of them failed or in error")
    total: int
    elapsed_s: float
    eta_s: float | None = Field(description="time left, None until a run has finished")
    last: dict | None = Field(description="the last run finished: hash, run, outcome, message")


class CampaignView(View):
    id: str
    name: str
    source: str = Field(description="file:NAME or yaml")
    out_dir: str = Field(description="results.parquet, report.html and runs/<hash>/")
    workers: int
    record: bool
    total: int = Field(description="runs in the campaign")
    created_at: str
    status: Literal["starting", "running", "finished", "failed", "stopped", "interrupted"]
    progress: CampaignProgressView | None
    summary: dict | None = Field(description="when it ended: outcomes, report, failures first")
    error: str | None = Field(description="why it failed")
    runs: list[str] = Field(description="its runs in the registry (GET /api/runs/{id}), as they finished")
