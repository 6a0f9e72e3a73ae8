"""LOLIMOT, the local linear model tree (Nelles and Isermann 1996; seeds/001, section 3.3).

y = sum_i Phi_i(z) * (w_i0 + w_i . x): premise inputs z choose the operating regime through normalized
Gaussian validity functions Phi_i placed on axis-orthogonal hyperrectangles (centre at the box centre,
sigma = `sigma_factor` * box width, in premise coordinates scaled to [0, 1] over the training data);
consequent inputs x enter the local affine models, each fitted by weighted least squares with its
validity as weights. Training starts from one box and repeatedly splits the local model with the largest
validity-weighted squared error into halves along the dimension that lowers the training error most. It
stops at a model count, when the validation error has not improved for `patience` splits (keeping the
model with the lowest validation error), or when no split lowers the training error, so the training
error never rises with more local models.

For dynamic models a `NarxStructure` builds the regressor vector from lagged inputs and outputs:
series-parallel prediction feeds measured past outputs, parallel prediction (simulation) its own.
Training is numpy, vectorized over samples and local models; evaluation inside kernels is compiled
(`lolimot_evaluate`, `narx_step`) over one flat float64 array per model (`LolimotModel.compile`).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit

from server.errors import UserInputError

FORMAT_VERSION = 1
_RIDGE = 1e-9  # relative ridge on standardized regressors: keeps nearly empty regimes solvable


@dataclass(frozen=True)
class NarxStructure:
    """Which lags of which inputs and of the output form the regressor vector.

    Regressor order: for each input in turn its lags in the given order, then the output lags.
    Input lag 0 is the input at the same instant as the predicted output.
    """

    input_lags: tuple[tuple[int, ...], ...]
    output_lags: tuple[int, ...]

    def __post_init__(self) -> None:
        if any(lag < 0 for lags in self.input_lags for lag in lags):
            raise UserInputError(f"NARX input lags must be >= 0, got {self.input_lags}")
        if not self.output_lags or any(lag < 1 for lag in self.output_lags):
            raise UserInputError(f"NARX output lags must be >= 1 and at least one, got {self.output_lags}")

    @property
    def input_count(self) -> int:
        return len(self.input_lags)

    @property
    def max_lag(self) -> int:
        return max([*self.output_lags, *(lag for lags in self.input_lags for lag in lags)])

    @property
    def regressor_count(self) -> int:
        return sum(len(lags) for lags in self.input_lags) + len(self.output_lags)

    def source_and_lag(self) -> tuple[np.ndarray, np.ndarray]:
        """Per regressor: input index (-1 for the output) and lag."""
        sources = [i for i, lags in enumerate(self.input_lags) for _ in lags] + [-1] * len(self.output_lags)
        lags = [lag for lags in self.input_lags for lag in lags] + list(self.output_lags)
        return np.array(sources, dtype=np.int64), np.array(lags, dtype=np.int64)

    def regressors(self, inputs: np.ndarray, output: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Regressor matrix and target for k = max_lag .. N-1 from inputs (N, n_in) and output (N,)."""
        inputs = np.asarray(inputs, dtype=np.float64)
        output = np.asarray(output, dtype=np.float64)
        if inputs.ndim != 2 or inputs.shape[1] != self.input_count or output.shape != (inputs.shape[0],):
            raise UserInputError(
                f"NARX data must be inputs (N, {self.input_count}) and output (N,), "
                f"got {inputs.shape} and {output.shape}"
            )
        lag_max = self.max_lag
        count = inputs.shape[0] - lag_max
        if count < 1:
            raise UserInputError(f"NARX data needs more than {lag_max} samples, got {inputs.shape[0]}")
        sources, lags = self.source_and_lag()
        columns = [
            (inputs[:, src] if src >= 0 else output)[lag_max - lag : lag_max - lag + count]
            for src, lag in zip(sources, lags, strict=True)
        ]
        return np.column_stack(columns), output[lag_max:]


