"""Compensated event blocks (seeds/000): events located inside a fixed step instead of on the grid.

Step k covers (t[k-1], t[k]] of length Ts. A crossing of g = u - c inside the step is placed at
alpha = g[k-1] / (g[k-1] - g[k]) in [0, 1], t_e = t[k-1] + alpha * Ts.
"""

from __future__ import annotations

from numba import njit

RISING = 1
FALLING = 2
BOTH = 3


@njit(cache=True, nogil=True)
def crossing_alpha(g_prev: float, g_now: float) -> float:
    """Place in the step, in [0, 1], where the linear interpolant of g goes through zero."""
    denom = g_prev - g_now
    if denom == 0.0:
        return 1.0
    alpha = g_prev / denom
    if alpha < 0.0:
        return 0.0
    if alpha > 1.0:
        return 1.0
    return alpha


@njit(cache=True, nogil=True)
def crossed(g_prev: float, g_now: float, direction: int) -> bool:
    """True when g crossed zero inside the step in the given direction (rising: g_prev < 0 <= g_now)."""
    rising = g_prev < 0.0 <= g_now
    falling = g_prev > 0.0 >= g_now
    if direction == RISING:
        return rising
    if direction == FALLING:
        return falling
    return rising or falling
