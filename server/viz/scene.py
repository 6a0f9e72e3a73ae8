"""The viser 3D scene beside the service: the road around the truck with its gradient and the cycle's
target speed, the truck on it pitching with the grade and its wheels turning, and the engine's crank
train moving with the run's crank angle.

The truck stays at the scene's origin and the road moves under it (the road's frame is shifted by the
distance driven and the altitude there), so viser's own camera controls keep it in view. The crank
train is drawn ENGINE_SCALE times life size above the truck: the crankshaft turns by the run's
`crank_angle_deg`; cylinder i's crank pin sits at phi_i = crank angle - theta_i (theta_i its gas-exchange
TDC, `engine.cylinder_offsets_rad`) from its bore axis, its piston at r cos phi + sqrt(l^2 - r^2 sin^2 phi)
from the crank axis (the slider-crank of the torque model); a V engine (8 cylinders or more) is drawn
with two banks at +-45 deg, cylinders 1..n/2 on the first. The cylinder that fired last (phi in
[360, 360 + 720/n) deg) and injects is lit; a cylinder whose injector is switched off is grey.

The scene reads published frames only (`FrameHub.frame`) about SCENE_HZ times a second in its own
thread; a paused run sends nothing new.
"""

from __future__ import annotations

import contextlib
import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser

from server.service.frames import Frame, FrameHub
from server.sim.driver.cycles import SpeedCycle
from server.sim.loop.closed_loop import ClosedLoop
from server.sim.plant import engine as en

SCENE_HZ = 30.0
ENGINE_SCALE = 6.0
ENGINE_POSITION = (2.0, 0.0, 6.5)  # above the cab
CAMERA_POSITION = (-2.0, -26.0, 11.0)
CAMERA_LOOK_AT = (0.0, 0.0, 4.0)
ROAD_BEHIND_M, ROAD_AHEAD_M = 150.0, 450.0
ROAD_STEP_M = 2.0
SPEED_HEIGHT_M_PER_KMH = 0.05  # the target-speed line: 80 km/h drawn 4 m above the road
SPEED_LINE_Y_M = -4.0
TRAILER = (13.6, 2.55, 3.0)  # length, width, height, m
CAB = (2.4, 2.5, 2.9)
AXLES_X_M = (4.6, 0.8, -7.0, -8.3, -9.6)  # front, drive axle, trailer axles (x from the cab's rear)
COLORS = {"road_flat": (110, 110, 110), "uphill": (200, 90, 60), "downhill": (70, 130, 200),
          "target": (44, 160, 44), "cab": (31, 119, 180), "trailer": (220, 220, 225), "wheel": (30, 30, 30),
          "crank": (120, 120, 130), "rod": (170, 170, 180), "piston": (190, 190, 200),
          "liner": (150, 160, 175), "firing": (255, 110, 20), "off": (80, 80, 80)}


@dataclass(frozen=True)
class Scenery:
    """What the scene draws of a run that does not change while it runs."""

    road_distance_m: np.ndarray
    road_gradient_pct: np.ndarray
    target_distance_m: np.ndarray  # the cycle's target speed along the road (empty: driven by hand)
    target_speed_kmh: np.ndarray
    wheel_radius_m: float
    crank_radius_m: float
    conrod_m: float
    bore_m: float
    cylinder_offset_rad: np.ndarray
    gradient_offset_pct: float = 0.0


def scenery_of(loop: ClosedLoop, cycle: SpeedCycle | None) -> Scenery:
    """A run's scenery from its loop (truck, the plant's road) and the cycle its driver follows."""
    engine = loop.truck.engine
    tables = loop.plant.tables
    target_s, target_kmh = np.zeros(0), np.zeros(0)
    if cycle is not None:
        if cycle.is_distance_based:
            target_s = np.asarray(cycle.position, float)
            target_kmh = np.asarray(cycle.target_speed_kmh, float)
        else:  # a time-based cycle along the distance its target speed covers (as `road_points`)
            speed = np.asarray(cycle.target_speed_kmh, float)
            steps = 0.5 * (speed[1:] + speed[:-1]) / 3.6 * np.diff(np.asarray(cycle.position, float))
            target_s, target_kmh = np.concatenate(([0.0], np.cumsum(steps))), speed
    return Scenery(np.asarray(tables.road_distance_m, float), np.asarray(tables.road_gradient_pct, float),
                   target_s, target_kmh, loop.truck.vehicle.dynamic_radius_m, engine.stroke_m / 2.0,
                   engine.conrod_m, engine.bore_m, en.cylinder_offsets_rad(engine))


