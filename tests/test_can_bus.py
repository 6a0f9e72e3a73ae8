"""Engine CAN: every DBC message round-trips, periods and latencies hold, python-can carries the same."""

import json
import subprocess
import sys
import uuid

import numpy as np
import pytest

from server.errors import UserInputError
from server.paths import PROJECT_ROOT
from server.sim.ecu.can_bus import (
    DBC_PATH,
    CanMailbox,
    InProcessBus,
    PythonCanBus,
    TruckCan,
    load_cantools_database,
    message_layout,
    message_layouts,
    open_bus,
)

STEP_S = 100e-6


def mid_range_values(codec: TruckCan, message_name: str) -> dict[str, float]:
    """A value for every signal, inside its DBC range and on its resolution grid."""
    message = codec.database.get_message_by_name(message_name)
    values = {}
    for signal in message.signals:
        raw = (2**signal.length - 1) // 3
        values[signal.name] = raw * signal.scale + signal.offset
    return values


@pytest.fixture(scope="module")
def codec() -> TruckCan:
    return TruckCan()


def test_the_dbc_holds_both_directions(codec):
    fmr_signals = {s for m in codec.message_names if m.startswith("FMR_") for s in codec.signal_names(m)}
    pld_signals = {s for m in codec.message_names if m.startswith("PLD_") for s in codec.signal_names(m)}
    assert {
        "torque_demand_nm",
        "engine_speed_reference_rpm",
        "engine_brake_request",
        "torque_reduction_request",
        "cruise_state",
        "speed_limit_kmh",
    } <= fmr_signals
    assert {
        "engine_speed_rpm",
        "engine_torque_nm",
        "charge_air_pressure_bar",
        "fuel_temperature_degc",
        "injection_quantity_mg",
        "latest_dtc_code",
    } <= pld_signals


def test_every_message_round_trips(codec):
    for name in codec.message_names:
        values = mid_range_values(codec, name)
        data = codec.encode(name, values)
        assert len(data) == 8
        decoded_name, decoded = codec.decode(codec.frame_id(name), data)
        assert decoded_name == name
        assert decoded == pytest.approx(values, abs=1e-9)


def test_values_are_quantised_to_the_signal_resolution(codec):
    values = mid_range_values(codec, "FMR_EngineRequest") | {"torque_demand_nm": 100.3}
    _, decoded = codec.decode(0x100, codec.encode("FMR_EngineRequest", values))
    assert decoded["torque_demand_nm"] == 100.25


def test_out_of_range_and_missing_signals_are_user_errors(codec):
    values = mid_range_values(codec, "FMR_EngineRequest")
    with pytest.raises(UserInputError, match="torque_demand_nm"):
        codec.encode("FMR_EngineRequest", values | {"torque_demand_nm": 1e6})
    del values["retarder_request"]
    with pytest.raises(UserInputError, match="retarder_request"):
        codec.encode("FMR_EngineRequest", values)
    with pytest.raises(UserInputError, match="unknown CAN message"):
        codec.encode("FMR_Nothing", {})


def test_periods_and_latencies_in_base_steps(codec):
    timing = codec.timing(STEP_S)
    assert timing["FMR_EngineRequest"].period_steps == 100
    assert timing["FMR_EngineRequest"].latency_steps == 5
    assert timing["PLD_EngineSensors"].period_steps == 1000
    assert timing["PLD_Diagnostics"].latency_steps == 20
    due_steps = [n for n in range(1000) if timing["PLD_EngineState"].due(n)]
    assert due_steps == list(range(0, 1000, 100))
    # a latency shorter than a step still takes one step
    assert codec.timing(1e-3)["FMR_EngineRequest"].latency_steps == 1


def test_a_step_that_does_not_divide_the_periods_is_refused(codec):
    with pytest.raises(UserInputError, match="FMR_EngineRequest"):
        codec.timing(3e-3)


def test_latency_is_honoured_in_process(codec):
    bus = InProcessBus(codec.latency_steps_by_id(STEP_S))
    data = codec.encode("FMR_EngineRequest", mid_range_values(codec, "FMR_EngineRequest"))
    bus.send(200, 0x100, data)
    assert [bus.receive(step) for step in range(200, 205)] == [[]] * 5
    (frame,) = bus.receive(205)
    assert (frame.sent_step, frame.deliver_step, frame.data) == (200, 205, data)
    assert bus.receive(300) == []


def test_frames_arrive_in_delivery_order_then_send_order(codec):
    bus = InProcessBus(codec.latency_steps_by_id(STEP_S))
    bus.send(0, 0x300, b"\x01" * 8)  # 20 steps
    bus.send(0, 0x200, b"\x02" * 8)  # 5 steps
    bus.send(0, 0x100, b"\x03" * 8)  # 5 steps
    frames = bus.receive(100)
    assert [f.frame_id for f in frames] == [0x200, 0x100, 0x300]


