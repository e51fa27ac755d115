"""The embedded ``synthetic`` data set: determinism, a rigid human body, plausible motion."""

from __future__ import annotations

import numpy as np
import pytest

from mocapbench.datasets.registry import DATASETS, load_dataset
from mocapbench.datasets.representation import to_world
from mocapbench.datasets.synthetic import (
    J,
    SKELETON,
    SyntheticDataset,
    euler,
    place_on_floor,
    pose,
)
from mocapbench.errors import InputError


@pytest.fixture(scope="module")
def default():
    return load_dataset("synthetic")


@pytest.fixture(scope="module")
def worlds(default):
    return {c.name: c.world() for c in default.clips()}


def by_kind(worlds, kind):
    out = {n: w for n, w in worlds.items() if n.startswith(f"synthetic_{kind}_")}
    assert out, f"no {kind} clips"
    return out


# -- the data set ----------------------------------------------------------------------------
def test_registered_and_shaped(default):
    assert "synthetic" in DATASETS.list()
    assert isinstance(default, SyntheticDataset)
    names = default.clip_names()
    assert len(names) == 24 and names[0] == "synthetic_walk_000" and names[1] == "synthetic_wave_001"
    assert {n.split("_")[1] for n in names} == {"walk", "wave", "squat", "reach", "idle"}
    clip = default.clip(names[0])
    assert clip.positions.shape == (240, 21, 3) and clip.positions.dtype == np.float64
    assert clip.fps == 30.0 and clip.skeleton is SKELETON
    assert np.all(clip.positions[0, SKELETON.root] == 0.0)  # no displacement on frame 0
    np.testing.assert_allclose(clip.world()[0, SKELETON.root], clip.origin, atol=1e-12)


def test_splits_non_empty_disjoint_and_complete(default):
    parts = default.split()
    assert all(len(parts[k]) > 0 for k in ("train", "validation", "test"))
    flat = parts["train"] + parts["validation"] + parts["test"]
    assert sorted(flat) == sorted(default.clip_names()) and len(set(flat)) == len(flat)
    assert {n.split("_")[1] for n in parts["train"]} >= {"walk", "squat"}


def test_deterministic_by_seed_and_different_across_seeds():
    a = SyntheticDataset(n_clips=6, seed=3).clips()
    b = SyntheticDataset(n_clips=6, seed=3).clips()
    c = SyntheticDataset(n_clips=6, seed=4).clips()
    for x, y, z in zip(a, b, c):
        assert x.name == y.name == z.name
        np.testing.assert_array_equal(x.positions, y.positions)
        np.testing.assert_array_equal(x.origin, y.origin)
        assert np.abs(x.positions - z.positions).max() > 0.01, x.name


def test_a_clip_does_not_depend_on_how_many_clips_there_are():
    few = SyntheticDataset(n_clips=3).clip("synthetic_squat_002")
    many = SyntheticDataset(n_clips=24).clip("synthetic_squat_002")
    np.testing.assert_array_equal(few.positions, many.positions)


def test_fps_changes_frame_count_not_the_motion():
    slow = SyntheticDataset(n_clips=6, fps=30.0)
    fast = SyntheticDataset(n_clips=6, fps=60.0)
    for name in slow.clip_names():
        x, y = slow.clip(name), fast.clip(name)
        assert (x.n_frames, y.n_frames) == (240, 480)
        assert x.n_frames / x.fps == y.n_frames / y.fps == 8.0
        # the pose is a function of time: the same at the shared instants, to rounding
        np.testing.assert_allclose(x.positions[:, 1:], y.positions[::2, 1:], rtol=0, atol=1e-12)
        # the root's path is integrated frame by frame, so it agrees to centimetres only
        assert np.abs(x.world() - y.world()[::2]).max() < 0.1, name
    assert SyntheticDataset(n_clips=1, fps=25.0, seconds=4.0).clip("synthetic_walk_000").n_frames == 100


def test_kinds_option_and_bad_options():
    only = SyntheticDataset(n_clips=4, kinds=["squat", "wave"])
    assert only.clip_names() == ["synthetic_squat_000", "synthetic_wave_001", "synthetic_squat_002", "synthetic_wave_003"]
    for bad in (dict(n_clips=0), dict(n_clips=2.5), dict(fps=0), dict(seconds=-1), dict(seconds=0.01),
                dict(kinds=["jump"]), dict(kinds=[])):
        with pytest.raises(InputError):
            SyntheticDataset(**bad)
    with pytest.raises(InputError, match="no clip"):
        SyntheticDataset(n_clips=2).clip("synthetic_walk_007")


