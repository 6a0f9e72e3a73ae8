"""Identify the turbocharger as the source does (seeds/001, section 3.3): a LOLIMOT NARX model

    p2(k) = f(u(k), u(k-1), n(k), n(k-1), p2(k-1), p2(k-2))

u the injection quantity (or pulse width), n the engine speed, p2 the charge-air pressure, sampled at
0.2 s by default. u(k) is the mean input over the sample interval that ends at t_k (the exhaust energy
that drives the turbine accumulates over it), n(k) the engine speed at t_k (the cylinders' air flow
pulls on the manifold at once), p2(k) the pressure at t_k. Training data come from an APRBS
excitation of the physical model over its whole input space, validation from a separate
urban-traffic-like sequence simulated in parallel mode; or both from a recording (CSV or MDF4),
the first 70 % for training and the rest for validation.
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from server.errors import UserInputError
from server.sim.identify.lolimot import FitResult, LolimotModel, NarxStructure, fit_lolimot
from server.sim.plant.turbo import TurboParams, simulate_turbo

TURBO_NARX = NarxStructure(input_lags=((0, 1), (0, 1)), output_lags=(1, 2))
PRESSURE = "charge_air_pressure_bar"
SPEED = "engine_speed_rpm"
INPUT_CHOICES = ("injection_quantity_mg", "pulse_width_ms")
# Premise (operating regime): u(k-1), n(k-1), p2(k-1); consequents: all six regressors.
PREMISE_COLUMNS = (1, 3, 4)
CONSEQUENT_COLUMNS = (0, 1, 2, 3, 4, 5)

FULL_LOAD_SPEED_RPM = (600.0, 1000.0, 1300.0, 1800.0, 2000.0)
FULL_LOAD_QUANTITY_MG = (140.0, 250.0, 250.0, 200.0, 120.0)
SPEED_SPAN_RPM = (600.0, 2000.0)
IDLE_QUANTITY_MG = 15.0
HOLD_MAX_S = 4.0
SPEED_RATE_RPM_S = 1000.0  # fastest engine speed change of the excitation (a gear shift)
SIM_STEP_MAX_S = 0.005
MIN_SAMPLES = 100
TRAIN_FRACTION = 0.7


@dataclass(frozen=True)
class TurboData:
    """Sampled turbo data: input (quantity or pulse width), engine speed and charge-air pressure."""

    input_name: str
    input_values: np.ndarray
    engine_speed_rpm: np.ndarray
    charge_air_pressure_bar: np.ndarray
    sample_s: float

    def inputs(self) -> np.ndarray:
        return np.column_stack([self.input_values, self.engine_speed_rpm])

    def split(self, fraction: float) -> tuple[TurboData, TurboData]:
        """The first `fraction` of the samples and the rest."""
        cut = int(round(fraction * self.input_values.size))

        def part(s: slice) -> TurboData:
            return TurboData(self.input_name, self.input_values[s], self.engine_speed_rpm[s],
                             self.charge_air_pressure_bar[s], self.sample_s)
        return part(slice(0, cut)), part(slice(cut, None))


def full_load_quantity_mg(engine_speed_rpm: np.ndarray) -> np.ndarray:
    """Largest injection quantity the engine control allows at a speed (smoke limit at low speed,
    torque curve, governor cut-off above rated speed): the boundary of the input space."""
    return np.interp(engine_speed_rpm, FULL_LOAD_SPEED_RPM, FULL_LOAD_QUANTITY_MG)


def aprbs(rng: np.random.Generator, samples: int, span: tuple[float, float], hold_samples: tuple[int, int],
          edge_probability: float = 0.2) -> np.ndarray:
    """Amplitude-modulated PRBS: random levels over `span`, each held a random number of samples.

    A level is one of the two ends of the span with `edge_probability` (the boundaries of the input
    space, such as idle, need data of their own), otherwise uniform inside it.
    """
    values = np.empty(samples)
    k = 0
    while k < samples:
        hold = int(rng.integers(hold_samples[0], hold_samples[1] + 1))
        if rng.uniform() < edge_probability:
            values[k : k + hold] = span[int(rng.integers(0, 2))]
        else:
            values[k : k + hold] = rng.uniform(*span)
        k += hold
    return values


def rate_limited(values: np.ndarray, max_change: float) -> np.ndarray:
    """Follow `values` with at most `max_change` per sample (an engine's speed cannot jump)."""
    out = np.empty_like(values)
    level = values[0]
    for k, target in enumerate(values):
        level += min(max(target - level, -max_change), max_change)
        out[k] = level
    return out


def urban_cycle(rng: np.random.Generator, duration_s: float, step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Urban-traffic-like quantity and speed on a fine grid: stops at idle, accelerations through the
    gears with shift pauses, cruising with small pedal changes, coasting down to the next stop."""
    times: list[float] = [0.0]
    quantity: list[float] = [IDLE_QUANTITY_MG]
    speed: list[float] = [600.0]

    def go(duration: float, q: float, n: float) -> None:
        times.append(times[-1] + duration)
        quantity.append(q)
        speed.append(n)

    while times[-1] < duration_s:
        go(0.5, IDLE_QUANTITY_MG, 600.0)
        go(rng.uniform(4.0, 15.0), IDLE_QUANTITY_MG, 600.0)  # waiting at the lights
        go(1.0, rng.uniform(120.0, 200.0), 900.0)  # pulling away
        for _gear in range(int(rng.integers(2, 5))):
            top = rng.uniform(1400.0, 1900.0)
            go(rng.uniform(3.0, 7.0), rng.uniform(150.0, 250.0), top)
            go(0.3, 0.0, top - 100.0)  # shift: fuel off
            go(0.5, 0.0, top * rng.uniform(0.65, 0.75))
            go(0.4, rng.uniform(100.0, 200.0), top * 0.72)
        cruise_speed = speed[-1]
        for _ in range(int(rng.integers(2, 6))):
            go(rng.uniform(2.0, 6.0), rng.uniform(30.0, 110.0), cruise_speed + rng.uniform(-100.0, 100.0))
        go(rng.uniform(6.0, 12.0), 0.0, 800.0)  # coasting
        go(2.0, IDLE_QUANTITY_MG, 600.0)
    grid = np.arange(int(round(duration_s / step_s))) * step_s
    speed_rpm = np.interp(grid, times, speed)
    return np.minimum(np.interp(grid, times, quantity), full_load_quantity_mg(speed_rpm)), speed_rpm


def _substeps(sample_s: float) -> int:
    return max(1, int(np.ceil(sample_s / SIM_STEP_MAX_S - 1e-9)))


def sample_physical(params: TurboParams, quantity_fine: np.ndarray, speed_fine: np.ndarray, sample_s: float
                    ) -> TurboData:
    """Run the physical model on a fine grid (sample_s / substeps) and sample it: interval-mean quantity,
    end-of-interval speed and pressure."""
    substeps = _substeps(sample_s)
    samples = quantity_fine.size // substeps
    quantity_fine = quantity_fine[: samples * substeps]
    speed_fine = speed_fine[: samples * substeps]
    trace = simulate_turbo(params, quantity_fine, speed_fine, sample_s / substeps)
    return TurboData(
        input_name="injection_quantity_mg",
        input_values=quantity_fine.reshape(samples, substeps).mean(axis=1),
        engine_speed_rpm=speed_fine[substeps - 1 :: substeps].copy(),
        charge_air_pressure_bar=trace.charge_air_pressure_bar[substeps - 1 :: substeps].copy(),
        sample_s=sample_s,
    )


def physical_training_data(params: TurboParams, sample_s: float, duration_s: float = 1800.0, seed: int = 1
                           ) -> TurboData:
    """APRBS over the whole input space: speed 600-2000 rpm, moving between its levels at up to
    1000 rpm/s, and quantity from zero to the full-load quantity at that speed; holds 0.4-4 s."""
    rng = np.random.default_rng(seed)
    substeps = _substeps(sample_s)
    samples = int(round(duration_s / sample_s))
    hold = (max(1, int(round(0.4 / sample_s))), max(2, int(round(HOLD_MAX_S / sample_s))))
    load = np.repeat(aprbs(rng, samples, (0.0, 1.0), hold), substeps)
    speed = rate_limited(np.repeat(aprbs(rng, samples, SPEED_SPAN_RPM, hold), substeps),
                         SPEED_RATE_RPM_S * sample_s / substeps)
    return sample_physical(params, load * full_load_quantity_mg(speed), speed, sample_s)


def physical_validation_data(params: TurboParams, sample_s: float, duration_s: float = 600.0, seed: int = 2
                             ) -> TurboData:
    """The urban-traffic-like sequence run through the physical model."""
    substeps = _substeps(sample_s)
    quantity, speed = urban_cycle(np.random.default_rng(seed), duration_s, sample_s / substeps)
    return sample_physical(params, quantity, speed, sample_s)


@dataclass(frozen=True)
class TurboIdentification:
    """What `identify turbo` reports, with the model itself."""

    model: LolimotModel
    fit: FitResult
    train_time_s: float
    validation_max_abs_error_bar: float
    validation_rmse_bar: float
    validation_simulated_bar: np.ndarray
    validation_measured_bar: np.ndarray
    sample_s: float

    def poles(self) -> list[list[float]]:
        """[slow, fast] pole of each local model (real parts; the imaginary parts are reported apart)."""
        return [[float(p.real) for p in row] for row in self.model.local_poles()]

    def gains(self) -> list[float]:
        """Static gain of each local model from the first input (bar per mg, or per ms)."""
        return [float(g) for g in self.model.static_gains(0)]

    def summary(self) -> dict[str, object]:
        poles = self.model.local_poles()
        return {
            "train_time_s": round(self.train_time_s, 3),
            "local_models": self.model.local_model_count,
            "validation_max_abs_error_bar": self.validation_max_abs_error_bar,
            "validation_rmse_bar": self.validation_rmse_bar,
            "poles": self.poles(),
            "poles_max_abs_imag": float(np.abs(poles.imag).max()),
            "gains": self.gains(),
            "gain_input": self.model.names[0] if self.model.names else "",
            "sample_s": self.sample_s,
            "grown_models": self.fit.history[-1].local_models,
            "stop_reason": self.fit.stop_reason,
        }


def identify_turbo(train: TurboData, validation: TurboData, max_models: int = 40, patience: int = 8
                   ) -> TurboIdentification:
    """Train the NARX LOLIMOT on `train`; pick the tree with the lowest parallel-mode RMSE on `validation`."""
    for name, data in (("training", train), ("validation", validation)):
        check_turbo_data(data, name)
    if not 1 <= max_models <= 50:
        raise UserInputError(f"max_models (--max-models) must be within [1, 50], got {max_models}")
    started = time.perf_counter()
    regressors, target = TURBO_NARX.regressors(train.inputs(), train.charge_air_pressure_bar)
    lag = TURBO_NARX.max_lag
    measured = validation.charge_air_pressure_bar

    def parallel_rmse(model: LolimotModel) -> float:
        simulated = model.simulate(validation.inputs(), measured[:lag])
        return float(np.sqrt(np.mean((simulated[lag:] - measured[lag:]) ** 2)))

    fit = fit_lolimot(regressors, target, premise_columns=PREMISE_COLUMNS,
                      consequent_columns=CONSEQUENT_COLUMNS,
                      max_models=max_models, validation=parallel_rmse, patience=patience, narx=TURBO_NARX,
                      names=(train.input_name, SPEED, PRESSURE), sample_s=train.sample_s)
    train_time_s = time.perf_counter() - started
    simulated = fit.model.simulate(validation.inputs(), measured[:lag])
    error = simulated[lag:] - measured[lag:]
    return TurboIdentification(
        model=fit.model, fit=fit, train_time_s=train_time_s,
        validation_max_abs_error_bar=float(np.abs(error).max()),
        validation_rmse_bar=float(np.sqrt(np.mean(error**2))),
        validation_simulated_bar=simulated, validation_measured_bar=measured.copy(),
        sample_s=train.sample_s,
    )


def check_turbo_data(data: TurboData, label: str) -> None:
    """Refuse data that cannot identify anything, saying which signal and why."""
    signals = {data.input_name: data.input_values, SPEED: data.engine_speed_rpm,
               PRESSURE: data.charge_air_pressure_bar}
    for name, values in signals.items():
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise UserInputError(
                f"{label} data: `{name}` has {bad.size} NaN or infinite samples "
                f"(first at sample {int(bad[0])})"
            )
    if data.input_values.size < MIN_SAMPLES:
        raise UserInputError(
            f"{label} data: {data.input_values.size} samples at {data.sample_s:g} s are too few; "
            f"need at least {MIN_SAMPLES}"
        )
    for name, values in signals.items():
        spread = float(values.max() - values.min())
        if spread <= 1e-6 * max(1.0, float(np.abs(values).max())):
            what = "excites nothing" if name != PRESSURE else "shows no response"
            raise UserInputError(f"{label} data: `{name}` is constant ({values[0]:g}), so it {what}")


# ---- recordings ------------------------------------------------------------------------------------------


def load_recording(path: str | Path, sample_s: float) -> TurboData:
    """Read a CSV or MDF4 recording and resample it onto a `sample_s` grid (linear interpolation over
    `time_s`, or over the MDF timestamps; a CSV without `time_s` is taken as already sampled at sample_s)."""
    path = Path(path)
    if not path.is_file():
        raise UserInputError(f"--data {path}: no such file")
    if path.suffix.lower() in (".mf4", ".mdf"):
        columns, time_s = _read_mdf(path)
    else:
        columns, time_s = _read_csv(path)
    input_name = next((name for name in INPUT_CHOICES if name in columns), None)
    missing = [name for name in (SPEED, PRESSURE) if name not in columns]
    if input_name is None:
        missing.insert(0, " or ".join(INPUT_CHOICES))
    if missing:
        raise UserInputError(f"--data {path}: missing columns {missing}; found {sorted(columns)}")
    wanted = {name: columns[name] for name in (input_name, SPEED, PRESSURE)}
    if time_s is not None:
        wanted = _resample(path, time_s, wanted, sample_s)
    return TurboData(input_name, wanted[input_name], wanted[SPEED], wanted[PRESSURE], sample_s)


def _read_csv(path: Path) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    if not rows:
        raise UserInputError(f"--data {path}: the file is empty; expected a header line of column names")
    header = [name.strip() for name in rows[0]]
    body = [row for row in rows[1:] if row]
    values = np.full((len(body), len(header)), np.nan)
    for line, row in enumerate(body, start=2):
        if len(row) != len(header):
            raise UserInputError(f"--data {path}:{line}: {len(row)} fields, the header has {len(header)}")
        for j, text in enumerate(row):
            try:
                values[line - 2, j] = float(text) if text.strip() else np.nan
            except ValueError:
                raise UserInputError(
                    f"--data {path}:{line}: column `{header[j]}` is not a number: {text!r}"
                ) from None
    columns = {name: values[:, j] for j, name in enumerate(header)}
    return columns, columns.pop("time_s", None)


def _read_mdf(path: Path) -> tuple[dict[str, np.ndarray], np.ndarray]:
    import asammdf

    try:
        mdf = asammdf.MDF(str(path))
    except Exception as exc:  # asammdf raises many kinds for a file that is not MDF
        raise UserInputError(f"--data {path}: not a readable MDF4 file ({exc})") from None
    with mdf:
        names = set(mdf.channels_db)
        columns: dict[str, np.ndarray] = {}
        stamps: dict[str, np.ndarray] = {}
        for name in (*INPUT_CHOICES, SPEED, PRESSURE):
            if name in names:
                signal = mdf.get(name)
                columns[name] = np.asarray(signal.samples, dtype=np.float64)
                stamps[name] = np.asarray(signal.timestamps, dtype=np.float64)
    if not stamps:
        return {name: np.empty(0) for name in names}, np.empty(0)
    reference = next(iter(stamps))
    time_s = stamps[reference]
    for name in list(columns):
        if not np.array_equal(stamps[name], time_s):
            columns[name] = np.interp(time_s, stamps[name], columns[name])
    return columns, time_s


def _resample(path: Path, time_s: np.ndarray, columns: dict[str, np.ndarray], sample_s: float
              ) -> dict[str, np.ndarray]:
    if time_s.size < 2 or not np.all(np.isfinite(time_s)):
        raise UserInputError(f"--data {path}: `time_s` needs at least 2 finite samples")
    if np.any(np.diff(time_s) <= 0.0):
        first = int(np.flatnonzero(np.diff(time_s) <= 0.0)[0]) + 1
        raise UserInputError(f"--data {path}: `time_s` must increase, but does not at sample {first}")
    grid = np.arange(time_s[0], time_s[-1] + 1e-9, sample_s)
    resampled = {}
    for name, values in columns.items():
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise UserInputError(
                f"--data {path}: `{name}` has {bad.size} NaN or infinite samples "
                f"(first at sample {int(bad[0])})"
            )
        resampled[name] = np.interp(grid, time_s, values)
    return resampled