class RoadHeights:
    """The road's height over distance: the slope sin(atan(gradient)) integrated from distance 0 (the
    gradient linear between the road's points and held beyond them, as the plant reads it), once, on a
    grid of ROAD_STEP_M with the road's own points; beyond the grid the end slopes go on."""

    def __init__(self, scenery: Scenery) -> None:
        s, g = scenery.road_distance_m, scenery.road_gradient_pct
        lo, hi = min(float(s[0]), 0.0) - ROAD_AHEAD_M, float(s[-1]) + ROAD_AHEAD_M
        grid = np.union1d(np.concatenate([np.arange(lo, hi, ROAD_STEP_M), [hi]]), s[(s > lo) & (s < hi)])
        slope = np.sin(np.arctan(np.interp(grid, s, g) / 100.0))
        height = np.concatenate([[0.0], np.cumsum(0.5 * (slope[1:] + slope[:-1]) * np.diff(grid))])
        self.grid, self.height = grid, height - np.interp(0.0, grid, height)
        self.end_slopes = (slope[0], slope[-1])

    def __call__(self, distance_m: np.ndarray) -> np.ndarray:
        d = np.asarray(distance_m, dtype=np.float64)
        below, above = self.grid[0], self.grid[-1]
        inside = np.interp(d, self.grid, self.height)
        return np.where(d < below, self.height[0] + (d - below) * self.end_slopes[0],
                        np.where(d > above, self.height[-1] + (d - above) * self.end_slopes[1], inside))


def quaternion(axis: str, angle_rad: float) -> np.ndarray:
    """wxyz of a rotation by angle about the x, y or z axis."""
    half = 0.5 * angle_rad
    wxyz = np.zeros(4)
    wxyz[0] = math.cos(half)
    wxyz["xyz".index(axis) + 1] = math.sin(half)
    return wxyz


