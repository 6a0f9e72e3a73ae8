name: ecu_shift_cruise_fault
description: >
  A short run for the ECU boundary's tests: the cruise control set at 60 km/h, a 6 % climb from 3 s on
  that costs speed and gears, an injector switched off (a PLD-side DTC) and a short open circuit on the
  redundant pedal track (an FMR-side DTC and limp-home, which switches the cruise control off).
truck: v8_420kw_40t
cycle: [[0, 60, 0], [3, 60, 0], [3.01, 60, 6], [30, 60, 6]]
driver: {cruise_kmh: 60}
initial: {vehicle_speed_kmh: 60, gear: 14}
duration_s: 10
seed: 3
faults:
  - {target: cyl3, kind: injector_off, start_s: 1.5, end_s: 3}
  - {target: pedal_redundant, kind: open_circuit, start_s: 8.5, end_s: 9.0}
