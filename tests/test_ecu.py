"""FMR and PLD functions: pedal map, cruise control, limiter, engine brake, idle PI, smoke and inverse maps.

The closed-loop tests drive the ECU against the smallest plant that shows each function: a crankshaft
inertia for the governor, and a truck as one mass on driving resistances (rolling, air, gradient) in a
fixed gear for cruise control and the limiter; the ECU reaches it through the in-process CAN bus.
"""

import math

import numpy as np
import pytest

from server.errors import UserInputError
from server.sim.ecu.can_bus import InProcessBus, TruckCan
from server.sim.ecu.fmr import (
    BUTTON_MINUS,
    BUTTON_OFF,
    BUTTON_PLUS,
    BUTTON_RESUME,
    BUTTON_SET,
    CRUISE_ACTIVE,
    CRUISE_OFF,
    CRUISE_SUSPENDED,
    Fmr,
    FmrInputs,
    FmrParams,
)
from server.sim.ecu.maps import interp2
from server.sim.ecu.pld import (
    P_GOVERNOR_I,
    P_QUANTITY_MG,
    P_SMOKE_LIMITED,
    P_SMOKE_MG,
    P_TORQUE_NM,
    Pld,
    PldParams,
    PldSensors,
    governor_step,
    inverse_torque_map,
    pld_cylinder_event,
    pld_quantity_task,
    smoke_limit_quantity_mg,
    torque_map_from_efficiency,
)
from server.sim.ecu.sensors import injected_quantity_mg

STEP_S = 500e-6
CYLINDERS = 8
# an 8-cylinder 15.9 l truck diesel of about 420 kW (the source's engine class)
SPEED_RPM = np.array([500.0, 600, 800, 1000, 1100, 1300, 1500, 1800, 2100, 2300])
FULL_LOAD_NM = np.array([1100.0, 1500, 2200, 2700, 2700, 2600, 2500, 2230, 1500, 200])
DRAG_NM = -(100.0 + 0.06 * SPEED_RPM)
QUANTITY_MG = np.arange(0.0, 325.0, 25.0)
INDICATED_EFFICIENCY = 0.45
FIRING_ORDER = (1, 5, 4, 2, 6, 3, 7, 8)
ENGINE_INERTIA_KG_M2 = 5.0
RPM_PER_RAD_S = 30.0 / math.pi


def firing_tdc_deg() -> np.ndarray:
    tdc = np.zeros(CYLINDERS)
    for slot, cylinder in enumerate(FIRING_ORDER):
        tdc[cylinder - 1] = 90.0 * slot
    return tdc


def pld_params(**settings) -> PldParams:
    torque = torque_map_from_efficiency(SPEED_RPM, QUANTITY_MG, INDICATED_EFFICIENCY, DRAG_NM, CYLINDERS)
    q, n = np.meshgrid(QUANTITY_MG, SPEED_RPM, indexing="ij")
    return PldParams(
        speed_axis_rpm=SPEED_RPM,
        quantity_axis_mg=QUANTITY_MG,
        torque_map_nm=torque,
        full_load_speed_rpm=SPEED_RPM,
        full_load_torque_nm=FULL_LOAD_NM,
        soi_map_deg=4.0 + 0.004 * n + 0.02 * q,
        pressure_map_bar=np.minimum(300.0 + 0.4 * n + 2.5 * q, 1500.0),
        firing_tdc_deg=firing_tdc_deg(),
        **settings,
    )


def fmr_params(**settings) -> FmrParams:
    return FmrParams.from_engine_curves(SPEED_RPM, FULL_LOAD_NM, DRAG_NM, **settings)


@pytest.fixture(scope="module")
def codec() -> TruckCan:
    return TruckCan()


def engine_torque_nm(pld: Pld, speed_rpm: float, cylinders_firing: int = CYLINDERS) -> float:
    """Mean crankshaft torque of the quantities the PLD commands, `cylinders_firing` of them injecting."""
    p = pld.params
    q_mg = float(pld.quantity_mg.mean())
    full = interp2(q_mg, speed_rpm, p.quantity_axis_mg, p.speed_axis_rpm, p.torque_map_nm)
    drag = interp2(0.0, speed_rpm, p.quantity_axis_mg, p.speed_axis_rpm, p.torque_map_nm)
    return drag + (full - drag) * cylinders_firing / CYLINDERS


class Loop:
    """FMR and PLD on the in-process bus at 500 us base steps, tasks every 10 ms, crank events per task."""

    def __init__(self, codec, fmr: FmrParams | None = None, pld: PldParams | None = None):
        self.bus = InProcessBus(codec.latency_steps_by_id(STEP_S))
        self.fmr = Fmr(fmr or fmr_params(), codec, STEP_S)
        self.pld = Pld(pld or pld_params(), codec, STEP_S)
        self.step = 0

    def task(self, fmr_inputs: FmrInputs | None, sensors: PldSensors) -> None:
        """One 10 ms period: both units take what arrived, run and transmit; then every crank event.
        (Frames delivered between tasks are only read at the task, so one receive per task is enough.)"""
        frames = self.bus.receive(self.step)
        self.fmr.mailbox.take(frames)
        self.pld.mailbox.take(frames)
        if fmr_inputs is not None:
            self.fmr.task(fmr_inputs)
            self.fmr.transmit(self.step, self.bus)
        self.pld.task(self.step, sensors)
        for cylinder in range(self.pld.params.cylinders):
            self.pld.crank_event(cylinder)
        self.pld.transmit(self.step, self.bus)
        self.step += self.fmr.task_steps

    def pld_torque_nm(self) -> float:
        state = self.fmr.mailbox.values.get("PLD_EngineState")
        return 0.0 if state is None else state["engine_torque_nm"]


def run_idle(
    loop: Loop,
    seconds: float,
    speed_rpm: float,
    load_nm,
    cylinders_firing=CYLINDERS,
    pedal: float = 0.0,
    pto_rpm: float = 0.0,
):
    """Crankshaft inertia J dw/dt = engine torque - load, the ECU in the loop; rows (t, rpm, q, I)."""
    rows = []
    for k in range(round(seconds / 0.01)):
        t = k * 0.01
        inputs = FmrInputs(pedal, 0.0, 0.0, speed_rpm, pto_active=pto_rpm > 0, pto_speed_rpm=pto_rpm)
        loop.task(inputs, PldSensors(speed_rpm, 1.0, 40.0, 40.0, 85.0))
        torque = engine_torque_nm(loop.pld, speed_rpm, cylinders_firing) - load_nm(t)
        speed_rpm = max(speed_rpm + torque / ENGINE_INERTIA_KG_M2 * 0.01 * RPM_PER_RAD_S, 0.0)
        rows.append((t, speed_rpm, loop.pld.quantity_mg[0], loop.pld.state_f[P_GOVERNOR_I]))
    return np.array(rows)


