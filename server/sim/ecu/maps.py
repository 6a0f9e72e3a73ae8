"""The ECU's map look-ups (seeds/001, 3.5: "multidimensional maps"): 1-D and 2-D tables held constant
beyond their axes, as compiled kernels, and the checks a calibration's axes and tables must pass."""

from __future__ import annotations

import numpy as np
from numba import njit

from server.errors import UserInputError


@njit(cache=True, nogil=True)
def axis_position(x: float, axis: np.ndarray) -> tuple[int, float]:
    """Index i and fraction f with x = axis[i] + f * (axis[i+1] - axis[i]), clamped to the axis ends."""
    n = axis.shape[0]
    if x <= axis[0]:
        return 0, 0.0
    if x >= axis[n - 1]:
        return n - 2, 1.0
    i = np.searchsorted(axis, x, side="right") - 1
    return i, (x - axis[i]) / (axis[i + 1] - axis[i])


@njit(cache=True, nogil=True)
def interp1(x: float, axis: np.ndarray, values: np.ndarray) -> float:
    """Linear interpolation, held constant beyond the ends."""
    i, f = axis_position(x, axis)
    return values[i] + f * (values[i + 1] - values[i])


@njit(cache=True, nogil=True)
def interp2(x: float, y: float, x_axis: np.ndarray, y_axis: np.ndarray, table: np.ndarray) -> float:
    """Bilinear interpolation of table[x index, y index], held constant beyond the axes."""
    i, fx = axis_position(x, x_axis)
    j, fy = axis_position(y, y_axis)
    low = table[i, j] + fy * (table[i, j + 1] - table[i, j])
    high = table[i + 1, j] + fy * (table[i + 1, j + 1] - table[i + 1, j])
    return low + fx * (high - low)


def check_axis(owner: str, name: str, axis: np.ndarray) -> None:
    if axis.ndim != 1 or axis.size < 2 or not np.all(np.isfinite(axis)) or not np.all(np.diff(axis) > 0):
        raise UserInputError(f"{owner}.{name} must be a strictly increasing 1-D array of >= 2 finite values")


def check_table(owner: str, name: str, table: np.ndarray, shape: tuple[int, ...]) -> None:
    if table.shape != shape or not np.all(np.isfinite(table)):
        raise UserInputError(f"{owner}.{name} must be a finite array of shape {shape}, got {table.shape}")


def float_array(values) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(values, dtype=np.float64))
