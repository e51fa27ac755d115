"""BVH files as benchmark clips (thesis 3.3) and the BVH-backed data sets."""

import warnings

import numpy as np
import pytest

from mocapbench.datasets import Clip, bvh
from mocapbench.datasets.bvh_dataset import (
    BandaiNamco1,
    BVHDirDataset,
    body_joints,
    body_skeleton,
    canonical_offsets,
    clip_from_bvh,
    detect_scale,
    reference_joint,
)
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.datasets.registry import DATASETS, load_dataset
from mocapbench.datasets.representation import root_trajectory, to_world
from mocapbench.errors import InputError, MocapbenchError


def cmu(n_frames=60, seed=0, path="cmu.bvh"):
    return bvh.loads(cmu_style_bvh(n_frames=n_frames, fps=120, seed=seed), path=path)


def rescaled(b, factor):
    """The same motion in other units: offsets and position channels times ``factor``."""
    out = b.copy()
    out.skeleton.offsets *= factor
    out.skeleton.end_sites = [(p, o * factor) for p, o in out.skeleton.end_sites]
    out.motion[:, :3] *= factor
    return out


def chain_skeleton(parents):
    J = len(parents)
    return bvh.BVHSkeleton([f"j{i}" for i in range(J)], parents, np.ones((J, 3)), [("Zrotation",)] * J)


# -- reference joint --------------------------------------------------------------------
def test_reference_joint_of_a_normal_file_is_the_root():
    assert reference_joint(cmu().skeleton) == 0
    assert body_joints(cmu()).tolist() == list(range(31))


def test_reference_joint_descends_single_child_carriers():
    # 0 -> 1 -> 2, and 2 has two children: the body root is 2
    sk = chain_skeleton([-1, 0, 1, 2, 2, 4])
    assert reference_joint(sk) == 2
    assert body_joints(sk).tolist() == [2, 3, 4, 5]
    assert reference_joint(chain_skeleton([-1, 0, 1, 2])) == 0  # never branches: keep the ROOT
    assert reference_joint(chain_skeleton([-1])) == 0


@pytest.mark.data
def test_reference_joint_of_the_shared_data_is_hips(bandai_files):
    sk = bvh.load_skeleton(bandai_files[0])
    assert sk.names[reference_joint(sk)] == "Hips"
    assert body_joints(sk).tolist() == list(range(1, 22))


# -- canonical offsets --------------------------------------------------------------------
def test_canonical_offsets_are_the_median_over_frames():
    # Clips of different lengths and people (offsets differ), even total frame count.
    clips = [rescaled(cmu(3, 0), 1.0), rescaled(cmu(4, 1), 1.1), rescaled(cmu(7, 2), 0.9)]
    expect = np.median(np.concatenate([c.local_translations() for c in clips]), axis=0)
    np.testing.assert_array_equal(canonical_offsets(clips), expect)
    np.testing.assert_array_equal(canonical_offsets(clips[:2]), np.median(np.concatenate(
        [c.local_translations() for c in clips[:2]]), axis=0))


def test_canonical_offsets_from_paths_and_topology_check(tmp_path):
    a, b = tmp_path / "a.bvh", tmp_path / "b.bvh"
    a.write_text(cmu_style_bvh(n_frames=5, seed=0))
    b.write_text(cmu_style_bvh(n_frames=6, seed=1))
    expect = np.median(np.concatenate([bvh.load(a).local_translations(), bvh.load(b).local_translations()]), axis=0)
    np.testing.assert_array_equal(canonical_offsets([a, b]), expect)
    odd = tmp_path / "odd.bvh"
    odd.write_text(cmu_style_bvh(n_frames=5).replace("LeftHandIndex1", "LeftIndex"))
    with pytest.raises(InputError, match="LeftIndex") as info:
        canonical_offsets([a, odd])
    assert info.value.path == str(odd)


@pytest.mark.data
def test_canonical_offsets_on_shared_clips(bandai_files):
    clips = [bvh.load(f) for f in bandai_files[:3]]
    expect = np.median(np.concatenate([c.local_translations() for c in clips]), axis=0)
    np.testing.assert_array_equal(canonical_offsets(clips), expect)


# -- clip_from_bvh ---------------------------------------------------------------------------
def test_clip_from_cmu_style_file():
    b = cmu(120)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an explicit scale warns about nothing
        clip = clip_from_bvh(b, scale=0.01, name="walk")
    assert isinstance(clip, Clip) and clip.name == "walk" and clip.fps == 120.0
    assert clip.skeleton.names == tuple(b.skeleton.names) and clip.skeleton.root == 0
    np.testing.assert_array_equal(clip.skeleton.parents, b.skeleton.parents)
    np.testing.assert_allclose(clip.skeleton.offsets[1:], b.skeleton.offsets[1:] * 0.01, atol=0)
    np.testing.assert_array_equal(clip.skeleton.offsets[0], 0.0)
    world = b.positions() * 0.01
    # the CMU-style file's bones are constant, so the canonical offsets are its own
    np.testing.assert_allclose(clip.world(), world, atol=1e-9, rtol=0)
    np.testing.assert_allclose(clip.origin, world[0, 0], atol=0)
    np.testing.assert_array_equal(clip.positions[0, 0], 0.0)  # root row: displacement, zero first
    np.testing.assert_allclose(clip.positions[1:, 0], np.diff(world[:, 0], axis=0), atol=1e-12)
    np.testing.assert_allclose(clip.positions[:, 5], world[:, 5] - world[:, 0], atol=1e-12)
    assert clip.bvh is b and clip.joint_index.tolist() == list(range(31)) and clip.scale == 0.01
    assert clip.source == "cmu.bvh"