# Pedal map ------------------------------------------------------------------------------------------


def test_pedal_map_runs_from_drag_to_full_load(codec):
    fmr = Fmr(fmr_params(), codec, STEP_S)
    for n, full, drag in zip(SPEED_RPM, FULL_LOAD_NM, DRAG_NM, strict=True):
        assert fmr.pedal_torque_nm(0.0, n) == pytest.approx(drag)
        assert fmr.pedal_torque_nm(1.0, n) == pytest.approx(full)
        assert fmr.pedal_torque_nm(0.5, n) == pytest.approx((full + drag) / 2)
    # between speed nodes, linear in speed
    assert fmr.pedal_torque_nm(1.0, 700.0) == pytest.approx((1500 + 2200) / 2)
    torques = [fmr.pedal_torque_nm(p, 1234.0) for p in np.linspace(0, 1, 41)]
    assert np.all(np.diff(torques) > 0)


def test_pedal_progression_is_below_linear_at_part_pedal(codec):
    progressive = Fmr(fmr_params(progression=1.5), codec, STEP_S)
    linear = Fmr(fmr_params(), codec, STEP_S)
    assert progressive.pedal_torque_nm(0.3, 1000.0) < linear.pedal_torque_nm(0.3, 1000.0)


def test_bad_maps_name_the_field():
    with pytest.raises(UserInputError, match="pedal_map_nm"):
        FmrParams(np.linspace(0, 1, 3), SPEED_RPM, np.zeros((2, SPEED_RPM.size)))
    with pytest.raises(UserInputError, match="torque_map_nm must rise"):
        pld_params().__class__(**{**pld_params().__dict__, "torque_map_nm": np.zeros((13, 10))})
    with pytest.raises(UserInputError, match="idle_speed_rpm"):
        pld_params(idle_speed_rpm=50.0)
    with pytest.raises(UserInputError, match="task_s"):
        Fmr(fmr_params(), TruckCan(), 0.003)


def test_fmr_inputs_out_of_range_are_refused(codec):
    fmr = Fmr(fmr_params(), codec, STEP_S)
    with pytest.raises(UserInputError, match=r"pedal must be within \[-0.1, 1.1\]"):
        fmr.task(FmrInputs(1.5, 0.0, 50.0, 1000.0))
    with pytest.raises(UserInputError, match="engine_brake_stage"):
        fmr.task(FmrInputs(0.0, 0.0, 50.0, 1000.0, engine_brake_stage=4))


# Inverse torque map and smoke limiter ---------------------------------------------------------------


def test_inverse_torque_map_round_trip():
    p = pld_params()
    rng = np.random.default_rng(2)
    for q, n in zip(rng.uniform(0, 300, 500), rng.uniform(450, 2400, 500), strict=True):
        torque = interp2(q, n, p.quantity_axis_mg, p.speed_axis_rpm, p.torque_map_nm)
        assert inverse_torque_map(torque, n, p.quantity_axis_mg, p.speed_axis_rpm, p.torque_map_nm) == (
            pytest.approx(q, abs=1e-9)
        )
    # below the drag torque the fuel is cut; beyond the map the last quantity
    assert inverse_torque_map(-500.0, 1200.0, p.quantity_axis_mg, p.speed_axis_rpm, p.torque_map_nm) == 0.0
    assert inverse_torque_map(1e5, 1200.0, p.quantity_axis_mg, p.speed_axis_rpm, p.torque_map_nm) == 300.0


def test_torque_map_from_efficiency_is_the_source_formula():
    torque = torque_map_from_efficiency(SPEED_RPM, QUANTITY_MG, 0.45, DRAG_NM, CYLINDERS, 42.7e6)
    # M = z * eta_i * q * H_u / (4 pi) less friction: 100 mg per stroke, 8 cylinders
    assert torque[4, 3] == pytest.approx(8 * 0.45 * 100e-6 * 42.7e6 / (4 * math.pi) + DRAG_NM[3])


def test_smoke_limit_is_the_air_mass_over_the_minimum_air_fuel_ratio():
    cylinder_m3 = 0.0159 / 8
    q = smoke_limit_quantity_mg(1.0, 40.0, cylinder_m3, 0.9, 20.0)
    air_mg = 1.0e5 / (287.05 * 313.15) * cylinder_m3 * 0.9 * 1e6
    assert q == pytest.approx(air_mg / 20.0)
    assert smoke_limit_quantity_mg(2.0, 40.0, cylinder_m3, 0.9, 20.0) == pytest.approx(2 * q)
    assert smoke_limit_quantity_mg(1.0, 80.0, cylinder_m3, 0.9, 20.0) < q  # hot air is thinner


def test_full_pedal_without_boost_is_smoke_limited_then_full_load_limited(codec):
    loop = Loop(codec)
    full = FmrInputs(1.0, 0.0, 30.0, 1100.0)
    loop.task(full, PldSensors(1100.0, 1.0, 40.0, 40.0, 85.0))
    loop.task(full, PldSensors(1100.0, 1.0, 40.0, 40.0, 85.0))
    pld = loop.pld
    assert pld.state_i[P_SMOKE_LIMITED] == 1
    assert pld.quantity_mg[0] == pytest.approx(pld.state_f[P_SMOKE_MG])
    assert pld.quantity_mg[0] * 20.0 == pytest.approx(1.0e5 / (287.05 * 313.15) * 0.0159 / 8 * 0.9 * 1e6)
    boosted = PldSensors(1100.0, 2.6, 40.0, 40.0, 85.0)
    loop.task(full, boosted)
    assert pld.state_i[P_SMOKE_LIMITED] == 0
    torque = interp2(
        pld.quantity_mg[0],
        1100.0,
        pld.params.quantity_axis_mg,
        pld.params.speed_axis_rpm,
        pld.params.torque_map_nm,
    )
    assert torque == pytest.approx(2700.0)  # the full-load curve at 1100 rpm


# Idle governor --------------------------------------------------------------------------------------


