"""The truck's J1939 vehicle network: j1939_vehicle.dbc read by two tools (cantools, canmatrix) with the
standard's identifiers and rates, frames decoded by hand per the standard, the network of a run in bursts
equal to a per-task producer, and `hilbench run --can-log` in every format decoding (cantools, asammdf's
extract_bus_logging) to the run's recorded values within one bit; DM1 received by can-j1939."""

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from server.sim.ecu.dm import Dm1Sender
from server.sim.ecu.faults import DtcRecord
from server.sim.ecu.j1939 import VEHICLE_DBC_PATH, parse_id, vehicle_dbc
from server.sim.ecu.vehicle_network import VehicleNetwork
from server.sim.loop.closed_loop import loop_signal_names
from server.sim.scenarios.can_log import CanLog, RunBusLog, read_can_log
from server.sim.scenarios.recording import read_recording
from server.sim.trucks.params import AMBIENT_PRESSURE_BAR
from server.sim.trucks.presets import load_truck

PROFILE = str(Path(__file__).parent / "profiles" / "ecu_shift_cruise_fault.yaml")
TRUCK = "v8_420kw_40t"
# message -> (PGN, priority, source address, destination or None, cycle ms), from J1939-71
STANDARD = {"EEC1": (61444, 3, 0, None, 10), "EEC2": (61443, 3, 0, None, 50),
            "EEC3": (65247, 6, 0, None, 250),
            "CCVS1": (65265, 6, 0, None, 100), "LFE1": (65266, 6, 0, None, 100),
            "ET1": (65262, 6, 0, None, 1000), "IC1": (65270, 6, 0, None, 500),
            "ETC1": (61442, 3, 3, None, 10), "ETC2": (61445, 6, 3, None, 100), "TSC1_TE": (0, 3, 3, 0, 10),
            "EBC1": (61441, 6, 11, None, 100), "ERC1_RD": (61440, 6, 16, None, 100),
            "ERC1_ER": (61440, 6, 15, None, 100), "DM1": (65226, 6, 0, None, 1000)}


def synthetic_rows(names: tuple[str, ...], seconds: float = 10.0) -> np.ndarray:
    """Rows of a loop's columns every 10 ms with values moving through their ranges (and a shift)."""
    t = np.round(np.arange(0.0, seconds + 1e-9, 0.01), 2)
    rows = np.zeros((t.size, len(names)))
    wave = 0.5 + 0.5 * np.sin(t)
    columns = {"time_s": t, "engine_speed_measured_rpm": 600 + 1400 * wave,
               "engine_mean_torque_nm": 2500 * wave,
               "torque_demand_nm": 2400 * wave, "pedal": wave, "vehicle_speed_kmh": 85 * wave,
               "cruise_set_kmh": np.where(t > 5, 80.0, 0.0), "speed_limit_kmh": 85.0, "brake": 1 - wave,
               "clutch": 1.0, "clutch_locked": 1.0, "fuel_rate_gph": 60000 * wave,
               "charge_air_pressure_bar": 1.013 + 2.0 * wave, "gear": np.where((t > 4) & (t < 4.5), 0, 12),
               "gearbox_input_speed_rpm": 600 + 1400 * wave, "retarder_torque_nm": 3000 * (1 - wave),
               "retarder_request": 1 - wave, "engine_brake_torque_nm": 0.0, "engine_brake_request": 0.0,
               "limp_home": np.where(t > 8, 1.0, 0.0)}
    for name, value in columns.items():
        rows[:, names.index(name)] = value
    return rows


