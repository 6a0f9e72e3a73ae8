"""Table look-ups of one value in plain Python, for the code that runs once per driver task.

On a short table `np.interp` on one value costs more in its call than in its arithmetic; the same
arithmetic on lists of floats gives the same number several times faster.
"""

from __future__ import annotations

import bisect


def interp_held(x: float, xp: list[float], fp: list[float]) -> float:
    """`np.interp(x, xp, fp)` for one value (held beyond the ends), with numpy's arithmetic, so the same
    number."""
    last = len(xp) - 1
    if x < xp[0]:
        return fp[0]
    if x >= xp[last]:
        return fp[last]
    j = bisect.bisect_right(xp, x) - 1
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]
