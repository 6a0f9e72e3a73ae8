name: cruise_control_gradient
description: >
  Source Fig. 17: cruise control set at 60 km/h on a flat road, then 3 % downhill, then 3 % uphill. The
  torque falls downhill (engine brake and retarder when the truck runs above the set speed) and rises
  uphill; the speed stays near 60 km/h.
truck: v8_420kw_40t
cycle: [[0, 60, 0], [60, 60, 0], [60.01, 60, -3], [120, 60, -3], [120.01, 60, 3], [200, 60, 3]]
driver: {cruise_kmh: 60}
initial: {vehicle_speed_kmh: 60, gear: 14}
duration_s: 180
expectations:
  - {check: mean, signal: cruise_set_kmh, window_s: [20, 180], min: 59, max: 61}
  - {check: mean, signal: vehicle_speed_kmh, window_s: [30, 60], min: 58, max: 62, note: flat}
  - {check: mean, signal: vehicle_speed_kmh, window_s: [90, 120], min: 57, max: 64, note: downhill}
  - {check: mean, signal: vehicle_speed_kmh, window_s: [150, 180], min: 56, max: 63, note: uphill}
  - {check: mean, signal: engine_torque_nm, window_s: [30, 60], min: 250, max: 700, note: flat}
  - {check: mean, signal: engine_torque_nm, window_s: [80, 110], max: 0, note: "downhill: engine brake"}
  - {check: mean, signal: engine_torque_nm, window_s: [140, 180], min: 1500, note: uphill}
