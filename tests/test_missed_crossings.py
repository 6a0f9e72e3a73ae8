"""A slip or motion that starts from exactly zero against its given direction is a crossing too: missed,
it grew in the wrong direction for good (the uncompensated full-power run reached -58000 rpm)."""


from server.sim.scenarios.profiles import build_loop, load_drive_profile


def test_uncompensated_full_power_run_keeps_the_engine_in_its_speed_range():
    loop = build_loop(load_drive_profile("full_power_acceleration_40t"), compensate=False)
    result = loop.run(60.0)  # the clutch slipped the wrong way from 47 s before the fix
    speed = result.column("engine_speed_rpm")
    assert result.success
    assert speed.min() > 0.0 and speed.max() < 2600.0
    assert abs(speed[-1] - result.column("gearbox_input_speed_rpm")[-1]) < 1.0  # clutch locked again