def test_idle_governor_holds_idle_and_rejects_a_load_step(codec):
    loop = Loop(codec)
    rows = run_idle(loop, 6.0, 700.0, lambda t: 300.0 if t >= 3.0 else 0.0)
    settled = rows[(rows[:, 0] > 2.0) & (rows[:, 0] < 3.0), 1]
    assert settled == pytest.approx(600.0, abs=2.0)
    after_load = rows[rows[:, 0] > 5.0, 1]
    assert after_load == pytest.approx(600.0, abs=2.0)
    assert rows[(rows[:, 0] > 3.0), 1].min() > 540.0


def test_one_valve_off_raises_the_others_quantity_by_eight_sevenths(codec):
    loop = Loop(codec)
    rows = run_idle(loop, 3.0, 600.0, lambda t: 0.0)
    before = rows[-50:, 2].mean()
    rows = run_idle(loop, 5.0, rows[-1, 1], lambda t: 0.0, cylinders_firing=7)
    assert rows[:, 1].min() < 599.0  # the speed drops first
    assert rows[-50:, 1] == pytest.approx(600.0, abs=1.0)  # then idle speed returns
    assert rows[-50:, 2].mean() / before == pytest.approx(8 / 7, rel=0.01)


def test_governor_integrator_does_not_wind_up_in_saturation(codec):
    loop = Loop(codec)
    p = loop.pld.params
    rows = run_idle(loop, 8.0, 600.0, lambda t: 1500.0 if 1.0 <= t < 4.0 else 0.0)
    saturated = rows[(rows[:, 0] > 2.0) & (rows[:, 0] < 4.0)]
    assert saturated[:, 1].max() < 450.0  # the governor cannot hold this load
    assert saturated[:, 3].max() <= p.governor_max_torque_nm
    assert np.ptp(saturated[:, 3]) == 0.0  # held, not integrating the large error
    recovery = rows[rows[:, 0] >= 4.0]
    assert recovery[:, 1].max() < 650.0  # no large overshoot once the load is gone
    assert recovery[recovery[:, 0] > 6.0, 1] == pytest.approx(600.0, abs=2.0)


def test_governor_step_anti_windup_against_plain_pi():
    integrator = np.zeros(1)
    plain = 0.0
    for _ in range(300):
        output = governor_step(600.0, 400.0, integrator, 4.0, 20.0, 900.0, 0.01, 5000.0)
        plain += 20.0 * 200.0 * 0.01
    assert output == 900.0
    assert integrator[0] == pytest.approx(900.0 - 4.0 * 200.0)  # just enough to reach the ceiling
    assert plain > 100 * integrator[0]
    # a limiter downstream that delivers only 500 Nm lowers the ceiling
    assert governor_step(600.0, 400.0, integrator, 4.0, 20.0, 900.0, 0.01, 500.0) == 900.0
    integrator[0] = 0.0
    for _ in range(300):
        output = governor_step(600.0, 500.0, integrator, 4.0, 20.0, 900.0, 0.01, 500.0)
    assert output == 500.0 and integrator[0] == pytest.approx(100.0)


def test_pto_speed_reference_is_governed_at_standstill(codec):
    loop = Loop(codec)
    rows = run_idle(loop, 4.0, 600.0, lambda t: 200.0, pto_rpm=1200.0)
    assert rows[-50:, 1] == pytest.approx(1200.0, abs=3.0)
    outputs = loop.fmr.task(FmrInputs(0.0, 0.0, 20.0, 1200.0, pto_active=True, pto_speed_rpm=1200.0))
    assert outputs.engine_speed_reference_rpm == 0.0  # not while driving


def test_lost_fmr_frames_leave_the_engine_at_idle(codec):
    loop = Loop(codec)
    for _ in range(2):
        loop.task(FmrInputs(1.0, 0.0, 30.0, 1100.0), PldSensors(1100.0, 2.6, 40.0, 40.0, 85.0))
    assert loop.pld.quantity_mg[0] > 100.0
    for _ in range(12):
        loop.task(None, PldSensors(1100.0, 2.6, 40.0, 40.0, 85.0))
    assert loop.pld.quantity_mg[0] == 0.0  # overrun above idle: no demand, fuel cut


# Crank events ---------------------------------------------------------------------------------------


def test_crank_event_pulse_width_delivers_the_quantity_through_the_valve(codec):
    pld = Pld(pld_params(), codec, STEP_S)
    pld.state_f[P_QUANTITY_MG] = 120.0
    pld.sensors = PldSensors(1400.0, 2.0, 40.0, 40.0, 85.0)
    pld.crank_event(2)
    density = 830.0 * (1 - 0.00083 * 25.0)
    delivered = injected_quantity_mg(pld.pulse_width_ms[2], pld.pressure_bar[2], 0.25, 0.25, density)
    assert delivered == pytest.approx(120.0)
    assert pld.pressure_bar[2] == pytest.approx(300 + 0.4 * 1400 + 2.5 * 120)
    assert pld.soi_deg[2] == pytest.approx(4.0 + 0.004 * 1400 + 0.02 * 120)
    assert pld.pulse_width_ms[[0, 1, 3]].sum() == 0.0  # only that cylinder
    warm_width, warm_soi = pld.pulse_width_ms[2], pld.soi_deg[2]
    pld.sensors = PldSensors(1400.0, 2.0, 40.0, 80.0, 20.0)  # hot fuel, cold coolant
    pld.crank_event(2)
    assert pld.pulse_width_ms[2] > warm_width
    assert pld.soi_deg[2] == pytest.approx(warm_soi + 0.05 * 50.0)
    with pytest.raises(UserInputError, match=r"cylinder index must be within \[0, 7\]"):
        pld.crank_event(8)


def test_crank_event_angles_lead_each_firing_tdc():
    angles = pld_params().crank_event_angles_deg()
    assert angles[0] == 660.0 and angles[4] == 30.0  # cylinder 1 fires at 0 deg, cylinder 5 at 90 deg


# FMR: cruise control, limiter, engine brake, anti-slip -----------------------------------------------


def cruise(fmr: Fmr, buttons: int = 0, v: float = 60.0, brake: float = 0.0, pedal: float = 0.0, **kw):
    return fmr.task(FmrInputs(pedal, brake, v, 1200.0, 800.0, cruise_buttons=buttons, **kw))