def test_bus_snapshot_restores_frames_in_flight(codec):
    bus = InProcessBus(codec.latency_steps_by_id(STEP_S))
    bus.send(0, 0x100, b"\x00" * 8)
    snapshot = bus.snapshot()
    assert len(bus.receive(10)) == 1
    bus.restore(snapshot)
    assert len(bus.receive(10)) == 1


def periodic_traffic(codec: TruckCan, bus, steps: int) -> list[tuple[int, int, int, bytes]]:
    """Both units send each message when due for `steps` steps; returns what the bus delivered."""
    timing = codec.timing(STEP_S)
    delivered = []
    for step in range(steps):
        for t in timing.values():
            if t.due(step):
                values = mid_range_values(codec, t.name)
                first = codec.signal_names(t.name)[0]
                values[first] = codec.database.get_message_by_name(t.name).signals[0].offset + step % 7
                bus.send(step, t.frame_id, codec.encode(t.name, values))
        delivered += [(f.sent_step, f.deliver_step, f.frame_id, f.data) for f in bus.receive(step)]
    return delivered


def test_python_can_virtual_bus_carries_the_same_frames(codec):
    reference = periodic_traffic(codec, InProcessBus(codec.latency_steps_by_id(STEP_S)), 2500)
    bus = PythonCanBus("virtual", f"hilbench-{uuid.uuid4().hex}", STEP_S, codec.latency_steps_by_id(STEP_S))
    try:
        over_python_can = periodic_traffic(codec, bus, 2500)
    finally:
        bus.close()
    assert len(reference) == 25 + 25 + 3 * 3 + 3  # 10 ms twice, 100 ms four times, over 0.25 s
    assert over_python_can == reference


def test_mailbox_keeps_the_latest_value_and_its_age(codec):
    bus = open_bus("inprocess", STEP_S, codec)
    mailbox = CanMailbox(codec)
    values = mid_range_values(codec, "PLD_EngineState") | {"engine_speed_rpm": 600.0}
    bus.send(0, 0x200, codec.encode("PLD_EngineState", values))
    mailbox.take(bus.receive(10))
    assert mailbox.values["PLD_EngineState"]["engine_speed_rpm"] == 600.0
    assert mailbox.age_steps("PLD_EngineState", 30) == 25
    assert mailbox.age_steps("FMR_VehicleState", 30) is None
    fmr_side = CanMailbox(codec, listen_to=("PLD",))
    pld_side = CanMailbox(codec, listen_to=("FMR",))
    bus.send(40, 0x200, codec.encode("PLD_EngineState", values))
    frames = bus.receive(50)
    fmr_side.take(frames)
    pld_side.take(frames)
    assert list(fmr_side.values) == ["PLD_EngineState"] and pld_side.values == {}


def test_bad_bus_names_are_user_errors(codec):
    with pytest.raises(UserInputError, match="inprocess"):
        open_bus("carrier-pigeon", STEP_S, codec)
    with pytest.raises(UserInputError, match="interface"):
        PythonCanBus("pcan", "x", STEP_S, codec.latency_steps_by_id(STEP_S))


def test_a_socketcan_channel_that_cannot_open_is_one_user_error(codec):
    with pytest.raises(UserInputError, match="cannot open CAN socketcan channel 'hilbench-none'"):
        open_bus("socketcan:hilbench-none", STEP_S, codec)


def test_compiled_layout_gives_the_same_bytes_and_values_as_cantools():
    compiled, reference = TruckCan(compiled=True), TruckCan(compiled=False)
    stream = np.random.default_rng(11)
    for name in compiled.message_names:
        message = reference.database.get_message_by_name(name)
        for _ in range(200):
            values = {s.name: float(stream.uniform(s.minimum, s.maximum)) for s in message.signals}
            data = reference.encode(name, values)
            assert compiled.encode(name, values) == data
            assert compiled.decode(message.frame_id, data) == reference.decode(message.frame_id, data)
    values = mid_range_values(compiled, "FMR_EngineRequest") | {"torque_demand_nm": 1e6}
    with pytest.raises(UserInputError, match="torque_demand_nm must be within"):
        compiled.encode("FMR_EngineRequest", values)


def test_compiled_packers_equal_their_python_twins_and_round_ties_to_even(codec):
    from server.sim.ecu.can_bus import pack_signals, round_half_even, unpack_signals

    assert [round_half_even(x) for x in (0.5, 1.5, 2.5, -0.5, 2.4999999999999996, 65534.5)] == [
        round(x) for x in (0.5, 1.5, 2.5, -0.5, 2.4999999999999996, 65534.5)]
    stream = np.random.default_rng(5)
    out_c, out_p = np.zeros(codec.layout_i.shape[1]), np.zeros(codec.layout_i.shape[1])
    for m, message in enumerate(codec.database.messages):
        for _ in range(50):
            values = np.array([stream.uniform(s.minimum, s.maximum) for s in message.signals]
                              + [0.0] * (codec.layout_i.shape[1] - len(message.signals)))
            args = (values, m, codec.layout_i, codec.layout_f, codec.signal_count)
            word, bad = pack_signals(*args)
            assert (word, bad) == pack_signals.py_func(*args) and bad == -1
            word = np.uint64(word)  # a Python int above 2**63 would not pass as int64
            unpack_signals(word, m, codec.layout_i, codec.layout_f, codec.signal_count, out_c)
            unpack_signals.py_func(word, m, codec.layout_i, codec.layout_f, codec.signal_count, out_p)
            assert np.array_equal(out_c, out_p)
    values[0] = 1e9
    assert pack_signals(values, m, codec.layout_i, codec.layout_f, codec.signal_count)[1] == 0


