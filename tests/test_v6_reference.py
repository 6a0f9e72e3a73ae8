"""The V-6 at a fixed step against its variable-step reference (issue 26): compensated within 1 rpm RMS, the
uncompensated run's reset walk in the crank phase. 8 s of idle with its load step (at 5 s) are the shortest
span that shows both; the 100 s figure is `hilbench bench --engine v6`'s."""

from __future__ import annotations

from server.sim.si_engine import compare, scenarios


def test_the_compensated_run_tracks_the_reference_and_the_uncompensated_one_walks():
    runs = compare.compare_scenario(scenarios.load_scenario("idle_load_step"), 500e-6, duration_s=8.0)
    assert runs.reference.success
    good = runs.errors(compensated=True)
    bad = runs.errors(compensated=False)
    assert good["engine_speed_rpm"]["rms"] < 1.0
    assert bad["engine_speed_rpm"]["rms"] > 1.5 * good["engine_speed_rpm"]["rms"]
    # reset walk: the crank angle's phase error grows in the uncompensated run, not in the compensated one
    assert abs(good["crank_angle_deg"]["final"]) < 5.0
    assert abs(bad["crank_angle_deg"]["final"]) > 30.0
    assert good["manifold_pressure_bar"]["max"] < 0.2 * bad["manifold_pressure_bar"]["max"]


def test_with_the_fuelling_open_loop_the_compensated_run_is_the_reference_to_a_thousandth_of_an_rpm():
    """No oxygen-sensor switching decisions: the integration's error alone, and the reset walk alone."""
    runs = compare.compare_scenario(scenarios.load_scenario("source_100s_open_loop"), 500e-6, duration_s=8.0)
    good = runs.errors(compensated=True)
    bad = runs.errors(compensated=False)
    assert good["engine_speed_rpm"]["rms"] < 1e-3
    assert bad["engine_speed_rpm"]["rms"] > 0.3
    assert good["crank_angle_deg"]["max"] < 0.01
    assert abs(bad["crank_angle_deg"]["final"]) > 30.0