def test_cruise_buttons_and_brake(codec):
    fmr = Fmr(fmr_params(), codec, STEP_S)
    assert cruise(fmr, BUTTON_SET, v=20.0).cruise_state == CRUISE_OFF  # below 30 km/h
    out = cruise(fmr, BUTTON_SET, v=60.4)
    assert (out.cruise_state, out.cruise_set_kmh) == (CRUISE_ACTIVE, 60.4)
    assert cruise(fmr, BUTTON_PLUS).cruise_set_kmh == pytest.approx(61.4)
    assert cruise(fmr, BUTTON_MINUS).cruise_set_kmh == pytest.approx(60.4)
    assert cruise(fmr, brake=0.3).cruise_state == CRUISE_SUSPENDED
    assert cruise(fmr, BUTTON_PLUS).cruise_set_kmh == pytest.approx(60.4)  # no change while suspended
    out = cruise(fmr, BUTTON_RESUME, v=55.0)
    assert (out.cruise_state, out.cruise_set_kmh) == (CRUISE_ACTIVE, 60.4)
    assert out.torque_demand_nm > 800.0  # below the set speed: more than the running torque
    assert cruise(fmr, BUTTON_SET, v=100.0).cruise_set_kmh == 85.0  # never above the speed limit
    out = cruise(fmr, BUTTON_OFF)
    assert (out.cruise_state, out.cruise_set_kmh) == (CRUISE_OFF, 0.0)
    assert cruise(fmr, BUTTON_RESUME).cruise_state == CRUISE_OFF  # nothing to resume


def test_driver_pedal_overrides_cruise_upwards(codec):
    fmr = Fmr(fmr_params(), codec, STEP_S)
    cruise(fmr, BUTTON_SET)
    assert cruise(fmr, pedal=1.0).torque_demand_nm == pytest.approx(fmr.pedal_torque_nm(1.0, 1200.0))
    assert cruise(fmr, pedal=0.0).torque_demand_nm < 1000.0


def test_cruise_above_set_speed_uses_engine_brake_then_retarder(codec):
    fmr = Fmr(fmr_params(), codec, STEP_S)
    cruise(fmr, BUTTON_SET)
    out = cruise(fmr, v=61.0)
    assert out.engine_brake_request == 0.0
    out = cruise(fmr, v=62.0)  # 1.5 km/h offset, then 1 per km/h
    assert out.engine_brake_request == pytest.approx(0.5) and out.retarder_request == 0.0
    assert out.torque_demand_nm == pytest.approx(fmr.pedal_torque_nm(0.0, 1200.0))
    out = cruise(fmr, v=63.0)
    assert out.engine_brake_request == 1.0 and out.retarder_request == pytest.approx(0.5)


def test_engine_brake_lever(codec):
    fmr = Fmr(fmr_params(), codec, STEP_S)
    out = fmr.task(FmrInputs(0.0, 0.0, 60.0, 1500.0, engine_brake_stage=2))
    assert out.engine_brake_request == pytest.approx(2 / 3)
    assert out.torque_demand_nm == pytest.approx(fmr.pedal_torque_nm(0.0, 1500.0))
    assert fmr.task(FmrInputs(0.3, 0.0, 60.0, 1500.0, engine_brake_stage=2)).engine_brake_request == 0.0
    assert fmr.task(FmrInputs(0.0, 0.0, 20.0, 800.0, engine_brake_stage=3)).engine_brake_request == 0.0


def test_anti_slip_request_reduces_driving_torque(codec):
    fmr = Fmr(fmr_params(), codec, STEP_S)
    full = fmr.task(FmrInputs(1.0, 0.0, 20.0, 1200.0)).torque_demand_nm
    out = fmr.task(FmrInputs(1.0, 0.0, 20.0, 1200.0, anti_slip_reduction=0.4))
    assert out.torque_demand_nm == pytest.approx(0.6 * full)
    assert out.torque_reduction_request == 0.4


def test_speed_limiter_ceiling(codec):
    fmr = Fmr(fmr_params(), codec, STEP_S)
    full = fmr.pedal_torque_nm(1.0, 1400.0)
    drag = fmr.pedal_torque_nm(0.0, 1400.0)
    assert fmr.task(FmrInputs(1.0, 0.0, 82.0, 1400.0)).torque_demand_nm == pytest.approx(full)
    out = fmr.task(FmrInputs(1.0, 0.0, 84.0, 1400.0))
    assert out.torque_demand_nm == pytest.approx((full + drag) / 2) and out.speed_limited
    assert fmr.task(FmrInputs(1.0, 0.0, 86.0, 1400.0)).torque_demand_nm == pytest.approx(drag)


class Truck:
    """40 t as one mass in a fixed gear: m dv/dt = (T_e i eta - T_retarder) / r - F_roll - F_air - F_grade."""

    mass_kg = 40000.0
    ratio = 3.4
    wheel_radius_m = 0.5
    efficiency = 0.95
    engine_brake_nm = 1200.0
    retarder_nm = 3000.0

    def engine_rpm(self, v_kmh: float) -> float:
        return v_kmh / 3.6 / self.wheel_radius_m * self.ratio * RPM_PER_RAD_S

    def accelerate(self, v_kmh, engine_nm, engine_brake, retarder, gradient_pct, dt_s) -> float:
        v = v_kmh / 3.6
        slope = math.atan(gradient_pct / 100.0)
        climbing = (0.0055 * math.cos(slope) + math.sin(slope)) * self.mass_kg * 9.81
        resistance = climbing + 0.5 * 1.2 * 5.5 * v * v
        wheel_nm = (engine_nm - engine_brake * self.engine_brake_nm) * self.ratio * self.efficiency
        wheel_nm -= retarder * self.retarder_nm
        inertia = self.mass_kg + ENGINE_INERTIA_KG_M2 * (self.ratio / self.wheel_radius_m) ** 2
        return max(v + (wheel_nm / self.wheel_radius_m - resistance) / inertia * dt_s, 0.0) * 3.6


