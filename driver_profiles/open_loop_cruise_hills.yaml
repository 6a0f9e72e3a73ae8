# 100 s at a constant quantity in gear 13 over a road that climbs 2 %, then falls 2 % (after seeds/001
# §3.6, experiment 3, without the cruise controller): the speed sinks uphill and rises downhill.
# Also the 100 s open-loop benchmark scenario.
name: open_loop_cruise_hills
description: constant quantity in gear 13 from 60 km/h over a 2 % climb and a 2 % descent
truck: v8_420kw_40t
duration_s: 100
road: [[0, 0.0], [400, 0.0], [500, 2.0], [900, 2.0], [1000, -2.0], [1250, -2.0], [1350, 0.0]]
initial:
  vehicle_speed_kmh: 60
  gear: 13
schedule:
  - {time_s: 0, injection_quantity_mg: 90, charge_air_pressure_bar: 2.0, clutch: 1}
