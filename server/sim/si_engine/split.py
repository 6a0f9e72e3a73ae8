"""The V-6 split as the first source's Fig. 13 splits it: the ECU with its sensor models in a process of its
own, the plant in this one, in lockstep over a pipe once per 10 ms task.

Per task the plant process sends the plant's state at the task instant with the pedal and the fault mask;
the ECU process reads its sensors from it (its own seeded noise generator), runs `ecu.ecu_task` and answers
with the actuator commands (throttle, fuel, spark, EGR) and its state (for the recorded row). The same
functions run in the same order as in `loop.run_tasks`, so the split run is the in-process run bit for bit;
what it adds is the exchange's cost. The actuators' dynamics (the throttle and EGR valves' lags, the oxygen
sensor element's lag) stay continuous states of the plant, integrated with it.
"""

from __future__ import annotations

import multiprocessing
import time

import numpy as np

from server.sim.si_engine import ecu as ec
from server.sim.si_engine import kernel as kn
from server.sim.si_engine import loop as lp
from server.sim.si_engine import model as md
from server.sim.si_engine import params as pm
from server.sim.si_engine import sensors as sn

COMMANDS = (md.U_THROTTLE_CMD_DEG, md.U_FUEL_G, md.U_SPARK_DEG, md.U_EGR_CMD)
REQUEST_SIZE = md.X_SIZE + 2  # plant state, pedal, fault mask
REPLY_SIZE = len(COMMANDS) + ec.E_SIZE


def ecu_process(conn, seed: int) -> None:
    """The ECU process: answer each request until an empty one."""
    state = lp.initial_state(seed)
    p = pm.parameter_array()
    table = ec.spark_map()
    readings = np.zeros(sn.S_SIZE)
    u = state.u
    reply = np.zeros(REPLY_SIZE)
    data = np.zeros(REQUEST_SIZE)  # each request read into it: writable, the type the warm-up compiled
    scratch = lp.initial_state(seed)  # a task on a copy first, so the kernel is loaded before "ready"
    data[:md.X_SIZE] = scratch.x
    lp.ecu_step(data[:md.X_SIZE], scratch.u, scratch.e, scratch.rng, p, data[md.X_SIZE],
                int(data[md.X_SIZE + 1]), table, ec.SPARK_SPEEDS_RPM, ec.SPARK_CHARGES_G, np.zeros(sn.S_SIZE))
    conn.send_bytes(b"ready")
    while conn.recv_bytes_into(data):  # an empty request ends it
        lp.ecu_step(data[:md.X_SIZE], u, state.e, state.rng, p, data[md.X_SIZE], int(data[md.X_SIZE + 1]),
                    table, ec.SPARK_SPEEDS_RPM, ec.SPARK_CHARGES_G, readings)
        for i, index in enumerate(COMMANDS):
            reply[i] = u[index]
        reply[len(COMMANDS):] = state.e
        conn.send_bytes(reply.tobytes())
    conn.close()


def run_split(inputs: lp.TestInputs, step_s: float = 500e-6, compensate: bool = True, seed: int = 0
              ) -> lp.V6Run:
    """The whole test with the ECU in a process of its own; wall time from its first task to its last."""
    n = lp.steps_per_task(step_s)
    state = lp.initial_state(seed)
    p = pm.parameter_array()
    offsets = pm.cylinder_offsets_rad()
    work = kn.new_work()
    rows = np.empty((inputs.tasks + 1, lp.N_SIGNALS))
    rows[0] = lp.initial_row(state)
    request = np.zeros(REQUEST_SIZE)
    reply = np.zeros(REPLY_SIZE)
    ours, theirs = multiprocessing.get_context("spawn").Pipe()
    child = multiprocessing.get_context("spawn").Process(target=ecu_process, args=(theirs, seed), daemon=True)
    child.start()
    try:
        if ours.recv_bytes() != b"ready":
            raise RuntimeError("the ECU process did not start")
        start = time.perf_counter()
        x, z, modes, u = state.x, state.z, state.modes, state.u
        for k in range(inputs.tasks):
            lp.apply_test_inputs(u, inputs.dyno_nm[k], inputs.vehicle[k], int(inputs.faults[k]))
            request[:md.X_SIZE] = x
            request[md.X_SIZE] = inputs.pedal[k]
            request[md.X_SIZE + 1] = float(inputs.faults[k])
            ours.send_bytes(request.tobytes())
            ours.recv_bytes_into(reply)
            for i, index in enumerate(COMMANDS):
                u[index] = reply[i]
            state.e[:] = reply[len(COMMANDS):]
            kn.advance(x, z, modes, u, p, offsets, n, step_s, bool(compensate), work)
            lp.record_row(modes[md.M_STEP] * step_s, x, z, modes, u, state.e, p, offsets, rows[k + 1])
        wall = time.perf_counter() - start
        ours.send_bytes(b"")
    finally:
        child.join(timeout=10)
        if child.is_alive():
            child.terminate()
        ours.close()
    return lp.V6Run(data=rows, step_s=step_s, compensate=bool(compensate), wall_time_s=wall, final=state)
