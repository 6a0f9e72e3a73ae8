"""The live stream's min-max decimation: each bucket keeps its extremes of every series, in the order they
came, on the run's own instants; a plot of it has the same envelope as a plot of every row."""

from __future__ import annotations

import numpy as np

from server.viz.decimate import envelope

MS = 1_000_000


def test_each_bucket_keeps_its_smallest_and_largest_value_in_the_order_they_came():
    t = np.arange(100) * 10 * MS  # 1 s of 10 ms rows
    dip = 800.0 - 40.0 * ((t // MS) % 200 == 120)  # a one-row dip every 200 ms, as an injector cut
    falling = np.linspace(10.0, 0.0, t.size)
    times, values = envelope(t, np.column_stack([dip, falling]), 100 * MS)
    assert times.size == 20 and set(times) <= set(t)  # two rows of the run's own per 100 ms bucket
    np.testing.assert_array_equal(times[::2], t[::10])
    np.testing.assert_array_equal(times[1::2], t[9::10])
    for k, series in enumerate((dip, falling)):
        buckets = series.reshape(10, 10)
        assert np.array_equal(np.sort(values.reshape(10, 2, 2)[:, :, k], axis=1),
                              np.column_stack([buckets.min(1), buckets.max(1)]))
    assert values[:, 1][0] == 10.0 and np.all(np.diff(values[:, 1]) <= 0)  # falling stays falling
    assert values[:, 0].min() == 760.0  # the dip is as deep as it was


def test_a_bucket_of_one_row_keeps_that_row_and_one_series_stays_one_dimensional():
    t = np.array([0, 150, 310]) * MS
    times, values = envelope(t, np.array([1.0, 2.0, 3.0]), 100 * MS)
    np.testing.assert_array_equal(times, t)
    np.testing.assert_array_equal(values, [1.0, 2.0, 3.0])
