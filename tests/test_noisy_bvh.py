"""Noise written into BVH files (mocapbench.testing.noisy_bvh): exact for files with position
channels, IK (lossy) for 3-channel files."""

import numpy as np
import pytest

from mocapbench.datasets import bvh
from mocapbench.datasets.bvh_dataset import body_joints
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.datasets.representation import to_representation, to_world
from mocapbench.errors import InputError
from mocapbench.noise import create_noise
from mocapbench.testing.noisy_bvh import make_noisy, with_position_channels, world_to_translations, write_noisy

CM = 0.01


def _reload(b):
    return bvh.loads(bvh.dumps(b), path="<reloaded>")


@pytest.fixture(scope="module")
def cmu():
    return bvh.loads(cmu_style_bvh(n_frames=90, fps=120, seed=3), path="cmu.bvh")


@pytest.fixture(scope="module")
def cmu6(cmu):
    return with_position_channels(cmu)


def _same_layout(a, b):
    sa, sb = a.skeleton, b.skeleton
    assert sa.names == sb.names and np.array_equal(sa.parents, sb.parents)
    assert sa.channels == sb.channels
    np.testing.assert_array_equal(sa.offsets, sb.offsets)
    assert len(sa.end_sites) == len(sb.end_sites)
    for (pa, oa), (pb, ob) in zip(sa.end_sites, sb.end_sites):
        assert pa == pb and np.array_equal(oa, ob)
    assert a.frame_time == b.frame_time and a.n_frames == b.n_frames


# -- helpers ------------------------------------------------------------------------------
def test_world_to_translations_known_answer():
    # A root carrier, a hips joint and two children, all 6 channels; the hips turned 90
    # degrees about Z, so a child world offset of (0, 2, 0) is (2, 0, 0) in the hips' frame.
    text = """HIERARCHY
ROOT Carrier
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Hips
  {
    OFFSET 0 10 0
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    JOINT Spine
    {
      OFFSET 0 5 0
      CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 1 0
      }
    }
    JOINT Leg
    {
      OFFSET 0 -5 0
      CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 -1 0
      }
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.0333333
1 0 0 0 0 0  0 10 0 90 0 0  0 5 0 0 0 0  0 -5 0 0 0 0
"""
    b = bvh.loads(text)
    # body: Hips (under Carrier at (1, 0, 0)), Spine and Leg. Targets: Hips at (1, 12, 3),
    # Spine 2 above it, Leg 4 below.
    world_body = np.array([[[1.0, 12.0, 3.0], [1.0, 14.0, 3.0], [1.0, 8.0, 3.0]]])
    trans = world_to_translations(b, world_body)
    np.testing.assert_allclose(trans[0, 0], [1, 0, 0], atol=1e-12)  # the carrier keeps its own
    np.testing.assert_allclose(trans[0, 1], [0, 12, 3], atol=1e-12)  # carrier unrotated: a plain difference
    np.testing.assert_allclose(trans[0, 2], [2, 0, 0], atol=1e-12)  # Rz(90)^T (0, 2, 0) = (2, 0, 0)
    np.testing.assert_allclose(trans[0, 3], [-4, 0, 0], atol=1e-12)  # Rz(90)^T (0, -4, 0)
    with pytest.raises(ValueError, match="body joints"):
        world_to_translations(b, world_body[:, :2])
    np.testing.assert_allclose(b.positions(translations=trans)[:, 1:], world_body, atol=1e-12)


def test_with_position_channels_keeps_the_motion(cmu):
    six = with_position_channels(cmu)
    assert all(c[:3] == bvh.POSITION_CHANNELS for c in six.skeleton.channels)
    assert [c[3:] for c in six.skeleton.channels[1:]] == cmu.skeleton.channels[1:]
    assert six.skeleton.channels[0] == cmu.skeleton.channels[0]  # the root had them already
    np.testing.assert_allclose(_reload(six).positions(end_sites=True), cmu.positions(end_sites=True), atol=1e-9)


# -- exact: files with position channels -------------------------------------------------------
def _check_exact(clean, noisy):
    assert noisy.exact
    out = _reload(noisy.bvh)
    _same_layout(out, clean)
    body = body_joints(clean.skeleton)
    got = out.positions()[:, body]
    # The file reproduces the noisy world positions to the text's precision.
    assert np.abs(got - noisy.world).max() < 1e-5
    assert noisy.max_error < 1e-5
    # Zeroed joints sit at the origin, every other one is the noise's to_world (metres -> file units).
    np.testing.assert_array_equal(noisy.zeroed, ~noisy.sample.mask)
    assert np.abs(got[noisy.zeroed]).max() < 1e-5
    world = to_world(noisy.sample.noisy, 0, noisy.clean.origin) / noisy.scale
    np.testing.assert_allclose(got[~noisy.zeroed], world[~noisy.zeroed], atol=1e-5)
    # Rotations are the clean file's.
    rot_cols = [int(clean.skeleton.channel_starts[j]) + n for j, ch in enumerate(clean.skeleton.channels)
                for n, c in enumerate(ch) if c in bvh.ROTATION_CHANNELS]
    np.testing.assert_allclose(out.motion[:, rot_cols], clean.motion[:, rot_cols], atol=1e-6)
    # Rotation and mirroring are off: where the root and a joint are observed (and the root
    # was the frame before), the joint's root-relative position is the noise's.
    rep = to_representation(got * noisy.scale, 0)
    seen = noisy.sample.mask & noisy.sample.mask[:, :1]
    seen[:, 0] &= np.r_[True, noisy.sample.mask[:-1, 0]]
    seen[0, 0] = False
    np.testing.assert_allclose(rep[seen], noisy.sample.noisy[seen], atol=1e-6)
    return got


