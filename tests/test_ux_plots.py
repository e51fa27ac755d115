"""Bar plots: a log axis that starts near the data."""

import numpy as np

from mocapbench.plots import log_axis_start


def test_log_axis_starts_near_the_data_not_at_rounding_noise():
    means = np.array([0.674, 0.0111, 0.015, 1e-30])  # the noisy input, two methods, an exact one
    lows = means * 0.9
    left = log_axis_start(means, lows)
    assert left == 0.674 * 1e-6 / 2  # the exact method's 1e-30 does not stretch the axis
    assert log_axis_start(np.array([0.02, 0.03, 0.05]), np.array([0.01, 0.02, 0.04])) is None  # linear serves
    left = log_axis_start(np.array([10.0, 0.05]), np.array([9.0, 0.04]))
    assert left == 0.02  # half the smallest value shown (an interval's low end)
