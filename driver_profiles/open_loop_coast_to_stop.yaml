# Coasting from 60 km/h in gear 12 without fuel: retarder, then engine brake, then clutch open,
# neutral and the service brake until the truck stops, and stays stopped on the 3 % downhill end.
name: open_loop_coast_to_stop
description: retarder, engine brake and service brake from 60 km/h to rest
truck: v8_420kw_40t
duration_s: 40
road: [[0, 0.0], [300, -3.0]]
initial:
  vehicle_speed_kmh: 60
  gear: 12
schedule:
  - {time_s: 0, injection_quantity_mg: 0, clutch: 1}
  - {time_s: 2, retarder: 1.0}
  - {time_s: 6, engine_brake: 1.0}
  - {time_s: 10, clutch: 0, gear: 0, engine_brake: 0, injection_quantity_mg: 15, brake: 0.3}