def test_the_vehicle_dbc_has_the_standard_ids_and_rates_in_cantools_and_canmatrix():
    import canmatrix.formats
    import cantools

    database = cantools.database.load_file(str(VEHICLE_DBC_PATH))
    matrix = canmatrix.formats.loadp_flat(str(VEHICLE_DBC_PATH))
    frames = {f.name: f for f in matrix.frames}
    assert {m.name for m in database.messages} == set(STANDARD)
    for message in database.messages:
        pgn, priority, source, destination, cycle_ms = STANDARD[message.name]
        unpacked = cantools.j1939.frame_id_unpack(message.frame_id)
        assert message.is_extended_frame and message.protocol == "j1939"
        assert (unpacked.priority, unpacked.source_address) == (priority, source)
        assert message.cycle_time == cycle_ms
        assert cantools.j1939.pgn_from_frame_id(message.frame_id) == pgn
        ours = parse_id(message.frame_id)
        assert (ours.pgn, ours.priority, ours.source) == (pgn, priority, source)
        if destination is not None:
            assert unpacked.pdu_specific == destination == ours.destination
        other = frames[message.name]
        assert other.arbitration_id.pgn == pgn and other.arbitration_id.j1939_source == source
        assert int(other.attributes["GenMsgCycleTime"]) == cycle_ms


def test_frames_decode_by_hand_with_the_standards_scalings():
    names = loop_signal_names(8)
    rows = synthetic_rows(names, 0.0)
    values = {"engine_speed_measured_rpm": 1234.5, "vehicle_speed_kmh": 61.25, "fuel_rate_gph": 41600.0,
              "charge_air_pressure_bar": 2.513, "gear": 11, "pedal": 0.5}
    for name, value in values.items():
        rows[0, names.index(name)] = value
    frames = VehicleNetwork(load_truck(TRUCK), names, 0.01).frames(rows)
    data = {parse_id(int(i)).pgn: bytes(d) for i, d in zip(frames.can_id, frames.data, strict=True)}
    assert int.from_bytes(data[61444][3:5], "little") * 0.125 == 1234.5  # EEC1 bytes 4-5, SPN 190
    assert int.from_bytes(data[65265][1:3], "little") / 256 == 61.25  # CCVS1 bytes 2-3, SPN 84
    assert int.from_bytes(data[65266][0:2], "little") * 0.05 == pytest.approx(50.0)  # LFE1, SPN 183, l/h
    assert data[65270][1] * 2 == 150  # IC1 byte 2, SPN 102: boost (gauge) kPa
    assert data[61445][3] - 125 == 11  # ETC2 byte 4, SPN 523: current gear
    assert data[61443][1] * 0.4 == pytest.approx(50.0)  # EEC2 byte 2, SPN 91
    assert data[65262][0] - 40 == 85  # ET1 byte 1, SPN 110
    assert data[65265][7] == 0xFF  # bits no signal uses are sent as 1s


def test_the_network_in_bursts_is_what_a_per_task_producer_sends(tmp_path):
    """Whole run at once against one task at a time: the same frames, bytes and timestamps (DM1 included,
    a BAM crossing task boundaries)."""
    names = loop_signal_names(8)
    rows = synthetic_rows(names)
    records = [DtcRecord("P0203", "cyl3", "circuit_open", 1.61, 3.08),
               DtcRecord("P2138", "pedal", "cross_check", 8.55, 9.05),
               DtcRecord("P2127", "pedal_redundant", "range_low", 8.55, 9.05)]
    truck = load_truck(TRUCK)
    logs = []
    for split in (rows.shape[0], 1, 7):
        path = tmp_path / f"split{split}.csv"
        log = RunBusLog(path, truck, names, 0.01, dtcs=lambda: records)
        for start in range(0, rows.shape[0], split):
            log.write(rows[start:start + split])
        log.close()
        logs.append(path.read_text())
    assert logs[0] == logs[1] == logs[2]
    frames = read_can_log(tmp_path / "split1.csv")
    names_by_id = {m.frame_id: m.name for m in vehicle_dbc().database.messages}
    for name, (_pgn, _priority, _source, _destination, cycle_ms) in STANDARD.items():
        can_id = next(i for i, n in names_by_id.items() if n == name)
        stamps = frames.time_s[frames.can_id == can_id]
        if name in ("TSC1_TE", "DM1"):
            continue
        assert np.allclose(np.diff(stamps), cycle_ms / 1000.0), name
    tsc1 = frames.time_s[frames.can_id == 0x0C000003]
    assert tsc1.min() > 4.0 and tsc1.max() < 4.5  # only while the gearbox shifts


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".trc", ".csv", ".log", ".mf4"])
def test_each_log_format_gives_back_the_frames_and_times(tmp_path, suffix):
    names = loop_signal_names(8)
    frames = VehicleNetwork(load_truck(TRUCK), names, 0.01).frames(synthetic_rows(names, 2.0))
    log = CanLog(tmp_path / f"bus{suffix}")
    log.write(frames)
    log.close()
    back = read_can_log(tmp_path / f"bus{suffix}")
    assert np.array_equal(back.can_id, frames.can_id) and np.array_equal(back.data, frames.data)
    assert np.allclose(back.time_s, frames.time_s, atol=2e-6)  # .trc keeps 0.1 us, .blf 1 ns


