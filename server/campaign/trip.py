"""A run's trip figures from its rows: distance, time, mean speed, fuel, gear changes.

Issue 16's trip summary (VECTO's figures per mission) replaces this function where it lands: `execute`
calls `trip_figures` once per run on the collected columns, and the results table takes its keys as columns.
"""

from __future__ import annotations

import math

import numpy as np

TRIP_SIGNALS = ("time_s", "distance_m", "fuel_rate_gph", "gear")
MIN_DISTANCE_FOR_PER_KM_M = 10.0  # below this the fuel per km says nothing


def trip_figures(time_s: np.ndarray, distance_m: np.ndarray, fuel_rate_gph: np.ndarray,
                 gear: np.ndarray) -> dict[str, float]:
    """Distance, time and mean speed over the run, fuel as the trapezoidal integral of the fuel rate (g/h)
    over time, fuel per km (NaN on less than 10 m) and the number of gear changes."""
    duration_s = float(time_s[-1] - time_s[0]) if time_s.size else 0.0
    distance_km = float(distance_m[-1] - distance_m[0]) / 1000.0 if distance_m.size else 0.0
    fuel_g = float(np.trapezoid(fuel_rate_gph, time_s)) / 3600.0 if time_s.size > 1 else 0.0
    return {
        "distance_km": distance_km,
        "duration_s": duration_s,
        "mean_speed_kmh": distance_km / (duration_s / 3600.0) if duration_s > 0.0 else math.nan,
        "fuel_g": fuel_g,
        "fuel_g_per_km": (fuel_g / distance_km if distance_km * 1000.0 >= MIN_DISTANCE_FOR_PER_KM_M
                          else math.nan),
        "gear_changes": float(np.count_nonzero(np.diff(gear))) if gear.size > 1 else 0.0,
    }
