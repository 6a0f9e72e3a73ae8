# Open-loop full-power acceleration of the 40 t truck with two gear shifts (after seeds/001 §3.6,
# experiment 2, without the ECU): a constant quantity near full load, cut back during each shift
# so the free engine does not race while the AMT has the clutch open.
name: open_loop_full_load
description: full-load acceleration from 20 km/h in gear 8 with shifts to gears 10 and 12
truck: v8_420kw_40t
duration_s: 20
initial:
  vehicle_speed_kmh: 20
  gear: 8
schedule:
  - {time_s: 0, injection_quantity_mg: 230, charge_air_pressure_bar: 2.5, clutch: 1}
  - {time_s: 2, injection_quantity_mg: 30, gear: 10}
  - {time_s: 3, injection_quantity_mg: 230}
  - {time_s: 8, injection_quantity_mg: 30, gear: 12}
  - {time_s: 9, injection_quantity_mg: 230}