def test_a_bad_can_log_path_is_one_line_and_exit_2(tmp_path):
    result = subprocess.run([sys.executable, "-m", "server", "run", PROFILE, "--can-log",
                             str(tmp_path / "x.txt")], capture_output=True, text=True, timeout=300)
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "--can-log must end in one of" in result.stderr


@pytest.fixture(scope="module")
def logged_run(tmp_path_factory):
    """The ECU boundary's 10 s profile (shifts, cruise control, an injector and two pedal-track faults) run
    through `hilbench run --out --can-log` once per log format."""
    folder = tmp_path_factory.mktemp("logged_run")
    runs = {}

    def run(suffix: str):
        if suffix not in runs:
            out, log = folder / f"run{suffix}.csv", folder / f"bus{suffix}"
            result = subprocess.run([sys.executable, "-m", "server", "run", PROFILE, "--out", str(out),
                                     "--can-log", str(log)], capture_output=True, text=True, timeout=900)
            assert result.returncode == 0, result.stderr
            runs[suffix] = (read_recording(out), log)
        return runs[suffix]
    return run


def expected_at(recording, stamps: np.ndarray) -> dict[str, np.ndarray]:
    """The recorded values the frames carry, at the frames' instants."""
    index = np.searchsorted(recording.time_s, stamps - 1e-9)
    assert np.allclose(recording.time_s[index], stamps)
    s = {k: v[index] for k, v in recording.signals.items()}
    return {"EngineSpeed": s["engine_speed_measured_rpm"], "WheelBasedVehicleSpeed": s["vehicle_speed_kmh"],
            "EngineFuelRate": s["fuel_rate_gph"] / 832.0,
            "EngIntakeManifold1Press": np.maximum(s["charge_air_pressure_bar"] - AMBIENT_PRESSURE_BAR, 0)
            * 100,
            "TransCurrentGear": s["gear"]}


BIT = {"EngineSpeed": ("EEC1", 0.125), "WheelBasedVehicleSpeed": ("CCVS1", 1 / 256),
       "EngineFuelRate": ("LFE1", 0.05), "EngIntakeManifold1Press": ("IC1", 2.0),
       "TransCurrentGear": ("ETC2", 1)}


@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".blf", ".asc", ".mf4"])
def test_the_logged_bus_decodes_with_cantools_to_the_recorded_values(logged_run, suffix):
    recording, log = logged_run(suffix)
    frames = read_can_log(log)
    database = vehicle_dbc().database
    decoded: dict[str, list] = {name: [] for name in BIT}
    known = {m.frame_id for m in database.messages}
    for t, can_id, data in zip(frames.time_s, frames.can_id, frames.data, strict=True):
        if int(can_id) not in known:  # TP.CM and TP.DT of a DM1 BAM
            continue
        message = database.get_message_by_frame_id(int(can_id))
        for signal, (name, _bit) in BIT.items():
            if message.name == name:
                decoded[signal].append((t, message.decode(bytes(data))[signal]))
    for signal, (_name, bit) in BIT.items():
        stamps, values = np.array(decoded[signal]).T
        assert len(stamps) >= 20
        want = expected_at(recording, stamps)[signal]
        assert np.all(np.abs(values - want) <= bit), signal
    gears = np.array(decoded["TransCurrentGear"])[:, 1]
    assert 0 in gears and len(set(gears)) >= 3  # shifts are on the bus


