"""Speed cycles: VECTO .vdri and time-based CSV/inline tables, lookups, stops, look-ahead, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.errors import UserInputError
from server.paths import vecto_dir
from server.sim.driver.cycles import cycle_from_table, load_cycle


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture
def stop_and_go(tmp_path):
    """Like VECTO's stop-and-go cycle, shorter: stop 2 s at 0, 60 km/h, stop 3 s at 400 m, 40 km/h to 800."""
    rows = ["<s>,<v>,<grad>,<stop>", "0,0,0,2", "1,60,0,0", "200,60,2,0", "400,0,2,3", "401,40,-1,0",
            "800,40,0,0"]
    return load_cycle(write(tmp_path, "stop_go.vdri", "\n".join(rows) + "\n"))


def test_distance_cycle_holds_each_rows_speed_and_drives_away_from_stops(stop_and_go):
    c = stop_and_go
    assert c.is_distance_based and c.end == 800.0
    assert c.target_speed_at(0.0) == 60.0  # the stop at 0 is served by waiting; then the next row's speed
    assert c.target_speed_at(150.0) == 60.0
    assert c.target_speed_at(400.5) == 40.0
    assert c.target_speed_at(800.0) == 0.0  # the cycle has ended
    assert c.finished(800.0) and not c.finished(799.9)


def test_gradient_is_linear_between_rows_like_the_plant_road(stop_and_go):
    assert stop_and_go.gradient_at(100.0) == pytest.approx(2.0 * 99.0 / 199.0)
    assert stop_and_go.gradient_at(300.0) == pytest.approx(2.0)
    assert stop_and_go.road_points()[:3] == [(0.0, 0.0), (1.0, 0.0), (200.0, 2.0)]


def test_next_stop_after_the_last_served_one(stop_and_go):
    first = stop_and_go.next_stop(-math.inf)
    assert (first.distance_m, first.stop_time_s) == (0.0, 2.0)
    second = stop_and_go.next_stop(first.distance_m)
    assert (second.distance_m, second.stop_time_s) == (400.0, 3.0)
    assert stop_and_go.next_stop(second.distance_m) is None


def test_lookahead_brakes_onto_the_stop_with_the_planned_deceleration(stop_and_go):
    decel = 0.5
    # 16.67 m/s needs v^2 / (2 a) = 277.8 m to stop: before that point the cycle speed holds
    assert stop_and_go.lookahead_target_kmh(100.0, decel, served_stop_m=0.0) == 60.0
    for gap_m in (250.0, 100.0, 10.0):
        expected = math.sqrt(2.0 * decel * gap_m) * 3.6
        assert stop_and_go.lookahead_target_kmh(400.0 - gap_m, decel, 0.0) == pytest.approx(expected)
    # a stop not yet served but already passed asks for 0 now; once served, drive on at 40 km/h
    assert stop_and_go.lookahead_target_kmh(402.0, decel, served_stop_m=0.0) == 0.0
    assert stop_and_go.lookahead_target_kmh(402.0, decel, served_stop_m=400.0) == 40.0


def test_lookahead_onto_a_lower_speed_ahead(tmp_path):
    c = load_cycle(write(tmp_path, "down.vdri", "<s>,<v>,<stop>\n0,80,0\n1000,50,0\n2000,50,0\n"))
    v1, v2, a = 80.0 / 3.6, 50.0 / 3.6, 0.4
    start_m = 1000.0 - (v1**2 - v2**2) / (2.0 * a)
    assert c.lookahead_target_kmh(start_m - 1.0, a) == 80.0
    assert c.lookahead_target_kmh(start_m + 100.0, a) == pytest.approx(
        math.sqrt(v2**2 + 2 * a * (1000.0 - start_m - 100.0)) * 3.6)
    assert c.lookahead_target_kmh(1500.0, a) == 50.0


def test_time_cycle_from_csv_is_linear_in_time(tmp_path):
    path = write(tmp_path, "city.csv", "# a test cycle\ntime_s,speed_kmh,gradient_pct\n0,0,0\n10,36,1\n"
                 "20,36,1\n30,0,0\n")
    c = load_cycle(path)
    assert not c.is_distance_based and c.end == 30.0
    assert c.target_speed_at(5.0) == pytest.approx(18.0)
    assert c.gradient_at(5.0) == pytest.approx(0.5)
    assert c.next_stop(-math.inf) is None
    # the cycle brakes at 1 m/s^2 from 20 s; planning 0.5 m/s^2 (1.8 km/h per s) onto 0 km/h at 30 s
    # means slowing down from 10 s on
    assert c.lookahead_target_kmh(10.0, 0.5) == pytest.approx(36.0)
    assert c.lookahead_target_kmh(20.0, 0.5) == pytest.approx(1.8 * 10.0)
    assert c.lookahead_target_kmh(25.0, 0.5) == pytest.approx(1.8 * 5.0)
    # the road covers the cycle's distance: 50 m + 100 m + 50 m
    points = c.road_points()
    assert [p[0] for p in points] == pytest.approx([0.0, 50.0, 150.0, 200.0])


def test_inline_table_is_a_time_based_cycle_and_standstill_adds_no_road():
    c = cycle_from_table([[0, 0], [5, 0], [15, 36, 2.0], [60, 36, 2.0]], "profile.yaml: cycle")
    assert not c.is_distance_based
    assert c.target_speed_at(10.0) == pytest.approx(18.0)
    assert [p[0] for p in c.road_points()] == pytest.approx([0.0, 50.0, 500.0])


