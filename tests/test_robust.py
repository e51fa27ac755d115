"""The shared outlier detector (methods/_robust.py): known answers, planted bursts, and the
promises every denoiser relies on (mask honoured, causal, clean data left alone)."""

import numpy as np
import pytest

from mocapbench.datasets.representation import to_representation
from mocapbench.datasets.skeleton import Skeleton
from mocapbench.errors import InputError
from mocapbench.methods._gapfill import rest_pose
from mocapbench.methods._robust import (
    bone_confirmed,
    bone_outliers,
    causal_temporal_outliers,
    detect_outliers,
    temporal_outliers,
)
from mocapbench.methods.conformance import FPS, toy_clip, toy_skeleton


def plant_bursts(clean, rng, window=30, tries=3, p=0.3, span=(5, 20), std=0.1, zero_fraction=0.1):
    """The thesis's corruption, planted here so the test knows every entry's truth: per block
    of ``window`` frames and per joint (root row included), ``tries`` coins of probability
    ``p``, each a burst of i.i.d. Gaussian noise (``std`` metres per coordinate) over a span
    of 5-20 frames; then ``zero_fraction`` of the entries zeroed and unobserved."""
    noisy = clean.copy()
    n_frames, n_joints, _ = clean.shape
    for start in range(0, n_frames, window):
        for j in range(n_joints):
            for _ in range(tries):
                if rng.random() < p:
                    length = int(rng.integers(span[0], span[1] + 1))
                    s = start + int(rng.integers(0, window - length + 1))
                    seg = noisy[s : s + length, j]
                    seg += rng.normal(0.0, std, seg.shape)
    mask = rng.random((n_frames, n_joints)) >= zero_fraction
    noisy[~mask] = 0.0
    return noisy, mask


def planted_figures(causal, n_clips=6, n_frames=300):
    """(recall of burst entries with error > 5 cm, share of clean observed entries flagged)."""
    caught = big = false = clean_n = 0
    for seed in range(n_clips):
        clip = toy_clip(seed, n_frames=n_frames)
        noisy, mask = plant_bursts(clip.positions, np.random.default_rng(100 + seed))
        refined = detect_outliers(noisy, mask, clip.skeleton, clip.fps, causal=causal)
        err = np.linalg.norm(noisy - clip.positions, axis=-1)
        flagged = mask & ~refined
        burst = mask & (err > 0.05)
        clean = mask & (err == 0)
        caught += (flagged & burst).sum()
        big += burst.sum()
        false += (flagged & clean).sum()
        clean_n += clean.sum()
    return caught / big, false / clean_n


@pytest.mark.parametrize("causal", [False, True], ids=["offline", "causal"])
def test_planted_bursts_recall_and_precision(causal):
    recall, false_rate = planted_figures(causal)
    # Measured: offline 0.98 / 0.1%, causal 0.99 / 2.9% (the causal test cannot know the first
    # clean samples after a burst are clean unless their bones confirm them).
    assert recall > 0.9, f"only {recall:.1%} of burst entries above 5 cm flagged"
    assert false_rate < (0.01 if not causal else 0.05), f"{false_rate:.2%} of clean entries flagged"


@pytest.mark.parametrize("causal", [False, True], ids=["offline", "causal"])
def test_clean_toy_clips_are_left_alone(causal):
    for seed in range(6):
        clip = toy_clip(seed, n_frames=240)
        mask = np.ones(clip.positions.shape[:2], dtype=bool)
        refined = detect_outliers(clip.positions, mask, clip.skeleton, clip.fps, causal=causal)
        per_joint = (~refined).mean(axis=0)
        assert per_joint.max() <= 0.02, f"clip {seed}: joint {per_joint.argmax()} flagged on {per_joint.max():.1%} of clean frames"


def test_clean_clip_with_gaps_is_left_alone():
    clip = toy_clip(3, n_frames=240)
    mask = np.random.default_rng(0).random(clip.positions.shape[:2]) > 0.1
    noisy = np.where(mask[..., None], clip.positions, 0.0)
    for causal in (False, True):
        refined = detect_outliers(noisy, mask, clip.skeleton, clip.fps, causal=causal)
        assert (mask & ~refined).sum() <= 0.005 * mask.sum()


