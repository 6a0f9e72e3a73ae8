name: payload_grades
description: >
  VECTO's generic 40 t long-haul truck told to hold 80 km/h on a constant grade, from VECTO's low loading
  to the full 40 t: the speed it holds, the gear it settles in and the fuel it burns per km.
base:
  truck: vecto:truck_40t_declaration/40t_Long_Haul_Truck.vecto
  cycle: [[0, 80], [3600, 80]]        # the driver holds 80 km/h; the grade comes from the matrix
  initial: {vehicle_speed_kmh: 80, gear: 12}
  duration_s: 90
matrix:
  params:
    payload_kg: [2600, 19300, 25400]  # VECTO long haul: low and reference loading; full to 40 t
    road_gradient_offset_pct: [0, 1, 2, 3]
expectations:
  - {dtc: expected}                   # no fault, so no DTC
  - {check: min, signal: engine_speed_rpm, window_s: [0, 90], min: 500, note: runs through the downshifts}
  - {check: min, signal: vehicle_speed_kmh, window_s: [60, 90], min: 30, note: keeps climbing}
report:
  plot: [vehicle_speed_kmh, gear, fuel_rate_gph]
  rows: payload_kg
  columns: road_gradient_offset_pct
