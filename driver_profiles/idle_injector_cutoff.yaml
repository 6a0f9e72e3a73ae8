name: idle_injector_cutoff
description: >
  Source Fig. 15: idle in neutral, injection valve 4 switched off at 3 s. Torque and speed drop once per
  cycle; the idle governor raises the other seven cylinders' quantity towards 8/7 and idle speed returns.
truck: v8_420kw_40t
initial: {gear: 0}
duration_s: 10
faults:
  - {target: cyl4, kind: injector_off, start_s: 3.0}
expectations:
  - {check: mean, signal: engine_speed_rpm, window_s: [2, 3], min: 555, max: 565, note: idle before}
  - {check: mean, signal: injectors_active, window_s: [3.2, 10], min: 7, max: 7}
  - {check: min, signal: engine_speed_rpm, window_s: [3, 4], max: 552, note: the speed drops}
  - {check: mean, signal: engine_speed_rpm, window_s: [7, 10], min: 557, max: 563, note: idle returns}
  - {check: ratio, signal: injection_quantity_mg, window_s: [7, 10], over_window_s: [2, 3], min: 1.10,
     max: 1.16, note: close to 8/7 = 1.143}
