name: full_power_acceleration_40t
description: >
  Source Fig. 16: full pedal from standstill with the 40 t truck. Upshifts, drive-chain oscillations after
  each shift, smoke limitation while the charge-air pressure builds (turbo lag), then the road speed
  limiter (85 km/h) holds the truck.
truck: v8_420kw_40t
cycle: [[0, 100], [200, 100]]
driver: {follow_acceleration_limits: false, speed_time_constant_s: 0.3, start_max_pedal: 1.0}
duration_s: 100
expectations:
  - {check: increases, signal: gear, window_s: [0, 100], min: 2, note: at least two upshifts}
  - {check: max, signal: smoke_limited, window_s: [0, 30], min: 1, note: smoke limiter active}
  - {check: max, signal: charge_air_pressure_bar, window_s: [20, 50], min: 2.5}
  - {check: mean, signal: vehicle_speed_kmh, window_s: [70, 100], min: 83, max: 86, note: limiter holds}
  - {check: max, signal: vehicle_speed_kmh, window_s: [0, 100], max: 87}