def test_unobserved_entries_stay_unobserved_and_are_never_read():
    clip = toy_clip(1, n_frames=200)
    noisy, mask = plant_bursts(clip.positions, np.random.default_rng(1))
    for causal in (False, True):
        a = detect_outliers(noisy, mask, clip.skeleton, clip.fps, causal=causal)
        assert not (a & ~mask).any()
        other = noisy.copy()
        other[~mask] = np.random.default_rng(2).normal(0, 1.0, (int((~mask).sum()), 3))
        b = detect_outliers(other, mask, clip.skeleton, clip.fps, causal=causal)
        np.testing.assert_array_equal(a, b)


def test_causal_detector_never_reads_the_future():
    clip = toy_clip(2, n_frames=200)
    noisy, mask = plant_bursts(clip.positions, np.random.default_rng(3))
    a = detect_outliers(noisy, mask, clip.skeleton, clip.fps, causal=True)
    cut = 120
    future = noisy.copy()
    future[cut:] += np.random.default_rng(4).normal(0, 0.3, future[cut:].shape)
    fmask = mask.copy()
    fmask[cut:] = ~fmask[cut:]
    b = detect_outliers(future, fmask, clip.skeleton, clip.fps, causal=True)
    np.testing.assert_array_equal(a[:cut], b[:cut])
    assert not np.array_equal(a[cut:], b[cut:])  # the change did reach the detector


def _rest_clip(n_frames=40):
    """The toy skeleton standing still in its rest pose (root row: zero displacement)."""
    skel = toy_skeleton()
    return skel, np.repeat(rest_pose(skel)[None], n_frames, axis=0)


def test_bone_test_blames_the_joint_that_breaks_two_bones():
    skel, x = _rest_clip(5)
    # Arm_L (3) has a parent bone (Spine) and a child bone (Hand_L): move it off both.
    x[2, 3] += [0.0, 0.15, 0.08]
    mask = np.ones(x.shape[:2], dtype=bool)
    flags = bone_outliers(x, mask, skel)
    assert flags[2].tolist() == [j == 3 for j in range(skel.n_joints)]
    assert not flags[[0, 1, 3, 4]].any()


def test_bone_test_blames_a_leaf_for_its_lone_broken_bone():
    skel, x = _rest_clip(5)
    hand, arm = 4, 3
    x[2, hand] += 0.1 * (x[2, hand] - x[2, arm]) / np.linalg.norm(x[2, hand] - x[2, arm])  # 10 cm along its bone
    flags = bone_outliers(x, np.ones(x.shape[:2], dtype=bool), skel)
    assert np.flatnonzero(flags[2]).tolist() == [hand]


def test_bone_test_never_blames_the_root_and_ignores_unobserved_ends():
    skel, x = _rest_clip(5)
    # Every child of the root (Spine 1, Leg_L 7, Leg_R 8) breaks its bone to the root.
    x[2, [1, 7, 8]] *= 1.5
    mask = np.ones(x.shape[:2], dtype=bool)
    flags = bone_outliers(x, mask, skel)
    assert not flags[:, skel.root].any()
    assert flags[2, [1, 7, 8]].all()
    mask[2, 1] = False  # an unobserved end: its bones are not tested, it is not flagged
    assert not bone_outliers(x, mask, skel)[2, 1]


def test_a_non_rigid_bone_is_not_flagged_wholesale():
    clip = toy_clip(4, n_frames=200)
    x = clip.positions.copy()
    # Hand_R's bone stretches by up to 30% (a joint that is not rigidly attached).
    arm, hand = 5, 6
    scale = 1.0 + 0.3 * np.sin(np.linspace(0, 6 * np.pi, x.shape[0]))[:, None]
    x[:, hand] = x[:, arm] + (x[:, hand] - x[:, arm]) * scale
    mask = np.ones(x.shape[:2], dtype=bool)
    assert not bone_outliers(x, mask, clip.skeleton)[:, hand].any()
    # Causally a bone is judged on the frames so far: until its history shows that it is not
    # rigid, the bone test alone can blame it; the temporal test's doubt is still required.
    assert bone_outliers(x, mask, clip.skeleton, causal=True)[:, hand].mean() < 0.15
    for causal in (False, True):
        assert (~detect_outliers(x, mask, clip.skeleton, clip.fps, causal=causal)).mean() < 0.01


