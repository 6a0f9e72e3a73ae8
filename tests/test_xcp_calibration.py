"""pyxcp, the real XCP master, against the service's XCP slave over TCP and UDP: it reads the A2L through
GET_ID, every CHARACTERISTIC's address (values, curves, maps) reads back its value, and a DOWNLOAD into a
parameter or a curve is a calibration command like `PATCH /api/params`: applied at a task, shown by
/api/state, `GET /api/params/tables` and the recording, in the command log (replay repeats it bit for bit),
refused out of range with ERR_OUT_OF_RANGE and nothing changed."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest

from tests.conftest import free_port

pytest.importorskip("pyxcp")
pya2l = pytest.importorskip("pya2l")
from pya2l import model  # noqa: E402
from pyxcp.master.errorhandler import SystemExit as XcpRefused  # noqa: E402

from server.service.replay import replay_run  # noqa: E402
from server.sim.loop import tuning  # noqa: E402
from server.sim.scenarios.recording import read_recording  # noqa: E402
from server.xcp.codes import Err  # noqa: E402
from server.xcp.description import description_of_truck  # noqa: E402
from server.xcp.memory import CAL_BASE, MEAS_BASE, MemoryMap  # noqa: E402
from tests.xcp_master import xcp_master, xcp_service  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """The service with its XCP slave and a run by hand in real time whose lease the REST client gave up."""
    port = free_port()
    with xcp_service(tmp_path_factory.mktemp("xcp"), port) as client:
        assert client.post("/api/sim/start", json={"mode": "realtime"}).status_code == 200
        yield client, port


@pytest.fixture(scope="module")
def memory():
    """The memory map of the default truck (the runs' truck)."""
    return MemoryMap(description_of_truck())


def params(client) -> dict[str, float]:
    return {p["name"]: p["value"] for p in client.get("/api/params").json()}


def tables(client) -> dict[str, list]:
    return {t["name"]: t["values"] for t in client.get("/api/params/tables").json()}


def param_address(name: str) -> int:
    return CAL_BASE + 8 * [p.name for p in tuning.CATALOGUE].index(name)


def value_at(master, address: int) -> float:
    return struct.unpack("<d", master.shortUpload(8, address))[0]


def write_value(master, address: int, value: float) -> None:
    master.setMta(address)
    master.download(struct.pack("<d", value))


def error_code(exc: XcpRefused) -> int:
    """The XCP error code of a refusal pyxcp raises (pyxcp names it SystemExit; it is an Exception)."""
    return int(exc.error_code)


@pytest.mark.parametrize("protocol", ["TCP", "UDP"])
def test_the_a2l_by_get_id_and_every_characteristic_reads_back(bench, protocol, tmp_path):
    client, port = bench
    with xcp_master(port, protocol) as master:
        name = master.identifier(1)
        text = master.identifier(4)
        assert name == "hilbench_v8_420kw_40t"
        path = tmp_path / f"{name}.a2l"
        path.write_text(text, encoding="ascii")
        db = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR")
        try:
            characteristics = db.query(model.Characteristic).all()
            axes = db.query(model.AxisPts).all()
            now = params(client)
            fresh = description_of_truck()
            tables = {t.name: t.values for t in fresh.tables} | {a.name: a.points for a in fresh.axes}
            for c in characteristics:
                if c.type == "VALUE":
                    assert value_at(master, c.address) == now[c.name], c.name
                    continue
                size = int(np.prod([a.maxAxisPoints for a in c.axis_descr]))
                master.setMta(c.address)
                values = np.frombuffer(master.fetch(size * 8), dtype="<f8")
                np.testing.assert_array_equal(values, tables[c.name].ravel(), err_msg=c.name)
            for a in axes:
                master.setMta(a.address)
                values = np.frombuffer(master.fetch(a.maxAxisPoints * 8), dtype="<f8")
                np.testing.assert_array_equal(values, tables[a.name], err_msg=a.name)
            assert len(characteristics) == len(fresh.params) + len(fresh.tables)
            mod_par = db.query(model.ModPar).one()
            epk = mod_par.epk.identifier.encode()
            assert master.shortUpload(len(epk), mod_par.addr_epk[0].address) == epk
        finally:
            db.close()


def take_lease(client) -> None:
    """The REST client holds the control lease (a lease that lapsed over the earlier tests is told once)."""
    if client.put("/api/controls", json={"pedal": 0.0}).status_code == 409:
        assert client.put("/api/controls", json={"pedal": 0.0}).status_code == 200


def _wait_for(predicate, timeout_s: float = 5.0):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def test_download_is_a_calibration_command_on_state_recording_and_replay(bench, memory):
    client, port = bench
    with xcp_master(port, "TCP") as master:
        address = param_address("speed_limit_kmh")
        take_lease(client)  # the REST client holds the control lease ...
        with pytest.raises(XcpRefused) as refused:
            write_value(master, address, 70.0)
        assert error_code(refused.value) == Err.ACCESS_DENIED
        assert params(client)["speed_limit_kmh"] != 70.0
        client.post("/api/sim/release")  # ... until it gives it up
        master.shortDownload(address, 0, struct.pack("<d", 75.0))
        assert params(client)["speed_limit_kmh"] == 75.0
        write_value(master, address, 70.0)
        assert params(client)["speed_limit_kmh"] == 70.0
        assert value_at(master, address) == 70.0
        _wait_for(lambda: client.get("/api/state").json()["values"]["speed_limit_kmh"] == 70.0)
        full_load = tables(client)["pld_full_load_torque_nm"]
        point = memory.tables["pld_full_load_torque_nm"].address + 8 * 5
        write_value(master, point, full_load[5] - 150.0)  # one point of the full-load curve
        full_load[5] -= 150.0
        assert value_at(master, point) == full_load[5]
        assert tables(client)["pld_full_load_torque_nm"] == full_load
        pt1 = [0.1 * (i + 1) for i in range(10)]  # the whole PT1 curve in one DOWNLOAD
        master.setMta(memory.tables["pld_full_load_pt1_s"].address)
        master.download(np.array(pt1, dtype="<f8").tobytes())
        assert tables(client)["pld_full_load_pt1_s"] == pt1
        run_id = client.get("/api/state").json()["run_id"]
    stopped = client.post("/api/sim/stop")
    assert stopped.status_code == 200, stopped.text
    commands = client.get(f"/api/runs/{run_id}/commands").json()
    calibration = [c for c in commands if c["command"] == "params" and c["client"].startswith("xcp-tcp-")]
    assert [c["body"] for c in calibration] == [{"speed_limit_kmh": 75.0}, {"speed_limit_kmh": 70.0},
                                                {"pld_full_load_torque_nm": full_load},
                                                {"pld_full_load_pt1_s": pt1}]
    events = client.get(f"/api/runs/{run_id}/events").json()
    assert any(e["kind"] == "param" and e["name"] == "speed_limit_kmh" and e["detail"].endswith("-> 70")
               for e in events)
    session = client.app.state.session
    recording = read_recording(session.registry.run_dir(run_id) / "recording.mf4")
    assert any(e.kind == "param" and e.name == "pld_full_load_torque_nm"
               and e.detail == f"[5] {full_load[5] + 150:g} -> {full_load[5]:g}" for e in recording.events)
    limit = recording.signals["speed_limit_kmh"]
    changed_at = calibration[1]["time_s"]
    assert np.all(limit[recording.time_s > changed_at + 0.011] == 70.0)
    assert np.all(limit[recording.time_s < changed_at] != 70.0)
    assert replay_run(session.registry, run_id).identical
    assert client.post("/api/sim/start", json={"mode": "realtime"}).status_code == 200
    client.post("/api/sim/release")


def test_out_of_range_and_read_only_writes_are_refused_and_change_nothing(bench, memory):
    client, port = bench
    names = [p.name for p in tuning.CATALOGUE]
    before, tables_before = params(client), tables(client)
    torque_map = memory.tables["pld_torque_map_nm"].address  # [quantity, speed], rows along quantity
    map_points = (("pld_soi_map_deg", memory.tables["pld_soi_map_deg"].address, 40.0),  # beyond 30 deg
                  ("pld_torque_map_nm", torque_map + 8 * 10, tables_before["pld_torque_map_nm"][0][0]),
                  ("pld_full_load_torque_nm", memory.tables["pld_full_load_torque_nm"].address, -1.0))
    with xcp_master(port, "UDP") as master:
        for name, value in (("speed_limit_kmh", 200.0), ("idle_speed_rpm", float("nan")),
                            ("payload_kg", -1.0)):
            with pytest.raises(XcpRefused) as refused:
                write_value(master, param_address(name), value)
            assert error_code(refused.value) == Err.OUT_OF_RANGE, name
        for name, address, value in map_points:  # out of range, and a torque map falling with quantity
            with pytest.raises(XcpRefused) as refused:
                write_value(master, address, value)
            assert error_code(refused.value) == Err.OUT_OF_RANGE, name
        table = CAL_BASE + 8 * len(names)  # the first axis, read-only
        for address in (table, MEAS_BASE):
            with pytest.raises(XcpRefused) as refused:
                write_value(master, address, 1.0)
            assert error_code(refused.value) == Err.WRITE_PROTECTED
        with pytest.raises(XcpRefused) as refused:
            master.shortUpload(8, 0x0300_0000)
        assert error_code(refused.value) == Err.ACCESS_DENIED
        assert master.getStatus() is not None  # the connection carries on
    assert params(client) == before and tables(client) == tables_before


def test_calibration_pages_switch_the_ecu_and_are_recorded(bench):
    client, port = bench
    hub = client.app.state.session.hub
    address = param_address("idle_speed_rpm")
    with xcp_master(port, "TCP") as master:
        master.setCalPage(0x83, 0, 1)  # ECU and XCP on the reference page
        reference = value_at(master, address)
        assert master.getCalPage(0x01, 0) == 1 and master.getCalPage(0x02, 0) == 1
        with pytest.raises(XcpRefused) as refused:
            write_value(master, address, 700.0)
        assert error_code(refused.value) == Err.WRITE_PROTECTED
        master.setCalPage(0x02, 0, 0)  # XCP on the working page while the ECU runs on the reference
        write_value(master, address, 700.0)
        assert params(client)["idle_speed_rpm"] == reference  # not yet: the ECU runs on the reference
        master.setCalPage(0x01, 0, 0)  # the ECU on the working page
        assert params(client)["idle_speed_rpm"] == 700.0
        run_id = client.get("/api/state").json()["run_id"]
        _wait_for(lambda: sum(e.kind == "cal_page" for e in hub.events_after(0)) == 2)
    kinds = [(e.name, e.run_id) for e in hub.events_after(0) if e.kind == "cal_page"]
    assert kinds == [("reference", run_id), ("working", run_id)]


def test_while_paused_a_rest_change_reads_back_at_once_and_the_reference_page_resets(bench):
    client, port = bench
    address = param_address("governor_kp_nm_per_rpm")
    with xcp_master(port, "TCP") as master:
        reference = value_at(master, address)
        assert client.post("/api/sim/pause").status_code == 200
        patched = client.patch("/api/params", json={"values": {"governor_kp_nm_per_rpm": 7.5}})
        assert patched.status_code == 200, patched.text
        assert value_at(master, address) == 7.5  # no task has run since
        clock_s = master.getDaqClock().timestamp / 1e6  # the slave's clock: simulated time
        assert clock_s == pytest.approx(client.get("/api/state").json()["time_s"], abs=1e-6)
        client.post("/api/sim/release")
        master.copyCalPage(0, 1, 0, 0)  # the reference page onto the working page
        assert params(client)["governor_kp_nm_per_rpm"] == reference == value_at(master, address)
    assert client.post("/api/sim/resume").status_code == 200  # the master's DISCONNECT gave the lease back