@pytest.mark.slow
def test_asammdf_extract_bus_logging_decodes_the_mdf4_log_to_the_recorded_values(logged_run):
    from asammdf import MDF

    recording, log = logged_run(".mf4")
    with MDF(log) as mdf:
        extracted = mdf.extract_bus_logging({"CAN": [(str(VEHICLE_DBC_PATH), 0)]})
        for signal, (name, bit) in BIT.items():
            decoded = extracted.get(f"{name}.{signal}")
            assert len(decoded.timestamps) >= 20
            want = expected_at(recording, decoded.timestamps)[signal]
            assert np.all(np.abs(decoded.samples - want) <= bit), signal


@pytest.mark.slow
def test_can_j1939_receives_dm1_with_the_spn_and_fmi_of_the_injected_faults(logged_run):
    """The run's log played onto a python-can virtual bus; can-j1939, an independent J1939 stack, receives
    DM1 through its own transport-protocol code: the open injector (SPN 653 FMI 5, MIL and amber), then the
    two pedal-track DTCs together in one BAM (SPN 91 FMI 2, SPN 29 FMI 4), then none."""
    import can
    import j1939

    _recording, log = logged_run(".blf")
    channel = f"hilbench-j1939-{time.monotonic_ns()}"
    ecu = j1939.ElectronicControlUnit()
    ecu.connect(interface="virtual", channel=channel)
    name = j1939.Name(arbitrary_address_capable=0, industry_group=j1939.Name.IndustryGroup.OnHighway,
                      vehicle_system_instance=0, vehicle_system=0, function=130, function_instance=0,
                      ecu_instance=0, manufacturer_code=666, identity_number=4711)
    tester = j1939.ControllerApplication(name, 249)  # an off-board diagnostic tool
    ecu.add_ca(controller_application=tester)
    received, lock = [], threading.Lock()

    def on_dm1(source, lamps, dtcs, _timestamp):
        with lock:
            received.append((source, dict(lamps), [(d["spn"], d["fmi"], d["oc"]) for d in dtcs]))

    dm1 = j1939.Dm1(tester)
    dm1.subscribe(on_dm1)
    tester.start()
    bench = can.Bus(interface="virtual", channel=channel)
    try:
        deadline = time.monotonic() + 5
        while tester.state != j1939.ControllerApplication.State.NORMAL and time.monotonic() < deadline:
            time.sleep(0.05)
        for message in can.LogReader(str(log)):
            bench.send(message)
            if parse_id(message.arbitration_id).pgn == 60160:
                time.sleep(0.002)  # keep TP.DT packets apart as a bus would
        time.sleep(1.0)
    finally:
        bench.shutdown()
        tester.stop()
        ecu.disconnect()
    dtc_lists = [dtcs for source, _lamps, dtcs in received if source == 0]
    assert (653, 5, 1) in [d for dtcs in dtc_lists for d in dtcs]
    both = [dtcs for dtcs in dtc_lists if len(dtcs) == 2]
    assert both and {(spn, fmi) for spn, fmi, _oc in both[0]} == {(91, 2), (29, 4)}
    injector = next(lamps for source, lamps, dtcs in received if dtcs and dtcs[0][0] == 653)
    assert injector["mil"] == j1939.DtcLamp.ON and injector["awl"] == j1939.DtcLamp.ON
    assert dtc_lists[-1] == [(0, 0, 0)]  # no active DTC at the end


