"""The V-6's sensors as the ECU reads them, with the bench's fault relays (bit mask FAULT_*).

Crank sensor (engine speed), MAP (manifold pressure), MAF (the throttle's air flow as a voltage, 0.5 V +
0.04 V per g/s; open circuit reads 0 V, a short to supply 5 V), throttle position and the heated exhaust
gas oxygen sensor: a switching (narrow-band) sensor, 0.45 V at stoichiometry, about 0.85 V rich and 0.05 V
lean (a tanh of the AFR's relative distance from stoichiometry, 0.8 V of swing within +-1 %: the bench's
shape of a zirconia sensor's step), with uniform noise of
+-O2_NOISE_V from the bench's own seeded generator (a 64-bit LCG in the run's state, so a run is the same
bit for bit from its seed). Stuck lean or rich reads a fixed level plus the noise; the slow-sensor fault
multiplies the sensor element's time constant (the plant's U_O2_TAU_FACTOR) by O2_SLOW_FACTOR.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from server.sim.si_engine import model as md
from server.sim.si_engine import params as pm

S_SPEED_RAD_S = 0
S_MAP_BAR = 1
S_MAF_V = 2
S_O2_V = 3
S_THROTTLE_DEG = 4
S_SIZE = 5

FAULT_O2_STUCK_LEAN = 1
FAULT_O2_STUCK_RICH = 2
FAULT_O2_SLOW = 4
FAULT_MAF_OPEN = 8
FAULT_MAF_SHORT = 16
FAULT_NAMES = {"o2_stuck_lean": FAULT_O2_STUCK_LEAN, "o2_stuck_rich": FAULT_O2_STUCK_RICH,
               "o2_slow": FAULT_O2_SLOW, "maf_open": FAULT_MAF_OPEN, "maf_short": FAULT_MAF_SHORT}

MAF_V_OFFSET = 0.5
MAF_V_PER_G_S = 0.04
O2_THRESHOLD_V = 0.45
O2_SWING_V = 0.4
O2_STEEPNESS = 200.0  # per unit relative richness: 0.1 V from 0.45 at 0.13 % off stoichiometry
O2_NOISE_V = 0.03
O2_STUCK_LEAN_V = 0.08
O2_STUCK_RICH_V = 0.82
O2_SLOW_FACTOR = 8.0

LCG_MULTIPLIER = np.uint64(6364136223846793005)  # Knuth's MMIX constants
LCG_INCREMENT = np.uint64(1442695040888963407)
LCG_SHIFT = np.uint64(11)


def new_rng(seed: int) -> np.ndarray:
    """The generator's state, one uint64, from a seed."""
    state = (int(seed) * int(LCG_MULTIPLIER) + int(LCG_INCREMENT)) % (1 << 64)
    return np.array([state], dtype=np.uint64)


@njit(cache=True, nogil=True)
def uniform(rng) -> float:
    """A uniform number in [0, 1) from the 53 high bits of the next LCG state."""
    rng[0] = rng[0] * LCG_MULTIPLIER + LCG_INCREMENT
    return float(rng[0] >> LCG_SHIFT) * (1.0 / 9007199254740992.0)


@njit(cache=True, nogil=True)
def o2_volts(afr: float) -> float:
    """The healthy switching sensor's voltage for the AFR its element sees."""
    richness = (pm.STOICHIOMETRIC_AFR - afr) / pm.STOICHIOMETRIC_AFR
    return O2_THRESHOLD_V + O2_SWING_V * math.tanh(O2_STEEPNESS * richness)


@njit(cache=True, nogil=True)
def maf_volts(flow_g_s: float) -> float:
    """The MAF's output voltage, limited to its 0.5 .. 4.5 V span."""
    return min(max(MAF_V_OFFSET + MAF_V_PER_G_S * flow_g_s, MAF_V_OFFSET), 4.5)


@njit(cache=True, nogil=True)
def read_sensors(x, p, faults: int, rng, s) -> None:
    """The sensors' readings at this instant, after the fault relays, into s (S_*)."""
    s[S_SPEED_RAD_S] = x[md.X_SPEED_RAD_S]
    s[S_MAP_BAR] = x[md.X_MANIFOLD_BAR]
    s[S_THROTTLE_DEG] = x[md.X_THROTTLE_DEG]
    if faults & FAULT_MAF_OPEN:
        s[S_MAF_V] = 0.0
    elif faults & FAULT_MAF_SHORT:
        s[S_MAF_V] = 5.0
    else:
        s[S_MAF_V] = maf_volts(md.throttle_flow_g_s(x[md.X_THROTTLE_DEG], x[md.X_MANIFOLD_BAR], p))
    noise = O2_NOISE_V * (2.0 * uniform(rng) - 1.0)
    if faults & FAULT_O2_STUCK_LEAN:
        s[S_O2_V] = O2_STUCK_LEAN_V + noise
    elif faults & FAULT_O2_STUCK_RICH:
        s[S_O2_V] = O2_STUCK_RICH_V + noise
    else:
        s[S_O2_V] = o2_volts(x[md.X_O2_AFR]) + noise


@njit(cache=True, nogil=True)
def o2_tau_factor(faults: int) -> float:
    """The plant's O2 time-constant factor for these faults."""
    return O2_SLOW_FACTOR if faults & FAULT_O2_SLOW else 1.0
