"""Recordings: CSV and MDF4 round trips with units and events, units from names, bad paths and data."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from server.errors import UserInputError
from server.sim.ecu.faults import DtcRecord, FaultEvent
from server.sim.scenarios.recording import (
    RecordedEvent,
    events_from_dtcs,
    events_from_faults,
    read_recording,
    sidecar_path,
    unit_for_signal,
    write_recording,
)


def sample_run():
    time_s = np.arange(200) * 0.01
    signals = {
        "engine_speed_rpm": 600.0 + 50.0 * np.sin(time_s),
        "vehicle_speed_kmh": np.linspace(0.0, 12.3456789, time_s.size),
        "gear": (time_s > 1.0).astype(np.int64) + 1,
        "charge_air_pressure_bar": np.full(time_s.size, 1.013),
        "injection_quantity_mg": 1.0 / 3.0 + time_s,
    }
    events = [
        RecordedEvent(1.5, "dtc_set", "P0105", "charge_air_pressure out_of_range"),
        RecordedEvent(0.5, "fault_on", "charge_air_pressure", "short_to_ground 0"),
    ]
    return time_s, signals, events


@pytest.mark.parametrize("suffix", [".csv", ".mf4"])
def test_round_trip_keeps_values_names_order_units_and_events(tmp_path, suffix):
    time_s, signals, events = sample_run()
    path = tmp_path / f"run{suffix}"
    write_recording(path, time_s, signals, {"gear": "-"}, events)
    rec = read_recording(path)
    np.testing.assert_array_equal(rec.time_s, time_s)
    assert list(rec.signals) == list(signals)
    for name, values in signals.items():
        np.testing.assert_array_equal(rec.signals[name], values)
    assert rec.units == {
        "engine_speed_rpm": "rpm", "vehicle_speed_kmh": "km/h", "gear": "-",
        "charge_air_pressure_bar": "bar", "injection_quantity_mg": "mg",
    }
    assert rec.events == tuple(sorted(events, key=lambda e: e.time_s))


def test_csv_is_a_plain_table_with_time_first_and_units_in_the_sidecar(tmp_path):
    time_s, signals, events = sample_run()
    path = tmp_path / "run.csv"
    write_recording(path, time_s, signals, events=events)
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["time_s", *signals]
    assert len(rows) == time_s.size + 1
    assert all(float(row[0]) == t for row, t in zip(rows[1:], time_s, strict=True))
    sidecar_path(path).unlink()
    rec = read_recording(path)
    assert rec.units["engine_speed_rpm"] == "rpm" and rec.events == ()


def test_mf4_channels_carry_units_and_time_is_the_master(tmp_path):
    from asammdf import MDF

    time_s, signals, events = sample_run()
    path = tmp_path / "run.mf4"
    write_recording(path, time_s, signals, events=events)
    with MDF(str(path)) as mdf:
        speed = mdf.get("engine_speed_rpm")
        assert speed.unit == "rpm"
        np.testing.assert_array_equal(speed.timestamps, time_s)
        kinds = mdf.get("event_kind")
        np.testing.assert_array_equal(kinds.timestamps, [0.5, 1.5])
        assert [bytes(k).decode() for k in kinds.samples] == ["fault_on", "dtc_set"]


@pytest.mark.parametrize(
    "name, unit",
    [
        ("engine_speed_rpm", "rpm"), ("engine_torque_nm", "Nm"), ("vehicle_speed_kmh", "km/h"),
        ("charge_air_pressure_bar", "bar"), ("injection_quantity_mg", "mg"), ("pulse_width_ms", "ms"),
        ("road_gradient_pct", "%"), ("distance_m", "m"), ("time_s", "s"), ("fuel_rate_gph", "g/h"),
        ("crank_angle_deg", "deg"), ("cyl3_torque_nm", "Nm"), ("cyl8_pulse_width_ms", "ms"),
        ("vehicle_acceleration_m_s2", "m/s^2"), ("wheel_speed_m_s", "m/s"),
        ("coolant_temperature_degc", "degC"),
        ("gear", ""), ("pedal", ""), ("smoke_limited", ""), ("injectors_active", ""), ("clutch", ""),
    ],
)
def test_unit_follows_from_the_name_suffix(name, unit):
    assert unit_for_signal(name) == unit


def test_fault_and_dtc_records_become_events():
    faults = [FaultEvent(2.0, "injector_3", "switched_off", 0.0, True),
              FaultEvent(5.0, "injector_3", "switched_off", 0.0, False)]
    dtcs = [DtcRecord("P0203", "cyl3", "circuit_open", 2.2, 5.3), DtcRecord("P0105", "map", "short", 4.0)]
    assert [(e.time_s, e.kind, e.name) for e in events_from_faults(faults)] == [
        (2.0, "fault_on", "injector_3"), (5.0, "fault_off", "injector_3")]
    assert [(e.time_s, e.kind, e.name) for e in events_from_dtcs(dtcs)] == [
        (2.2, "dtc_set", "P0203"), (5.3, "dtc_cleared", "P0203"), (4.0, "dtc_set", "P0105")]


def test_rewriting_replaces_the_file_and_leaves_no_temporary(tmp_path):
    time_s, signals, _ = sample_run()
    path = tmp_path / "run.mf4"
    write_recording(path, time_s, signals)
    write_recording(path, time_s[:10], {"gear": signals["gear"][:10]})
    assert list(read_recording(path).signals) == ["gear"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mf4"]


def test_failed_write_keeps_the_previous_recording(tmp_path):
    time_s, signals, _ = sample_run()
    path = tmp_path / "run.csv"
    write_recording(path, time_s, signals)
    before = path.read_bytes()
    with pytest.raises(UserInputError, match="'bad_rpm'"):
        write_recording(path, time_s, {"bad_rpm": np.zeros(3)})
    assert path.read_bytes() == before


@pytest.mark.parametrize(
    "name, message",
    [
        ("run.txt", r"unknown extension '\.txt'; allowed: \.csv, \.mf4"),
        ("run", r"unknown extension '\(none\)'"),
        ("missing/run.csv", "directory .*missing does not exist"),
    ],
)
def test_bad_paths_name_the_path_and_what_is_allowed(tmp_path, name, message):
    time_s, signals, _ = sample_run()
    with pytest.raises(UserInputError, match=message):
        write_recording(tmp_path / name, time_s, signals)


def test_reading_bad_files_names_the_file_and_line(tmp_path):
    with pytest.raises(UserInputError, match="no such file"):
        read_recording(tmp_path / "absent.mf4")
    with pytest.raises(UserInputError, match="unknown extension"):
        read_recording(tmp_path / "run.parquet")
    broken = tmp_path / "broken.csv"
    broken.write_text("time_s,engine_speed_rpm\n0.0,600\n0.01,fast\n")
    with pytest.raises(UserInputError, match=r"line 3, column 'engine_speed_rpm': not a number: 'fast'"):
        read_recording(broken)
    no_mdf = tmp_path / "fake.mf4"
    no_mdf.write_text("not mdf")
    with pytest.raises(UserInputError, match="not a readable MDF4 file"):
        read_recording(no_mdf)


@pytest.mark.parametrize(
    "time_s, signals, message",
    [
        (np.array([0.0, 0.1, 0.1]), {"gear": np.zeros(3)}, "time_s must increase strictly; sample 2"),
        (np.array([0.0, np.nan]), {"gear": np.zeros(2)}, "time_s must be finite"),
        (np.arange(3.0), {"Engine Speed": np.zeros(3)}, "'Engine Speed' must be lower_snake_case"),
        (np.arange(3.0), {"gear": np.zeros(4)}, "signal 'gear' must be numbers of shape"),
        (np.arange(3.0), {}, "at least one signal"),
    ],
)
def test_bad_data_names_the_signal(tmp_path, time_s, signals, message):
    with pytest.raises(UserInputError, match=message):
        write_recording(tmp_path / "run.csv", time_s, signals)


def test_units_for_a_signal_that_is_not_recorded_are_refused(tmp_path):
    time_s, signals, _ = sample_run()
    with pytest.raises(UserInputError, match="units given for 'pedal'"):
        write_recording(tmp_path / "run.mf4", time_s, signals, {"pedal": ""})