@dataclass(frozen=True)
class LolimotModel:
    """A trained local linear model tree; the arrays are read-only."""

    premise_columns: np.ndarray  # (nz,) indices into the regressor vector
    consequent_columns: np.ndarray  # (nx,)
    premise_offset: np.ndarray  # (nz,) z_scaled = (z - offset) / scale
    premise_scale: np.ndarray  # (nz,)
    lower: np.ndarray  # (M, nz) box corners in scaled premise coordinates
    upper: np.ndarray  # (M, nz)
    coefficients: np.ndarray  # (M, 1 + nx): offset, then one weight per consequent column
    sigma_factor: float
    narx: NarxStructure | None = None
    names: tuple[str, ...] = field(default=())  # input names then the output name (optional)
    sample_s: float | None = None  # sampling period of a dynamic model (optional)

    def __post_init__(self) -> None:
        for name in ("premise_columns", "consequent_columns", "premise_offset", "premise_scale", "lower",
                     "upper", "coefficients"):
            getattr(self, name).setflags(write=False)

    @property
    def local_model_count(self) -> int:
        return int(self.coefficients.shape[0])

    def centers_and_sigmas(self) -> tuple[np.ndarray, np.ndarray]:
        return 0.5 * (self.lower + self.upper), self.sigma_factor * (self.upper - self.lower)

    def validity(self, regressors: np.ndarray) -> np.ndarray:
        """Normalized validity of each local model for each row of the regressor matrix: (N, M)."""
        z = (regressors[:, self.premise_columns] - self.premise_offset) / self.premise_scale
        centers, sigmas = self.centers_and_sigmas()
        return _normalized_validity(z, centers, sigmas)

    def predict(self, regressors: np.ndarray) -> np.ndarray:
        """Model output for each row of a regressor matrix (series-parallel for a NARX model)."""
        regressors = np.asarray(regressors, dtype=np.float64)
        local = _with_bias(regressors[:, self.consequent_columns]) @ self.coefficients.T
        return np.sum(self.validity(regressors) * local, axis=1)

    def predict_one_step(self, inputs: np.ndarray, output: np.ndarray) -> np.ndarray:
        """Series-parallel prediction from measured inputs and output; first max_lag samples are measured."""
        structure = self._require_narx()
        regressors, _ = structure.regressors(inputs, output)
        return np.concatenate([np.asarray(output[: structure.max_lag], dtype=np.float64),
                               self.predict(regressors)])

    def simulate(self, inputs: np.ndarray, initial_output: np.ndarray) -> np.ndarray:
        """Parallel prediction: own past outputs fed back; the first max_lag outputs are given."""
        structure = self._require_narx()
        inputs = np.ascontiguousarray(inputs, dtype=np.float64)
        lag_max = structure.max_lag
        initial = np.asarray(initial_output, dtype=np.float64)
        if inputs.ndim != 2 or inputs.shape[1] != structure.input_count or initial.shape != (lag_max,):
            raise UserInputError(
                f"simulate needs inputs (N, {structure.input_count}) and {lag_max} initial outputs, "
                f"got {inputs.shape} and {initial.shape}"
            )
        model_arr = self.compile()
        state = new_narx_state(model_arr)
        prime_narx_state(model_arr, state, inputs[:lag_max], initial)
        output = np.empty(inputs.shape[0])
        output[:lag_max] = initial
        narx_simulate(model_arr, state, inputs[lag_max:], output[lag_max:])
        return output

    def local_poles(self) -> np.ndarray:
        """Poles of each local model's output recursion (M, number of output lags), largest first."""
        structure = self._require_narx()
        order = max(structure.output_lags)
        poles = np.empty((self.local_model_count, order), dtype=np.complex128)
        for i, a in enumerate(self._output_weights()):
            characteristic = np.zeros(order + 1)
            characteristic[0] = 1.0
            for lag, weight in zip(structure.output_lags, a, strict=True):
                characteristic[lag] -= weight
            roots = np.roots(characteristic)
            poles[i] = roots[np.argsort(-np.abs(roots))]
        return poles

    def static_gains(self, input_index: int) -> np.ndarray:
        """Each local model's steady-state gain from one input to the output (M,)."""
        structure = self._require_narx()
        if not 0 <= input_index < structure.input_count:
            raise UserInputError(
                f"input_index must be within [0, {structure.input_count - 1}], got {input_index}"
            )
        sources, _ = structure.source_and_lag()
        weights = self._weights_by_regressor()
        numerator = weights[:, sources == input_index].sum(axis=1)
        return numerator / (1.0 - self._output_weights().sum(axis=1))

    def _weights_by_regressor(self) -> np.ndarray:
        structure = self._require_narx()
        weights = np.zeros((self.local_model_count, structure.regressor_count))
        weights[:, self.consequent_columns] = self.coefficients[:, 1:]
        return weights

    def _output_weights(self) -> np.ndarray:
        sources, _ = self._require_narx().source_and_lag()
        return self._weights_by_regressor()[:, sources == -1]

    def _require_narx(self) -> NarxStructure:
        if self.narx is None:
            raise UserInputError("this LOLIMOT model is static: it has no NARX structure")
        return self.narx

    def compile(self) -> np.ndarray:
        """One flat float64 array for `lolimot_evaluate` and `narx_step` (layout in `_unpack`)."""
        m, nz = self.lower.shape
        nx = self.consequent_columns.shape[0]
        if self.narx is None:
            n_in, lag_max = 0, 0
            regressor_count = 1 + int(max(self.premise_columns.max(), self.consequent_columns.max()))
            sources = np.zeros(regressor_count)
            lags = np.zeros(regressor_count)
        else:
            n_in, lag_max = self.narx.input_count, self.narx.max_lag
            regressor_count = self.narx.regressor_count
            sources, lags = self.narx.source_and_lag()
        centers, sigmas = self.centers_and_sigmas()
        header = [FORMAT_VERSION, m, nz, nx, regressor_count, n_in, lag_max, 0.0]
        parts = [np.array(header, dtype=np.float64), sources, lags, self.premise_columns,
                 self.consequent_columns, self.premise_offset, 1.0 / self.premise_scale, centers.ravel(),
                 (1.0 / sigmas).ravel(), self.coefficients.ravel()]
        return np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts])

    def save(self, path: str | Path) -> None:
        """Write the model to an .npz file (no pickles)."""
        meta = {"format_version": FORMAT_VERSION, "sigma_factor": self.sigma_factor,
                "names": list(self.names), "sample_s": self.sample_s,
                "narx": None if self.narx is None else
                {"input_lags": [list(lags) for lags in self.narx.input_lags],
                 "output_lags": list(self.narx.output_lags)}}
        with open(path, "wb") as handle:
            np.savez(handle, meta=np.array(json.dumps(meta)), premise_columns=self.premise_columns,
                     consequent_columns=self.consequent_columns, premise_offset=self.premise_offset,
                     premise_scale=self.premise_scale, lower=self.lower, upper=self.upper,
                     coefficients=self.coefficients)

    @classmethod
    def load(cls, path: str | Path) -> LolimotModel:
        """Read a model written by `save`; a missing or malformed file is a `UserInputError`."""
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {key: data[key] for key in data.files}
        except FileNotFoundError:
            raise UserInputError(f"LOLIMOT model file {path} does not exist") from None
        except (OSError, ValueError) as exc:
            raise UserInputError(f"LOLIMOT model file {path} is not a saved model (.npz): {exc}") from None
        keys = ("meta", "premise_columns", "consequent_columns", "premise_offset", "premise_scale", "lower",
                "upper", "coefficients")
        missing = [key for key in keys if key not in arrays]
        if missing:
            raise UserInputError(f"LOLIMOT model file {path} lacks {missing}")
        meta = json.loads(str(arrays["meta"]))
        if meta.get("format_version") != FORMAT_VERSION:
            raise UserInputError(
                f"LOLIMOT model file {path}: format_version must be {FORMAT_VERSION}, "
                f"got {meta.get('format_version')}"
            )
        narx = meta["narx"]
        return cls(
            premise_columns=arrays["premise_columns"].astype(np.int64),
            consequent_columns=arrays["consequent_columns"].astype(np.int64),
            premise_offset=arrays["premise_offset"], premise_scale=arrays["premise_scale"],
            lower=arrays["lower"], upper=arrays["upper"], coefficients=arrays["coefficients"],
            sigma_factor=float(meta["sigma_factor"]),
            narx=None if narx is None else NarxStructure(tuple(tuple(lags) for lags in narx["input_lags"]),
                                                         tuple(narx["output_lags"])),
            names=tuple(meta["names"]),
            sample_s=meta.get("sample_s"),
        )