def test_very_short_clips_still_generate():
    for seconds, frames in ((1 / 30, 1), (0.1, 3), (0.5, 15)):
        for clip in SyntheticDataset(n_clips=6, seconds=seconds).clips():
            assert clip.n_frames == frames and np.all(np.isfinite(clip.positions))


# -- the skeleton ------------------------------------------------------------------------------
def test_skeleton_is_a_mirrorable_human_body():
    assert SKELETON.n_joints == 21 and SKELETON.names[SKELETON.root] == "Hips"
    perm, unpaired = SKELETON.mirror_permutation()
    assert unpaired == ()
    assert SKELETON.names[perm[J["Hand_L"]]] == "Hand_R"
    np.testing.assert_allclose(SKELETON.offsets[perm] * [-1, 1, 1], SKELETON.offsets, atol=0)
    # rest pose, root on the floor-standing height: proportions of a ~1.75 m adult
    rest, glob = pose(np.tile(np.eye(3), (1, 21, 1, 1)), np.eye(3)[None])
    world = rest + place_on_floor(rest, glob)[:, None]
    y = world[0, :, 1]
    assert 0.95 <= y[J["Hips"]] <= 1.05
    assert 1.5 <= y[J["Head"]] <= 1.7  # the head joint, ~15 cm below the crown
    assert 1.35 <= y[J["UpperArm_L"]] <= 1.5  # shoulder height
    assert 0.0 < y[J["Toes_L"]] < 0.05 and 0.05 < y[J["Foot_L"]] < 0.12
    leg = np.linalg.norm(world[0, J["UpperLeg_L"]] - world[0, J["Foot_L"]])
    arm = np.linalg.norm(world[0, J["UpperArm_L"]] - world[0, J["Hand_L"]])
    assert 0.8 <= leg <= 0.9 and 0.5 <= arm <= 0.6
    assert np.all(world[0, [J["Hand_L"], J["UpperLeg_L"]], 0] > 0)  # left is +X, facing +Z
    assert world[0, J["Toes_L"], 2] > world[0, J["Foot_L"], 2]


def test_euler_convention():
    # X first, then Z, then Y: R = Ry @ Rz @ Rx, and the signs the motion code relies on
    a = np.array([0.3, -0.7, 1.1])
    c, s = np.cos, np.sin
    rx = np.array([[1, 0, 0], [0, c(a[0]), -s(a[0])], [0, s(a[0]), c(a[0])]])
    ry = np.array([[c(a[1]), 0, s(a[1])], [0, 1, 0], [-s(a[1]), 0, c(a[1])]])
    rz = np.array([[c(a[2]), -s(a[2]), 0], [s(a[2]), c(a[2]), 0], [0, 0, 1]])
    np.testing.assert_allclose(euler(a), ry @ rz @ rx, atol=1e-15)
    down = np.array([0.0, -1.0, 0.0])
    assert (euler(np.array([-0.5, 0, 0])) @ down)[2] > 0  # negative X: a hanging limb swings forward
    assert (euler(np.array([0, 0, 0.5])) @ down)[0] > 0  # positive Z: towards +X


# -- the motion --------------------------------------------------------------------------------
def test_bone_lengths_are_the_skeletons_on_every_frame(worlds):
    p = SKELETON.parents
    child = SKELETON.bones
    for name, w in worlds.items():
        lengths = np.linalg.norm(w[:, child] - w[:, p[child]], axis=-1)
        np.testing.assert_allclose(lengths, np.broadcast_to(SKELETON.bone_lengths[child], lengths.shape),
                                   rtol=0, atol=1e-9, err_msg=name)


def test_feet_on_the_floor_head_above_hips(worlds):
    for name, w in worlds.items():
        lowest = w[:, :, 1].min(axis=1)
        assert lowest.min() > -1e-9, name  # nothing below the floor
        assert np.mean(lowest < 0.05) >= 0.95, name  # and something within 5 cm of it
        assert np.all(w[:, J["Head"], 1] > w[:, J["Hips"], 1] + 0.3), name


def test_speeds_are_human(worlds):
    for name, w in worlds.items():
        speed = np.linalg.norm(np.diff(w, axis=0), axis=-1) * 30.0
        assert speed.max() < 10.0, name
        assert speed.max() > 0.3, name  # and something does move


