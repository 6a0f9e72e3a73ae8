"""The V-6's fixed-step runs against its variable-step reference: RMS and max of the error per signal
on the ECU-task grid both record, and the crank phase error (wrapped into [-360, 360) deg) whose growth
over the run is the uncompensated run's reset walk."""

from __future__ import annotations

from dataclasses import dataclass

from server.sim.error_metrics import phase_error_deg, rms_max
from server.sim.si_engine import loop as lp
from server.sim.si_engine import reference as rf
from server.sim.si_engine.scenarios import Scenario

GRID_SIGNALS = ("engine_speed_rpm", "manifold_pressure_bar", "mean_torque_nm", "exhaust_afr")


def errors(reference: rf.ReferenceRun, run: lp.V6Run) -> dict[str, dict[str, float]]:
    """Per signal {rms, max} of run - reference; crank phase also its value at the end of the run; none
    when the reference failed (its rows end where it stopped, and its message says why)."""
    if not reference.success:
        return {}
    if run.data.shape != reference.data.shape:
        raise ValueError(f"runs differ in length: {run.data.shape} against {reference.data.shape}")
    out = {name: rms_max(run.column(name) - reference.column(name)) for name in GRID_SIGNALS}
    phase = phase_error_deg(run.column("crank_angle_deg"), reference.column("crank_angle_deg"))
    out["crank_angle_deg"] = {**rms_max(phase), "final": float(phase[-1])}
    return out


@dataclass(frozen=True)
class V6Comparison:
    """The reference, the compensated and the uncompensated run of one scenario, and their errors."""

    scenario: str
    step_s: float
    reference: rf.ReferenceRun
    compensated: lp.V6Run
    uncompensated: lp.V6Run

    def errors(self, compensated: bool) -> dict[str, dict[str, float]]:
        return errors(self.reference, self.compensated if compensated else self.uncompensated)


def compare_scenario(scenario: Scenario, step_s: float = 500e-6, duration_s: float | None = None,
                     rtol: float = rf.DEFAULT_RTOL, seed: int = 0) -> V6Comparison:
    """The three runs of a scenario over duration_s (default its own)."""
    inputs = scenario.inputs(duration_s)
    lp.steps_per_task(step_s)
    reference = rf.run_reference(inputs, rtol, seed)
    return V6Comparison(scenario=scenario.name, step_s=step_s, reference=reference,
                        compensated=lp.run_fixed_step(inputs, step_s, True, seed),
                        uncompensated=lp.run_fixed_step(inputs, step_s, False, seed))
