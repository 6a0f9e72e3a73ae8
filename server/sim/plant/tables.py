"""A table look-up of one value, compiled, for the code that runs once per driver task.

`np.interp` on one value costs more in its call than in its arithmetic; this is its arithmetic for one
value, callable from the driver's kernels and from Python alike.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, _nrt=False)
def interp_held(x: float, xp: np.ndarray, fp: np.ndarray) -> float:
    """`np.interp(x, xp, fp)` for one value (held beyond the ends), with numpy's arithmetic, so the same
    number."""
    last = xp.shape[0] - 1
    if x < xp[0]:
        return fp[0]
    if x >= xp[last]:
        return fp[last]
    j = np.searchsorted(xp, x, side="right") - 1
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]