def drive(loop: Loop, v_kmh: float, seconds: float, gradient_pct, pedal: float = 0.0, buttons_at=None):
    """The truck on a gradient profile (of time); rows (t, v, torque demand, engine torque, brakes)."""
    truck = Truck()
    rows = []
    for k in range(round(seconds / 0.01)):
        t = k * 0.01
        rpm = truck.engine_rpm(v_kmh)
        buttons = (buttons_at or {}).get(k, 0)
        inputs = FmrInputs(pedal, 0.0, v_kmh, rpm, loop.pld_torque_nm(), cruise_buttons=buttons)
        loop.task(inputs, PldSensors(rpm, 2.0, 40.0, 40.0, 85.0))
        out = loop.fmr.outputs
        engine_nm = engine_torque_nm(loop.pld, rpm)
        for _ in range(2):
            v_kmh = truck.accelerate(
                v_kmh, engine_nm, out.engine_brake_request, out.retarder_request, gradient_pct(t), 0.005
            )
        brakes = out.engine_brake_request + out.retarder_request
        rows.append((t, v_kmh, out.torque_demand_nm, engine_nm, brakes))
    return np.array(rows)


@pytest.mark.slow
def test_cruise_holds_60_kmh_flat_downhill_uphill(codec):
    loop = Loop(codec)

    def gradient(t):
        return 0.0 if t < 40 else (-2.5 if t < 80 else 2.5)

    rows = drive(loop, 60.0, 120.0, gradient, buttons_at={0: BUTTON_SET})
    t, v, torque = rows[:, 0], rows[:, 1], rows[:, 3]
    phases = (("flat", 0.0), ("down", 40.0), ("up", 80.0))
    windows = {name: (t > start + 25) & (t < start + 40) for name, start in phases}
    mean_torque = {name: torque[w].mean() for name, w in windows.items()}
    assert mean_torque["down"] < mean_torque["flat"] < mean_torque["up"]
    assert np.abs(v - 60.0).max() < 3.0
    assert v[windows["flat"]] == pytest.approx(60.0, abs=0.1)
    assert v[windows["up"]] == pytest.approx(60.0, abs=0.1)
    # downhill: fuel cut, then the engine brake holds the truck just above the set speed
    assert mean_torque["down"] < 0.0
    assert rows[windows["down"], 4].mean() > 0.3
    assert v[windows["down"]] == pytest.approx(62.2, abs=0.5)


@pytest.mark.slow
def test_speed_limiter_holds_the_truck_at_85(codec):
    loop = Loop(codec)
    rows = drive(loop, 78.0, 80.0, lambda t: 0.0, pedal=1.0)
    assert rows[:, 1].max() < 85.2
    final = rows[-1000:, 1]
    assert final.max() < 85.1
    assert final.min() > 83.0
    assert loop.fmr.outputs.speed_limited


# Determinism, snapshots and the compiled twins -------------------------------------------------------


def test_closed_loop_is_deterministic_and_snapshots_restore(codec):
    first = Loop(codec)
    a = run_idle(first, 1.0, 700.0, lambda t: 100.0)
    snapshot = (first.fmr.snapshot(), first.pld.snapshot(), first.bus.snapshot(), first.step)
    b = run_idle(first, 1.0, a[-1, 1], lambda t: 100.0)
    first.fmr.restore(snapshot[0])
    first.pld.restore(snapshot[1])
    first.bus.restore(snapshot[2])
    first.step = snapshot[3]
    again = run_idle(first, 1.0, a[-1, 1], lambda t: 100.0)
    np.testing.assert_array_equal(b, again)
    second = Loop(codec)
    np.testing.assert_array_equal(a, run_idle(second, 1.0, 700.0, lambda t: 100.0))


def test_compiled_ecu_kernels_equal_their_python_twins():
    p = pld_params()
    scalars = np.array([600.0, 4.0, 20.0, 900.0, 0.01, 0.0159 / 8, 0.9, 800.0])
    smoke_ratio = np.linspace(18.0, 24.0, p.full_load_speed_rpm.size)
    pt1 = np.linspace(0.6, 0.2, p.full_load_speed_rpm.size)
    results = []
    for quantity_task, event, inverse in (
        (pld_quantity_task, pld_cylinder_event, inverse_torque_map),
        (pld_quantity_task.py_func, pld_cylinder_event.py_func, inverse_torque_map.py_func),
    ):
        stream = np.random.default_rng(9)
        state_f, state_i = np.zeros(7), np.zeros(7, dtype=np.int64)
        outs = [np.zeros(CYLINDERS) for _ in range(4)]
        trace = []
        for k in range(300):
            demand, n, boost = stream.uniform(-300, 3000), stream.uniform(450, 2300), stream.uniform(0.9, 3.0)
            braking, limp = float(k % 50 == 0), k % 70 == 0
            q = quantity_task(
                demand,
                0.0,
                braking,
                limp,
                n,
                boost,
                40.0,
                p.quantity_axis_mg,
                p.speed_axis_rpm,
                p.torque_map_nm,
                p.full_load_speed_rpm,
                p.full_load_torque_nm,
                smoke_ratio,
                pt1,
                scalars,
                state_f,
                state_i,
            )
            event(
                k % CYLINDERS,
                n,
                q,
                60.0,
                40.0,
                p.quantity_axis_mg,
                p.speed_axis_rpm,
                p.soi_map_deg,
                p.pressure_map_bar,
                p.calibration(),
                *outs,
            )
            trace.append(
                (
                    q,
                    inverse(demand, n, p.quantity_axis_mg, p.speed_axis_rpm, p.torque_map_nm),
                    *state_f,
                    *state_i,
                )
            )
        results.append((np.array(trace), *outs))
    for a, b in zip(*results, strict=True):
        np.testing.assert_array_equal(a, b)


# The whole chain: wheel signals, meter, analog sensors, relays, diagnosis, FMR and PLD on CAN -----------


