"""The V-6 at a fixed step against its variable-step reference (issue 26): compensated within 1 rpm RMS, the
uncompensated run's reset walk in the crank phase. 8 s of the throttle steps (idle, two steps) are the
shortest span that shows both; the 100 s figure is `hilbench bench --engine v6`'s."""

from __future__ import annotations

from server.sim.si_engine import compare, scenarios


def test_the_compensated_run_tracks_the_reference_and_the_uncompensated_one_walks():
    runs = compare.compare_scenario(scenarios.load_scenario("throttle_steps"), 500e-6, duration_s=8.0)
    assert runs.reference.success
    good = runs.errors(compensated=True)
    bad = runs.errors(compensated=False)
    assert good["engine_speed_rpm"]["rms"] < 1.0
    assert bad["engine_speed_rpm"]["rms"] > 3.0 * good["engine_speed_rpm"]["rms"]
    # reset walk: the crank angle's phase error grows in the uncompensated run; in the compensated one it
    # is what the speed's own small error integrates to
    assert good["crank_angle_deg"]["rms"] < 10.0
    assert abs(bad["crank_angle_deg"]["final"]) > 5.0 * max(abs(good["crank_angle_deg"]["final"]), 5.0)
    assert good["manifold_pressure_bar"]["max"] < 2e-3