def test_frame_queue_kernels_equal_their_python_twins(codec):
    from server.sim.ecu.can_bus import queue_pop_due, queue_push

    results = []
    for push, pop in ((queue_push, queue_pop_due), (queue_push.py_func, queue_pop_due.py_func)):
        queue_i, queue_w = np.zeros((8, 5), dtype=np.int64), np.zeros(8, np.uint64)
        queue_n = np.zeros(2, np.int64)
        out_i, out_w = np.zeros_like(queue_i), np.zeros_like(queue_w)
        pushed = [push(queue_i, queue_w, queue_n, 0, deliver, 0x100 + k, 8, np.uint64(k << 60))
                  for k, deliver in enumerate((5, 3, 5, 20, 3, 9, 1, 2, 4))]
        count = pop(queue_i, queue_w, queue_n, 5, out_i, out_w)
        left = queue_i[: queue_n[0]].tolist()
        results.append((pushed, out_i[:count].tolist(), out_w[:count].tolist(), left))
    assert results[0] == results[1]
    pushed, delivered, words, left = results[0]
    assert pushed == [True] * 8 + [False]  # full at 8
    assert [row[0] for row in delivered] == [1, 2, 3, 3, 5, 5] and [row[2] for row in left] == [0x103, 0x105]


def test_cached_layouts_are_what_cantools_parses_from_the_dbc(tmp_path):
    from_cantools = tuple(message_layout(m) for m in load_cantools_database(DBC_PATH).messages)
    first = message_layouts(DBC_PATH, tmp_path)
    (cache_file,) = tmp_path.glob("truck-*.layout.json")
    assert first == from_cantools and message_layouts(DBC_PATH, tmp_path) == from_cantools
    assert from_cantools[0].cycle_time_ms == 10 and from_cantools[0].latency_us == 500
    cache_file.write_text("{not json")  # a broken cache is parsed again and rewritten
    assert message_layouts(DBC_PATH, tmp_path) == from_cantools
    assert json.loads(cache_file.read_text())["messages"][0]["name"] == "FMR_EngineRequest"


def test_a_changed_dbc_gets_its_own_cached_layouts(tmp_path):
    changed = tmp_path / "truck.dbc"
    changed.write_text(DBC_PATH.read_text().replace('BA_ "GenMsgCycleTime" BO_ 384 100;',
                                                    'BA_ "GenMsgCycleTime" BO_ 384 50;'))
    def vehicle_state_period_ms(dbc_path) -> int:
        return {m.name: m.cycle_time_ms for m in message_layouts(dbc_path, tmp_path)}["FMR_VehicleState"]

    assert vehicle_state_period_ms(DBC_PATH) == 100 and vehicle_state_period_ms(changed) == 50
    assert len(list(tmp_path.glob("truck-*.layout.json"))) == 2
    assert vehicle_state_period_ms(DBC_PATH) == 100  # from its own cache file


def test_a_dbc_the_compiled_path_cannot_pack_or_cannot_read_is_a_user_error(tmp_path):
    big_endian = tmp_path / "big_endian.dbc"
    big_endian.write_text(DBC_PATH.read_text().replace(
        "pulse_width_ms : 40|16@1+", "pulse_width_ms : 40|16@0+"))
    with pytest.raises(UserInputError, match="PLD_EngineSensors.pulse_width_ms: only little-endian"):
        message_layouts(big_endian, tmp_path)
    with pytest.raises(UserInputError, match="CAN database .*missing.dbc: cannot read it"):
        TruckCan(tmp_path / "missing.dbc")


def test_the_in_process_loop_imports_neither_python_can_nor_asammdf_nor_pandas():
    """In a fresh process (this one has python-can loaded by other tests): import the closed loop, run it
    on the in-process bus for 0.2 s, and list which of python-can, cantools, asammdf, pandas got loaded."""
    message_layouts(DBC_PATH)  # the layouts cached where the child finds them, as after any first run
    script = (
        "import sys\n"
        "from server.sim.loop.closed_loop import ClosedLoop\n"
        "from server.sim.trucks.presets import load_truck\n"
        "result = ClosedLoop(load_truck('v8_420kw_40t')).run(0.2)\n"
        "assert result.column('engine_speed_rpm').size > 0\n"
        "print(sorted(m for m in ('can', 'cantools', 'asammdf', 'pandas') if m in sys.modules))\n"
    )
    child = subprocess.run([sys.executable, "-c", script], cwd=PROJECT_ROOT, capture_output=True, text=True,
                           timeout=600)
    assert child.returncode == 0, child.stderr
    assert child.stdout.strip() == "[]"
