"""The FMR in a process of its own on python-can's udp_multicast: lockstep equals builtin bit for bit through
`hilbench run`, python-can's own logger records the run's frames and they decode with the bench's DBCs (the
transmission's ETC2 and TSC1 with the J1939 one), and
bad ECU options are one line and exit status 2."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from server.sim.ecu.boundary import fresh_channel, udp_group_port

PROFILE = str(Path(__file__).parent / "profiles" / "ecu_shift_cruise_fault.yaml")
ECU_DIR = Path(__file__).parents[1] / "server" / "sim" / "ecu"


def hilbench(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "server", *args], capture_output=True, text=True,
                          timeout=timeout)


def one_line_error(result, *needles: str) -> None:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    for needle in needles:
        assert needle in lines[0]


@pytest.mark.slow
def test_lockstep_process_run_equals_the_builtin_run_bit_for_bit(tmp_path):
    """Shifts, cruise control, an injector and a pedal-track fault: the same recording (every value at full
    precision), the same DTCs and fault events, the same final state."""
    runs = {}
    for kind, extra in (("builtin", ()), ("process", ("--lockstep",))):
        out = tmp_path / f"{kind}.csv"
        result = hilbench("run", PROFILE, "--ecu", kind, *extra, "--out", str(out), "--json")
        assert result.returncode == 0, result.stderr
        runs[kind] = (json.loads(result.stdout), out.read_text(), Path(f"{out}.json").read_text())
    (builtin, builtin_csv, builtin_events), (process, process_csv, process_events) = runs.values()
    assert process_csv == builtin_csv
    assert process_events == builtin_events
    assert process["dtcs"] == builtin["dtcs"] and process["faults"] == builtin["faults"]
    assert process["final"] == builtin["final"]
    assert {d["code"] for d in builtin["dtcs"]} >= {"P0203", "P2127"}  # the run has both faults in it
    assert builtin["final"]["gear"] != 14.0  # it shifted
    link = process["ecu"]["link"]
    assert process["ecu"]["kind"] == "process" and process["ecu"]["lockstep"] is True
    assert link["tasks"] == 1000 and link["frames_missing"] == 0


@pytest.mark.slow
def test_python_can_logger_records_the_run_and_the_log_decodes_with_the_bench_dbcs(tmp_path):
    import can
    import cantools

    channel = fresh_channel("udp_multicast")
    group, port = udp_group_port(channel)
    log = tmp_path / "run.asc"
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "udp_multicast", "-c", group,
                               "--bus-kwargs", f"port={port}", "-f", str(log)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(3.0)  # the logger joins the group
        result = hilbench("run", PROFILE, "--ecu", "process", "--lockstep", "--can-channel", channel,
                          "--duration", "1", "--json")
        assert result.returncode == 0, result.stderr
        time.sleep(0.5)
    finally:
        logger.send_signal(signal.SIGINT)
        logger.wait(timeout=30)
    databases = [cantools.database.load_file(str(ECU_DIR / name))
                 for name in ("truck.dbc", "hil_io.dbc", "j1939_vehicle.dbc")]
    names: dict[str, int] = {}
    for message in can.LogReader(str(log)):
        decoded = [db for db in databases if message.arbitration_id in {m.frame_id for m in db.messages}]
        assert decoded, f"frame id {message.arbitration_id:#x} is in neither DBC"
        spec = decoded[0].get_message_by_frame_id(message.arbitration_id)
        values = spec.decode(bytes(message.data))
        names[spec.name] = names.get(spec.name, 0) + 1
        if spec.name == "HIL_Inputs":
            assert 0.0 <= values["pedal_track1_v"] <= 5.0
    assert names["HIL_Time"] == 100  # a time frame per 10 ms task
    assert names["ETC2"] == 10  # the transmission's gear every 100 ms (TSC1 only while it shifts)
    assert names["FMR_EngineRequest"] == 100 and names["HIL_FmrStatus"] == 100
    assert names["PLD_EngineState"] >= 99


def test_the_bench_io_codec_packs_what_cantools_decodes_from_hil_io_dbc():
    """The bench's own bit layouts against cantools on the DBC, both ways, and a raw value too wide for its
    signal refused by name."""
    import cantools

    from server.errors import UserInputError
    from server.sim.ecu.hil_io import INPUTS, STATUS, HilIo

    hil = HilIo()
    database = cantools.database.load_file(str(ECU_DIR / "hil_io.dbc"))
    inputs = (4095, 1, 2048, 1, 0, 17, 3, 250)
    decoded = database.get_message_by_name(INPUTS).decode(hil.pack(INPUTS, inputs), scaling=False)
    assert tuple(decoded.values()) == inputs
    status = {"step": 4_000_000_000, "cruise_state": 2, "speed_limited": 1, "limp_home": 0,
              "active_dtc_count": 7, "measured_mask": 0b10101, "input_age_ms": 2047}
    data = database.get_message_by_name(STATUS).encode(status, scaling=False)
    assert hil.unpack(hil.ids[STATUS], data) == tuple(status.values())
    assert hil.unpack_double(hil.pack_double(-1234.5678)) == -1234.5678
    with pytest.raises(UserInputError, match="HIL_Inputs.cruise_buttons must be a raw value within"):
        hil.pack(INPUTS, (0, 0, 0, 0, 0, 32, 0, 0))


@pytest.mark.parametrize(("args", "needles"), [
    (("run", PROFILE, "--ecu", "process", "--can-interface", "carrier-pigeon"),
     ("--can-interface", "udp_multicast")),
    (("run", PROFILE, "--ecu", "process", "--can-channel", "10.1.2.3:5000"),
     ("--can-channel", "GROUP[:PORT]")),
    (("run", PROFILE, "--lockstep"), ("--lockstep", "builtin")),
    (("run", PROFILE, "--ecu", "external"), ("--can-interface",)),
    (("run", "open_loop_full_load", "--ecu", "process"), ("--ecu process", "closed-loop")),
    (("ecu", "fmr", "--can-interface", "nope"), ("--can-interface", "udp_multicast")),
    (("ecu", "fmr", "--can-interface", "udp_multicast", "--can-channel", "10.0.0.1"),
     ("--can-channel", "GROUP[:PORT]")),
])
def test_bad_ecu_options_are_one_line_and_exit_2(capsys, args, needles):
    from server.cli import main

    try:
        status = main(list(args))
    except SystemExit as exc:  # argparse's own errors
        status = exc.code
    one_line_error(subprocess.CompletedProcess(args, status, "", capsys.readouterr().err), *needles)


@pytest.mark.slow
def test_an_external_fmr_that_never_answers_is_a_silent_bus_at_start():
    result = hilbench("run", PROFILE, "--ecu", "external", "--lockstep", "--can-interface", "udp_multicast",
                      "--can-channel", fresh_channel("udp_multicast"), "--duration", "1")
    one_line_error(result, "--ecu external", "silent at start")


def _fmr_child(parent: int) -> int | None:
    """The pid of the `ecu fmr` process `parent` started, if it runs."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == parent and " ecu fmr " in command:
            return int(entry.name)
    return None


