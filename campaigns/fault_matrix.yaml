name: fault_matrix
description: >
  The second source's fault bench, systematically: every sensor relay kind on every analog input and every
  injection valve switched off, at idle in neutral and at full power (full pedal at 1700 rpm in gear 12).
  Each run asks whether the ECU confirms the right DTC within its debounce time, goes to limp-home where
  the input calls for it (and only there), and keeps the engine running.
base:
  truck: v8_420kw_40t
matrix:
  operating_points:
    idle:                       # idle in neutral; the charge-air cross-check with the ambient pressure
      initial: {gear: 0}        # needs 3 s of low load, so the faults come at 4 s
      duration_s: 6
    full_power:                 # the source's Fig. 16 driver at full pedal, from 50 km/h in gear 12: full
      profile: full_power_acceleration_40t   # load at about 1700 rpm until the upshift at 5 s
      initial: {vehicle_speed_kmh: 50, gear: 12}
      duration_s: 5
      expectations: []          # its own are about the whole 100 s from standstill
  faults:
    - none
    - {target: sensors, kind: [open_circuit, short_to_ground, short_to_supply, stuck], start_s: 4}
    # offsets that leave the healthy window (range), or, for the pedal tracks, break their agreement
    - {target: charge_air_pressure_bar, kind: offset, value: 4.0, start_s: 4, expect: range_high}
    - {target: [charge_air_temperature_degc, fuel_temperature_degc, coolant_temperature_degc], kind: offset,
       value: 150, start_s: 4, expect: range_high}
    - {target: pedal, kind: offset, value: -0.3, start_s: 4, expect: [range_low, cross_check]}
    - {target: pedal_redundant, kind: offset, value: -0.3, start_s: 4, expect: [range_low, cross_check]}
    - {target: vehicle_speed_kmh, kind: offset, value: 200, start_s: 4, expect: range_high}
    # noise whose sample-to-sample jumps exceed the input's rate limit; a confirmation needs more detections
    # than healthy samples, so noise has 0.5 s, not the debounce time of a steady fault
    - {target: charge_air_pressure_bar, kind: noise, value: 0.5, start_s: 4, expect: rate, within_s: 0.5}
    - {target: [charge_air_temperature_degc, fuel_temperature_degc, coolant_temperature_degc], kind: noise,
       value: 20, start_s: 4, expect: rate, within_s: 0.5}
    - {target: vehicle_speed_kmh, kind: noise, value: 10, start_s: 4, expect: rate, within_s: 0.5}
    # the pedal tracks sit 0.25 V inside their window at idle and at full pedal: noise the rate check would
    # see leaves the window about half the time, the range and the plausibility counters share the
    # detections, and it takes noise this large and up to a second to confirm one (smaller noise is never
    # confirmed: each counter heals as fast as it counts)
    - {target: [pedal, pedal_redundant], kind: noise, value: 0.5, start_s: 4,
       expect: [range_low, range_high, rate, cross_check], within_s: 1.0}
    - {target: injectors, kind: injector_off, start_s: 4}
expectations:
  - {signal: engine_speed_rpm, check: min, after_fault_s: [0, end], min: 400, note: the engine keeps running}
  - {dtc: expected}
  - {limp_home: expected}
report:
  plot: [engine_speed_rpm, injection_quantity_mg, limp_home]
  rows: fault
  columns: operating_point
