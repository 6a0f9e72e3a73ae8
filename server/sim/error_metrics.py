"""How a fixed-step run is measured against its reference, the truck's and the V-6's alike: RMS and max of
an error signal, and the crank-angle error wrapped onto the 720 deg cycle. It stands beside the layers
(plain numpy, no model), so every layer that compares runs uses the same two definitions."""

from __future__ import annotations

import numpy as np


def rms_max(errors: np.ndarray) -> dict[str, float]:
    """RMS and max of |errors| (0 for none)."""
    if errors.size == 0:
        return {"rms": 0.0, "max": 0.0}
    return {"rms": float(np.sqrt(np.mean(errors**2))), "max": float(np.max(np.abs(errors)))}


def phase_error_deg(angle_deg: np.ndarray, reference_deg: np.ndarray) -> np.ndarray:
    """Crank-angle difference wrapped into [-360, 360) deg (angles on the 720 deg cycle), so a wrap one run
    has just passed and the other not yet is no error of 720 deg."""
    return (angle_deg - reference_deg + 360.0) % 720.0 - 360.0
