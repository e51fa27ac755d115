"""The per-frame causal detector (CausalDetector) equals the whole-clip causal detector,
decision for decision, on a 31-joint capture under the paper noise and under every switch."""

from __future__ import annotations

import numpy as np
import pytest

from mocapbench import denoise as dn
from mocapbench.datasets.representation import to_representation
from mocapbench.datasets.skeleton import Clip, Skeleton
from mocapbench.methods._robust import CausalDetector, detect_outliers
from mocapbench.noise import corrupt
from mocapbench.testing.bvh_samples import cmu_style_bvh

FPS = 120.0


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    path = tmp_path_factory.mktemp("cmu") / "capture.bvh"
    path.write_text(cmu_style_bvh(600, FPS, 0))
    cap = dn.load_capture(path)
    world = cap.world * cap.scale
    return Clip("capture", to_representation(world, 0), cap.skeleton, FPS, origin=world[0, 0])


def _samples(clip, seeds=(0, 1)):
    out = []
    for seed in seeds:
        s = corrupt(clip, "paper", seed)
        out.append((s.noisy, s.mask))
    noisy, mask = out[0]
    gaps = mask.copy()
    gaps[100:160, 5] = False  # a joint lost for half a second: extrapolation over a gap
    gaps[300:305] = False  # every joint lost, the root included
    out.append((noisy, gaps))
    return out


def _stepped(det, noisy, mask):
    return np.stack([det.step(noisy[t], mask[t]) for t in range(len(noisy))])


def test_stepped_equals_whole_clip_on_a_full_skeleton_with_the_paper_noise(capture):
    assert capture.skeleton.n_joints == 31
    for noisy, mask in _samples(capture):
        parts = detect_outliers(noisy, mask, capture.skeleton, FPS, causal=True, return_parts=True)
        # both tests and the greedy bone attribution do decide here
        assert parts["temporal"].sum() > 500 and parts["bone"].sum() > 500
        np.testing.assert_array_equal(_stepped(CausalDetector(capture.skeleton, FPS), noisy, mask), parts["mask"])


@pytest.mark.parametrize("params", [
    {"bones": False},
    {"temporal": False},
    {"min_agree": 0.7, "bone_tol": 0.02},
    {"max_gap_scale": 0.5, "jump_tol": 0.02},
    {"max_gap_scale": 8.0, "confirm_tol": 0.01},
])
def test_stepped_equals_whole_clip_under_every_switch(capture, params):
    noisy, mask = _samples(capture)[2]
    whole = detect_outliers(noisy, mask, capture.skeleton, FPS, causal=True, **params)
    assert (mask & ~whole).sum() > 100
    np.testing.assert_array_equal(_stepped(CausalDetector(capture.skeleton, FPS, **params), noisy, mask), whole)


def test_reset_restarts_and_unobserved_entries_are_never_read(capture):
    noisy, mask = _samples(capture)[0]
    det = CausalDetector(capture.skeleton, FPS)
    _stepped(det, noisy[:50], mask[:50])
    det.reset()
    poisoned = np.where(mask[..., None], noisy, np.nan)
    np.testing.assert_array_equal(_stepped(det, poisoned, mask),
                                  detect_outliers(noisy, mask, capture.skeleton, FPS, causal=True))


def test_a_skeleton_without_bones_runs_the_temporal_test_alone():
    sk = Skeleton(("root",), np.array([-1]), np.zeros((1, 3)))
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(0, 0.01, (80, 1, 3)), axis=0)
    x[40] += 0.5  # a spike
    mask = np.ones((80, 1), bool)
    whole = detect_outliers(x, mask, sk, FPS, causal=True)
    assert not whole[40, 0]
    np.testing.assert_array_equal(_stepped(CausalDetector(sk, FPS), x, mask), whole)