def cylinder_mesh(radius: float, length: float, axis: str, segments: int = 20
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of a closed cylinder centred on the origin along the x, y or z axis."""
    angles = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(angles), radius * np.sin(angles)], axis=1)
    local = np.zeros((2 * segments + 2, 3))
    local[:segments, :2], local[:segments, 2] = ring, -0.5 * length
    local[segments:2 * segments, :2], local[segments:2 * segments, 2] = ring, 0.5 * length
    local[-2, 2], local[-1, 2] = -0.5 * length, 0.5 * length
    faces = []
    for k in range(segments):
        a, b = k, (k + 1) % segments
        faces += [(a, b, segments + b), (a, segments + b, segments + a),
                  (2 * segments, b, a), (2 * segments + 1, segments + a, segments + b)]
    order = {"x": (2, 0, 1), "y": (1, 2, 0), "z": (0, 1, 2)}[axis]
    return local[:, order], np.array(faces, dtype=np.uint32)


class CrankTrain:
    """The crank train's nodes and its kinematics (see the module docstring)."""

    def __init__(self, server: viser.ViserServer, scenery: Scenery) -> None:
        scene = server.scene
        self.r, self.l = scenery.crank_radius_m, scenery.conrod_m
        self.offsets_rad = scenery.cylinder_offset_rad
        n = self.offsets_rad.size
        self.banks_rad = np.array([(-math.pi / 4 if i < n // 2 else math.pi / 4) if n >= 8 else 0.0
                                   for i in range(n)])
        pitch = 1.3 * scenery.bore_m
        per_bank = n // 2 if n >= 8 else n
        self.x_m = np.array([(i % per_bank) * pitch + (0.5 * pitch if n >= 8 and i >= n // 2 else 0.0)
                             for i in range(n)])
        self.x_m -= 0.5 * (self.x_m.min() + self.x_m.max())
        self.root = scene.add_frame("/engine", show_axes=False, position=ENGINE_POSITION, scale=ENGINE_SCALE)
        self.crank = scene.add_frame("/engine/crankshaft", show_axes=False)
        length = float(self.x_m.max() - self.x_m.min()) + pitch
        shaft = cylinder_mesh(0.35 * self.r, length, "x")
        scene.add_mesh_simple("/engine/crankshaft/journal", *shaft, color=COLORS["crank"])
        self.pistons, self.rods, self.liners = [], [], []
        bore = scenery.bore_m
        for i in range(n):
            pin_local = self.banks_rad[i] - self.offsets_rad[i]  # pin angle in the turning shaft's frame
            scene.add_box(f"/engine/crankshaft/web{i + 1}", color=COLORS["crank"],
                          dimensions=(0.25 * bore, 0.3 * bore, self.r), wxyz=quaternion("x", -pin_local),
                          position=(self.x_m[i], 0.5 * self.r * math.sin(pin_local),
                                    0.5 * self.r * math.cos(pin_local)))
            bank = quaternion("x", -self.banks_rad[i])
            liner = cylinder_mesh(0.5 * bore * 1.08, 2.2 * self.r, "z")
            axis = self._axis(i)
            middle = (self.r + self.l + 0.2 * bore) * axis
            self.liners.append(scene.add_mesh_simple(
                f"/engine/liner{i + 1}", *liner, color=COLORS["liner"], opacity=0.35, wxyz=bank,
                position=(self.x_m[i], middle[1], middle[2])))
            piston = cylinder_mesh(0.5 * bore, 0.9 * bore, "z")
            self.pistons.append(scene.add_mesh_simple(f"/engine/piston{i + 1}", *piston,
                                                      color=COLORS["piston"], wxyz=bank))
            self.rods.append(scene.add_line_segments(f"/engine/rod{i + 1}", np.zeros((1, 2, 3)),
                                                     COLORS["rod"], thickness=0.15 * bore))
        self.crank_angle_deg = 0.0
        self.lit = np.zeros(n, dtype=bool)
        self.off = np.zeros(n, dtype=bool)

    def _axis(self, i: int) -> np.ndarray:
        return np.array([0.0, math.sin(self.banks_rad[i]), math.cos(self.banks_rad[i])])

    def phases_deg(self, crank_angle_deg: float) -> np.ndarray:
        """phi_i of each cylinder on the 720 deg cycle (0: gas-exchange TDC, 360: firing TDC)."""
        return (crank_angle_deg - np.degrees(self.offsets_rad)) % 720.0

    def piston_distance_m(self, phi_rad: np.ndarray) -> np.ndarray:
        """Piston pin from the crank axis along the bore: r cos phi + sqrt(l^2 - r^2 sin^2 phi)."""
        return self.r * np.cos(phi_rad) + np.sqrt(self.l ** 2 - (self.r * np.sin(phi_rad)) ** 2)

    def update(self, crank_angle_deg: float, injecting: np.ndarray, off: np.ndarray) -> None:
        theta = math.radians(crank_angle_deg)
        self.crank.wxyz = quaternion("x", -theta)
        phases = self.phases_deg(crank_angle_deg)
        phi = np.radians(phases)
        distance = self.piston_distance_m(phi)
        n = phases.size
        lit = (phases >= 360.0) & (phases < 360.0 + 720.0 / n) & injecting & ~off
        for i in range(n):
            axis = self._axis(i)
            angle = self.banks_rad[i] + phi[i]
            pin = np.array([self.x_m[i], self.r * math.sin(angle), self.r * math.cos(angle)])
            piston_pin = np.array([self.x_m[i], 0.0, 0.0]) + distance[i] * axis
            self.pistons[i].position = piston_pin + 0.3 * self.r * axis
            self.rods[i].points = np.array([[pin, piston_pin]])
            if lit[i] != self.lit[i] or off[i] != self.off[i]:
                state = "off" if off[i] else "firing" if lit[i] else None
                self.liners[i].color = COLORS[state or "liner"]
                self.pistons[i].color = COLORS[state or "piston"]
        self.crank_angle_deg, self.lit, self.off = crank_angle_deg, lit, off.copy()


class TruckScene:
    """The scene of one run (see the module docstring): built from its scenery, moved by its frames."""

    def __init__(self, server: viser.ViserServer, scenery: Scenery) -> None:
        self.server = server
        self.scenery = scenery
        self.heights = RoadHeights(scenery)
        scene = server.scene
        self.road = scene.add_frame("/road", show_axes=False)
        self._road_lines: list = []
        self._road_span = (math.inf, -math.inf)
        self.truck = scene.add_frame("/truck", show_axes=False)
        scene.add_box("/truck/cab", color=COLORS["cab"], dimensions=CAB,
                      position=(CAB[0] / 2 + 3.6, 0.0, CAB[2] / 2 + 0.9))
        scene.add_box("/truck/trailer", color=COLORS["trailer"], dimensions=TRAILER,
                      position=(-TRAILER[0] / 2 + 3.2, 0.0, TRAILER[2] / 2 + 1.2))
        radius = scenery.wheel_radius_m
        tyre = cylinder_mesh(radius, 0.35, "y")
        self.wheels = []
        for k, x in enumerate(AXLES_X_M):
            for side in (-1.0, 1.0):
                wheel = scene.add_frame(f"/truck/wheel{k}{'lr'[side > 0]}", show_axes=False,
                                        position=(x, side * 1.05, radius))
                scene.add_mesh_simple(f"{wheel.name}/tyre", *tyre, color=COLORS["wheel"])
                scene.add_box(f"{wheel.name}/spoke", color=(230, 230, 230),
                              dimensions=(0.12, 0.37, 1.6 * radius))
                self.wheels.append(wheel)
        self.speed_label = scene.add_label("/truck/speed", "", position=(0.0, 0.0, TRAILER[2] + 2.5))
        self.engine = CrankTrain(server, scenery)
        self.cylinders = scenery.cylinder_offset_rad.size

    def _draw_road(self, distance_m: float) -> None:
        """The road (and the target-speed line) from ROAD_BEHIND_M behind to ROAD_AHEAD_M ahead, in the
        road's frame; drawn again only once the truck has gone a third of the way to either end."""
        for handle in self._road_lines:
            handle.remove()
        s = np.arange(distance_m - ROAD_BEHIND_M, distance_m + ROAD_AHEAD_M + ROAD_STEP_M, ROAD_STEP_M)
        z = self.heights(s)
        road = self.scenery
        grade = np.interp(0.5 * (s[1:] + s[:-1]), road.road_distance_m, road.road_gradient_pct)
        points = np.stack([np.stack([s[:-1], np.zeros(s.size - 1), z[:-1]], 1),
                           np.stack([s[1:], np.zeros(s.size - 1), z[1:]], 1)], axis=1)
        kinds = np.where(grade > 0.5, "uphill", np.where(grade < -0.5, "downhill", "road_flat"))
        colors = np.array([COLORS[kind] for kind in kinds], dtype=np.uint8)
        scene = self.server.scene
        self._road_lines = [scene.add_line_segments("/road/surface", points, np.repeat(colors[:, None], 2, 1),
                                                    thickness=3.0)]
        target = self.scenery
        if target.target_distance_m.size:
            kmh = np.interp(s, target.target_distance_m, target.target_speed_kmh)
            line = np.stack([s, np.full(s.size, SPEED_LINE_Y_M), z + kmh * SPEED_HEIGHT_M_PER_KMH], 1)
            self._road_lines.append(scene.add_line_segments("/road/target_speed",
                                                            np.stack([line[:-1], line[1:]], 1),
                                                            COLORS["target"], thickness=0.25))
        self._road_span = (distance_m - ROAD_BEHIND_M / 3, distance_m + ROAD_AHEAD_M / 3)

    def update(self, frame: Frame, off: frozenset[int]) -> None:
        values = frame.values
        distance = values.get("distance_m", 0.0)
        if not self._road_span[0] <= distance <= self._road_span[1]:
            self._draw_road(distance)
        height = float(self.heights(np.array([distance]))[0])
        self.road.position = (-distance, 0.0, -height)
        self.truck.wxyz = quaternion("y", -math.atan(values.get("road_gradient_pct", 0.0) / 100.0))
        rolled = distance / self.scenery.wheel_radius_m
        for wheel in self.wheels:
            wheel.wxyz = quaternion("y", rolled)
        widths = np.array([values.get(f"cyl{i + 1}_pulse_width_ms", 0.0) for i in range(self.cylinders)])
        off_mask = np.array([i + 1 in off for i in range(self.cylinders)])
        self.engine.update(values.get("crank_angle_deg", 0.0), widths > 0.0, off_mask)
        target = ""
        if self.scenery.target_distance_m.size:
            kmh = float(np.interp(distance, self.scenery.target_distance_m, self.scenery.target_speed_kmh))
            target = f", target {kmh:.0f} km/h"
        self.speed_label.text = (f"{values.get('vehicle_speed_kmh', 0.0):.1f} km/h{target}, "
                                 f"{values.get('engine_speed_rpm', 0.0):.0f} rpm, "
                                 f"gear {values.get('gear', 0):.0f}")

    def remove(self) -> None:
        for handle in (*self._road_lines, self.road, self.truck, self.engine.root):
            handle.remove()


class SceneServer:
    """viser on its own port, and the thread that draws the newest frame SCENE_HZ times a second.
    `scenery(run_id)` and `injectors_off(run_id)` come from the service (see viewers.py)."""

    def __init__(self, hub: FrameHub, scenery: Callable[[str], Scenery | None],
                 injectors_off: Callable[[str], frozenset[int]], host: str = "127.0.0.1",
                 port: int = 0) -> None:
        self.hub = hub
        self._scenery = scenery
        self._injectors_off = injectors_off
        with contextlib.redirect_stdout(sys.stderr):  # viser's banner: stdout is for a command's output
            self.server = viser.ViserServer(host=host, port=port, label="hilbench", verbose=False)
        self.server.scene.set_up_direction("+z")
        # viser's panel docked at the right edge and minimized to its strip (a click there shows it; it
        # floated over half a 1280x800 tab), the camera on the cab and the crank train above it
        self.server.gui.configure_theme(control_width="small", show_logo=False, show_share_button=False)
        self.server.gui.main_panel.dock_right()
        self.server.gui.main_panel.minimize()
        self.server.initial_camera.position = CAMERA_POSITION
        self.server.initial_camera.look_at = CAMERA_LOOK_AT
        self.scene: TruckScene | None = None
        self.run_id: str | None = None
        self.updates: deque[float] = deque(maxlen=int(5 * SCENE_HZ))
        self._seq = -1
        self._drawing = threading.Lock()  # the scene's thread, or a caller drawing a frame itself
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="hilbench-viser", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return self.server.get_port()

    def rate_hz(self, window_s: float = 1.0) -> float:
        """Scene updates per second over the last window_s of wall time."""
        now = time.monotonic()
        return sum(1 for t in list(self.updates) if now - t <= window_s) / window_s

    def draw(self, frame: Frame) -> bool:
        """Draw one frame (a new run's scene first); False when there is nothing to draw."""
        if frame.run_id is None:
            return False
        with self._drawing:
            if frame.run_id != self.run_id:
                scenery = self._scenery(frame.run_id)
                if scenery is None:
                    return False
                if self.scene is not None:
                    self.scene.remove()
                self.scene, self.run_id = TruckScene(self.server, scenery), frame.run_id
            with self.server.atomic():
                self.scene.update(frame, self._injectors_off(frame.run_id))
            self.updates.append(time.monotonic())
        return True

    def _serve(self) -> None:
        period = 1.0 / SCENE_HZ
        due = time.monotonic()
        while not self._stopping.is_set():
            frame = self.hub.frame
            if frame.seq != self._seq:
                self._seq = frame.seq
                self.draw(frame)
            due += period
            delay = due - time.monotonic()
            if delay < -period:  # fell behind (a long pause): start counting again from now
                due, delay = time.monotonic(), 0.0
            self._stopping.wait(max(delay, 0.0))

    def stop(self) -> None:
        self._stopping.set()
        self._thread.join(5.0)
        with contextlib.redirect_stdout(sys.stderr):
            self.server.stop()
