"""The first source's Table 1 on its own system, the V-6 in closed loop: the 100 s scenario
(`source_100s`: idle with load steps, throttle steps) at 500 us, run as the variable-step reference, the
fixed step without and with compensation, and compensated with the ECU and its sensors in a process of their
own beside the plant (split.py, the source's Fig. 13 split), each fixed-step run measured against the
reference; then the same scenario with the fuelling open loop (`source_100s_open_loop`) against its own
reference, where no switch of the oxygen sensor read a task apart in two runs shifts their fuelling: the
integration's error alone, and a step sweep there (SWEEP_STEPS_US) for both fixed-step methods.

How it is measured: one process, one run after the other; a short run of each first compiles or loads its
numba kernels (`compile_time_s`, apart), so each wall time is the simulation alone. The reference's
right-hand side is compiled too (numba), its integrator scipy's (Python), as the source's reference was
Simulink's variable-step solver.
"""

from __future__ import annotations

import time

from server.sim.si_engine import compare as cp
from server.sim.si_engine import loop as lp
from server.sim.si_engine import reference as rf
from server.sim.si_engine import split as sp
from server.sim.si_engine.scenarios import check_duration_s, load_scenario

SCENARIO = "source_100s"
OPEN_LOOP_SCENARIO = "source_100s_open_loop"  # the numerics alone: no oxygen-sensor switching decisions
SWEEP_STEPS_US = (100, 250, 500, 1000, 2000)  # each divides the 10 ms ECU task
STEP_US = 500
DURATION_S = 100.0
WARM_UP_S = 0.05


def run_bench(duration_s: float = DURATION_S, scenario_name: str = SCENARIO, progress=None) -> dict:
    """The bench's JSON: reference, fixed step, fixed step compensated, with errors and real-time factors."""
    duration_s = check_duration_s(duration_s)
    scenario = load_scenario(scenario_name)
    say = progress or (lambda _text: None)
    step_s = STEP_US / 1e6
    say("compiling or loading the V-6 kernels (numba cache)")
    start = time.perf_counter()
    warm = scenario.inputs(WARM_UP_S)
    rf.run_reference(warm)
    lp.run_fixed_step(warm, step_s, True)
    lp.run_fixed_step(warm, step_s, False)
    compile_s = time.perf_counter() - start
    inputs = scenario.inputs(duration_s)
    say(f"reference_variable_step, {duration_s:g} s")
    reference = rf.run_reference(inputs)
    rows = [{"configuration": "reference_variable_step", "wall_time_s": reference.wall_time_s,
             "speed_gain": 1.0, "realtime_factor": reference.real_time_factor, "errors": {},
             "rtol": reference.rtol, "rhs_calls": reference.rhs_calls, "segments": reference.segments,
             "success": reference.success, "message": reference.message}]
    for name, runner, compensate in (("fixed_step_uncompensated", lp.run_fixed_step, False),
                                     ("fixed_step_compensated", lp.run_fixed_step, True),
                                     ("fixed_step_compensated_ecu_process", sp.run_split, True)):
        say(f"{name} at {STEP_US} us, {duration_s:g} s")
        run = runner(inputs, step_s, compensate)
        rows.append({"configuration": name, "wall_time_s": run.wall_time_s,
                     "speed_gain": reference.wall_time_s / max(run.wall_time_s, 1e-9),
                     "realtime_factor": run.real_time_factor, "errors": cp.errors(reference, run),
                     "success": True, "message": "ok"})
    say(f"{OPEN_LOOP_SCENARIO}: reference and both fixed-step runs, {duration_s:g} s")
    open_scenario = load_scenario(OPEN_LOOP_SCENARIO)
    open_loop = cp.compare_scenario(open_scenario, step_s, duration_s)
    say(f"{OPEN_LOOP_SCENARIO}: step sweep {', '.join(map(str, SWEEP_STEPS_US))} us")
    open_inputs = open_scenario.inputs(duration_s)
    sweep = []
    for step_us in SWEEP_STEPS_US:
        entry = {"step_us": step_us}
        for compensate in (True, False):
            run = lp.run_fixed_step(open_inputs, step_us / 1e6, compensate)
            errors = cp.errors(open_loop.reference, run)
            entry["compensated" if compensate else "uncompensated"] = {
                "engine_speed_rpm": errors["engine_speed_rpm"], "crank_angle_deg": errors["crank_angle_deg"],
                "wall_time_s": run.wall_time_s}
        sweep.append(entry)
    return {"engine": "v6", "scenario": scenario.name, "step_us": STEP_US,
            "sim_time_s": reference.simulated_time_s, "compile_time_s": compile_s, "rows": rows,
            "open_loop": {"scenario": OPEN_LOOP_SCENARIO,
                          "compensated": open_loop.errors(True), "uncompensated": open_loop.errors(False),
                          "step_sweep": sweep}}
