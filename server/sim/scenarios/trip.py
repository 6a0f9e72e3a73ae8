"""A finished closed-loop run summed up as VECTO sums up a run (its .vsum, VSUM.md): time, distance, speed,
fuel per km, per 100 km and per tonne-km, CO2, positive and negative engine work, the energy accounts,
and the shares of time accelerating, decelerating, cruising and standing.

The energy accounts follow VECTO's sign convention (> 0 work applied to the truck, < 0 losses; kWh):
the engine's positive and negative work (at its cycle-mean torque; the negative includes the engine
brake), air, rolling and grade resistance, acceleration (the change of the kinetic energy of the truck,
its wheels and the rotating drive chain, and of the drive shaft's twist), the service brake, the
transmission (gear and axle losses, shaft damping), the retarder, the clutch (slip, and the speeds
merged at locks and synchronisations), and the auxiliaries (none on the bench). Their sum is the
residual, which closes against the engine's work to the integration's accuracy. The losses come from
the plant's own integrals (`ClosedLoopResult.accounts`); the engine's work by sign (from its cycle-mean
torque), time, distance and the driving shares from the recorded rows.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from server.errors import UserInputError
from server.sim.loop.closed_loop import ClosedLoopResult
from server.sim.trucks.params import Truck

J_PER_KWH = 3.6e6
FUEL_DENSITY_KG_L = 0.832  # VECTO 3.0's diesel (Physics.FuelDensity)
CO2_PER_FUEL = 3.16  # VECTO 3.0's diesel: kg CO2 per kg fuel (Physics.CO2PerFuelWeight)
PHASE_ACCELERATION_M_S2 = 0.125  # VECTO's driving conditions: a_3s above this accelerates, below minus it
PHASE_WINDOW_S = 3.0  # ... decelerates (a_3s: the acceleration averaged over 3 s)
STANDING_M_S = 0.1  # below this the truck stands


class DrivingPhases:
    """The shares of the time accelerating, decelerating, cruising and standing (VSUM.md's conditions) and
    the mean acceleration of the accelerating and the decelerating rows, from rows given in chunks as a
    run goes: a row is classified once the rows PHASE_WINDOW_S / 2 after it have come (at the run's ends
    the window is cut short), so chunked and whole give the same counts."""

    def __init__(self) -> None:
        self._time_s = np.zeros(0)
        self._speed_m_s = np.zeros(0)
        self._first_s = math.nan
        self._next = 0  # the first row of the buffers not classified yet
        self.counts = np.zeros(4, dtype=np.int64)  # accelerating, decelerating, cruising, standing
        self.acceleration_sums = np.zeros(2)  # of the accelerating rows' a_3s, of the decelerating rows'

    def update(self, time_s: np.ndarray, speed_m_s: np.ndarray) -> None:
        if math.isnan(self._first_s) and time_s.size:
            self._first_s = float(time_s[0])
        self._time_s = np.concatenate([self._time_s, time_s])
        self._speed_m_s = np.concatenate([self._speed_m_s, speed_m_s])
        self._classify(self._time_s[-1] - PHASE_WINDOW_S / 2.0)

    def finish(self) -> None:
        """Classify the last rows (their window cut at the run's end)."""
        if self._time_s.size:
            self._classify(math.inf)

    def _classify(self, until_s: float) -> None:
        t, v = self._time_s, self._speed_m_s
        half = PHASE_WINDOW_S / 2.0
        end = int(np.searchsorted(t, until_s, side="right"))
        rows = slice(self._next, end)
        tr = t[rows]
        if tr.size:
            span_s = np.minimum(tr + half, t[-1]) - np.maximum(tr - half, self._first_s)
            a_3s = (np.interp(tr + half, t, v) - np.interp(tr - half, t, v)) / np.clip(span_s, 1e-9, None)
            standing = v[rows] < STANDING_M_S
            accelerating = ~standing & (a_3s > PHASE_ACCELERATION_M_S2)
            decelerating = ~standing & (a_3s < -PHASE_ACCELERATION_M_S2)
            cruising = ~standing & ~accelerating & ~decelerating
            self.counts += [np.count_nonzero(m) for m in (accelerating, decelerating, cruising, standing)]
            self.acceleration_sums += [a_3s[accelerating].sum(), a_3s[decelerating].sum()]
        # keep the rows the next ones' windows reach back to (and one before, to interpolate from)
        keep = max(int(np.searchsorted(t, t[min(end, t.size - 1)] - half, side="left")) - 1, 0)
        self._time_s, self._speed_m_s = t[keep:], v[keep:]
        self._next = end - keep

    def shares(self) -> dict[str, float]:
        total = max(int(self.counts.sum()), 1)
        rows = np.maximum(self.counts[:2], 1)  # the mean over no rows is 0 (its sum is)
        a_pos, a_neg = (self.acceleration_sums / rows).tolist()
        return {
            "accelerating_share": float(self.counts[0] / total),
            "decelerating_share": float(self.counts[1] / total),
            "cruising_share": float(self.counts[2] / total),
            "standing_share": float(self.counts[3] / total),
            "mean_acceleration_m_s2": a_pos,
            "mean_deceleration_m_s2": a_neg,
        }


class TripMeter:
    """What the trip summary needs from the recorded rows, taken in chunks as a run goes (so a run that
    keeps only its last row still has its summary): the first and last time and distance, the engine's
    positive and negative work at its cycle-mean torque (VECTO's EposICE and EnegICE before the engine
    brake; the power's parts integrated by the trapezoidal rule) and the driving phases."""

    def __init__(self, names: tuple[str, ...], truck: Truck) -> None:
        self.truck = truck
        self._columns = [names.index(name) for name in ("time_s", "distance_m", "vehicle_speed_kmh",
                                                        "engine_speed_rpm", "engine_mean_torque_nm")]
        self._gear_column = names.index("gear")
        self._first: np.ndarray | None = None  # time and distance at the first row
        self.start: dict = {}  # the first row's vehicle speed and gear: how the run started
        self._last: np.ndarray | None = None  # time, distance and power at the last row so far
        self.work_j = np.zeros(2)  # positive, negative
        self.phases = DrivingPhases()

    def update(self, rows: np.ndarray) -> None:
        """The next rows of the run (every column, in the loop's order)."""
        if rows.shape[0] == 0:
            return
        time_s, distance_m, speed_kmh, engine_rpm, torque_nm = (rows[:, k] for k in self._columns)
        power_w = torque_nm * engine_rpm * math.pi / 30.0
        if self._first is None:
            self._first = np.array([time_s[0], distance_m[0]])
            self.start = {"vehicle_speed_kmh": float(speed_kmh[0]), "gear": int(rows[0, self._gear_column])}
        else:
            time_s = np.concatenate([[self._last[0]], time_s])
            power_w = np.concatenate([[self._last[2]], power_w])
        self.work_j += [np.trapezoid(np.maximum(power_w, 0.0), time_s),
                        np.trapezoid(np.minimum(power_w, 0.0), time_s)]
        self._last = np.array([time_s[-1], distance_m[-1], power_w[-1]])
        self.phases.update(rows[:, self._columns[0]], speed_kmh / 3.6)

    def summary(self, accounts: dict[str, float]) -> dict:
        """The trip summary (`trip_summary`) of the rows taken, with the run's `ClosedLoopResult.accounts`."""
        if self._first is None:
            raise ValueError("a trip summary needs at least one row")
        self.phases.finish()
        return _summary(self.truck, accounts, float(self._last[0] - self._first[0]),
                        float(self._last[1] - self._first[1]) / 1000.0, self.work_j / J_PER_KWH,
                        self.phases.shares())


def energy_accounts_kwh(accounts: dict[str, float], positive_kwh: float, negative_kwh: float
                        ) -> dict[str, float]:
    """The run's energy accounts in VECTO's convention (see the module docstring), kWh, with their
    residual (the sum of all of them): the plant's accounts (J) and the engine's work by sign."""
    e = {key: value / J_PER_KWH for key, value in accounts.items()}
    table = {
        "engine_positive": positive_kwh,
        "engine_negative": negative_kwh - e["engine_brake_j"],
        "air": -e["aero_j"],
        "rolling": -e["rolling_j"],
        "grade": -e["potential_j"],
        "acceleration": -(e["kinetic_j"] + e["shaft_elastic_j"]),
        "brakes": -e["service_brake_j"],
        "transmission": -(e["driveline_loss_j"] + e["shaft_damping_j"]),
        "retarder": -e["retarder_j"],
        "clutch": -(e["clutch_loss_j"] + e["event_j"]),
        "auxiliaries": 0.0,
    }
    table["residual"] = sum(table.values())
    return table


def _times(value: float | None, factor: float | None) -> float | None:
    """value * factor, None (no figure: no distance, no payload) when either is None."""
    return None if value is None or factor is None else value * factor


def trip_summary(result: ClosedLoopResult, truck: Truck) -> dict:
    """The summary (see the module docstring) of a finished run that kept its rows, as a plain, JSON-ready
    dict (None where a figure has no meaning: per km without distance, per tonne-km without payload). A run
    that streamed its rows away feeds them to a `TripMeter` as they go instead."""
    meter = TripMeter(result.names, truck)
    meter.update(result.data)
    return meter.summary(result.accounts)


def _summary(truck: Truck, accounts: dict[str, float], duration_s: float, distance_km: float,
             engine_work_kwh: np.ndarray, phases: dict[str, float]) -> dict:
    vehicle = truck.vehicle
    fuel_g = accounts["fuel_g"]
    per_km = fuel_g / distance_km if distance_km > 0.0 else None
    payload_t = vehicle.payload_kg / 1000.0
    energy = energy_accounts_kwh(accounts, float(engine_work_kwh[0]), float(engine_work_kwh[1]))
    engine_work = energy["engine_positive"]
    hours = duration_s / 3600.0
    return {
        "time_s": duration_s,
        "distance_km": distance_km,
        "average_speed_kmh": distance_km / hours if hours > 0.0 else None,
        "altitude_change_m": accounts["potential_j"] / (vehicle.total_mass_kg * vehicle.gravity_m_s2),
        "mass_kg": vehicle.curb_mass_kg + vehicle.curb_mass_extra_kg,
        "loading_kg": vehicle.payload_kg,
        "fuel_g": fuel_g,
        "fuel_g_per_h": fuel_g / hours if hours > 0.0 else None,
        "fuel_g_per_km": per_km,
        "fuel_l_per_100km": _times(per_km, 100.0 / (FUEL_DENSITY_KG_L * 1000.0)),
        "fuel_g_per_tkm": _times(per_km, 1.0 / payload_t if payload_t > 0.0 else None),
        "co2_g_per_km": _times(per_km, CO2_PER_FUEL),
        "co2_g_per_tkm": _times(per_km, CO2_PER_FUEL / payload_t if payload_t > 0.0 else None),
        "engine_positive_work_kwh": engine_work,
        "engine_negative_work_kwh": energy["engine_negative"],
        "average_positive_power_kw": engine_work * 3600.0 / duration_s if duration_s > 0.0 else None,
        "average_negative_power_kw": (energy["engine_negative"] * 3600.0 / duration_s if duration_s > 0.0
                                      else None),
        "energy_kwh": energy,
        "energy_residual_share": energy["residual"] / engine_work if engine_work > 0.0 else None,
        **phases,
    }


# the .vsum columns written (VSUM.md's names and units), each with its trip_summary key (None: given)
VSUM_COLUMNS = (
    ("Job [-]", None), ("Input File [-]", None), ("Cycle [-]", None), ("Status", None),
    ("time [s]", "time_s"), ("distance [km]", "distance_km"), ("speed [km/h]", "average_speed_kmh"),
    ("∆altitude [m]", "altitude_change_m"), ("Ppos [kW]", "average_positive_power_kw"),
    ("Pneg [kW]", "average_negative_power_kw"), ("FC-Map [g/h]", "fuel_g_per_h"),
    ("FC-Map [g/km]", "fuel_g_per_km"), ("FC-Map [l/100km]", "fuel_l_per_100km"),
    ("FC-Map [g/tkm]", "fuel_g_per_tkm"), ("CO2 [g/km]", "co2_g_per_km"), ("CO2 [g/tkm]", "co2_g_per_tkm"),
    ("EposICE [kWh]", ("energy_kwh", "engine_positive")),
    ("EnegICE [kWh]", ("energy_kwh", "engine_negative")),
    ("Eair [kWh]", ("energy_kwh", "air")), ("Eroll [kWh]", ("energy_kwh", "rolling")),
    ("Egrad [kWh]", ("energy_kwh", "grade")), ("Eacc [kWh]", ("energy_kwh", "acceleration")),
    ("Eaux [kWh]", ("energy_kwh", "auxiliaries")), ("Ebrake [kWh]", ("energy_kwh", "brakes")),
    ("Etransm [kWh]", ("energy_kwh", "transmission")), ("Eretarder [kWh]", ("energy_kwh", "retarder")),
    ("Eclutch [kWh]", ("energy_kwh", "clutch")), ("Mass [kg]", "mass_kg"), ("Loading [kg]", "loading_kg"),
    ("a_pos [m/s²]", "mean_acceleration_m_s2"), ("a_neg [m/s²]", "mean_deceleration_m_s2"),
    ("pAcc [%]", "accelerating_share"), ("pDec [%]", "decelerating_share"), ("pCruise [%]", "cruising_share"),
    ("pStop [%]", "standing_share"),
)


def vsum_appends(path: str | Path) -> bool:
    """True when `path` is a .vsum file with a trip summary's columns (a row goes below them), False when
    there is no such file yet; a file with other columns is refused (checked before a run, so it is not
    run for nothing)."""
    target = Path(path)
    if not target.is_file() or target.stat().st_size == 0:
        return False
    with target.open(encoding="utf-8", newline="") as existing:
        if next(csv.reader(existing), None) != [name for name, _ in VSUM_COLUMNS]:
            raise UserInputError(f"--vsum: {target} exists with other columns than a trip summary's; "
                                 "give a new file or one this bench wrote")
    return True


def write_vsum(path: str | Path, summary: dict, job: str, input_file: str, cycle: str, status: str) -> None:
    """The trip summary as one .vsum row (VECTO's column names and units; FC-Map is the fuel map's
    consumption, no WHTC or auxiliary correction); appended to a file that already has these columns,
    so runs can be put beside each other and beside VECTO's own; a file with other columns is refused,
    not overwritten."""
    target = Path(path)
    header = [name for name, _ in VSUM_COLUMNS]
    given = {"Job [-]": job, "Input File [-]": input_file, "Cycle [-]": cycle, "Status": status}
    row = []
    for name, key in VSUM_COLUMNS:
        if key is None:
            row.append(given[name])
            continue
        value = summary[key[0]][key[1]] if isinstance(key, tuple) else summary[key]
        if value is None:
            row.append("")
            continue
        row.append(f"{value * 100.0 if name.endswith('[%]') else value:.6g}")
    append = vsum_appends(target)
    with target.open("a" if append else "w", encoding="utf-8", newline="") as out:
        writer = csv.writer(out)
        if not append:
            writer.writerow(header)
        writer.writerow(row)