def test_exact_noise_on_a_six_channel_file(cmu6):
    noisy = make_noisy(cmu6, seed=0)
    _check_exact(cmu6, noisy)
    # the paper noise plants 10% zeros (exactly round(0.1 * 30 * 31) per 30-frame block)
    assert noisy.zeroed.sum() == 3 * round(0.1 * 30 * 31)


def test_exact_noise_on_a_shared_clip(bandai_files):
    f = next(p for p in bandai_files if p.stem.endswith("walk_normal_001"))
    clean = bvh.load(f)
    noisy = make_noisy(clean, seed=0)
    got = _check_exact(clean, noisy)
    assert noisy.scale == CM
    assert noisy.zeroed.sum() == (clean.n_frames // 30) * round(0.1 * 30 * 21) + round(0.1 * (clean.n_frames % 30) * 21)
    # joint_Root (above the body) keeps its channels
    np.testing.assert_array_equal(noisy.bvh.motion[:, :6], clean.motion[:, :6])
    # the noise is there: a third of the entries in bursts of 0.1 m
    clean_world = clean.positions()[:, noisy.body]
    d = np.linalg.norm((got - got[:, :1]) - (clean_world - clean_world[:, :1]), axis=-1)[~noisy.zeroed]
    assert 0.2 < np.mean(d > 1.0) < 0.6  # 1 cm


def test_reproducible_by_seed(cmu6):
    a, b, c = make_noisy(cmu6, seed=1), make_noisy(cmu6, seed=1), make_noisy(cmu6, seed=2)
    np.testing.assert_array_equal(a.bvh.motion, b.bvh.motion)
    assert not np.array_equal(a.bvh.motion, c.bvh.motion)
    np.testing.assert_array_equal(write_noisy(cmu6, seed=1).motion, a.bvh.motion)


def test_paper_noise_turns_and_mirrors_nothing_unless_asked(cmu6):
    assert make_noisy(cmu6, seed=0).bvh.n_frames == cmu6.n_frames
    turned = make_noisy(cmu6, seed=0, rotate=True)
    straight = make_noisy(cmu6, seed=0)
    assert not np.allclose(turned.world, straight.world)


def test_a_noise_instance_takes_no_extra_parameters(cmu6):
    model = create_noise("paper", rotate=False, mirror=0.0)
    np.testing.assert_array_equal(make_noisy(cmu6, model, seed=0).bvh.motion, make_noisy(cmu6, seed=0).bvh.motion)
    with pytest.raises(InputError, match="noise parameters"):
        make_noisy(cmu6, model, seed=0, std=0.2)


# -- lossy: 3-channel files ------------------------------------------------------------------------
def test_three_channel_file_falls_back_to_ik(cmu):
    noisy = make_noisy(cmu, seed=0)
    assert not noisy.exact
    out = _reload(noisy.bvh)
    _same_layout(out, cmu)
    body = body_joints(cmu.skeleton)
    got, clean = out.positions()[:, body], cmu.positions()[:, body]
    seen = ~noisy.zeroed
    # The IK moved the body towards the noise: the file is nearer the noisy positions than
    # the clean file is, and farther from the clean one than zero.
    to_noisy = np.linalg.norm(got - noisy.world, axis=-1)[seen].mean()
    clean_to_noisy = np.linalg.norm(clean - noisy.world, axis=-1)[seen].mean()
    assert to_noisy < 0.8 * clean_to_noisy
    assert np.linalg.norm(got - clean, axis=-1).mean() > 0.5  # cm
    # Bones keep their lengths (a 3-channel file cannot change them).
    par = cmu.skeleton.parents[body[1:]]
    allpos = out.positions()
    lengths = np.linalg.norm(allpos[:, body[1:]] - allpos[:, par], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(np.linalg.norm(cmu.skeleton.offsets[body[1:]], axis=1),
                                                        lengths.shape), atol=1e-6)
    # The root's translation is the noisy root where it is observed.
    rs = seen[:, 0]
    np.testing.assert_allclose(got[rs, 0], noisy.world[rs, 0], atol=1e-6)
    assert noisy.max_error > 1.0  # lossy, and it says how much


def test_no_frames_is_an_input_error():
    empty = bvh.loads(cmu_style_bvh(n_frames=0))
    with pytest.raises(InputError, match="no frames"):
        make_noisy(empty)
