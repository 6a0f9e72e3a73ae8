"""The driver's one-value table look-up gives numpy's number."""

from __future__ import annotations

import numpy as np

from server.sim.plant.tables import interp_held


def test_table_lookup_equals_numpy_interp_at_knots_between_and_beyond():
    stream = np.random.default_rng(8)
    for _ in range(300):
        n = int(stream.integers(2, 12))
        xp, fp = np.sort(stream.uniform(0.0, 3000.0, n)), stream.uniform(-3000.0, 3000.0, n)
        for x in [*stream.uniform(-100.0, 3100.0, 10), *xp]:
            assert interp_held(float(x), xp, fp) == float(np.interp(x, xp, fp))
            assert interp_held.py_func(float(x), xp, fp) == float(np.interp(x, xp, fp))