def test_other_proportions_fall_back_to_the_clips_own_bone_lengths():
    # A performer 15% larger than the canonical skeleton: offline, every bone takes the
    # clip's median length, so clean frames stay clean and bursts are still found.
    skel = toy_skeleton()
    big = Skeleton(skel.names, skel.parents, skel.offsets * 1.15, root=skel.root)
    clip = toy_clip(5, n_frames=300)
    world = clip.world()
    root_path = world[:, skel.root]
    scaled = root_path[:, None] + (world - root_path[:, None]) * 1.15
    x = to_representation(scaled, skel.root)
    mask = np.ones(x.shape[:2], dtype=bool)
    assert not bone_outliers(x, mask, skel).any()
    noisy, nmask = plant_bursts(x, np.random.default_rng(6))
    flagged = nmask & ~detect_outliers(noisy, nmask, skel, FPS)
    err = np.linalg.norm(noisy - x, axis=-1)
    assert (flagged & (err > 0.05)).sum() > 0.9 * (nmask & (err > 0.05)).sum()
    assert (flagged & (err == 0)).sum() < 0.01 * (nmask & (err == 0)).sum()
    assert big.bone_lengths[1] == pytest.approx(1.15 * skel.bone_lengths[1])


def test_temporal_test_flags_a_single_spike_and_nothing_else():
    t = np.arange(60) / FPS
    x = np.zeros((60, 2, 3))
    x[:, 0] = np.stack([0.5 * t, 1.0 + 0.2 * t, -0.3 * t], axis=1)  # a line
    x[:, 1] = np.stack([np.sin(t), np.cos(t), 0 * t], axis=1)  # slow curve
    x[30, 0] += [0.08, 0.0, 0.0]
    x[45, 1] += [0.0, -0.06, 0.03]
    mask = np.ones((60, 2), dtype=bool)
    assert np.argwhere(temporal_outliers(x, mask)).tolist() == [[30, 0], [45, 1]]
    # Causally the two samples after a spike are extrapolated from it, and flagged too.
    assert np.argwhere(causal_temporal_outliers(x, mask)).tolist() == [[30, 0], [31, 0], [32, 0], [45, 1], [46, 1], [47, 1]]
    mask[31, 0] = False  # an unobserved sample is never flagged
    assert [31, 0] not in np.argwhere(causal_temporal_outliers(x, mask)).tolist()


def test_temporal_test_keeps_the_clean_neighbours_of_a_burst():
    t = np.arange(120) / FPS
    clean = np.zeros((120, 1, 3))
    clean[:, 0] = np.stack([0.3 * np.sin(2 * np.pi * 0.7 * t), 0.9 + 0.1 * t, 0.2 * np.cos(2 * np.pi * 0.5 * t)], axis=1)
    noisy = clean.copy()
    noisy[50:65, 0] += np.random.default_rng(7).normal(0, 0.1, (15, 3))
    flags = temporal_outliers(noisy, np.ones((120, 1), dtype=bool))[:, 0]
    err = np.linalg.norm(noisy - clean, axis=-1)[:, 0]
    assert flags[err > 0.05].all()
    assert not flags[:50].any() and not flags[65:].any()


def test_root_row_frame_zero_is_never_flagged_and_root_bursts_are_found():
    clip = toy_clip(6, n_frames=200)
    x = clip.positions.copy()
    root = clip.skeleton.root
    x[0, root] = [0.3, 0.0, 0.0]  # nonsense on the structural zero
    x[80:95, root] += np.random.default_rng(8).normal(0, 0.1, (15, 3))
    mask = np.ones(x.shape[:2], dtype=bool)
    for causal in (False, True):
        refined = detect_outliers(x, mask, clip.skeleton, clip.fps, causal=causal)
        assert refined[0, root]
        err = np.linalg.norm(x - clip.positions, axis=-1)[:, root]
        assert (~refined[1:, root] == (err[1:] > 0.05))[err[1:] > 0.05].mean() > 0.9


