"""The exact first-order scan behind the causal gap fill."""

import numpy as np
import pytest

from mocapbench.methods._gapfill import first_order_scan


def _loop(a, b, start):
    est, out = start, np.empty_like(b)
    for t in range(b.shape[0]):
        est = a[t] * est + b[t]
        out[t] = est
    return out


@pytest.mark.parametrize("T", [1, 2, 15, 16, 17, 1000, 1001])
def test_first_order_scan_equals_the_loop(T):
    rng = np.random.default_rng(T)
    a = rng.choice([0.0, 0.93, 1.0], size=(T, 5, 1), p=[0.5, 0.3, 0.2])  # reset, move, hold
    b = np.where(a == 0.0, 1.0, np.where(a == 1.0, 0.0, 0.07)) * rng.normal(size=(T, 5, 3))
    start = rng.normal(size=(5, 3))
    np.testing.assert_allclose(first_order_scan(a, b, start), _loop(a, b, start), rtol=0, atol=1e-12)


def test_hand_worked_values():
    # x1 = 0.5 * 2 + 1 = 2; x2 = 0 * 2 + 3 = 3 (a reset); x3 = 1 * 3 + 0 = 3 (a hold)
    out = first_order_scan(np.array([0.5, 0.0, 1.0]), np.array([1.0, 3.0, 0.0]), np.array(2.0))
    np.testing.assert_array_equal(out, [2.0, 3.0, 3.0])


def test_is_causal():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(0, 1, (500, 3, 1)), rng.normal(size=(500, 3, 3))
    start = np.zeros((3, 3))
    np.testing.assert_allclose(first_order_scan(a[:200], b[:200], start), first_order_scan(a, b, start)[:200],
                               rtol=0, atol=1e-13)
