"""The service's J1939 vehicle network. It logs the bus of every run beside its recording: `GET
/api/runs/{id}/can` as MDF4 bus logging (asammdf's extract_bus_logging decodes it), BLF or ASC, whose
engine speed is the recording's. On a live bus (J1939-73 / J1939-21 on request): can-j1939, an independent
J1939 stack, on the same python-can bus as a running run receives DM1 with an injected fault's SPN and
FMI through its own transport-protocol code, clears the DTC with DM11 (the cockpit's command path:
stamped, in the command log, repeated by replay) and reads it back in DM2; frames the bench does not
expect are counted and shown in /api/state, the run going on."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from conftest import issued, service_client

from server.service.registry import RunRegistry
from server.service.replay import replay_run
from server.sim.ecu.dm import PGN_ACKNOWLEDGEMENT, PGN_DM2, PGN_DM11
from server.sim.ecu.j1939 import VEHICLE_DBC_PATH, vehicle_dbc
from server.sim.scenarios.can_log import read_can_log
from server.sim.scenarios.recording import read_recording

A: dict[str, str] = {}  # alice's X-Client-Id, issued once the service is up


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    folder = tmp_path_factory.mktemp("service")
    with service_client(folder) as client:
        A.update(issued(client, "alice"))
        client.folder = folder
        yield client


def test_a_runs_bus_downloads_as_mf4_blf_and_asc_and_decodes_to_its_recording(api, tmp_path):
    from asammdf import MDF

    run_id = api.post("/api/sim/start", json={"mode": "paused"}, headers=A).json()["run_id"]
    api.put("/api/controls", json={"pedal": 0.4}, headers=A)
    api.post("/api/sim/step", json={"tasks": 150}, headers=A)
    assert api.get(f"/api/runs/{run_id}/can").status_code == 409  # still running
    api.post("/api/sim/stop", headers=A)
    recording = read_recording(api.get(f"/api/runs/{run_id}").json()["recording"])
    speed = recording.signals["engine_speed_measured_rpm"]
    for fmt in ("mf4", "blf", "asc"):
        response = api.get(f"/api/runs/{run_id}/can", params={"format": fmt})
        assert response.status_code == 200, response.text
        path = tmp_path / f"bus.{fmt}"
        path.write_bytes(response.content)
        frames = read_can_log(path)
        eec1 = vehicle_dbc().database.get_message_by_name("EEC1")
        mine = frames.can_id == eec1.frame_id
        assert mine.sum() == 151  # every 10 ms task, the first at the run's start
        decoded = np.array([eec1.decode(bytes(d))["EngineSpeed"] for d in frames.data[mine]])
        index = np.searchsorted(recording.time_s, frames.time_s[mine] - 1e-9)
        assert np.all(np.abs(decoded - speed[index]) <= 0.125)
    with MDF(tmp_path / "bus.mf4") as mdf:
        extracted = mdf.extract_bus_logging({"CAN": [(str(VEHICLE_DBC_PATH), 0)]})
        assert len(extracted.get("EEC1.EngineSpeed").samples) == 151
    assert api.get(f"/api/runs/{run_id}/can", params={"format": "trc"}).status_code == 422
    assert api.get("/api/runs/r-nope/can").status_code in (404, 422)


TESTER = 249  # an off-board diagnostic tool's address
PGN_COMPONENT_ID = 65259  # a PGN the bench's engine does not supply


class DiagnosticTool:
    """can-j1939's controller application at address 249 on a python-can virtual channel: the DM1s it
    decodes and every parameter group its transport-protocol code hands it."""

    def __init__(self, channel: str) -> None:
        import j1939

        self.j1939 = j1939
        self.ecu = j1939.ElectronicControlUnit()
        self.ecu.connect(interface="virtual", channel=channel)
        name = j1939.Name(arbitrary_address_capable=0, industry_group=j1939.Name.IndustryGroup.OnHighway,
                          vehicle_system_instance=0, vehicle_system=0, function=130, function_instance=0,
                          ecu_instance=0, manufacturer_code=666, identity_number=4711)
        self.ca = j1939.ControllerApplication(name, TESTER)
        self.ecu.add_ca(controller_application=self.ca)
        self.lock = threading.Lock()
        self.dm1: list[list[tuple[int, int, int]]] = []
        self.groups: list[tuple[int, int, bytes]] = []
        j1939.Dm1(self.ca).subscribe(self._on_dm1)
        self.ca.subscribe(self._on_group)
        self.ca.start()
        wait_for(lambda: self.ca.state == j1939.ControllerApplication.State.NORMAL, "address claimed")

    def _on_dm1(self, source, _lamps, dtcs, _timestamp) -> None:
        if source == 0:
            with self.lock:
                self.dm1.append([(d["spn"], d["fmi"], d["oc"]) for d in dtcs])

    def _on_group(self, _priority, pgn, source, _timestamp, data) -> None:
        with self.lock:
            self.groups.append((pgn, source, bytes(data)))

    def received(self, pgn: int) -> list[bytes]:
        with self.lock:
            return [data for p, source, data in self.groups if p == pgn and source == 0]

    def close(self) -> None:
        self.ca.stop()
        self.ecu.disconnect()


def wait_for(predicate, what: str, timeout_s: float = 20.0):
    deadline = time.monotonic() + timeout_s
    while not (value := predicate()):
        assert time.monotonic() < deadline, f"{what}: not within {timeout_s:g} s"
        time.sleep(0.05)
    return value


def acknowledgements(tester: DiagnosticTool, pgn: int) -> list[int]:
    """The control bytes of the acknowledgements to the tester's requests for `pgn`."""
    return [d[0] for d in tester.received(PGN_ACKNOWLEDGEMENT)
            if d[4] == TESTER and d[5] | d[6] << 8 | d[7] << 16 == pgn]


