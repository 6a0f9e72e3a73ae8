# Idle in neutral with the quantity that balances friction, then injector 3 switched off (seeds/001
# §3.6, experiment 1, without the ECU): torque drops once per cycle and, open loop, the speed sinks.
name: open_loop_idle_cylinder_cut
description: idle in neutral, cylinder 3 cut at 2 s
truck: v8_420kw_40t
duration_s: 6
initial:
  engine_speed_rpm: 600
  gear: 0
schedule:
  - {time_s: 0, injection_quantity_mg: 15.0, charge_air_pressure_bar: 1.05}
  - {time_s: 2, cut_cylinders: [3]}