def test_dm1_is_sent_every_second_and_on_change():
    records = [DtcRecord("P0203", "cyl3", "circuit_open", 1.61, 3.08)]
    t = np.round(np.arange(0, 501) * 0.01, 2)
    frames = Dm1Sender(lambda: records).frames(t, np.zeros(t.size))
    assert [f[0] for f in frames] == [0.0, 1.0, 1.61, 2.0, 3.0, 3.08, 4.0, 5.0]
    assert frames[2][2][2:6] == bytes([653 & 0xFF, 653 >> 8, 5, 1])  # SPN 653, FMI 5, occurrence 1


def test_the_bus_load_figure_counts_the_frames_the_network_sends():
    from server.sim.ecu.j1939 import vehicle_network_load

    names = loop_signal_names(8)
    rows = synthetic_rows(names)
    rows[:, names.index("gear")] = 12  # no shift: no TSC1
    frames = VehicleNetwork(load_truck(TRUCK), names, 0.01).frames(rows[:-1])  # 10 s: 0 .. 9.99 s
    load = vehicle_network_load()
    assert len(frames) / 10.0 == load["steady"]["frames_per_s"] - 1.0  # all but DM1 (the diagnostics')
    assert load["steady"]["percent_of_250k"] == pytest.approx(load["steady"]["frames_per_s"] * 131 / 2500)