@pytest.mark.slow
def test_killing_the_fmr_process_in_real_time_sets_the_dtc_and_safe_fuelling_and_a_new_one_heals_it(tmp_path):
    """Free-running on the wall clock: the FMR process killed mid-run, the PLD detects the silence within
    the DBC timeout (plus one task), sets U1001 and fuels for idle only; an FMR process started by hand on
    the same channel brings the requests back and heals the DTC; the bench ran on throughout."""
    import csv

    from server.sim.ecu.boundary import open_can_bus

    channel = fresh_channel("udp_multicast")
    out = tmp_path / "run.csv"
    bench = subprocess.Popen([sys.executable, "-m", "server", "run", "cruise_control_gradient", "--ecu",
                              "process", "--can-channel", channel, "--duration", "35", "--out", str(out),
                              "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    replacement = None
    try:
        listener = open_can_bus("udp_multicast", channel)
        try:  # the run goes once the bench's time frames are on the bus
            while (message := listener.recv(timeout=600)) is not None and message.arbitration_id != 0x10:
                pass
        finally:
            listener.shutdown()
        time.sleep(3.0)
        child = _fmr_child(bench.pid)
        assert child is not None
        subprocess.run(["kill", "-9", str(child)], check=True)
        replacement = subprocess.Popen([sys.executable, "-m", "server", "ecu", "fmr", "--can-interface",
                                        "udp_multicast", "--can-channel", channel],
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        stdout, stderr = bench.communicate(timeout=600)
    finally:
        for process in (bench, replacement):
            if process is not None and process.poll() is None:
                process.kill()
                process.wait()
    assert bench.returncode in (0, 1), stderr  # expectations may fail: the cruise control was lost a while
    summary = json.loads(stdout)
    (silence,) = summary["ecu"]["silences"]
    assert silence["detected_s"] - silence["last_request_s"] <= silence["timeout_s"] + 0.01 + 1e-9
    assert silence["resumed_s"] is not None
    (dtc,) = [d for d in summary["dtcs"] if d["code"] == "U1001"]
    assert dtc["set_time_s"] == silence["detected_s"] and dtc["clear_time_s"] == silence["resumed_s"]
    with out.open() as handle:
        rows = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(handle)]
    silent = [r for r in rows if silence["detected_s"] < r["time_s"] < silence["resumed_s"]]
    after = [r for r in rows if r["time_s"] > silence["resumed_s"] + 0.5]
    assert silent and after
    assert max(r["torque_demand_nm"] for r in silent) == 0.0  # no FMR decision holds
    assert max(r["injection_quantity_mg"] for r in silent) <= 40.0  # idle fuelling at most
    assert max(abs(r["torque_demand_nm"]) for r in after) > 0.0  # the new FMR's requests are back


@pytest.mark.slow
def test_can_player_replaying_a_log_is_an_external_fmr_the_engine_follows(tmp_path):
    """A recorded bus as the stimulus: the bench's own --can-log of a run (the J1939 network, which the bench
    does not expect from an FMR) merged with a vehicle unit's torque requests (FMR_EngineRequest, 10 ms, a
    step from 300 to 1000 Nm), replayed by `python -m can.player` onto a free-running `--ecu external` run:
    the recorded torque demand is the replayed one, the engine's torque follows it in gear, and the J1939
    frames are counted by id, never a crash."""
    import csv

    import can
    import cantools

    from server.sim.ecu.boundary import open_can_bus

    j1939_log = tmp_path / "network.asc"
    result = hilbench("run", PROFILE, "--duration", "6", "--can-log", str(j1939_log))
    assert result.returncode in (0, 1), result.stderr
    request = cantools.database.load_file(str(ECU_DIR / "truck.dbc")).get_message_by_name("FMR_EngineRequest")
    frames = [m for m in can.LogReader(str(j1939_log)) if m.timestamp < 6.0]
    for k in range(600):
        data = request.encode({"torque_demand_nm": 300.0 if k < 300 else 1000.0,
                               "engine_speed_reference_rpm": 0, "engine_brake_request": 0,
                               "retarder_request": 0, "torque_reduction_request": 0,
                               "request_counter": k % 16})
        frames.append(can.Message(timestamp=k * 0.01 + 0.001, arbitration_id=request.frame_id, data=data,
                                  is_extended_id=False))
    replay = tmp_path / "replay.asc"
    with can.Logger(str(replay)) as writer:
        for message in sorted(frames, key=lambda m: m.timestamp):
            writer.on_message_received(message)

    profile = tmp_path / "flat.yaml"
    profile.write_text("name: flat\ntruck: v8_420kw_40t\ncycle: [[0, 60, 0], [30, 60, 0]]\n"
                       "initial: {vehicle_speed_kmh: 60, gear: 14}\nduration_s: 12\nseed: 1\n")
    channel = fresh_channel("udp_multicast")
    group, port = udp_group_port(channel)
    out = tmp_path / "run.csv"
    listener = open_can_bus("udp_multicast", channel)
    bench = subprocess.Popen([sys.executable, "-m", "server", "run", str(profile), "--ecu", "external",
                              "--can-interface", "udp_multicast", "--can-channel", channel, "--out", str(out),
                              "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        try:  # the run goes once the bench's time frames are on the bus
            while (message := listener.recv(timeout=600)) is not None and message.arbitration_id != 0x10:
                pass
        finally:
            listener.shutdown()
        player = subprocess.run([sys.executable, "-m", "can.player", "--bus-kwargs", f"port={port}", "-i",
                                 "udp_multicast", "-c", group, str(replay)], capture_output=True, text=True,
                                timeout=120)
        assert player.returncode == 0, player.stderr
        stdout, stderr = bench.communicate(timeout=600)
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.wait()
    assert bench.returncode in (0, 1), stderr
    link = json.loads(stdout)["ecu"]["link"]
    assert link["frames_unexpected"] > 0 and "0xcf00400x" in link["unexpected_ids"]  # EEC1 from engine #1
    with out.open() as handle:
        rows = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(handle)]
    for demand_nm in (300.0, 1000.0):
        phase = [r for r in rows if r["torque_demand_nm"] == demand_nm]
        assert len(phase) > 200, demand_nm  # close to 3 s of the 10 ms tasks
        # settled, up to the bench driver's next shift (in neutral the engine runs up to its end-speed
        # governor, which takes the torque back as a real engine's does)
        after = [r for r in phase if r["time_s"] > phase[0]["time_s"] + 0.5]
        held = [r["engine_mean_torque_nm"] for r in after[:next(
            (k for k, r in enumerate(after) if r["gear"] != after[0]["gear"]), len(after))]]
        assert len(held) > 30 and abs(np.mean(held) - demand_nm) < 0.05 * demand_nm, (demand_nm, held)


@pytest.mark.slow
def test_a_profile_tuning_the_fmr_of_a_process_run_is_refused_and_leaves_no_fmr_process(tmp_path):
    import os

    from server.errors import UserInputError
    from server.sim.ecu.boundary import EcuSpec
    from server.sim.scenarios.profiles import build_loop, load_drive_profile

    profile = tmp_path / "tuned_fmr.yaml"
    profile.write_text(Path(PROFILE).read_text() + "params: {speed_limit_kmh: 80}\n")
    ecu = EcuSpec("process", "udp_multicast", fresh_channel("udp_multicast"), lockstep=True)
    with pytest.raises(UserInputError, match="speed_limit_kmh is the FMR's"):
        build_loop(load_drive_profile(str(profile)), ecu=ecu)
    assert _fmr_child(os.getpid()) is None  # the refused loop ended the FMR process it had started


@pytest.mark.slow
def test_a_process_runs_a2l_describes_what_the_bench_holds_without_the_fmrs_parameters(tmp_path):
    pya2l = pytest.importorskip("pya2l")
    from pya2l import model
    from pya2l.api.validate import Validator

    from server.sim.ecu.boundary import EcuSpec
    from server.sim.loop import tuning
    from server.sim.scenarios.profiles import build_loop, load_drive_profile
    from server.xcp.a2l import a2l_text
    from server.xcp.description import describe
    from server.xcp.memory import MemoryMap

    ecu = EcuSpec("process", "udp_multicast", fresh_channel("udp_multicast"), lockstep=True)
    loop = build_loop(load_drive_profile(PROFILE), ecu=ecu)
    try:
        description = describe(loop)
    finally:
        loop.close()
    held = set(description.params) | {t.name for t in description.tables}
    assert held == ({p.name for p in tuning.CATALOGUE} | set(tuning.TABLES_BY_NAME)) - tuning.FMR_OWNED
    assert description.name.endswith("_fmr_process")
    path = tmp_path / "process.a2l"
    path.write_text(a2l_text(description))
    session = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR")
    validator = Validator(session)
    validator()
    assert [d.text for d in validator.diagnostics] == []
    memory = MemoryMap(description)
    found = {c.name: c.address for c in session.query(model.Characteristic).all()}
    session.close()  # in this thread: SQLite's objects may not be closed from another
    assert found == {name: memory.params[name].address for name in description.params} | \
        {t.name: memory.tables[t.name].address for t in description.tables}