@dataclass(frozen=True)
class FitStep:
    """The tree after one growth step."""

    local_models: int
    training_rmse: float
    validation_error: float  # nan without validation


@dataclass(frozen=True)
class FitResult:
    model: LolimotModel  # the tree with the lowest validation error (or the last one without validation)
    history: tuple[FitStep, ...]
    stop_reason: str


def _with_bias(x: np.ndarray) -> np.ndarray:
    return np.column_stack([np.ones(x.shape[0]), x])


def _normalized_validity(z: np.ndarray, centers: np.ndarray, sigmas: np.ndarray) -> np.ndarray:
    log_mu = -0.5 * np.sum(((z[:, None, :] - centers[None, :, :]) / sigmas[None, :, :]) ** 2, axis=2)
    mu = np.exp(log_mu - log_mu.max(axis=1, keepdims=True))
    return mu / mu.sum(axis=1, keepdims=True)


def _weighted_least_squares(x_std: np.ndarray, y: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Local affine fits (M, 1 + nx) on standardized consequents, one per validity column."""
    gram = np.einsum("nm,ni,nj->mij", phi, x_std, x_std)
    rhs = np.einsum("nm,ni,n->mi", phi, x_std, y)
    size = x_std.shape[1]
    ridge = _RIDGE * (np.trace(gram, axis1=1, axis2=2)[:, None, None] / size + 1e-300) * np.eye(size)
    return np.linalg.solve(gram + ridge, rhs[..., None])[..., 0]


class _Trainer:
    """Growth state: scaled premise data, standardized consequents, boxes."""

    def __init__(self, regressors: np.ndarray, target: np.ndarray, premise_columns: np.ndarray,
                 consequent_columns: np.ndarray, sigma_factor: float) -> None:
        z = regressors[:, premise_columns]
        self.offset = z.min(axis=0)
        self.scale = z.max(axis=0) - self.offset
        if np.any(self.scale == 0.0):
            constant = [int(c) for c in premise_columns[self.scale == 0.0]]
            raise UserInputError(f"premise regressor columns {constant} are constant: nothing to partition")
        self.z = (z - self.offset) / self.scale
        x = regressors[:, consequent_columns]
        self.x_mean = x.mean(axis=0)
        self.x_std = x.std(axis=0)
        self.x_std[self.x_std == 0.0] = 1.0
        self.x_design = _with_bias((x - self.x_mean) / self.x_std)
        self.y = target
        self.sigma_factor = sigma_factor
        self.min_samples = 2 * self.x_design.shape[1]

    def fit(self, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Standardized local weights, validities and sum of squared errors for a set of boxes."""
        phi = _normalized_validity(self.z, 0.5 * (lower + upper), self.sigma_factor * (upper - lower))
        weights = _weighted_least_squares(self.x_design, self.y, phi)
        residual = self.y - np.sum(phi * (self.x_design @ weights.T), axis=1)
        return weights, phi, float(residual @ residual)

    def raw_coefficients(self, weights: np.ndarray) -> np.ndarray:
        """Undo the standardization: coefficients on the raw consequent inputs."""
        slopes = weights[:, 1:] / self.x_std
        return np.column_stack([weights[:, 0] - slopes @ self.x_mean, slopes])

    def samples_inside(self, lower: np.ndarray, upper: np.ndarray) -> int:
        inside = np.all((self.z >= lower) & (self.z <= upper), axis=1)
        return int(inside.sum())


def fit_lolimot(
    regressors: np.ndarray,
    target: np.ndarray,
    *,
    premise_columns: Sequence[int],
    consequent_columns: Sequence[int],
    max_models: int = 10,
    validation: Callable[[LolimotModel], float] | None = None,
    patience: int = 3,
    sigma_factor: float = 1.0 / 3.0,
    narx: NarxStructure | None = None,
    names: tuple[str, ...] = (),
    sample_s: float | None = None,
) -> FitResult:
    """Grow a LOLIMOT tree on a regressor matrix (N, R) and target (N,).

    `validation(model)` returns the error to minimise (for a NARX model typically the parallel-mode
    error on separate data); without it the last tree is returned.
    """
    regressors = np.asarray(regressors, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    premise = np.asarray(premise_columns, dtype=np.int64)
    consequent = np.asarray(consequent_columns, dtype=np.int64)
    _check_fit_inputs(regressors, target, premise, consequent, max_models, sigma_factor)
    trainer = _Trainer(regressors, target, premise, consequent, sigma_factor)
    nz = premise.shape[0]

    def make_model(lower: np.ndarray, upper: np.ndarray, weights: np.ndarray) -> LolimotModel:
        return LolimotModel(premise, consequent, trainer.offset, trainer.scale, lower.copy(), upper.copy(),
                            trainer.raw_coefficients(weights), sigma_factor, narx, names, sample_s)

    lower, upper = np.zeros((1, nz)), np.ones((1, nz))
    weights, phi, sse = trainer.fit(lower, upper)
    model = make_model(lower, upper, weights)
    history = [FitStep(1, float(np.sqrt(sse / target.size)), _validate(validation, model))]
    best_model, best_error, since_best = model, history[0].validation_error, 0
    stop_reason = "reached max_models"
    while lower.shape[0] < max_models:
        split = _best_split(trainer, lower, upper, phi, weights, sse)
        if split is None:
            stop_reason = "no split lowers the training error"
            break
        lower, upper, weights, phi, sse = split
        model = make_model(lower, upper, weights)
        step = FitStep(lower.shape[0], float(np.sqrt(sse / target.size)), _validate(validation, model))
        history.append(step)
        if validation is None or step.validation_error < best_error:
            best_model, best_error, since_best = model, step.validation_error, 0
        else:
            since_best += 1
            if since_best >= patience:
                stop_reason = f"validation error did not improve for {patience} splits"
                break
    return FitResult(best_model, tuple(history), stop_reason)


def _validate(validation: Callable[[LolimotModel], float] | None, model: LolimotModel) -> float:
    if validation is None:
        return float("nan")
    error = float(validation(model))
    return error if np.isfinite(error) else float("inf")


def _best_split(trainer: _Trainer, lower: np.ndarray, upper: np.ndarray, phi: np.ndarray,
                weights: np.ndarray, sse: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float] | None:
    """Split the worst local model that can be improved; None when no split lowers the training error."""
    residual = trainer.y - np.sum(phi * (trainer.x_design @ weights.T), axis=1)
    local_loss = phi.T @ (residual * residual)
    for worst in np.argsort(-local_loss):
        best = None
        for dim in range(lower.shape[1]):
            middle = 0.5 * (lower[worst, dim] + upper[worst, dim])
            low_half_upper = upper[worst].copy()
            low_half_upper[dim] = middle
            high_half_lower = lower[worst].copy()
            high_half_lower[dim] = middle
            if min(trainer.samples_inside(lower[worst], low_half_upper),
                   trainer.samples_inside(high_half_lower, upper[worst])) < trainer.min_samples:
                continue
            new_lower = np.vstack([np.delete(lower, worst, axis=0), lower[worst], high_half_lower])
            new_upper = np.vstack([np.delete(upper, worst, axis=0), low_half_upper, upper[worst]])
            new_weights, new_phi, new_sse = trainer.fit(new_lower, new_upper)
            if new_sse <= sse and (best is None or new_sse < best[4]):
                best = (new_lower, new_upper, new_weights, new_phi, new_sse)
        if best is not None:
            return best
    return None


def _check_fit_inputs(regressors: np.ndarray, target: np.ndarray, premise: np.ndarray, consequent: np.ndarray,
                      max_models: int, sigma_factor: float) -> None:
    if regressors.ndim != 2 or target.shape != (regressors.shape[0],):
        raise UserInputError(
            f"regressors must be (N, R) and target (N,), got {regressors.shape}, {target.shape}"
        )
    width = regressors.shape[1]
    for name, columns in (("premise_columns", premise), ("consequent_columns", consequent)):
        if columns.size == 0 or columns.min() < 0 or columns.max() >= width:
            raise UserInputError(
                f"{name} must be non-empty indices within [0, {width - 1}], got {columns.tolist()}"
            )
    if not np.all(np.isfinite(regressors)) or not np.all(np.isfinite(target)):
        raise UserInputError("regressors and target must be finite (no NaN or inf)")
    if not 1 <= max_models <= 200:
        raise UserInputError(f"max_models must be within [1, 200], got {max_models}")
    if not 0.05 <= sigma_factor <= 2.0:
        raise UserInputError(f"sigma_factor must be within [0.05, 2], got {sigma_factor}")
    needed = 2 * (consequent.size + 1)
    if regressors.shape[0] < needed:
        raise UserInputError(f"LOLIMOT needs at least {needed} samples, got {regressors.shape[0]}")


# ---- compiled evaluation -------------------------------------------------------------------------------
# Flat model array: header [version, M, nz, nx, R, n_in, max_lag, 0], then sources (R), lags (R),
# premise columns (nz), consequent columns (nx), premise offset (nz), inverse premise scale (nz),
# centres (M*nz), inverse sigmas (M*nz), coefficients (M*(1+nx)).
HEADER_SIZE = 8


@njit(cache=True, nogil=True)
def lolimot_evaluate(model: np.ndarray, regressors: np.ndarray) -> float:
    """Model output for one regressor vector; allocates nothing."""
    m = int(model[1])
    nz = int(model[2])
    nx = int(model[3])
    r = int(model[4])
    i_premise = HEADER_SIZE + 2 * r
    i_consequent = i_premise + nz
    i_offset = i_consequent + nx
    i_inv_scale = i_offset + nz
    i_centers = i_inv_scale + nz
    i_inv_sigmas = i_centers + m * nz
    i_coeffs = i_inv_sigmas + m * nz
    log_max = -np.inf
    for i in range(m):
        log_mu = 0.0
        for d in range(nz):
            z = (regressors[int(model[i_premise + d])] - model[i_offset + d]) * model[i_inv_scale + d]
            u = (z - model[i_centers + i * nz + d]) * model[i_inv_sigmas + i * nz + d]
            log_mu -= 0.5 * u * u
        log_max = max(log_max, log_mu)
    total_weight = 0.0
    total = 0.0
    for i in range(m):
        log_mu = 0.0
        for d in range(nz):
            z = (regressors[int(model[i_premise + d])] - model[i_offset + d]) * model[i_inv_scale + d]
            u = (z - model[i_centers + i * nz + d]) * model[i_inv_sigmas + i * nz + d]
            log_mu -= 0.5 * u * u
        weight = np.exp(log_mu - log_max)
        base = i_coeffs + i * (1 + nx)
        local = model[base]
        for j in range(nx):
            local += model[base + 1 + j] * regressors[int(model[i_consequent + j])]
        total += weight * local
        total_weight += weight
    return total / total_weight


def narx_state_size(model: np.ndarray) -> int:
    """Length of the NARX state: inputs now (n_in), input history (max_lag*n_in), output history
    (max_lag), regressor scratch (R)."""
    r, n_in, lag_max = int(model[4]), int(model[5]), int(model[6])
    return n_in + lag_max * n_in + lag_max + r


def new_narx_state(model: np.ndarray) -> np.ndarray:
    return np.zeros(narx_state_size(model), dtype=np.float64)


def prime_narx_state(
    model: np.ndarray, state: np.ndarray, past_inputs: np.ndarray, past_output: np.ndarray
) -> None:
    """Fill the history with the max_lag samples before the first prediction (oldest first)."""
    n_in, lag_max = int(model[5]), int(model[6])
    past_inputs = np.asarray(past_inputs, dtype=np.float64).reshape(lag_max, n_in)
    past_output = np.asarray(past_output, dtype=np.float64).reshape(lag_max)
    for j in range(1, lag_max + 1):
        state[n_in + (j - 1) * n_in : n_in + j * n_in] = past_inputs[lag_max - j]
        state[n_in + lag_max * n_in + j - 1] = past_output[lag_max - j]


@njit(cache=True, nogil=True)
def narx_step(model: np.ndarray, state: np.ndarray) -> float:
    """One parallel-mode sample: output from state[:n_in] (inputs now) and the history, then shift it in."""
    r = int(model[4])
    n_in = int(model[5])
    lag_max = int(model[6])
    i_hist_u = n_in
    i_hist_y = n_in + lag_max * n_in
    i_phi = i_hist_y + lag_max
    for k in range(r):
        source = int(model[HEADER_SIZE + k])
        lag = int(model[HEADER_SIZE + r + k])
        if source < 0:
            state[i_phi + k] = state[i_hist_y + lag - 1]
        elif lag == 0:
            state[i_phi + k] = state[source]
        else:
            state[i_phi + k] = state[i_hist_u + (lag - 1) * n_in + source]
    y = lolimot_evaluate(model, state[i_phi : i_phi + r])
    for j in range(lag_max - 1, 0, -1):
        state[i_hist_y + j] = state[i_hist_y + j - 1]
        for s in range(n_in):
            state[i_hist_u + j * n_in + s] = state[i_hist_u + (j - 1) * n_in + s]
    if lag_max > 0:
        state[i_hist_y] = y
        for s in range(n_in):
            state[i_hist_u + s] = state[s]
    return y


@njit(cache=True, nogil=True)
def narx_simulate(model: np.ndarray, state: np.ndarray, inputs: np.ndarray, out: np.ndarray) -> None:
    """Parallel-mode run over inputs (N, n_in) into out (N,)."""
    n_in = int(model[5])
    for k in range(inputs.shape[0]):
        for s in range(n_in):
            state[s] = inputs[k, s]
        out[k] = narx_step(model, state)


@njit(cache=True, nogil=True)
def narx_steady_output(model: np.ndarray, state: np.ndarray, inputs: np.ndarray, guess: float,
                       iterations: int) -> float:
    """The output a NARX model settles to under constant inputs, found by running it from `guess`;
    leaves `state` primed with that steady history."""
    n_in = int(model[5])
    lag_max = int(model[6])
    i_hist_u = n_in
    i_hist_y = n_in + lag_max * n_in
    for s in range(n_in):
        state[s] = inputs[s]
        for j in range(lag_max):
            state[i_hist_u + j * n_in + s] = inputs[s]
    for j in range(lag_max):
        state[i_hist_y + j] = guess
    y = guess
    for _ in range(iterations):
        y = narx_step(model, state)
    return y
