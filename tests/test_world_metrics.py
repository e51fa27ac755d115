"""World-space, drift, lag and peak-speed metrics: float64 loop references, hand-worked cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mocapbench.datasets.representation import to_representation
from mocapbench.metrics import lag, metric_info, peak_speed, root_drift_final, root_drift_max, score, world_mpjpe


def world_pair(seed: int, t: int = 200, j: int = 6):
    rng = np.random.default_rng(seed)
    world = np.cumsum(rng.normal(0, 0.01, (t, j, 3)), axis=0) + rng.normal(0, 0.3, (1, j, 3))
    other = world + rng.normal(0, 0.005, world.shape)
    return world, other


def ref_world_mpjpe(a_world, b_world):
    """A loop over frames and joints of world positions rebuilt from the representation."""
    total, n = 0.0, 0
    for t in range(a_world.shape[0]):
        for j in range(a_world.shape[1]):
            total += math.dist(a_world[t, j], b_world[t, j])
            n += 1
    return 1000.0 * total / n


def rebuild(rep, root):
    """World positions from the representation by an explicit running sum (origin zero)."""
    out = np.zeros_like(rep)
    pos = np.zeros(3)
    for t in range(rep.shape[0]):
        pos = pos + rep[t, root]
        for j in range(rep.shape[1]):
            out[t, j] = pos if j == root else pos + rep[t, j]
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_world_metrics_match_loop_references(seed):
    root = 0
    a_w, b_w = world_pair(seed)
    a, b = to_representation(a_w, root), to_representation(b_w, root)
    ra, rb = rebuild(a, root), rebuild(b, root)
    assert world_mpjpe(a, b, root) == pytest.approx(ref_world_mpjpe(ra, rb), rel=1e-10)
    drift = [1000.0 * math.dist(ra[t, root], rb[t, root]) for t in range(len(ra))]
    assert root_drift_final(a, b, root) == pytest.approx(drift[-1], rel=1e-10)
    assert root_drift_max(a, b, root) == pytest.approx(max(drift), rel=1e-10)


def test_a_sliding_root_is_caught():
    """The case the representation's metrics miss: the root slides 1 cm per frame."""
    root = 0
    a_w, _ = world_pair(2, t=247)
    a = to_representation(a_w, root)
    b = a.copy()
    b[1:, root, 0] += 0.01
    got = score(a, b, _skeleton(a.shape[1]))
    assert got["mpjpe"] == 0.0 and got["accel"] == 0.0
    assert got["drift_final"] == pytest.approx(2460.0, rel=1e-9)  # 246 frames x 10 mm
    assert got["drift_max"] == pytest.approx(2460.0, rel=1e-9)
    assert got["wmpjpe"] == pytest.approx(10.0 * np.arange(247).mean(), rel=1e-9)  # every joint moves with it


def ref_lag(a, b, root):
    """The correlation of every searched delay summed frame by frame, its peak refined by the
    parabola through it and its neighbours."""
    keep = [j for j in range(a.shape[1]) if j != root]
    va = np.diff(a[:, keep], axis=0).reshape(a.shape[0] - 1, -1)
    vb = np.diff(b[:, keep], axis=0).reshape(b.shape[0] - 1, -1)
    n = va.shape[0]
    limit = min(30, n // 4)
    if limit < 1:
        return 0.0
    lags = list(range(-limit, limit + 1))
    corr = [sum(float(va[t] @ vb[t + k]) for t in range(n) if 0 <= t + k < n) for k in lags]
    i = int(np.argmax(corr))
    shift = 0.0
    if 0 < i < len(corr) - 1:
        denom = corr[i - 1] - 2 * corr[i] + corr[i + 1]
        if denom < 0:
            shift = 0.5 * (corr[i - 1] - corr[i + 1]) / denom
    return lags[i] + shift


@pytest.mark.parametrize("frames", [9, 17, 64, 141, 300])
def test_lag_matches_the_loop_reference(frames):
    """Every searched delay within the padding of the FFT's circular correlation."""
    rng = np.random.default_rng(frames)
    a = np.cumsum(rng.normal(0, 0.01, (frames, 5, 3)), axis=0)
    b = np.roll(a, 2, axis=0) + rng.normal(0, 0.002, a.shape)
    assert lag(a, b, 0) == pytest.approx(ref_lag(a, b, 0), abs=1e-9)


def test_lag_finds_a_known_delay():
    root = 0
    t = np.arange(400) / 30.0
    base = np.stack([np.sin(2 * np.pi * 0.7 * t), np.cos(2 * np.pi * 1.3 * t), np.sin(2 * np.pi * 0.2 * t)], axis=-1)
    a = np.zeros((400, 3, 3))
    a[:, 1] = base * 0.3
    a[:, 2] = -base * 0.2
    for delay in (0, 2, 5):
        b = np.roll(a, delay, axis=0)
        b[:delay] = a[:1]
        assert lag(a, b, root) == pytest.approx(delay, abs=0.05)
    early = np.roll(a, -3, axis=0)
    early[-3:] = a[-1:]
    assert lag(a, early, root) == pytest.approx(-3, abs=0.05)
    assert metric_info("lag")["better"] == "zero"


def test_peak_speed_ratio_hand_worked():
    root = 0
    a = np.zeros((5, 2, 3))
    a[:, 1, 0] = [0.0, 1.0, 2.0, 2.5, 2.5]  # peak speed 1 per frame
    b = a.copy()
    b[:, 1, 0] = [0.0, 0.5, 1.0, 1.5, 2.0]  # peak speed 0.5 per frame
    assert peak_speed(a, b, root) == pytest.approx(0.5, rel=1e-12)
    assert peak_speed(a, a, root) == 1.0
    still = np.zeros((5, 2, 3))
    assert peak_speed(still, a, root) == 1.0  # no motion to compare with: defined as 1


def _skeleton(j):
    from mocapbench.datasets.skeleton import Skeleton

    parents = np.array([-1] + [0] * (j - 1))
    return Skeleton(tuple(f"j{i}" for i in range(j)), parents, np.ones((j, 3)) * (parents >= 0)[:, None], root=0)