@pytest.mark.slow
def test_with_a_process_fmr_the_bench_logs_the_restbus_only(tmp_path):
    """The engine side (EEC1, CCVS1, ..., DM1) is the FMR's to send; the bench sends the restbus."""
    log = tmp_path / "bus.asc"
    result = subprocess.run([sys.executable, "-m", "server", "run", PROFILE, "--ecu", "process", "--lockstep",
                             "--duration", "1", "--can-log", str(log)], capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 0, result.stderr
    database = vehicle_dbc().database
    sent = {database.get_message_by_frame_id(int(i)).name for i in read_can_log(log).can_id}
    assert sent == {"ETC1", "ETC2", "EBC1", "ERC1_RD"}


def test_requests_answered_as_j1939_21_asks():
    """DM2 of two DTCs as a BAM to global after the DM1 BAM under way; a global DM11 clears without an
    acknowledgement; DM3 empties DM2; a global request nobody supplies is not NACKed but counted."""
    from server.sim.ecu.dm_requests import RequestResponder

    records = [DtcRecord("P0203", "cyl3", "circuit_open", 0.5, 1.0),
               DtcRecord("P2138", "pedal", "cross_check", 0.6, 1.2),
               DtcRecord("P2127", "pedal_redundant", "range_low", 1.5, None),
               DtcRecord("P0113", "coolant_temperature_degc", "range_high", 1.5, None)]
    dm1 = Dm1Sender(lambda: records)
    t = np.round(np.arange(0, 151) * 0.01, 2)
    dm1.frames(t, np.zeros(t.size))  # two DTCs from 1.5 s: a DM1 BAM, packets at 1.55 and 1.6 s
    supplied = {0: {65226: 0x18FECA00, 61444: 0x0CF00400}, 3: {61445: 0x18F00503}}
    responder = RequestResponder(supplied, {61444, 61445, 65226}, lambda: records, lambda: False, dm1)

    def request(pgn: int, destination: int, time_s: float = 1.5):
        data = bytes([pgn & 0xFF, pgn >> 8 & 0xFF, pgn >> 16])
        return responder.receive(time_s, 0x18EA0000 | destination << 8 | 249, data)

    dm2 = request(65227, 0).frames
    assert [f[1] for f in dm2] == [0x1CECFF00, 0x1CEBFF00, 0x1CEBFF00]  # TP.CM BAM, 2 TP.DT, to global
    assert dm2[0][0] == pytest.approx(1.65) and dm2[0][2][5:8] == bytes([0xCB, 0xFE, 0x00])  # after DM1's
    payload = b"".join(f[2][1:] for f in dm2[1:])[:10]
    assert payload[2:5] == bytes([653 & 0xFF, 653 >> 8, 5]) and payload[6:9] == bytes([91, 0, 2])
    assert dm1.busy_until_s == pytest.approx(1.8)  # the next DM1 waits for this BAM
    clear = request(65235, 255)
    assert clear.clear_active and clear.requester == 249 and clear.frames == []
    assert request(65228, 0).frames[0][2][0] == 0  # DM3 to the engine: acknowledged
    assert request(65227, 0, 1.6).frames[0][2][2:6] == bytes(4)  # DM2 empty after DM3
    assert request(65259, 255).frames == [] and responder.unexpected["unsupported_request"] == 1
    nack = request(65259, 3).frames
    assert nack[0][1] == 0x18E8FF03 and nack[0][2][0] == 1 and nack[0][2][4] == 249  # NACK from the gearbox


def test_any_frame_is_counted_never_a_failure():
    """Random identifiers (11 and 29 bits), lengths 0..8 and bytes: each is answered or counted."""
    from server.sim.ecu.dm_requests import RequestResponder

    dm1 = Dm1Sender(lambda: [])
    responder = RequestResponder({0: {65226: 0x18FECA00}, 3: {61445: 0x18F00503}}, {61445, 65226},
                                 lambda: [], lambda: False, dm1)
    rng = np.random.default_rng(7)
    for _ in range(3000):
        extended = bool(rng.integers(2))
        can_id = int(rng.integers(1 << 29 if extended else 1 << 11))
        data = rng.integers(256, size=int(rng.integers(9)), dtype=np.uint8).tobytes()
        for _t, frame_id, payload in responder.receive(1.0, can_id, data, extended).frames:
            assert frame_id < 1 << 29 and len(payload) == 8
    figures = responder.figures()
    assert figures["received"] == 3000 and figures["unexpected"]["standard_id"] > 1000
    assert figures["unexpected"]["unknown_pgn"] > 1000 and len(figures["recent_unexpected"]) == 20


def test_hilbench_run_puts_the_network_on_a_live_bus_and_a_bad_one_is_one_line(tmp_path, capsys):
    """`hilbench run --vehicle-bus INTERFACE:CHANNEL` (python-can's virtual bus here, so another node in this
    process gets every frame): the node receives the run's network (EEC1 every 10 ms of the run, with the
    engine speed the recording has) and the JSON counts what was sent; a bus that is not
    INTERFACE:CHANNEL is one line and exit status 2."""
    import json

    import can

    from server.cli import main

    channel = f"hilbench-cli-{time.monotonic_ns()}"
    out = tmp_path / "run.csv"
    with can.Bus(interface="virtual", channel=channel) as node:
        status = main(["run", PROFILE, "--duration", "2", "--out", str(out), "--vehicle-bus",
                       f"virtual:{channel}", "--json"])
        received = list(iter(lambda: node.recv(timeout=0.0), None))
    assert status in (0, 1)
    figures = json.loads(capsys.readouterr().out)["vehicle_bus"]
    assert figures["interface"] == "virtual" and figures["sent"] == len(received) > 0
    dbc = vehicle_dbc()
    eec1 = [m for m in received if m.arbitration_id == dbc.layouts["EEC1"].can_id]
    assert len(eec1) == 201  # the rows of the 10 ms tasks from 0 to 2 s
    speed = dbc.decode(eec1[-1].arbitration_id, eec1[-1].data)[1]["EngineSpeed"]
    assert abs(speed - read_recording(out).signals["engine_speed_measured_rpm"][-1]) <= 0.125
    try:
        status = main(["run", PROFILE, "--vehicle-bus", "udp_multicast"])
    except SystemExit as exc:
        status = exc.code
    error = capsys.readouterr().err
    assert status == 2 and error.strip().count("\n") == 0
    assert "--vehicle-bus must be INTERFACE:CHANNEL" in error
