"""The viser scene, checked through viser's own Python handles: the crankshaft turns by the run's crank
angle at the frame's time, each piston sits where the slider-crank puts it, the cylinder that fired
last is lit, a cylinder whose injector is switched off is grey, the truck pitches with the grade."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.service.session import Session
from server.viz.scene import COLORS, RoadHeights, Scenery, SceneServer
from server.viz.viewers import session_injectors_off, session_scenery
from tests.conftest import ready


def handle_angle_deg(wxyz, axis: int) -> float:
    """The angle of a rotation about one axis (1 x, 2 y, 3 z) from its quaternion."""
    return math.degrees(2.0 * math.atan2(wxyz[axis], wxyz[0]))


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    session = Session(tmp_path_factory.mktemp("scene"))
    session.start()
    server = SceneServer(session.hub, session_scenery(session), session_injectors_off(session))
    try:
        ready(session)
        yield session, server
    finally:
        server.stop()
        session.shutdown()


def test_the_crank_train_moves_with_the_runs_crank_angle(scene):
    session, server = scene
    session.call("start", {"mode": "paused"})
    for tasks in (30, 13, 1):
        session.call("step", {"tasks": tasks})
        frame = session.hub.frame
        assert server.draw(frame)
        engine = server.scene.engine
        crank = frame.values["crank_angle_deg"]
        assert engine.crank_angle_deg == crank
        turned = -handle_angle_deg(engine.crank.wxyz, 1)  # the shaft turns by -theta about x
        assert (turned - crank) % 360.0 == pytest.approx(0.0, abs=1e-9) or \
            (turned - crank) % 360.0 == pytest.approx(360.0, abs=1e-9)
        phi = np.radians(engine.phases_deg(crank))
        for i, piston in enumerate(engine.pistons):
            axis = np.array([0.0, math.sin(engine.banks_rad[i]), math.cos(engine.banks_rad[i])])
            along = float(np.dot(np.asarray(piston.position) - [engine.x_m[i], 0.0, 0.0], axis))
            expected = engine.r * math.cos(phi[i]) + math.sqrt(engine.l**2 - (engine.r * math.sin(phi[i]))**2)
            assert along == pytest.approx(expected + 0.3 * engine.r, rel=1e-9)
        lit = [i for i, liner in enumerate(engine.liners) if liner.color == COLORS["firing"]]
        assert len(lit) == 1 and 360.0 <= engine.phases_deg(crank)[lit[0]] < 450.0  # V8 at idle: one fires


def test_an_injector_switched_off_greys_its_cylinder(scene):
    session, server = scene
    session.call("start", {"mode": "paused"})
    session.call("step", {"tasks": 20})
    fault = session.call("fault_add", {"target": "cyl3", "kind": "injector_off"})["result"]["fault"]
    for tasks in range(8):  # whatever the crank angle: cylinder 3 stays grey, never lit
        session.call("step", {"tasks": 1 + tasks})
        server.draw(session.hub.frame)
        liners = server.scene.engine.liners
        assert liners[2].color == COLORS["off"] and server.scene.engine.pistons[2].color == COLORS["off"]
        assert all(liner.color != COLORS["off"] for k, liner in enumerate(liners) if k != 2)
    session.call("fault_remove", {"id": fault["id"]})
    session.call("step", {"tasks": 1})
    server.draw(session.hub.frame)
    assert server.scene.engine.liners[2].color != COLORS["off"]


def test_the_truck_pitches_with_the_grade_of_the_cycle_road(scene):
    session, server = scene
    session.call("start", {"profile": "cruise_control_gradient", "mode": "paused"})
    session.call("step", {"tasks": 30})
    frame = session.hub.frame
    server.draw(frame)
    grade = frame.values["road_gradient_pct"]
    pitch_deg = -handle_angle_deg(server.scene.truck.wxyz, 2)
    assert pitch_deg == pytest.approx(math.degrees(math.atan(grade / 100)))
    distance = frame.values["distance_m"]
    height = RoadHeights(server.scene.scenery)(np.array([distance]))[0]
    assert tuple(server.scene.road.position) == pytest.approx((-distance, 0.0, -height))
    assert "target 60 km/h" in server.scene.speed_label.text
    rolled = handle_angle_deg(server.scene.wheels[0].wxyz, 2)
    assert math.radians(rolled) % (2 * math.pi) == pytest.approx(
        (distance / server.scene.scenery.wheel_radius_m) % (2 * math.pi), abs=1e-9)


def test_the_road_height_integrates_the_gradient():
    scenery = Scenery(np.array([0.0, 100.0, 100.1, 400.0]), np.array([0.0, 0.0, 5.0, 5.0]), np.zeros(0),
                      np.zeros(0), 0.5, 0.07, 0.25, 0.13, np.zeros(8))
    heights = RoadHeights(scenery)(np.array([50.0, 100.0, 300.0, 2000.0]))
    assert heights[0] == pytest.approx(0.0, abs=1e-12) and heights[1] == pytest.approx(0.0, abs=1e-12)
    slope = math.sin(math.atan(0.05))
    assert heights[2] == pytest.approx(slope * 199.95, rel=1e-4)
    assert heights[3] == pytest.approx(slope * 1899.95, rel=1e-4)  # beyond the road: its last gradient