def test_whole_chain_idle_with_tooth_speed_and_an_injector_switched_off(codec):
    """Base step 500 us: crank and cam edges into the ECU's speed meter and each cylinder's crank event
    located in the step; every 10 ms the analog inputs through relays and diagnosis into FMR and PLD.
    Injection valve 4 is switched off by the fault schedule at 2 s."""
    from server.sim.ecu import sensors as s
    from server.sim.ecu.faults import Diagnostics, FaultRelays, FaultSchedule, ScheduledFault, dtc_number

    loop = Loop(codec)
    pld = loop.pld
    crank_edges = s.table_edges(*s.tooth_wheel_table())
    cam_edges = s.table_edges(*s.cam_table())
    meter_params = s.ToothSpeedMeterParams().compile()
    meter_f, meter_i = s.new_meter_state()
    scratch_i, scratch_a = np.zeros(64, dtype=np.int64), np.zeros(64)
    event_angles = pld.params.crank_event_angles_deg()
    analog = s.AnalogSensors(seed=4)
    relays = FaultRelays(analog.names, CYLINDERS)
    diagnostics = Diagnostics(analog.names, CYLINDERS, 0.01)
    schedule = FaultSchedule([ScheduledFault("cyl4", "injector_off", 2.0)], relays, STEP_S)
    valve = s.InjectionValveParams()
    delivered_mg = np.zeros(CYLINDERS)
    current_seen = np.zeros(CYLINDERS, dtype=np.int64)
    commanded = np.zeros(CYLINDERS, dtype=np.int64)
    physical = np.array([1.0, 35.0, 40.0, 85.0, 0.0, 0.0, 0.0])
    speed_rad_s, theta_deg = 600.0 / RPM_PER_RAD_S, 100.0
    rows = []
    for n in range(1, round(6.0 / STEP_S) + 1):
        schedule.apply(n, relays)
        previous = theta_deg
        theta_deg = (theta_deg + math.degrees(speed_rad_s) * STEP_S) % 720.0
        s.crank_sensor_step(
            previous,
            theta_deg,
            speed_rad_s * RPM_PER_RAD_S,
            speed_rad_s * RPM_PER_RAD_S,
            n,
            STEP_S,
            True,
            *crank_edges,
            *cam_edges,
            meter_params,
            meter_f,
            meter_i,
            scratch_i,
            scratch_a,
        )
        for e in range(
            s.angle_events_in_step(previous, theta_deg, event_angles, 720.0, True, scratch_i, scratch_a)
        ):
            cylinder = scratch_i[e]
            pld.crank_event(cylinder)
            s.injection_valves(
                pld.pulse_width_ms[cylinder : cylinder + 1],
                pld.pressure_bar[cylinder : cylinder + 1],
                relays.injector_enabled[cylinder : cylinder + 1],
                valve.flow_area_mm2,
                valve.opening_delay_ms,
                valve.fuel_density_kg_m3,
                delivered_mg[cylinder : cylinder + 1],
                current_seen[cylinder : cylinder + 1],
            )
            commanded[cylinder] = pld.pulse_width_ms[cylinder] > 0
        if n % loop.fmr.task_steps == 0:
            frames = loop.bus.receive(n)
            loop.fmr.mailbox.take(frames)
            pld.mailbox.take(frames)
            values = analog.read(physical, relays.kind, relays.value, relays.stuck_v)
            reference = np.full(len(analog.names), np.nan)
            used = diagnostics.update(
                n, STEP_S, analog.voltage_v, analog.code, values, reference, commanded, current_seen
            )
            engine_state = loop.fmr.mailbox.values.get("PLD_EngineState", {})
            loop.fmr.task(FmrInputs(used[4], 0.0, used[6], engine_state.get("engine_speed_rpm", 0.0)))
            loop.fmr.set_diagnostics(0, 0, diagnostics.limp_home)
            loop.fmr.transmit(n, loop.bus)
            measured_rpm = meter_f[s.F_SEGMENT_SPEED_RPM]
            pld.task(n, PldSensors(measured_rpm, used[0], used[1], used[2], used[3]), diagnostics.limp_home)
            active = diagnostics.active
            pld.set_diagnostics(
                len(active),
                dtc_number(active[-1].code) if active else 0,
                diagnostics.limp_home,
                diagnostics.injector_fault_mask,
            )
            pld.transmit(n, loop.bus)
            tooth_rpm = meter_f[s.F_TOOTH_SPEED_RPM]
            rows.append((n * STEP_S, speed_rad_s * RPM_PER_RAD_S, tooth_rpm, pld.state_f[P_QUANTITY_MG]))
        drag = interp2(
            0.0,
            speed_rad_s * RPM_PER_RAD_S,
            pld.params.quantity_axis_mg,
            pld.params.speed_axis_rpm,
            pld.params.torque_map_nm,
        )
        fired = sum(
            interp2(
                q,
                speed_rad_s * RPM_PER_RAD_S,
                pld.params.quantity_axis_mg,
                pld.params.speed_axis_rpm,
                pld.params.torque_map_nm,
            )
            - drag
            for q in delivered_mg
        )
        speed_rad_s += (drag + fired / CYLINDERS) / ENGINE_INERTIA_KG_M2 * STEP_S
    rows = np.array(rows)
    t, true_rpm, tooth_rpm, quantity = rows.T
    assert meter_i[s.I_SYNC_LOSSES] == 0
    assert np.abs(tooth_rpm[t > 0.2] / true_rpm[t > 0.2] - 1).max() < 0.005
    before = quantity[(t > 1.5) & (t < 2.0)].mean()
    assert true_rpm[(t > 1.5) & (t < 2.0)] == pytest.approx(600.0, abs=2.0)
    assert true_rpm[(t > 2.0) & (t < 2.5)].min() < 597.0  # the speed drops when the valve is off
    assert true_rpm[(t > 5.5)] == pytest.approx(600.0, abs=1.0)  # and returns
    assert quantity[t > 5.5].mean() / before == pytest.approx(8 / 7, rel=0.01)
    (record,) = diagnostics.records
    assert (record.code, record.source) == ("P0204", "cyl4") and 2.0 < record.set_time_s < 2.2
    assert loop.fmr.mailbox.values["PLD_Diagnostics"]["latest_dtc_code"] == 0x0204
    assert loop.fmr.mailbox.values["PLD_Diagnostics"]["injector_fault_mask"] == 0b1000
    assert pld.mailbox.values["FMR_Diagnostics"] == {
        "active_dtc_count": 0,
        "latest_dtc_code": 0,
        "limp_home": 0,
    }


# Calibrated to a truck's engine -----------------------------------------------------------------------