def test_a_j1939_tester_reads_dm1_clears_with_dm11_and_reads_dm2(api):
    import can

    channel = f"hilbench-vehicle-{time.monotonic_ns()}"
    start = api.post("/api/sim/start", headers=A, json={
        "mode": "realtime", "vehicle_bus": {"interface": "virtual", "channel": channel}})
    assert start.status_code == 200, start.text
    run_id = start.json()["run_id"]
    tester = DiagnosticTool(channel)
    try:
        fault = api.post("/api/faults", headers=A, json={"target": "cyl3", "kind": "injector_off"}).json()
        wait_for(lambda: any((653, 5, 1) in dtcs for dtcs in tester.dm1), "DM1 with SPN 653 FMI 5")

        tester.j1939.Dm11(tester.ca).request_clear_all(0)
        wait_for(lambda: acknowledgements(tester, PGN_DM11) == [0], "DM11's positive acknowledgement")
        wait_for(lambda: any(r["clear_time_s"] is not None for r in api.get("/api/dtcs").json()["history"]),
                 "the DTC cleared")
        commands = api.get(f"/api/runs/{run_id}/commands").json()
        clear = next(c for c in commands if c["command"] == "dtcs_clear")
        assert clear["client"] == f"j1939:{TESTER}"
        first = api.get("/api/dtcs").json()["history"][0]
        assert first["clear_time_s"] == pytest.approx(clear["time_s"])  # cleared at the stamped instant

        wait_for(lambda: len(api.get("/api/dtcs").json()["history"]) == 2, "set again: the fault is there")
        api.delete(f"/api/faults/{fault['result']['fault']['id']}", headers=A)
        wait_for(lambda: not api.get("/api/dtcs").json()["active"], "the injector's DTC healed")
        tester.ca.send_request(0, PGN_DM2, 0)
        dm2 = wait_for(lambda: tester.received(PGN_DM2), "DM2")[-1]
        dtc = tester.j1939.DTC(dtc=int.from_bytes(dm2[2:6], "little"))
        assert (dtc.spn, dtc.fmi, dtc.oc) == (653, 5, 2)  # set, cleared by DM11, set again, healed

        tester.ca.send_request(0, PGN_COMPONENT_ID, 0)  # not the engine's: NACKed
        wait_for(lambda: acknowledgements(tester, PGN_COMPONENT_ID) == [1], "the negative acknowledgement")
        with can.Bus(interface="virtual", channel=channel) as other:
            other.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01\x02"))
            other.send(can.Message(arbitration_id=0x18FF0042, data=bytes(8)))  # proprietary B: unknown here
            other.send(can.Message(arbitration_id=0x18EA0042, data=b"\xe3\xfe"))  # a 2-byte request
            other.send(can.Message(arbitration_id=0x18FEF142, data=b"\x00" * 5))  # CCVS1 of 5 bytes
        want = {"standard_id": 1, "unknown_pgn": 1, "wrong_length": 2, "unsupported_request": 1}
        bus = wait_for(lambda: (s := api.get("/api/state").json()["vehicle_bus"])["unexpected"] == {
            **s["unexpected"], **want} and s, "the unexpected frames counted")
        assert bus["dm11"] == 1 and bus["nacks"] == 1 and TESTER in bus["sources_seen"]
        shown = bus["recent_unexpected"][-4]
        assert (shown["kind"], shown["id"], shown["bytes"]) == ("standard_id", "0x123", 2)
        assert api.get("/api/state").json()["status"] == "running"
    finally:
        tester.close()
    api.post("/api/sim/stop", headers=A)
    summary = api.get(f"/api/runs/{run_id}").json()["summary"]
    assert summary["vehicle_bus"]["unexpected_total"] == 5
    replayed = replay_run(RunRegistry(api.folder), run_id)  # the DM11's clear from the command log
    assert replayed.identical and replayed.commands >= 3, replayed


def test_a_vehicle_bus_that_does_not_open_is_refused_and_the_run_goes_on(api):
    running = api.post("/api/sim/start", headers=A, json={"mode": "paused"}).json()["run_id"]
    response = api.post("/api/sim/start", headers=A, json={
        "mode": "paused", "vehicle_bus": {"interface": "socketcan", "channel": "vcan0"}})
    assert response.status_code == 422 and "vehicle_bus.interface" in response.text
    assert api.get("/api/state").json()["run_id"] == running
    api.post("/api/sim/stop", headers=A)
