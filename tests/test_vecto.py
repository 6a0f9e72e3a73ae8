"""VECTO import: the readers reproduce the real files, and broken copies fail naming file, line and field."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from server.cli import main
from server.errors import UserInputError
from server.sim.trucks.presets import load_truck
from server.sim.trucks.vecto import job_cycle_paths, read_job, truck_from_vecto
from server.sim.trucks.vecto_formats import (
    read_vacc,
    read_vdri,
    read_vfld,
    read_vgbs,
    read_vmap,
    read_vrlm,
    read_vtlm,
    read_whtc,
)

JOB = "40t_Long_Haul_Truck.vecto"


def csv_rows(path: Path) -> list[list[float]]:
    """The file's data rows as floats, read with the csv module (independent of the reader under test)."""
    with path.open(encoding="utf-8-sig", errors="replace") as handle:
        rows = [row for row in csv.reader(handle) if row and not row[0].startswith("#")]
    return [[float(cell) if cell else np.nan for cell in row] for row in rows[1:]]


def json_body(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8-sig"))["Body"]


def copy_folder(vecto: Path, folder: str, tmp_path: Path) -> Path:
    """A private copy of one truck folder in tmp_path, to break; the declaration tables stay shared."""
    return Path(shutil.copytree(vecto / folder, tmp_path / folder))


def replace_line(path: Path, line_number: int, text: str) -> None:
    lines = path.read_text(encoding="utf-8-sig").splitlines()
    lines[line_number - 1] = text
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


# --- the real files ---------------------------------------------------------------------------


@pytest.mark.parametrize("folder", ["truck_40t_declaration", "truck_40t_engineering"])
def test_full_load_and_drag_equal_the_file_at_every_point(vecto: Path, folder: str) -> None:
    job = read_job(vecto / folder / JOB)
    rows = np.array(csv_rows(vecto / folder / "40t_Long_Haul_Truck.vfld"))
    curve = job.engine.full_load
    assert np.array_equal(curve.engine_speed_rpm, rows[:, 0])
    assert np.array_equal(curve.full_load_torque_nm, rows[:, 1])
    assert np.array_equal(curve.drag_torque_nm, rows[:, 2])
    assert np.array_equal(curve.pt1_time_constant_s, rows[:, 3])
    assert curve.full_load_torque_nm.max() == 2300.0


@pytest.mark.parametrize("folder", ["truck_40t_declaration", "truck_40t_engineering"])
def test_engine_gearbox_and_vehicle_values_equal_the_files(vecto: Path, folder: str) -> None:
    job = read_job(vecto / folder / JOB)
    engine = json_body(vecto / folder / "40t_Long_Haul_Truck.veng")
    gearbox = json_body(vecto / folder / "40t_Long_Haul_Truck.vgbx")
    vehicle = json_body(vecto / folder / "40t_Long_Haul_Truck.vveh")
    assert job.engine.displacement_m3 == pytest.approx(engine["Displacement"] * 1e-6, rel=1e-15)
    assert job.engine.idle_speed_rpm == engine["IdlingSpeed"] == 560.0
    assert job.engine.inertia_kg_m2 == engine["Inertia"] == 5.1471
    assert job.gearbox.axle.ratio == gearbox["Gears"][0]["Ratio"] == 2.59
    assert [gear.ratio for gear in job.gearbox.gears] == [gear["Ratio"] for gear in gearbox["Gears"][1:]]
    assert len(job.gearbox.gears) == 12 and job.gearbox.gears[0].ratio == 14.93
    assert job.gearbox.traction_interruption_s == 1.0
    assert job.vehicle.dynamic_radius_m == pytest.approx(vehicle["rdyn"] / 1000.0, rel=1e-15)
    assert job.vehicle.cdxa_m2 == vehicle["CdA"] == 6.2985
    assert job.vehicle.curb_mass_kg == vehicle["CurbWeight"] == 7100.0
    rows = np.array(csv_rows(vecto / folder / "40t_Long_Haul_Truck.vmap"))
    assert np.array_equal(job.engine.fuel_map.engine_speed_rpm, rows[:, 0])
    assert np.array_equal(job.engine.fuel_map.fuel_rate_g_h, rows[:, 2])


def test_engineering_masses_and_axles_come_from_the_vehicle_file(vecto: Path) -> None:
    job = read_job(vecto / "truck_40t_engineering" / JOB)
    vehicle = json_body(vecto / "truck_40t_engineering" / "40t_Long_Haul_Truck.vveh")
    assert not job.declaration_mode
    assert (job.vehicle.body_trailer_mass_kg, job.vehicle.cargo_mass_kg) == (7500.0, 19300.0)
    assert job.vehicle.total_mass_kg == 33900.0
    axles = vehicle["AxleConfig"]["Axles"]
    assert [axle.weight_share for axle in job.vehicle.axles] == [axle["AxleWeightShare"] for axle in axles]
    assert [axle.rolling_resistance_iso for axle in job.vehicle.axles] == [axle["RRCISO"] for axle in axles]
    assert [axle.tyre_count for axle in job.vehicle.axles] == [4 if a["TwinTyres"] else 2 for a in axles]
    assert job.vehicle.axles[1].inertia_kg_m2 == 4 * 14.9
    assert job.vehicle.retarder_losses is None
    polygon = job.gearbox.gears[0].shift_polygon
    assert polygon is not None
    assert np.array_equal(polygon.engine_torque_nm, [-400.0, 759.0, 1252.0, 2372.0])
    assert np.array_equal(polygon.upshift_speed_rpm, [1289.0, 1289.0, 1289.0, 1942.0])
    assert job.acceleration_limits is not None
    assert job.acceleration_limits.path.parent.name == "truck_40t_engineering"


def test_declaration_masses_axles_and_limits_come_from_the_segment_table(vecto: Path) -> None:
    job = read_job(vecto / "truck_40t_declaration" / JOB)
    assert job.declaration_mode and job.mission == "Long haul"
    # Class 5 tractor 4x2, long haul: 7500 kg trailer, 19300 kg payload, axles 20/25 % + 55 % over 3.
    assert (job.vehicle.body_trailer_mass_kg, job.vehicle.cargo_mass_kg) == (7500.0, 19300.0)
    shares = [axle.weight_share for axle in job.vehicle.axles]
    assert shares == pytest.approx([0.20, 0.25, 0.55 / 3, 0.55 / 3, 0.55 / 3], rel=1e-12)
    assert [axle.trailer for axle in job.vehicle.axles] == [False, False, True, True, True]
    assert job.vehicle.axles[1].rolling_resistance_iso == 0.00628
    assert job.vehicle.axles[4].wheel_inertia_per_wheel_kg_m2 == 19.2  # Wheels.csv, 385/65 R22.5
    assert job.vehicle.retarder_type == "Secondary" and job.vehicle.retarder_losses is not None
    assert job.vehicle.retarder_losses.loss_torque_nm[-1] == 20.58
    assert job.acceleration_limits is not None
    assert job.acceleration_limits.path.parent.name == "declaration_tables"
    regional = read_job(vecto / "truck_40t_declaration" / JOB, mission="Regional Delivery")
    assert regional.vehicle.cargo_mass_kg == 12900.0
    assert [axle.weight_share for axle in regional.vehicle.axles][:2] == [0.25, 0.25]


def test_loss_maps_hold_every_file_point_on_their_grid(vecto: Path) -> None:
    for path in sorted(vecto.glob("truck_40t_*/*.vtlm")):
        loss_map = read_vtlm(path)
        rows = csv_rows(path)
        assert loss_map.torque_loss_nm.size == len(rows)
        for speed, torque, loss, *_ in rows:
            i = np.searchsorted(loss_map.input_speed_rpm, speed)
            j = np.searchsorted(loss_map.input_torque_nm, torque)
            assert loss_map.torque_loss_nm[i, j] == loss


@pytest.mark.parametrize("folder", ["cycles_driver_strategy", "cycles_mission"])
def test_every_cycle_reads(vecto: Path, folder: str) -> None:
    paths = sorted((vecto / folder).glob("*.vdri"))
    assert paths
    for path in paths:
        cycle = read_vdri(path)
        rows = np.array(csv_rows(path))
        assert np.array_equal(cycle.distance_m, rows[:, 0]), path.name
        assert np.array_equal(cycle.target_speed_kmh, rows[:, 1]), path.name
        assert np.array_equal(cycle.gradient_pct, rows[:, 2]), path.name
        assert np.array_equal(cycle.stop_time_s, rows[:, 3]), path.name
        assert np.all(np.diff(cycle.distance_m) > 0)


def test_mission_cycle_lengths(vecto: Path) -> None:
    long_haul = read_vdri(vecto / "cycles_mission" / "LongHaul.vdri")
    assert long_haul.distance_m[-1] == 108191.0
    assert long_haul.stop_time_s[0] == 2.0
    uphill = read_vdri(vecto / "cycles_driver_strategy" / "Cycle_Accelerate_0_85_uphill_10.vdri")
    assert np.all(uphill.gradient_pct == 10.0)


def test_windows_1252_acceleration_limits_and_whtc(vecto: Path) -> None:
    limits = read_vacc(vecto / "declaration_tables" / "Truck.vacc")  # its header says m/s² in cp1252
    assert np.array_equal(limits.vehicle_speed_kmh, [0.0, 25.0, 50.0, 60.0, 120.0])
    assert np.array_equal(limits.max_deceleration_m_s2, [-1.0, -1.0, -1.0, -0.5, -0.5])
    whtc = read_whtc(vecto / "declaration_tables" / "WHTC.csv")  # starts with a '#' comment line
    assert np.array_equal(whtc.time_s, np.arange(1.0, 1801.0))
    assert whtc.engine_speed_norm_pct.max() <= 100.0
    assert np.any(whtc.torque_norm_pct == -1.0)


# --- the imported truck ----------------------------------------------------------------------


@pytest.mark.parametrize("folder", ["truck_40t_declaration", "truck_40t_engineering"])
def test_imported_truck_full_load_and_drag_equal_the_file_at_every_point(vecto: Path, folder: str) -> None:
    truck = load_truck(vecto / folder / JOB)
    rows = csv_rows(vecto / folder / "40t_Long_Haul_Truck.vfld")
    curves = truck.engine.curves
    assert curves.speed_rpm == tuple(row[0] for row in rows)
    assert curves.full_load_torque_nm == tuple(row[1] for row in rows)
    assert curves.drag_torque_nm == tuple(row[2] for row in rows)
    assert curves.full_load_pt1_s == tuple(row[3] for row in rows)


@pytest.mark.parametrize("folder", ["truck_40t_declaration", "truck_40t_engineering"])
def test_imported_truck_masses_ratios_radius_equal_the_files(vecto: Path, folder: str) -> None:
    truck = truck_from_vecto(vecto / folder / JOB)
    gearbox = json_body(vecto / folder / "40t_Long_Haul_Truck.vgbx")
    vehicle = json_body(vecto / folder / "40t_Long_Haul_Truck.vveh")
    engine = json_body(vecto / folder / "40t_Long_Haul_Truck.veng")
    assert truck.vehicle.curb_mass_kg == vehicle["CurbWeight"]
    assert (truck.vehicle.curb_mass_extra_kg, truck.vehicle.payload_kg) == (7500.0, 19300.0)
    assert truck.vehicle.cdxa_m2 == vehicle["CdA"]
    assert truck.vehicle.dynamic_radius_m == vehicle["rdyn"] / 1000.0
    assert truck.axle.ratio == gearbox["Gears"][0]["Ratio"]
    ratios = tuple(gear["Ratio"] for gear in gearbox["Gears"][1:])
    assert tuple(gear.ratio for gear in truck.gearbox.gears) == ratios
    assert truck.gearbox.shift_time_s == gearbox["TracInt"]
    assert truck.engine.idle_speed_rpm == engine["IdlingSpeed"]
    assert truck.engine.inertia_kg_m2 == engine["Inertia"]
    assert truck.engine.displacement_l == pytest.approx(engine["Displacement"] / 1000.0, rel=1e-12)
    # 5 axles: 2 x 14.9 (single) + 4 x 14.9 (twin) + 3 x 2 x 19.2 kg m2 per wheel.
    assert truck.vehicle.wheel_inertia_kg_m2 == pytest.approx(2 * 14.9 + 4 * 14.9 + 6 * 19.2, rel=1e-12)
    assert truck.acceleration_limits.max_accel_m_s2 == (1.0, 1.0, 0.642857143, 0.5, 0.5)


def test_imported_loss_maps_and_fuel_map_hold_the_file_points(vecto: Path) -> None:
    folder = vecto / "truck_40t_declaration"
    truck = truck_from_vecto(folder / JOB)
    axle_map = truck.axle.loss_map
    assert axle_map is not None
    points = set(zip(axle_map.input_speed_rpm, axle_map.input_torque_nm, axle_map.torque_loss_nm,
                     strict=True))
    assert points == {(row[0], row[1], row[2]) for row in csv_rows(folder / "Axle.vtlm")}
    top_gear_map = truck.gearbox.gears[-1].loss_map
    assert top_gear_map is not None
    direct = {(row[0], row[1], row[2]) for row in csv_rows(folder / "Direct Gear.vtlm")}
    assert set(zip(top_gear_map.input_speed_rpm, top_gear_map.input_torque_nm, top_gear_map.torque_loss_nm,
                   strict=True)) == direct
    fuel_rows = csv_rows(folder / "40t_Long_Haul_Truck.vmap")
    assert truck.engine.fuel_map.fuel_rate_gph == tuple(row[2] for row in fuel_rows)
    assert truck.retarder.loss_torque_nm[-1] == 20.58 and truck.retarder.max_torque_nm > 0.0


def test_engineering_truck_has_the_shift_polygon_and_no_retarder(vecto: Path) -> None:
    truck = truck_from_vecto(vecto / "truck_40t_engineering" / JOB)
    polygon = truck.gearbox.shift_polygon
    assert polygon is not None
    assert polygon.downshift_speed_rpm == (560.0, 560.0, 742.0, 1155.0)
    assert truck.retarder.max_torque_nm == 0.0


def test_derived_engine_geometry_matches_the_displacement(vecto: Path) -> None:
    engine = truck_from_vecto(vecto / "truck_40t_engineering" / JOB).engine
    assert engine.cylinders == 6 and engine.firing_interval_deg == 120.0
    assert sorted(engine.firing_order) == [1, 2, 3, 4, 5, 6]
    assert engine.stroke_m / engine.bore_m == pytest.approx(1.2, rel=1e-12)
    assert 0.125 < engine.bore_m < 0.135  # 12.73 l / 6: like Volvo D13 (131 mm) and Scania DC13 (130 mm)
    assert (engine.stroke_m / 2.0) / engine.conrod_m == pytest.approx(0.29, rel=1e-12)


def test_indicated_efficiency_reproduces_the_fuel_map_at_high_load(vecto: Path) -> None:
    """Torque from fuel through one eta_i (M = eta_i * fuel power / omega + drag) against the map's torque
    at every point of >= 50 % load: centred (median error 0), most points within 10 %."""
    engine = truck_from_vecto(vecto / "truck_40t_engineering" / JOB).engine
    curves, fuel = engine.curves, engine.fuel_map
    speed, torque, fuel_g_h = np.array(fuel.speed_rpm), np.array(fuel.torque_nm), np.array(fuel.fuel_rate_gph)
    drag = np.interp(speed, curves.speed_rpm, curves.drag_torque_nm)
    loaded = (torque >= 0.5 * np.interp(speed, curves.speed_rpm, curves.full_load_torque_nm)) & (fuel_g_h > 0)
    fuel_power_w = fuel_g_h[loaded] / 3.6e6 * engine.fuel_lower_heating_value_j_kg
    modelled_nm = engine.indicated_efficiency * fuel_power_w / (speed[loaded] * np.pi / 30.0) + drag[loaded]
    error = modelled_nm / torque[loaded] - 1.0
    assert loaded.sum() > 40
    assert abs(np.median(error)) < 0.01
    assert np.mean(np.abs(error) < 0.10) > 0.9


def test_declaration_truck_for_another_mission(vecto: Path) -> None:
    truck = truck_from_vecto(vecto / "truck_40t_declaration" / JOB, mission="Regional Delivery")
    assert truck.vehicle.payload_kg == 12900.0
    assert "mission Regional delivery" in truck.source


# --- broken copies ----------------------------------------------------------------------------


def test_missing_component_file_names_it_and_its_referrer(vecto: Path, tmp_path: Path) -> None:
    folder = copy_folder(vecto, "truck_40t_declaration", tmp_path)
    (folder / "40t_Long_Haul_Truck.vfld").unlink()
    with pytest.raises(UserInputError) as error:
        read_job(folder / JOB)
    message = str(error.value)
    assert "40t_Long_Haul_Truck.vfld: file not found" in message
    assert "40t_Long_Haul_Truck.veng key 'Body.FullLoadCurve'" in message


def test_missing_job_file(tmp_path: Path) -> None:
    with pytest.raises(UserInputError, match=r"nothing\.vecto: file not found"):
        read_job(tmp_path / "nothing.vecto")


def test_missing_loss_map_names_the_gear(vecto: Path, tmp_path: Path) -> None:
    folder = copy_folder(vecto, "truck_40t_engineering", tmp_path)
    (folder / "Indirect Gear.vtlm").unlink()
    expected = r"Indirect Gear\.vtlm: file not found .*'Body\.Gears\[1\]\.LossMap'"
    with pytest.raises(UserInputError, match=expected):
        read_job(folder / JOB)


def test_malformed_row_names_file_line_and_column(vecto: Path, tmp_path: Path) -> None:
    folder = copy_folder(vecto, "truck_40t_engineering", tmp_path)
    replace_line(folder / "40t_Long_Haul_Truck.vfld", 5, "1000,23OO,-160,0.6")
    with pytest.raises(UserInputError) as error:
        read_job(folder / JOB)
    assert str(error.value) == (
        f"{folder / '40t_Long_Haul_Truck.vfld'}: line 5: column 'Mfull [Nm]' must be a finite number, "
        "got '23OO'"
    )


def test_short_row_and_missing_column(tmp_path: Path) -> None:
    path = tmp_path / "short.vfld"
    path.write_text("n [U/min],Mfull [Nm],Mdrag [Nm]\n600,1000,-100\n800,1200\n")
    with pytest.raises(UserInputError, match=r"short\.vfld: line 3: column 'Mdrag \[Nm\]' is missing"):
        read_vfld(path)
    path.write_text("n [U/min],Mfull [Nm]\n600,1000\n800,1200\n")
    with pytest.raises(UserInputError, match=r"short\.vfld: line 1: no column 'Mdrag' in the header"):
        read_vfld(path)


def test_non_monotonic_curve_names_the_line(vecto: Path, tmp_path: Path) -> None:
    folder = copy_folder(vecto, "truck_40t_engineering", tmp_path)
    replace_line(folder / "40t_Long_Haul_Truck.vfld", 4, "1100,1791,-149,0.6")
    with pytest.raises(UserInputError) as error:
        read_job(folder / JOB)
    assert str(error.value) == (
        f"{folder / '40t_Long_Haul_Truck.vfld'}: line 5: column 'n [U/min]' must increase strictly, "
        "got 1000 after 1100 on line 4"
    )


def test_non_monotonic_cycle_names_the_line(vecto: Path, tmp_path: Path) -> None:
    path = tmp_path / "cycle.vdri"
    shutil.copy(vecto / "cycles_driver_strategy" / "Cycle_Drive_80_level.vdri", path)
    replace_line(path, 10, "7,80,0,0")
    with pytest.raises(UserInputError, match=r"cycle\.vdri: line 10: column '<s>' must increase strictly"):
        read_vdri(path)


@pytest.mark.parametrize("key", ["CurbWeight", "CurbWeightExtra", "Loading"])
def test_negative_mass_names_file_and_field(vecto: Path, tmp_path: Path, key: str) -> None:
    folder = copy_folder(vecto, "truck_40t_engineering", tmp_path)
    vehicle_path = folder / "40t_Long_Haul_Truck.vveh"
    document = json.loads(vehicle_path.read_text(encoding="utf-8-sig"))
    document["Body"][key] = -100.0
    vehicle_path.write_text(json.dumps(document), encoding="utf-8")
    with pytest.raises(UserInputError) as error:
        read_job(folder / JOB)
    assert str(error.value) == f"{vehicle_path}: key 'Body.{key}' must be >= 0, got -100"


def test_bad_axle_value_names_the_axle(vecto: Path, tmp_path: Path) -> None:
    folder = copy_folder(vecto, "truck_40t_engineering", tmp_path)
    vehicle_path = folder / "40t_Long_Haul_Truck.vveh"
    document = json.loads(vehicle_path.read_text(encoding="utf-8-sig"))
    document["Body"]["AxleConfig"]["Axles"][2]["RRCISO"] = "low"
    vehicle_path.write_text(json.dumps(document), encoding="utf-8")
    expected = r"key 'Body\.AxleConfig\.Axles\[2\]\.RRCISO' must be a finite number, got 'low'"
    with pytest.raises(UserInputError, match=expected):
        read_job(folder / JOB)


def test_axle_shares_must_add_up(vecto: Path, tmp_path: Path) -> None:
    folder = copy_folder(vecto, "truck_40t_engineering", tmp_path)
    vehicle_path = folder / "40t_Long_Haul_Truck.vveh"
    document = json.loads(vehicle_path.read_text(encoding="utf-8-sig"))
    document["Body"]["AxleConfig"]["Axles"][0]["AxleWeightShare"] = 0.5
    vehicle_path.write_text(json.dumps(document), encoding="utf-8")
    with pytest.raises(UserInputError, match=r"weight shares .* must add up to 1, got 1\.3"):
        read_job(folder / JOB)


def test_invalid_json_names_line_and_column(vecto: Path, tmp_path: Path) -> None:
    folder = copy_folder(vecto, "truck_40t_engineering", tmp_path)
    engine_path = folder / "40t_Long_Haul_Truck.veng"
    replace_line(engine_path, 11, '    "Displacement": 12730.0,,')
    with pytest.raises(UserInputError, match=r"40t_Long_Haul_Truck\.veng: line 11, column \d+: invalid JSON"):
        read_job(folder / JOB)


def test_missing_key_is_named(vecto: Path, tmp_path: Path) -> None:
    folder = copy_folder(vecto, "truck_40t_engineering", tmp_path)
    engine_path = folder / "40t_Long_Haul_Truck.veng"
    document = json.loads(engine_path.read_text(encoding="utf-8-sig"))
    del document["Body"]["IdlingSpeed"]
    engine_path.write_text(json.dumps(document), encoding="utf-8")
    with pytest.raises(UserInputError, match=r"veng: key 'Body\.IdlingSpeed' is missing"):
        read_job(folder / JOB)


def test_unknown_declaration_mission(vecto: Path) -> None:
    with pytest.raises(UserInputError, match=r"the mission must be one of Long haul, .*got 'Moon Landing'"):
        read_job(vecto / "truck_40t_declaration" / JOB, mission="Moon Landing")


def test_incomplete_loss_map_grid(tmp_path: Path) -> None:
    path = tmp_path / "gear.vtlm"
    path.write_text(
        "Input Speed [rpm],Input Torque [Nm],Torque Loss [Nm]\n"
        "0,0,1\n0,100,2\n1000,0,3\n1000,100,4\n2000,0,5\n"
    )
    expected = r"full grid .* missing 1 point\(s\), the first at 2000 rpm, 100 Nm"
    with pytest.raises(UserInputError, match=expected):
        read_vtlm(path)


def test_curve_value_checks(tmp_path: Path) -> None:
    path = tmp_path / "limits.vacc"
    path.write_text("v [km/h],acc [m/s2],dec [m/s2]\n0,1,-1\n50,0.5,0.2\n")
    expected = r"limits\.vacc: line 3: column 'dec \[m/s2\]' must be < 0, got 0\.2"
    with pytest.raises(UserInputError, match=expected):
        read_vacc(path)
    path = tmp_path / "shift.vgbs"
    path.write_text("M [Nm],nDown [rpm],nUp [rpm]\n0,600,1200\n1000,1300,1200\n")
    expected = r"shift\.vgbs: line 3: column 'nDown \[rpm\]' \(1300\) must be below"
    with pytest.raises(UserInputError, match=expected):
        read_vgbs(path)
    path = tmp_path / "drag.vfld"
    path.write_text("n [U/min],Mfull [Nm],Mdrag [Nm]\n600,1000,-100\n800,1200,50\n")
    with pytest.raises(UserInputError, match=r"drag\.vfld: line 3: column 'Mdrag \[Nm\]' must be <= 0"):
        read_vfld(path)
    path = tmp_path / "retarder.vrlm"
    path.write_text("Retarder Speed [rpm],Loss Torque [Nm]\n0,10\n100,-1\n")
    expected = r"retarder\.vrlm: line 3: column 'Loss Torque \[Nm\]' must be >= 0"
    with pytest.raises(UserInputError, match=expected):
        read_vrlm(path)
    path = tmp_path / "fuel.vmap"
    path.write_text("engine speed [1/min],torque [Nm],fuel consumption [g/h]\n600,0,1\n600,9,nan\n800,0,1\n")
    expected = r"fuel\.vmap: line 3: column 'fuel consumption \[g/h\]' must be a finite number, got 'nan'"
    with pytest.raises(UserInputError, match=expected):
        read_vmap(path)


def test_empty_file_and_header_only(tmp_path: Path) -> None:
    path = tmp_path / "empty.vdri"
    path.write_text("")
    with pytest.raises(UserInputError, match=r"empty\.vdri: empty file"):
        read_vdri(path)
    path.write_text("<s>,<v>,<grad>,<stop>\n")
    with pytest.raises(UserInputError, match=r"empty\.vdri: needs at least 2 data rows, found 0"):
        read_vdri(path)


def test_different_shift_polygons_per_gear_are_refused(vecto: Path, tmp_path: Path) -> None:
    folder = copy_folder(vecto, "truck_40t_engineering", tmp_path)
    shutil.copy(folder / "ShiftPolygons.vgbs", folder / "Other.vgbs")
    gearbox_path = folder / "40t_Long_Haul_Truck.vgbx"
    document = json.loads(gearbox_path.read_text(encoding="utf-8-sig"))
    document["Body"]["Gears"][3]["ShiftPolygon"] = "Other.vgbs"
    gearbox_path.write_text(json.dumps(document), encoding="utf-8")
    expected = r"2 different shift polygons \(Other\.vgbs, ShiftPolygons\.vgbs\)"
    with pytest.raises(UserInputError, match=expected):
        truck_from_vecto(folder / JOB)


# --- hilbench truck show ----------------------------------------------------------------------


def test_truck_show_json_reports_the_files_values(vecto: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["truck", "show", str(vecto / "truck_40t_declaration" / JOB), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["engine"]["full_load_torque_nm"] == [row[1] for row in csv_rows(
        vecto / "truck_40t_declaration" / "40t_Long_Haul_Truck.vfld")]
    assert summary["engine"]["peak_torque_speed_rpm"] == [1000.0, 1400.0]
    assert summary["engine"]["peak_power_kw"] == pytest.approx(1857.0 * 1800.0 * np.pi / 30.0 / 1000.0)
    assert summary["gearbox"]["ratios"][0] == 14.93 and summary["axle"]["ratio"] == 2.59
    assert summary["vehicle"]["total_mass_kg"] == 33900.0
    assert "declaration mode, mission Long haul" in summary["source"]
    assert "not applied: cross-wind correction CdOfVdecl, shift polygons (none given)" in summary["source"]


def test_truck_show_text(vecto: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["truck", "show", str(vecto / "truck_40t_engineering" / JOB)]) == 0
    out = capsys.readouterr().out
    assert "2300 Nm at 1000-1400 rpm, 350.0 kW at 1800 rpm" in out
    assert "12 gears: 14.93 11.64 9.02 7.04 5.64 4.4 3.39 2.65 2.05 1.6 1.28 1" in out
    assert "33900 kg = curb 7100 + trailer/body 7500 + payload 19300" in out
    assert "shift polygon yes" in out


def test_truck_show_broken_job_is_one_line_and_status_2(
    vecto: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = copy_folder(vecto, "truck_40t_engineering", tmp_path)
    replace_line(folder / "40t_Long_Haul_Truck.vfld", 3, "600,1282,-148,fast")
    assert main(["truck", "show", str(folder / JOB)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == (
        f"hilbench truck: error: {folder / '40t_Long_Haul_Truck.vfld'}: line 3: column '<PT1> [s]' "
        "must be a finite number, got 'fast'\n"
    )


def test_truck_show_unknown_name_exits_2_without_traceback() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "server", "truck", "show", "no_such_truck"], capture_output=True, text=True,
        timeout=60, check=False,
    )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert "no_such_truck" in result.stderr and "v8_420kw_40t" in result.stderr


@pytest.mark.parametrize(
    ("retarder_type", "expected"),
    [
        ("Primary", r"Retarder\.Type' = 'Primary': a retarder on the gearbox input is not supported"),
        ("Magnetic", r"Retarder\.Type' must be one of None, .*got 'Magnetic'"),
    ],
)
def test_unsupported_retarder_types(vecto: Path, tmp_path: Path, retarder_type: str, expected: str) -> None:
    folder = copy_folder(vecto, "truck_40t_declaration", tmp_path)
    vehicle_path = folder / "40t_Long_Haul_Truck.vveh"
    document = json.loads(vehicle_path.read_text(encoding="utf-8-sig"))
    document["Body"]["Retarder"]["Type"] = retarder_type
    vehicle_path.write_text(json.dumps(document), encoding="utf-8")
    with pytest.raises(UserInputError, match=expected):
        read_job(folder / JOB)


def test_time_based_cycle_is_named(tmp_path: Path) -> None:
    path = tmp_path / "timed.vdri"
    path.write_text("<t>,<v>,<grad>\n0,0,0\n1,5,0\n")
    with pytest.raises(UserInputError, match=r"timed\.vdri: line 1: a time-based cycle \(column '<t>'\)"):
        read_vdri(path)


def test_job_cycle_paths(vecto: Path) -> None:
    declaration = read_job(vecto / "truck_40t_declaration" / JOB)
    paths = job_cycle_paths(declaration)
    assert [path.name for path in paths] == ["LongHaul.vdri", "RegionalDelivery.vdri"]
    assert read_vdri(paths[1]).distance_m[-1] == 25836.0
    engineering = job_cycle_paths(read_job(vecto / "truck_40t_engineering" / JOB))
    assert len(engineering) == len(json_body(vecto / "truck_40t_engineering" / JOB)["Cycles"])
    first = "truck_40t_engineering/../../Cycles/Cycle_AccelerateAtBrake_80_0_level.vdri"
    assert engineering[0] == vecto / first


def test_torque_converter_is_refused(vecto: Path, tmp_path: Path) -> None:
    folder = copy_folder(vecto, "truck_40t_engineering", tmp_path)
    gearbox_path = folder / "40t_Long_Haul_Truck.vgbx"
    document = json.loads(gearbox_path.read_text(encoding="utf-8-sig"))
    document["Body"]["TorqueConverter"]["Enabled"] = True
    gearbox_path.write_text(json.dumps(document), encoding="utf-8")
    with pytest.raises(UserInputError, match=r"vgbx: key 'Body\.TorqueConverter\.Enabled' is true"):
        read_job(folder / JOB)


def test_value_the_truck_refuses_names_the_job(vecto: Path, tmp_path: Path) -> None:
    folder = copy_folder(vecto, "truck_40t_engineering", tmp_path)
    gearbox_path = folder / "40t_Long_Haul_Truck.vgbx"
    document = json.loads(gearbox_path.read_text(encoding="utf-8-sig"))
    document["Body"]["Gears"][3]["Ratio"] = 20.0  # gear 3 above gear 2
    gearbox_path.write_text(json.dumps(document), encoding="utf-8")
    with pytest.raises(UserInputError) as error:
        truck_from_vecto(folder / JOB)
    assert str(error.value).startswith(f"{folder / JOB}: gearbox.gears ratios must decrease: gear 3 (20)")


def test_truck_show_mission(vecto: Path, capsys: pytest.CaptureFixture[str]) -> None:
    job = str(vecto / "truck_40t_declaration" / JOB)
    assert main(["truck", "show", job, "--mission", "Regional Delivery", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["vehicle"]["payload_kg"] == 12900.0
    assert main(["truck", "show", "v8_420kw_40t", "--mission", "Long haul"]) == 2
    assert "--mission and --loading apply to a declaration-mode VECTO job" in capsys.readouterr().err
    engineering = str(vecto / "truck_40t_engineering" / JOB)
    assert main(["truck", "show", engineering, "--mission", "Long haul"]) == 2
    assert "a mission or a loading can only be chosen for a declaration-mode job" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("key", "value"), [("FullLoadCurve", "40t_Long_Haul_Truck.vfld"), ("MaxTorque", 1800)]
)
def test_per_gear_torque_limit_is_refused(vecto: Path, tmp_path: Path, key: str, value: object) -> None:
    folder = copy_folder(vecto, "truck_40t_engineering", tmp_path)
    gearbox_path = folder / "40t_Long_Haul_Truck.vgbx"
    document = json.loads(gearbox_path.read_text(encoding="utf-8-sig"))
    document["Body"]["Gears"][1][key] = value
    gearbox_path.write_text(json.dumps(document), encoding="utf-8")
    with pytest.raises(UserInputError, match=rf"key 'Body\.Gears\[1\]\.{key}' limits the gear's torque"):
        read_job(folder / JOB)
