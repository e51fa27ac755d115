"""Speed of the metrics on a long clip: 20,000 frames (11 minutes at 30 fps), 21 joints; and
of all of them on a clip the size of a Bandai-Namco test clip (142 frames, the median), as a
leaderboard scores thousands.

    python -m pytest bench/test_bench_metrics.py --benchmark-only -q
"""

from __future__ import annotations

import numpy as np
import pytest

from mocapbench.datasets.skeleton import Skeleton
from mocapbench.metrics import METRICS, metric_info, score

T, J = 20_000, 21
SHORT = 142


def _pair(t: int):
    rng = np.random.default_rng(0)
    parents = np.concatenate([[-1], rng.integers(0, np.arange(1, J))])  # a random tree, parents first
    skel = Skeleton(tuple(f"j{i}" for i in range(J)), parents, np.tile([0.0, 0.2, 0.0], (J, 1)), root=0)
    truth = np.cumsum(rng.normal(0, 0.005, (t, J, 3)), axis=0)
    pred = truth + rng.normal(0, 0.01, truth.shape)
    return truth, pred, skel


@pytest.fixture(scope="module")
def data():
    return _pair(T)


@pytest.mark.parametrize("name", METRICS.list())
def test_metric(benchmark, data, name):
    truth, pred, skel = data
    func = METRICS.get(name)
    kwargs = {k: getattr(skel, k) for k in metric_info(name)["needs"]}
    value = benchmark(func, truth, pred, **kwargs)
    assert np.isfinite(value)


def test_score_all(benchmark, data):
    truth, pred, skel = data
    out = benchmark(score, truth, pred, skel)
    assert set(out) == set(METRICS.list())


def test_score_all_short_clip(benchmark):
    truth, pred, skel = _pair(SHORT)
    out = benchmark(score, truth, pred, skel)
    assert set(out) == set(METRICS.list())
