"""Golden values: every metric on fixed-seed arrays, pinned to 1e-12 relative.

Any change to a metric's value turns this red. When a change is intended (a fixed bug, a
new definition), update the value here in the same commit and say why in its message.
The inputs are pinned too (their sums), so a change of NumPy's random stream shows as
that, not as a metric change.
"""

from __future__ import annotations

import numpy as np
import pytest

from mocapbench.datasets.skeleton import Skeleton
from mocapbench.metrics import METRICS, score

GOLDEN = {
    "accel": 58.584853022439205,
    "ble": 0.004411618111022183,
    "drift_final": 519.7589712759615,
    "drift_max": 597.7199041925433,
    "grad": 0.293096386593954,
    "grad_ratio": 2.359752270152543,
    "lag": 0.0026006788151299366,
    "mpjpe": 25.363895634066065,
    "mpjpe_worst1": 72.07801620641976,
    "mse": 0.010763383516528783,
    "pa_mpjpe": 22.001313051693327,
    "peak_speed": 3.210423605861017,
    "wmpjpe": 274.01634152352347,
}

# sums of |truth| and |pred - truth| over all entries
TRUTH_ABS_SUM = 1943.8383553730105
DIFF_ABS_SUM = 88.69876992293798


def golden_inputs():
    names = ("Hips", "Spine", "Head", "Arm_L", "Hand_L", "Arm_R", "Hand_R", "Leg_L", "Leg_R")
    parents = np.array([-1, 0, 1, 1, 3, 1, 5, 0, 0])
    offsets = np.array([0.0, 1.0, 0.0]) * (parents >= 0)[:, None]
    skel = Skeleton(names, parents, offsets, root=0)
    rng = np.random.default_rng(20200601)
    t = 257  # not a multiple of 100: the worst-1% count is floor(2.57) = 2 frames
    truth = np.cumsum(rng.normal(0, 0.01, (t, 9, 3)), axis=0) + rng.normal(0, 0.3, (1, 9, 3))
    pred = truth + rng.normal(0, 0.015, truth.shape)
    pred[100:110, 4] += 0.2  # a burst on one joint, for the tail metric
    return truth, pred, skel


def test_inputs_are_the_pinned_ones():
    truth, pred, _ = golden_inputs()
    assert truth.shape == (257, 9, 3)
    assert float(np.abs(truth).sum()) == pytest.approx(TRUTH_ABS_SUM, rel=1e-12)
    assert float(np.abs(pred - truth).sum()) == pytest.approx(DIFF_ABS_SUM, rel=1e-12)


def test_every_metric_has_a_golden_value():
    assert sorted(GOLDEN) == METRICS.list()


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_golden_value(name):
    truth, pred, skel = golden_inputs()
    assert score(truth, pred, skel, names=[name])[name] == pytest.approx(GOLDEN[name], rel=1e-12, abs=0)