def test_given_offsets_fix_the_bone_lengths():
    b = cmu(30)
    offsets = b.skeleton.offsets * 1.25
    offsets[0] = b.skeleton.offsets[0]
    clip = clip_from_bvh(b, offsets=offsets, scale=0.01)
    w = clip.world()
    bones = np.linalg.norm(w[:, 1:] - w[:, clip.skeleton.parents[1:]], axis=-1)
    np.testing.assert_allclose(bones, np.broadcast_to(np.linalg.norm(offsets[1:], axis=1) * 0.01, bones.shape), atol=1e-12)
    np.testing.assert_allclose(root_trajectory(clip.positions, 0, clip.origin), b.positions()[:, 0] * 0.01, atol=1e-12)


@pytest.mark.parametrize("factor, unit, scale", [(1.0, "cm", 0.01), (0.01, "m", 1.0), (10.0, "mm", 0.001),
                                                 (1 / 2.54, "in", 0.0254)])
def test_units_are_detected_with_a_warning(factor, unit, scale):
    b = rescaled(cmu(20), factor)
    assert detect_scale(b) == (scale, unit)
    with pytest.warns(UserWarning, match="no units given; assuming"):
        clip = clip_from_bvh(b)
    assert clip.scale == scale
    np.testing.assert_allclose(clip.world(), cmu(20).positions() * 0.01, atol=1e-9)


@pytest.mark.data
def test_travelling_joint_root_moves_the_body(bandai_files):
    f = next(p for p in bandai_files if "walk_normal_002" in p.name)
    b = bvh.load(f)
    clip = clip_from_bvh(b, scale=0.01)
    assert clip.skeleton.names[0] == "Hips" and "joint_Root" not in clip.skeleton.names
    assert clip.skeleton.n_joints == 21 and clip.fps == 30.0
    traj = root_trajectory(clip.positions, clip.skeleton.root, clip.origin)
    travel = traj[-1] - traj[0]
    assert 1.2 <= abs(travel[2]) <= 2.7, travel
    assert np.abs(travel[[0, 1]]).max() < 0.2
    # Hips keeps its real motion through joint_Root: the file's own FK of Hips
    np.testing.assert_allclose(traj, b.positions()[:, 1] * 0.01, atol=1e-9, rtol=0)


@pytest.mark.data
def test_to_world_equals_fk_when_bones_are_constant(bandai_files):
    f = next(p for p in bandai_files if "walk_normal_002" in p.name)
    b = bvh.load(f)
    # Make the non-root position channels below Hips constant (their median), as the
    # precondition of the target: canonical offsets equal to the clip's own offsets.
    sk = b.skeleton
    for j in range(2, sk.n_joints):
        cols = sk.channel_starts[j] + np.arange(3)
        b.motion[:, cols] = np.median(b.motion[:, cols], axis=0)
    offsets = canonical_offsets([b])
    clip = clip_from_bvh(b, offsets=offsets, scale=0.01)
    np.testing.assert_allclose(clip.world(), b.positions()[:, 1:] * 0.01, atol=1e-9, rtol=0)
    np.testing.assert_allclose(to_world(clip.positions, 0, clip.origin), clip.world(), atol=0)
    assert clip.joint_index.tolist() == list(range(1, 22))


# -- the bvh-dir data set ---------------------------------------------------------------------
@pytest.fixture
def bvh_folder(tmp_path):
    (tmp_path / "sub").mkdir()
    for i in range(4):
        (tmp_path / f"c{i}.bvh").write_text(cmu_style_bvh(n_frames=20 + 5 * i, seed=i))
    (tmp_path / "sub" / "c9.BVH").write_text(cmu_style_bvh(n_frames=12, seed=9))
    (tmp_path / "notes.txt").write_text("not a clip")
    return tmp_path


def test_bvh_dir_dataset(bvh_folder):
    ds = load_dataset(str(bvh_folder), units="cm")
    assert isinstance(ds, BVHDirDataset) and "bvh-dir" in DATASETS
    assert ds.clip_names() == ["c0", "c1", "c2", "c3", "sub/c9"]
    parts = ds.split()
    assert sorted(sum(parts.values(), [])) == ds.clip_names() and parts["train"] and parts["test"]
    train_files = [ds.file(n) for n in parts["train"]]
    np.testing.assert_array_equal(ds.canonical_offsets, canonical_offsets(train_files))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        clip = ds.clip("c2")
    assert clip.name == "c2" and clip.n_frames == 30 and clip.skeleton.n_joints == 31 and clip.scale == 0.01
    np.testing.assert_array_equal(clip.bvh_offsets, ds.canonical_offsets)
    assert ds.clip("c2") is clip  # cached
    assert len(ds.clips("test")) == len(parts["test"])
    assert ds.skeleton.same_topology(clip.skeleton)
    same = load_dataset("bvh-dir", path=str(bvh_folder), units=0.01)
    np.testing.assert_array_equal(same.clip("c2").positions, clip.positions)