def test_bone_confirmation_needs_every_observed_bone_exact():
    skel, x = _rest_clip(3)
    mask = np.ones(x.shape[:2], dtype=bool)
    ok = bone_confirmed(x, mask, skel)
    assert ok[:, 1:].all() and not ok[:, skel.root].any()
    x[1, 4] += [0.01, 0.0, 0.0]  # Hand_L 1 cm along its bone: it and Arm_L lose confirmation
    ok = bone_confirmed(x, mask, skel)
    assert not ok[1, 4] and not ok[1, 3] and ok[1, 5]


def test_return_parts_and_switches():
    clip = toy_clip(7, n_frames=150)
    noisy, mask = plant_bursts(clip.positions, np.random.default_rng(9))
    parts = detect_outliers(noisy, mask, clip.skeleton, clip.fps, return_parts=True)
    np.testing.assert_array_equal(parts["mask"], mask & ~parts["bone"] & ~parts["temporal"])
    none = detect_outliers(noisy, mask, clip.skeleton, clip.fps, bones=False, temporal=False)
    np.testing.assert_array_equal(none, mask)
    only_bones = detect_outliers(noisy, mask, clip.skeleton, clip.fps, temporal=False)
    np.testing.assert_array_equal(only_bones, mask & ~bone_outliers(noisy, mask, clip.skeleton))


def test_bad_input_raises_input_error():
    skel = toy_skeleton()
    x = np.zeros((10, skel.n_joints, 3))
    with pytest.raises(InputError, match="mask"):
        detect_outliers(x, np.ones((10, 3), dtype=bool), skel, FPS)
    with pytest.raises(InputError, match="joints"):
        detect_outliers(np.zeros((10, 4, 3)), np.ones((10, 4), dtype=bool), skel, FPS)
    with pytest.raises(InputError, match="fps"):
        detect_outliers(x, np.ones((10, skel.n_joints), dtype=bool), skel, 0.0)


def test_short_clips():
    skel = toy_skeleton()
    for n in (1, 2, 3):
        x = np.repeat(rest_pose(skel)[None], n, axis=0)
        for causal in (False, True):
            refined = detect_outliers(x, np.ones((n, skel.n_joints), dtype=bool), skel, FPS, causal=causal)
            assert refined.shape == (n, skel.n_joints) and refined.all()


@pytest.mark.parametrize("threads", ["2", "3"])
def test_the_line_tests_give_the_same_values_on_threads(monkeypatch, threads):
    """Blocks of 50 frames shared out to threads in parts of 50 and more, the per-joint steps
    (neighbours, robust scales) in parts of one joint and more: every distance and residual
    of the temporal tests, and the detector's flags, are one thread's bit for bit."""
    from mocapbench import compiled
    from mocapbench.methods import _robust

    clip = toy_clip(4, n_frames=500)
    noisy, mask = plant_bursts(clip.positions, np.random.default_rng(3))
    noisy = np.where(mask[..., None], noisy, 0.0)
    monkeypatch.setattr(_robust, "LINE_BLOCK", 50)
    monkeypatch.setattr(compiled, "MIN_PART", 50)
    monkeypatch.setattr(_robust, "joint_part", lambda n_frames: 1)  # the per-joint steps too

    def run():
        tests = _robust._LineTests(noisy, mask, ("forward", "backward", "centre"), 8.0)
        return [tests.dist[d] for d in ("forward", "backward", "centre")] + [tests.centre_resid,
                                                                            detect_outliers(noisy, mask, clip.skeleton, clip.fps)]

    monkeypatch.setenv("MOCAPBENCH_THREADS", "1")
    one = run()
    monkeypatch.setenv("MOCAPBENCH_THREADS", threads)
    for a, b in zip(one, run()):
        assert np.array_equal(a, b)
