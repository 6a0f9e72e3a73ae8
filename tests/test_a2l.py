"""The generated A2L: an independent parser (pya2ldb) imports it without a diagnostic, and it names every
recorded signal, every tunable parameter, the curves and maps, at the memory map's addresses."""

from __future__ import annotations

import subprocess
import sys

import pytest

from server.sim.loop import tuning
from server.xcp.a2l import a2l_text, measurement_name
from server.xcp.description import description_of_truck
from server.xcp.memory import MemoryMap

pya2l = pytest.importorskip("pya2l")
from pya2l import model  # noqa: E402
from pya2l.api.validate import Validator  # noqa: E402


@pytest.fixture(scope="module")
def description():
    return description_of_truck()


@pytest.fixture(scope="module")
def imported(description, tmp_path_factory):
    folder = tmp_path_factory.mktemp("a2l")
    path = folder / "bench.a2l"
    path.write_text(a2l_text(description, port=5555), encoding="ascii")
    session = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR")
    yield session
    session.close()


def test_pya2ldb_imports_it_without_diagnostics(imported):
    validator = Validator(imported)
    validator()
    assert [d.text for d in validator.diagnostics] == []


def test_every_signal_is_a_measurement_at_its_address(imported, description):
    memory = MemoryMap(description)
    found = {m.name: m for m in imported.query(model.Measurement).all()}
    assert len(found) == len(description.signals)
    for signal in description.signals:
        m = found[measurement_name(signal)]
        assert m.datatype == "FLOAT64_IEEE"
        assert m.ecu_address.address == memory.signals[signal].address
    assert "speed_limit_kmh_signal" in found  # the parameter of that name is the CHARACTERISTIC


def test_every_parameter_curve_and_map_is_a_characteristic(imported, description):
    memory = MemoryMap(description)
    found = {c.name: c for c in imported.query(model.Characteristic).all()}
    for p in tuning.CATALOGUE:
        c = found[p.name]
        assert (c.type, c.address, c.lowerLimit, c.upperLimit) == ("VALUE", memory.params[p.name].address,
                                                                    p.min, p.max)
        assert not c.read_only
    for t in description.tables:
        c = found[t.name]
        limits = tuning.TABLES_BY_NAME[t.name]
        assert c.type == ("CURVE" if t.values.ndim == 1 else "MAP") and not c.read_only
        assert (c.lowerLimit, c.upperLimit) == (limits.min, limits.max)
        assert c.address == memory.tables[t.name].address
        assert [a.axis_pts_ref.axisPoints for a in c.axis_descr] == list(t.axes)
        assert [a.maxAxisPoints for a in c.axis_descr] == list(t.values.shape)
    assert {"pld_full_load_torque_nm", "pld_smoke_air_fuel_ratio", "cruise_kp_nm_per_kmh",
            "cruise_ki_nm_per_kmh_s"} <= set(found)
    axes = {a.name: a for a in imported.query(model.AxisPts).all()}
    assert {n: a.address for n, a in axes.items()} == {n: p.address for n, p in memory.axes.items()}
    assert all(a.read_only for a in axes.values())


def test_if_data_names_xcp_on_tcp_and_udp_with_the_events(imported):
    module_if_data = [i.raw for i in imported.query(model.IfData).all() if "PROTOCOL_LAYER" in i.raw]
    assert len(module_if_data) == 1
    text = module_if_data[0]
    assert "XCP_ON_TCP_IP 0x0100 5555" in text and "XCP_ON_UDP_IP 0x0100 5555" in text
    for event in ('"task_10ms"', '"task_100ms"', '"combustion"'):
        assert f"/begin EVENT {event}" in text


def test_cli_writes_it_and_refuses_a_bad_folder(tmp_path):
    out = tmp_path / "bench.a2l"
    done = subprocess.run([sys.executable, "-m", "server", "a2l", "--out", str(out), "--port", "6000"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "XCP_ON_UDP_IP 0x0100 6000" in out.read_text()
    bad = subprocess.run([sys.executable, "-m", "server", "a2l", "--out", str(tmp_path / "no" / "x.a2l")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--out" in bad.stderr


def test_a_vecto_truck_gets_its_own_a2l(vecto, tmp_path):
    truck = vecto / "truck_40t_declaration" / "40t_Long_Haul_Truck.vecto"
    description = description_of_truck(str(truck))
    path = tmp_path / "vecto.a2l"
    path.write_text(a2l_text(description), encoding="ascii")
    session = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR")
    try:
        validator = Validator(session)
        validator()
        assert [d.text for d in validator.diagnostics] == []
        module = session.query(model.Module).one()
        assert module.name == "hilbench_40t_Long_Haul_Truck"
        assert session.query(model.Measurement).count() == len(description.signals)
    finally:
        session.close()