def test_walks_travel_and_alternate_feet_others_stay(worlds):
    for name, w in by_kind(worlds, "walk").items():
        step = np.linalg.norm(np.diff(w[:, J["Hips"]][:, [0, 2]], axis=0), axis=1).sum()
        assert 0.7 * 8 < step < 1.8 * 8, name  # 0.7-1.8 m/s
        bob = np.ptp(w[:, J["Hips"], 1])
        assert 0.01 < bob < 0.08, name  # the pelvis rises and falls
        # each foot leaves the floor and comes back: both touch on some frames, lift on others
        for foot in ("Toes_L", "Toes_R"):
            h = w[:, J[foot], 1]
            assert np.mean(h < 0.04) > 0.3 and np.mean(h > 0.08) > 0.1, (name, foot)
    for kind in ("wave", "squat", "reach", "idle"):
        for name, w in by_kind(worlds, kind).items():
            assert np.linalg.norm(w[-1, J["Hips"]] - w[0, J["Hips"]]) < 0.5, name


def test_planted_feet_do_not_slide(worlds):
    # the joint lowest on two successive frames barely moves horizontally (a median under
    # 5 cm/s, against 1-1.5 m/s of walking)
    for name, w in worlds.items():
        low = np.argmin(w[:, :, 1], axis=1)
        same = low[1:] == low[:-1]
        idx = low[1:][same]
        frames = np.flatnonzero(same) + 1
        slide = np.linalg.norm((w[frames, idx] - w[frames - 1, idx])[:, [0, 2]], axis=1) * 30.0
        assert np.median(slide) < 0.05, name


def test_motions_do_what_their_names_say(worlds):
    for name, w in by_kind(worlds, "wave").items():
        hands = w[:, [J["Hand_L"], J["Hand_R"]], 1].max(axis=1)
        assert np.any(hands > w[:, J["Head"], 1]), name  # a hand above the head
    for name, w in by_kind(worlds, "squat").items():
        assert np.ptp(w[:, J["Hips"], 1]) > 0.15, name  # the hips go down
    for name, w in by_kind(worlds, "reach").items():
        hand = w[:, [J["Hand_L"], J["Hand_R"]]] - w[:, [J["Hips"]]]
        reach = np.linalg.norm(hand[..., [0, 2]], axis=-1).max()
        assert reach > 0.4, name  # a hand goes well away from the body


def test_representation_round_trips(default):
    clip = default.clip("synthetic_walk_003")
    world = to_world(clip.positions, SKELETON.root, clip.origin)
    np.testing.assert_allclose(world, clip.world(), atol=0)
    assert np.abs(clip.positions[1:, SKELETON.root]).max() > 0.01  # the root really moves


def test_pose_is_the_one_forward_kinematics():
    # pose() is kinematics.forward_kinematics with the root's rotation applied and the root at
    # the origin: a hand-worked bone (a child one unit along +Y, its parent turned 90 degrees
    # about Z) and the general case against the plain reference loop.
    from mocapbench.testing.kinematics import forward_kinematics_reference

    rng = np.random.default_rng(5)
    local = euler(rng.normal(0, 0.6, (4, SKELETON.n_joints, 3)))
    root_rot = euler(rng.normal(0, 0.6, (4, 3)))
    rel, glob = pose(local, root_rot)
    ref_local = local.copy()
    ref_local[:, SKELETON.root] = root_rot @ local[:, SKELETON.root]
    offsets = np.broadcast_to(SKELETON.offsets, (4, SKELETON.n_joints, 3)).copy()
    offsets[:, SKELETON.root] = 0.0
    ref_pos, ref_glob = forward_kinematics_reference(SKELETON.parents, ref_local, offsets, return_rotations=True)
    np.testing.assert_allclose(rel, ref_pos, atol=1e-12)
    np.testing.assert_allclose(glob, ref_glob, atol=1e-12)
    np.testing.assert_array_equal(rel[:, SKELETON.root], 0.0)
    quarter = euler(np.array([0.0, 0.0, np.pi / 2]))  # +Y turns to -X
    spine = J["Spine"]
    turned = pose(np.tile(np.eye(3), (1, SKELETON.n_joints, 1, 1)), quarter[None])[0][0, spine]
    off = SKELETON.offsets[spine]
    np.testing.assert_allclose(turned, [-off[1], off[0], off[2]], atol=1e-15)
