"""DAQ with pyxcp over UDP and TCP: lists on the 10 ms task, the 100 ms task and every combustion while
the run goes in real time; every task's values arrive, equal to the recording at the same instants, stamped
in simulated time, monotonic."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.conftest import free_port

pytest.importorskip("pyxcp")
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy  # noqa: E402

from server.sim.loop.closed_loop import loop_signal_names  # noqa: E402
from server.sim.scenarios.recording import read_recording  # noqa: E402
from server.xcp.memory import MEAS_BASE  # noqa: E402
from tests.xcp_master import xcp_application, xcp_master, xcp_service  # noqa: E402

pytestmark = pytest.mark.slow
SIGNALS = ("engine_speed_rpm", "vehicle_speed_kmh", "charge_air_pressure_bar")
NAMES = loop_signal_names(8)
DAQ_S = 4.0


class Collector(DaqOnlinePolicy):
    """Keeps every sample pyxcp decodes: (DAQ list, slave timestamp in ns, values)."""

    def __init__(self, daq_lists) -> None:
        super().__init__(daq_lists)
        self.samples: list[tuple[int, int, list[float]]] = []

    def initialize(self) -> None:
        pass

    def finalize(self) -> None:
        pass

    def on_daq_list(self, daq_list: int, timestamp0: int, timestamp1: int, payload: list) -> None:
        self.samples.append((daq_list, timestamp1, list(payload)))


def daq_list(name: str, event: int, signals) -> DaqList:
    measurements = [(s, MEAS_BASE + 8 * NAMES.index(s), 0, "F64") for s in signals]
    return DaqList(name=name, event_num=event, stim=False, enable_timestamps=True, measurements=measurements,
                   priority=0, prescaler=1)


@pytest.mark.parametrize("protocol", ["UDP", "TCP"])
def test_daq_lists_carry_every_task_equal_to_the_recording(tmp_path, protocol):
    port = free_port()
    lists = [daq_list("task_10ms", 0, ("time_s", *SIGNALS)),
             daq_list("task_100ms", 1, ("time_s", SIGNALS[0])),
             daq_list("combustion", 2, ("time_s", "engine_speed_rpm"))]
    xcp_application(port, protocol)
    policy = Collector(lists)
    with xcp_service(tmp_path, port) as client:
        assert client.post("/api/sim/start", json={"mode": "realtime"}).status_code == 200
        client.put("/api/controls", json={"gear": "D", "pedal": 0.4})
        with xcp_master(port, protocol, policy=policy) as master:
            policy.setup()
            policy.start()
            time.sleep(DAQ_S)
            policy.stop()
            assert master.getStatus().sessionStatus.daqRunning is False
        run_id = client.get("/api/state").json()["run_id"]
        assert client.post("/api/sim/stop").status_code == 200
        recording = read_recording(client.app.state.session.registry.run_dir(run_id) / "recording.mf4")
    samples = {i: [(stamp, values) for n, stamp, values in policy.samples if n == i] for i in range(3)}
    row_of = {round(t / 0.01): i for i, t in enumerate(recording.time_s)}

    def check_against_recording(values: np.ndarray, signals) -> None:
        rows = np.array([row_of[round(t / 0.01)] for t in values[:, 0]])
        np.testing.assert_array_equal(recording.time_s[rows], values[:, 0])
        for k, name in enumerate(signals, start=1):
            np.testing.assert_array_equal(recording.signals[name][rows], values[:, k], err_msg=name)

    # every 10 ms task, none missing, equal to the recording; the DAQ timestamps are simulated time
    stamps = np.array([s for s, _ in samples[0]], dtype=np.float64) / 1e9
    values = np.array([v for _, v in samples[0]])
    assert len(values) >= 0.5 * DAQ_S / 0.01
    np.testing.assert_allclose(np.diff(values[:, 0]), 0.01, atol=1e-9)
    np.testing.assert_allclose(stamps - stamps[0], values[:, 0] - values[0, 0], atol=1e-6)
    check_against_recording(values, SIGNALS)
    # the 100 ms task: every tenth task
    values = np.array([v for _, v in samples[1]])
    np.testing.assert_allclose(np.diff(values[:, 0]), 0.1, atol=1e-9)
    np.testing.assert_allclose(values[:, 0] / 0.1, np.rint(values[:, 0] / 0.1), atol=1e-6)
    check_against_recording(values, SIGNALS[:1])
    # a sample per firing TDC (90 deg apart on the V8), stamped at its instant within its task
    stamps = np.array([s for s, _ in samples[2]], dtype=np.float64) / 1e9
    values = np.array([v for _, v in samples[2]])
    assert np.all(np.diff(stamps) > 0)
    offsets = (values[:, 0] - values[0, 0]) - (stamps - stamps[0])
    assert np.all((offsets > -0.0101) & (offsets < 0.0101))
    check_against_recording(values, ("engine_speed_rpm",))
    unwrapped = np.concatenate(([0.0], np.cumsum(np.diff(recording.signals["crank_angle_deg"]) % 720.0)))
    fired = np.diff(np.floor((unwrapped + recording.signals["crank_angle_deg"][0]) / 90.0))
    first, last = row_of[round(values[0, 0] / 0.01)], row_of[round(values[-1, 0] / 0.01)]
    assert len(values) == fired[first:last].sum() + np.count_nonzero(values[:, 0] == values[0, 0])


def test_the_feed_drops_rows_it_cannot_queue_and_never_waits(tmp_path):
    """With nothing draining its queue (the XCP thread stopped), the session's row listener drops the rows
    beyond its bound, counts them, and returns at once."""
    from server.xcp.feed import QUEUE_BATCHES

    with xcp_service(tmp_path, free_port()) as client:
        assert client.post("/api/sim/start", json={"mode": "paused"}).status_code == 200
        client.app.state.xcp.stop()  # its pump no longer drains the feed
        session, feed = client.app.state.session, client.app.state.xcp.feed
        run = session.run
        rows = np.tile(run.last_row, (3, 1))
        feed.daq_active = True
        durations = []
        for _ in range(QUEUE_BATCHES + 20):
            start = time.perf_counter()
            feed(run, rows)
            durations.append(time.perf_counter() - start)
        assert feed.batches.qsize() == QUEUE_BATCHES
        assert feed.dropped_rows == 20 * 3 and feed.failures == 0
        assert max(durations) < 0.05  # never waits for the queue (0.05 s: a loaded machine's scheduling)