def test_bvh_dir_guesses_units_once(bvh_folder):
    ds = BVHDirDataset(bvh_folder)
    with pytest.warns(UserWarning, match="centimetres") as record:
        ds.clip("c0")
        ds.clip("c1")
    assert len([w for w in record if "assuming" in str(w.message)]) == 1
    assert ds.scale == 0.01


def test_bvh_dir_refuses_mixed_skeletons(bvh_folder):
    odd = bvh_folder / "sub" / "odd.bvh"
    odd.write_text(cmu_style_bvh(n_frames=5).replace("JOINT LThumb", "JOINT LeftThumb"))
    ds = BVHDirDataset(bvh_folder, units="cm")
    with pytest.raises(InputError, match="skeleton differs.*LeftThumb") as info:
        ds.clip("c0")
    assert info.value.path == str(odd)


def test_bvh_dir_bad_arguments(tmp_path):
    with pytest.raises(MocapbenchError, match="no .bvh files"):
        BVHDirDataset(tmp_path)
    with pytest.raises(MocapbenchError, match="not a directory"):
        BVHDirDataset(tmp_path / "missing")
    (tmp_path / "a.bvh").write_text(cmu_style_bvh(n_frames=3))
    for bad in ("furlongs", -1.0, "x1"):
        with pytest.raises(MocapbenchError, match="units"):
            BVHDirDataset(tmp_path, units=bad)
    assert BVHDirDataset(tmp_path, units="inches").scale == 0.0254


def test_bvh_dir_reports_a_broken_file(bvh_folder):
    (bvh_folder / "c1.bvh").write_text(cmu_style_bvh(n_frames=5).rstrip("\n")[:-30])
    ds = BVHDirDataset(bvh_folder, units="cm")
    with pytest.raises(bvh.BVHError, match="truncated"):
        ds.clips()


# -- bandai-namco-1 -----------------------------------------------------------------------------
def test_bandai_without_data_says_how_to_configure(monkeypatch, tmp_path):
    monkeypatch.delenv("MOCAPBENCH_DATA", raising=False)
    with pytest.raises(MocapbenchError, match="MOCAPBENCH_DATA.*--data-dir"):
        load_dataset("bandai-namco-1")
    with pytest.raises(MocapbenchError, match="does not exist.*MOCAPBENCH_DATA.*--data-dir"):
        BandaiNamco1(data_dir=tmp_path)


@pytest.mark.data
def test_bandai_dataset(data_root):
    ds = load_dataset("bandai-namco-1", data_dir=str(data_root))
    names = ds.clip_names()
    assert len(names) == 174 and "dataset-1_walk_normal_002" in names
    assert ds.describe()["train"] + ds.describe()["validation"] + ds.describe()["test"] == 174
    assert ds.scale == 0.01
    clip = ds.clip("dataset-1_walk_normal_002")
    assert clip.skeleton.n_joints == 21 and clip.skeleton.names[0] == "Hips" and clip.fps == 30.0
    assert np.isfinite(clip.positions).all()
    # canonical bones: every frame of every clip has the same bone lengths
    w = clip.world()
    bones = np.linalg.norm(w[:, 1:] - w[:, clip.skeleton.parents[1:]], axis=-1)
    np.testing.assert_allclose(bones, np.broadcast_to(clip.skeleton.bone_lengths[1:], bones.shape), atol=1e-9)
    assert 1.2 < w[..., 1].max() - w[..., 1].min() < 2.0  # a person (feet to head joint), in metres


def test_a_captures_skeleton_is_the_clips():
    """load_capture builds the body's skeleton without the clip (no representation, no FK):
    the same names, parents and bones as clip_from_bvh's, root bone zero."""
    from mocapbench.datasets.capture import load_capture

    b = cmu(n_frames=20)
    offsets = b.skeleton.offsets * 1.0
    clip = clip_from_bvh(b, offsets=offsets, scale=0.01)
    got = body_skeleton(b.skeleton, offsets, 0.01)
    assert got.names == clip.skeleton.names and got.root == 0
    np.testing.assert_array_equal(got.parents, clip.skeleton.parents)
    np.testing.assert_array_equal(got.offsets, clip.skeleton.offsets)
    assert not got.offsets[0].any() and got.offsets[1:].any()
    cap = load_capture(b, units="cm")
    np.testing.assert_array_equal(cap.skeleton.offsets, clip_from_bvh(b, offsets=cap.offsets, scale=0.01).skeleton.offsets)
