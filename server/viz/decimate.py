"""Min-max decimation of traces for a live plot: what a viewer needs to draw a run, not every row.

A plot of the last 30 s is a few hundred pixels wide; the run records 100 rows a second of every signal.
Each bucket of `bucket_ns` of simulated time keeps two samples a series, its smallest and its largest
value, in the order they came, at the bucket's first and last instants: the envelope a plot draws (a dip
of one crank cycle stays as deep as it was), the instants rows of the run's own, monotonic stretches
exact. Recordings and a finished run's `.rrd` keep every row.
"""

from __future__ import annotations

import numpy as np


def envelope(time_ns: np.ndarray, values: np.ndarray, bucket_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """(time_ns, values) decimated as the module docstring says; `values` (n,) or (n, k), rows in time
    order. A bucket of one row keeps that row."""
    times = np.asarray(time_ns, dtype=np.int64)
    samples = np.asarray(values, dtype=np.float64)
    flat = samples.ndim == 1
    block = samples.reshape(times.size, -1)
    if times.size == 0:
        return times, samples
    bucket = times // bucket_ns
    starts = np.flatnonzero(np.concatenate(([True], bucket[1:] != bucket[:-1])))
    ends = np.concatenate((starts[1:], [times.size])) - 1
    of_row = np.repeat(np.arange(starts.size), np.diff(np.concatenate((starts, [times.size]))))
    low = np.minimum.reduceat(block, starts, axis=0)
    high = np.maximum.reduceat(block, starts, axis=0)
    rows = np.broadcast_to(np.arange(times.size)[:, None], block.shape)
    first_low = np.minimum.reduceat(np.where(block == low[of_row], rows, times.size), starts, axis=0)
    first_high = np.minimum.reduceat(np.where(block == high[of_row], rows, times.size), starts, axis=0)
    low_first = first_low <= first_high
    out_t = np.stack([times[starts], times[ends]], axis=1).reshape(-1)
    out_v = np.stack([np.where(low_first, low, high), np.where(low_first, high, low)], axis=1)
    out_v = out_v.reshape(-1, block.shape[1])
    keep = np.stack([np.ones(starts.size, dtype=bool), ends > starts], axis=1).reshape(-1)
    out_t, out_v = out_t[keep], out_v[keep]
    return out_t, (out_v[:, 0] if flat else out_v)