def test_pld_for_the_preset_engine_agrees_with_the_plant_full_load_quantity(codec):
    from server.sim.ecu.fmr import fmr_params_for_engine
    from server.sim.ecu.pld import firing_tdc_deg, pld_params_for_engine
    from server.sim.plant.engine import full_load_quantity_mg
    from server.sim.trucks.presets import load_truck

    engine = load_truck("v8_420kw_40t").engine
    p = pld_params_for_engine(engine)
    for n in (600.0, 1080.0, 1500.0, 1900.0):
        full_nm = float(np.interp(n, engine.curves.speed_rpm, engine.curves.full_load_torque_nm))
        q = inverse_torque_map(full_nm, n, p.quantity_axis_mg, p.speed_axis_rpm, p.torque_map_nm)
        assert q == pytest.approx(full_load_quantity_mg(engine, n), rel=1e-9)
    assert p.idle_speed_rpm == engine.idle_speed_rpm
    assert p.displacement_m3 == pytest.approx(0.01593, rel=1e-3)
    # firing order 1-5-7-2-6-3-4-8: cylinder 1 fires at 360 deg, cylinder 5 at 450 deg, 8 at 270 deg
    tdc = firing_tdc_deg(engine)
    assert (tdc[0], tdc[4], tdc[7]) == (360.0, 450.0, 270.0)
    assert sorted(np.diff(np.sort(tdc))) == [90.0] * 7
    fmr = Fmr(fmr_params_for_engine(engine), codec, STEP_S)
    assert fmr.pedal_torque_nm(1.0, 1080.0) == pytest.approx(2700.0)


def test_ecu_for_the_vecto_engine_holds_its_idle_speed(codec):
    from server.paths import vecto_dir
    from server.sim.ecu.fmr import fmr_params_for_engine
    from server.sim.ecu.pld import pld_params_for_engine
    from server.sim.trucks.presets import load_truck

    job = vecto_dir() / "truck_40t_engineering" / "40t_Long_Haul_Truck.vecto"
    if not job.exists():
        pytest.skip(f"VECTO data not found at {job}")
    engine = load_truck(job).engine
    loop = Loop(codec, fmr_params_for_engine(engine), pld_params_for_engine(engine))
    assert loop.pld.params.displacement_m3 == pytest.approx(0.01273, rel=1e-3)  # VECTO's 12.73 l
    rows = run_idle(loop, 4.0, 700.0, lambda t: 0.0)
    assert rows[-50:, 1] == pytest.approx(560.0, abs=1.0)  # VECTO's idle speed
    full_nm = loop.fmr.pedal_torque_nm(1.0, 1000.0)
    assert full_nm == pytest.approx(
        float(np.interp(1000.0, engine.curves.speed_rpm, engine.curves.full_load_torque_nm))
    )


def test_map_and_controller_kernels_equal_their_python_twins():
    from server.sim.ecu.maps import axis_position, interp1

    p = pld_params()
    stream = np.random.default_rng(4)
    for x, y in zip(stream.uniform(-50, 350, 200), stream.uniform(300, 2600, 200), strict=True):
        assert axis_position(y, p.speed_axis_rpm) == axis_position.py_func(y, p.speed_axis_rpm)
        assert interp1(y, p.full_load_speed_rpm, p.full_load_torque_nm) == interp1.py_func(
            y, p.full_load_speed_rpm, p.full_load_torque_nm
        )
        args = (x, y, p.quantity_axis_mg, p.speed_axis_rpm, p.torque_map_nm)
        assert interp2(*args) == interp2.py_func(*args)
        smoke = (x / 100.0, 40.0, 0.002, 0.9, 20.0)
        assert smoke_limit_quantity_mg(*smoke) == smoke_limit_quantity_mg.py_func(*smoke)
    integrators = np.zeros(1), np.zeros(1)
    for k in range(300):
        speed = 600.0 + 150.0 * math.sin(k / 20.0)
        available = 300.0 if k % 3 else 2000.0
        a = governor_step(600.0, speed, integrators[0], 4.0, 8.0, 900.0, 0.01, available)
        b = governor_step.py_func(600.0, speed, integrators[1], 4.0, 8.0, 900.0, 0.01, available)
        assert a == b and integrators[0][0] == integrators[1][0]


def test_limp_home_caps_the_torque_and_cancels_cruise(codec):
    loop = Loop(codec)
    boosted = PldSensors(1300.0, 2.6, 40.0, 40.0, 85.0)
    for _ in range(2):
        loop.task(FmrInputs(1.0, 0.0, 50.0, 1300.0), boosted)
    assert loop.pld.state_f[P_TORQUE_NM] == pytest.approx(2600.0)  # full load at 1300 rpm
    loop.pld.task(loop.step, boosted, limp_home=True)
    assert loop.pld.state_f[P_TORQUE_NM] == pytest.approx(loop.pld.params.limp_home_torque_nm)
    fmr = Fmr(fmr_params(), codec, STEP_S)
    cruise(fmr, BUTTON_SET)
    out = fmr.task(FmrInputs(1.0, 0.0, 60.0, 1200.0, limp_home=True))
    assert out.cruise_state == CRUISE_OFF and out.torque_demand_nm == fmr.params.limp_home_torque_nm


def test_fmr_and_pld_task_kernels_equal_their_python_twins(codec):
    from server.sim.ecu.fmr import fmr_task_kernel
    from server.sim.ecu.pld import numpy_sum, pld_frame_values, pld_task_kernel

    p = fmr_params()
    presses = (0, BUTTON_SET, BUTTON_PLUS, BUTTON_MINUS, BUTTON_RESUME, BUTTON_OFF)
    states = []
    for kernel in (fmr_task_kernel, fmr_task_kernel.py_func):
        stream = np.random.default_rng(3)
        fmr = Fmr(p, codec, STEP_S)
        rows = []
        for k in range(300):
            pedal, brake = float(stream.uniform(-0.05, 1.05)), float(stream.uniform(0, 0.2))
            speed_kmh, speed_rpm = float(stream.uniform(-1, 95)), float(stream.uniform(500, 2300))
            buttons = presses[k % 6] if k % 7 == 0 else 0
            kernel(pedal, brake, speed_kmh, speed_rpm, 800.0, buttons, k % 4, 0.1, k % 50 == 0, 1000.0,
                   k % 97 == 0, k % 3, k % 4, float(k % 11) * 10.0 - 20.0, p.pedal_axis, p.speed_axis_rpm,
                   p.pedal_map_nm, fmr.scalars, fmr.state_f, fmr.state_i, fmr.out)
            rows.append(fmr.out.copy())
        states.append(np.array(rows))
    assert np.array_equal(states[0], states[1])

    pld = Pld(pld_params(), codec, STEP_S)
    q = pld.params
    outs = []
    twins = ((pld_task_kernel, pld_frame_values), (pld_task_kernel.py_func, pld_frame_values.py_func))
    for kernel, frames in twins:
        stream = np.random.default_rng(4)
        state_f, state_i = np.zeros_like(pld.state_f), np.zeros_like(pld.state_i)
        values, scratch = np.zeros(8), np.zeros(CYLINDERS)
        rows = []
        for k in range(200):
            sensors = np.array([400.0 + 10 * k, 1.0 + 0.01 * k, 40.0, 40.0, 85.0])
            request = np.array([50.0 * (k % 30) - 300.0, 0.0, 0.3 if k % 40 == 0 else 0.0])
            arrived = -1 if k < 3 else k * 20 - (k % 300)
            quantity = kernel(k * 20, STEP_S, 0.1, request, arrived, k % 50 == 0, sensors,
                              q.quantity_axis_mg, q.speed_axis_rpm, q.torque_map_nm, q.full_load_speed_rpm,
                              q.full_load_torque_nm, q.smoke_air_fuel_ratio, q.full_load_pt1_s, pld.scalars,
                              state_f, state_i)
            widths = stream.uniform(0.3, 3.0, CYLINDERS)
            frames(1, state_f, state_i, sensors, np.full(CYLINDERS, quantity), widths, np.zeros(4), scratch,
                   values)
            rows.append([quantity, *state_f, *state_i, *values])
        outs.append(np.array(rows))
    assert np.array_equal(outs[0], outs[1])
    stream = np.random.default_rng(5)
    for n in range(0, 20):
        terms = stream.uniform(0.1, 3.0, n) * 10.0 ** stream.uniform(-3, 3, n)
        assert numpy_sum(terms, n) == numpy_sum.py_func(terms, n) == np.sum(terms)