def test_vecto_cycles_load(tmp_path):
    folder = vecto_dir() / "cycles_driver_strategy"
    if not folder.is_dir():
        pytest.skip(f"VECTO data not found at {folder}")
    c = load_cycle(folder / "Cycle_Drive_stop_85_stop_85_level.vdri")
    stops = [(s.distance_m, s.stop_time_s) for s in (c.next_stop(-1.0), c.next_stop(0.0))]
    assert stops == [(0.0, 2.0), (2000.0, 2.0)]
    assert c.target_speed_at(0.0) == 85.0 and c.end == 3000.0
    mission = load_cycle(vecto_dir() / "cycles_mission" / "UrbanDelivery.vdri")
    assert int(np.count_nonzero(mission.is_stop)) == 27


@pytest.mark.parametrize(
    "name, text, message",
    [
        ("c.txt", "x", r"unknown extension '\.txt'; allowed: \.vdri, \.csv"),
        ("c.csv", "time_s,speed_kmh\n0,0\n5,fast\n", r"line 3: column 'speed_kmh' must be a finite number"),
        ("c.csv", "time_s,speed\n0,0\n5,1\n", r"line 1: no column 'speed_kmh'"),
        ("c.csv", "time_s,speed_kmh\n0,0\n0,1\n", r"line 3: column 'time_s' must increase strictly"),
        ("c.csv", "time_s,speed_kmh\n0,0\n5,-3\n",
         r"line 3: column 'speed_kmh' must be within \[0, 200\], got -3"),
        ("c.csv", "time_s,speed_kmh,gradient_pct\n0,0,0\n5,10,120\n",
         r"line 3: column 'gradient_pct' must be within \[-100, 100\], got 120"),
        ("c.vdri", "<s>,<v>,<grad>,<stop>\n0,0,0,2\n10,300,0,0\n", r"line 3: column '<v>' must be within"),
        ("c.vdri", "<s>,<v>,<stop>\n0,0,2\n0,10,0\n", r"line 3: column '<s>' must increase strictly"),
    ],
)
def test_bad_cycle_files_name_the_file_line_and_column(tmp_path, name, text, message):
    path = write(tmp_path, name, text)
    with pytest.raises(UserInputError, match=message) as info:
        load_cycle(path)
    assert str(path) in str(info.value)


def test_missing_cycle_file_is_named(tmp_path):
    with pytest.raises(UserInputError, match="absent.vdri: file not found"):
        load_cycle(tmp_path / "absent.vdri")


@pytest.mark.parametrize(
    "rows, message",
    [
        ([[0, 0]], "at least 2 rows"),
        ([[0, 0], [5]], r"cycle\[1\]: expected \[time_s, speed_kmh\]"),
        ([[0, 0], [5, "fast"]], r"cycle\[1\]: expected"),
        ([[0, 0], [0, 5]], r"cycle\[1\]: time_s must increase strictly"),
        ([[0, 0], [5, 250]], r"cycle\[1\] speed_kmh must be within \[0, 200\]"),
        ([[-1, 0], [5, 20]], r"cycle\[0\]: time_s must be >= 0"),
    ],
)
def test_bad_inline_tables_name_the_row(rows, message):
    with pytest.raises(UserInputError, match=message):
        cycle_from_table(rows, "p.yaml: cycle")


def test_lookahead_needs_a_positive_deceleration(stop_and_go):
    with pytest.raises(UserInputError, match="deceleration must be > 0"):
        stop_and_go.lookahead_target_kmh(0.0, 0.0)


def test_lookups_and_lookahead_give_numpys_numbers_along_a_vecto_cycle():
    """The per-task look-ups (bisect on lists, the compiled look-ahead) against numpy's formulas on
    UrbanDelivery's rows, stops pending or served, and the compiled look-ahead against its Python twin."""
    from server.sim.driver.cycles import lookahead_kmh

    path = vecto_dir() / "cycles_mission" / "UrbanDelivery.vdri"
    if not path.is_file():
        pytest.skip(f"VECTO data not found at {path} (set HILBENCH_VECTO_DIR)")
    c = load_cycle(path)
    a = 0.5
    horizon = (c.max_speed_kmh / 3.6) ** 2 / (2.0 * a)
    stream = np.random.default_rng(3)
    for position in [*stream.uniform(-5.0, c.end + 5.0, 300), *c.position[::40]]:
        position = float(position)
        row = max(int(np.searchsorted(c.position, position, side="right")) - 1, 0)
        target = 0.0 if position >= c.end else float(c.drive_speed_kmh[row])
        assert c.target_speed_at(position) == target
        assert c.gradient_at(position) == float(np.interp(position, c.position, c.gradient_pct))
        for served in (-math.inf, position - 10.0, position + 10.0):
            pending = c.is_stop & (c.position > served)
            first = int(np.searchsorted(c.position, position, side="right"))
            last = int(np.searchsorted(c.position, position + horizon + 1.0, side="right"))
            speed_m_s = np.where(pending[first:last], 0.0, c.drive_speed_kmh[first:last]) / 3.6
            allowed = np.sqrt(speed_m_s**2 + 2.0 * a * (c.position[first:last] - position)) * 3.6
            expected = 0.0 if np.any(pending[:first]) else float(min(target, allowed.min(initial=math.inf)))
            assert c.lookahead_target_kmh(position, a, served) == expected
            arguments = (position, a, served, target, horizon, True, c.position, c.drive_speed_kmh,
                         c.target_speed_kmh, c.is_stop)
            assert lookahead_kmh(*arguments) == lookahead_kmh.py_func(*arguments)
