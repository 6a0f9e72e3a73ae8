"""The floor under a lockstep task: a bare python-can ping-pong between two processes on udp_multicast.

The bench side sends `out` frames (the last one the trigger), the echo side answers each trigger with `back`
frames (the last one naming the trigger's round), and the bench waits for that answer, as a lockstep task
does with no task at either end. Run `python -m server.benchmarks.ecu_pingpong echo CHANNEL BACK` for the
echo side; `round_trips` is the bench side.
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np

from server.sim.ecu.boundary import fresh_channel, open_can_bus

TRIGGER_ID, ANSWER_ID, FILLER_ID = 0x10, 0x3F5, 0x20
READY = "ping-pong echo ready"
IDLE_END_S = 30.0  # the echo side ends after this long without a trigger


def echo(channel: str, back: int) -> None:
    """Answer every trigger frame with `back` frames, the last one carrying the trigger's data."""
    import can

    bus = open_can_bus("udp_multicast", channel)
    try:
        print(READY, flush=True)
        while (message := bus.recv(timeout=IDLE_END_S)) is not None:
            if message.arbitration_id != TRIGGER_ID:
                continue
            for _ in range(back - 1):
                bus.send(can.Message(arbitration_id=FILLER_ID + 1, data=bytes(8), is_extended_id=False))
            bus.send(can.Message(arbitration_id=ANSWER_ID, data=message.data, is_extended_id=False))
    finally:
        bus.shutdown()


def round_trips(out: int, back: int, rounds: int) -> dict:
    """p50/p99 of `rounds` round trips of `out` frames there and `back` frames back, in ms."""
    import can

    channel = fresh_channel("udp_multicast")
    child = subprocess.Popen([sys.executable, "-m", "server.benchmarks.ecu_pingpong", "echo", channel,
                              str(back)], stdout=subprocess.PIPE, text=True)
    bus = open_can_bus("udp_multicast", channel)
    seconds = []
    try:
        if child.stdout.readline().strip() != READY:
            raise RuntimeError("the ping-pong echo process did not start")
        for k in range(rounds + 10):  # the first ten warm both sides up
            start = time.perf_counter()
            for _ in range(out - 1):
                bus.send(can.Message(arbitration_id=FILLER_ID, data=bytes(8), is_extended_id=False))
            data = k.to_bytes(8, "little")
            bus.send(can.Message(arbitration_id=TRIGGER_ID, data=data, is_extended_id=False))
            while True:
                message = bus.recv(timeout=2.0)
                if message is None:
                    raise RuntimeError(f"ping-pong: round {k} got no answer within 2 s")
                if message.arbitration_id == ANSWER_ID and bytes(message.data) == data:
                    break
            if k >= 10:
                seconds.append(time.perf_counter() - start)
    finally:
        bus.shutdown()
        child.terminate()
        child.wait(timeout=10)
    ms = np.array(seconds) * 1e3
    return {"frames_out": out, "frames_back": back, "rounds": rounds, "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": float(np.percentile(ms, 99)), "mean_ms": float(ms.mean())}


if __name__ == "__main__":
    echo(sys.argv[2], int(sys.argv[3]))