def test_the_fmr_obeys_tsc1_and_takes_the_gear_from_etc2_as_the_bench_sends_them(codec):
    """The transmission's J1939 frames as the bench puts them on the FMR's bus, read by the bench's own
    remote FMR: while TSC1 (0 % limit) comes the full pedal's demand is the engine's drag, once it stops
    the pedal's again; the gear is ETC2's; a torque-control TSC1 sets the demand (percent of the reference
    torque less the friction) as the builtin FMR's kernel computes it."""
    import can

    from server.sim.ecu.fmr import FS_LIMP_HOME_NM, O_TORQUE_DEMAND_NM, TSC1_TORQUE_CONTROL, fmr_task_kernel
    from server.sim.ecu.fmr_node import FmrNode
    from server.sim.ecu.hil_io import INPUTS
    from server.sim.ecu.j1939 import vehicle_dbc
    from server.sim.ecu.restbus import TransmissionFrames

    p = fmr_params()
    bus = can.Bus(interface="virtual", channel="tsc1-test", receive_own_messages=False)
    try:
        node = FmrNode(p, bus, lockstep=True)
        node.build(round(STEP_S * 1e6))
        transmission = TransmissionFrames(np.array([0.0, 14.0, 11.0, 9.0]), STEP_S)
        full_pedal = node.hil.pack(INPUTS, (3686, 1843, 410, 0, 0, 0, 0, 0))

        def task(step: int, gear: int, shifting: bool) -> float:
            frames = [(frame_id, data, True)
                      for frame_id, data in transmission.frames(step, gear, gear, shifting)]
            for frame_id, data, extended in [*frames, (node.hil.ids[INPUTS], full_pedal, False)]:
                node.take(can.Message(arbitration_id=frame_id, data=data, is_extended_id=extended))
            node.task(step)
            return float(node.fmr.out[O_TORQUE_DEMAND_NM])

        steps = transmission.etc2_period_steps
        (etc2_id, etc2), (tsc1_id, tsc1) = transmission.frames(0, 3, 3, True)
        dbc = vehicle_dbc()  # what cantools reads from the bytes the bench sends
        assert dbc.decode(etc2_id, etc2) == ("ETC2", pytest.approx(
            {"TransSelectedGear": 3, "TransActualGearRatio": 9.0, "TransCurrentGear": 3,
             "TransRequestedRange": 65535, "TransCurrentRange": 65535}))
        (_, mid_shift), _ = transmission.frames(0, 0, 2, True)  # in neutral on the way to gear 2
        decoded = dbc.decode(etc2_id, mid_shift)[1]
        assert (decoded["TransCurrentGear"], decoded["TransSelectedGear"]) == (0, 2)
        name, request = dbc.decode(tsc1_id, tsc1)
        assert name == "TSC1_TE" and request["EngOverrideCtrlMode"] == 3
        assert request["EngRqedTorque_TorqueLimit"] == 0 and request["OverrideCtrlModePriority"] == 1
        drag_nm = node.fmr.pedal_torque_nm(0.0, 0.0)
        assert task(steps, 0, True) == drag_nm and node.gear == 0
        assert task(steps + 20, 0, False) == pytest.approx(node.fmr.pedal_torque_nm(1.0, 0.0), rel=1e-3)
        assert task(2 * steps, 2, False) > drag_nm and node.gear == 2
        assert node.counts.overridden == 1
        (_, fifth), _ = transmission.frames(0, 5, 5, True)
        other_priority = (etc2_id & ~(0x7 << 26)) | (3 << 26)  # J1939-21: a message is its PGN and addresses
        node.take(can.Message(arbitration_id=other_priority, data=fifth, is_extended_id=True))
        assert node.gear == 5
    finally:
        bus.shutdown()
    fmr = Fmr(p, codec, STEP_S)
    fmr_task_kernel(1.0, 0.0, 40.0, 1200.0, 0.0, 0, 0, 0.0, False, 0.0, False, 5, TSC1_TORQUE_CONTROL, 30.0,
                    p.pedal_axis, p.speed_axis_rpm, p.pedal_map_nm, fmr.scalars, fmr.state_f, fmr.state_i,
                    fmr.out)
    expected_nm = 0.3 * p.max_torque_nm + fmr.pedal_torque_nm(0.0, 1200.0)
    assert fmr.out[O_TORQUE_DEMAND_NM] == pytest.approx(expected_nm)
    fmr_task_kernel(1.0, 0.0, 40.0, 1200.0, 0.0, 0, 0, 0.0, False, 0.0, True, 5, TSC1_TORQUE_CONTROL, 90.0,
                    p.pedal_axis, p.speed_axis_rpm, p.pedal_map_nm, fmr.scalars, fmr.state_f, fmr.state_i,
                    fmr.out)  # in limp-home a torque-control TSC1 asks for more than limp-home allows
    assert fmr.out[O_TORQUE_DEMAND_NM] == fmr.scalars[FS_LIMP_HOME_NM]
