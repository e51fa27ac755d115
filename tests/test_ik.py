"""The bone-length-constrained IK denoiser ``ik`` and its solver."""


import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocapbench.datasets.synthetic import SyntheticDataset
from mocapbench.errors import InputError
from mocapbench.methods import RegistryError, create_method
from mocapbench.tuning import tune
from mocapbench.methods import _ik_solver as solver
from mocapbench.methods._rotations import exp_so3, kabsch, log_so3, orthonormalize, rotation_between
from mocapbench.methods.conformance import check_method, check_params_roundtrip, toy_clip, toy_sample, toy_skeleton
from mocapbench.metrics import mse as _mse
from mocapbench.methods.ik import (
    IK,
    robust_weights,
    root_row,
    second_difference_gram,
    smoothing_weight,
    solve_ik,
    solve_ik_full,
    temporal_scale,
    temporal_track,
)
from mocapbench.testing.kernels import kernels_or_skip

FPS = 30.0


def rel(clip):
    """Root-relative positions with the root row at the origin (what IK fits)."""
    y = clip.positions.copy()
    y[:, clip.skeleton.root] = 0.0
    return y


def bone_lengths(pos, skeleton):
    """(T, B) bone lengths; the root sits at the origin (its row may hold a displacement)."""
    pos = pos.copy()
    pos[:, skeleton.root] = 0.0
    child = skeleton.bones
    return np.linalg.norm(pos[:, child] - pos[:, skeleton.parents[child]], axis=-1)


def synthetic_clip(seconds=6.0):
    return SyntheticDataset(n_clips=1, seconds=seconds).clips()[0]


def random_pose_clip(skeleton, n_frames=60, seed=0):
    """Local rotations (leaves at the identity, smooth in time) and their FK positions."""
    topo = solver.Topology.of(skeleton)
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames)[:, None, None] / FPS
    w = rng.uniform(0.2, 0.8, (1, skeleton.n_joints, 3)) * np.sin(2 * np.pi * rng.uniform(0.3, 1.2, (1, skeleton.n_joints, 3)) * t
                                                                    + rng.uniform(0, 6.3, (1, skeleton.n_joints, 3)))
    local = exp_so3(w)
    leaves = np.setdiff1d(np.arange(skeleton.n_joints), topo.solvable)
    local[:, leaves] = np.eye(3)
    return local, solver.forward_kinematics(local, topo)[1]


# -- rotation helpers against scipy ------------------------------------------------------------
def test_exp_log_match_scipy():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(500, 3))
    w *= rng.uniform(0, np.pi, (500, 1)) / np.linalg.norm(w, axis=1, keepdims=True)
    w[:3] *= 1e-9  # the series branch near zero
    w[3:6] *= np.pi / np.linalg.norm(w[3:6], axis=1, keepdims=True) * (1 - 1e-12)  # near pi
    r = exp_so3(w)
    np.testing.assert_allclose(r, Rotation.from_rotvec(w).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(exp_so3(log_so3(r)), r, atol=1e-12)
    np.testing.assert_allclose(log_so3(r[6:]), w[6:], atol=1e-10)


def test_rotation_between_is_the_swing_and_kabsch_matches_scipy():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(100, 3)), rng.normal(size=(100, 3))
    r = rotation_between(a, b)
    ua, ub = a / np.linalg.norm(a, axis=1, keepdims=True), b / np.linalg.norm(b, axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("tij,tj->ti", r, ua), ub, atol=1e-14)
    axis = log_so3(r)
    np.testing.assert_allclose(np.einsum("ti,ti->t", axis, a), 0.0, atol=1e-12)  # no twist: axis _|_ a
    np.testing.assert_allclose(np.einsum("ij,j->i", rotation_between(a[:1], -a[:1])[0], a[0]), -a[0], atol=1e-14)
    np.testing.assert_array_equal(rotation_between(np.zeros((1, 3)), b[:1])[0], np.eye(3))
    src = rng.normal(size=(20, 4, 3))
    dst = np.einsum("tij,tnj->tni", exp_so3(rng.normal(size=(20, 3))), src) + rng.normal(0, 0.1, (20, 4, 3))
    w = rng.uniform(0.1, 1.0, (20, 4))
    for k in range(20):
        ref, _ = Rotation.align_vectors(dst[k], src[k], weights=w[k])
        np.testing.assert_allclose(kabsch(src[k], dst[k], w[k]), ref.as_matrix(), atol=1e-10)
    q = orthonormalize(exp_so3(w[:, :3]) + 1e-6)
    np.testing.assert_allclose(q @ np.swapaxes(q, -1, -2), np.broadcast_to(np.eye(3), q.shape), atol=1e-14)


# -- the solver's algebra ------------------------------------------------------------------------
# The Gauss-Newton step against dense references: tests/test_ik_solver.py.


def test_temporal_track_equals_dense_least_squares_and_halves_at_the_cutoff():
    rng = np.random.default_rng(3)
    t = 40
    y = rng.normal(size=(t, 2, 3))
    w = rng.uniform(0, 1, (t, 2))
    w[5:12, 0] = 0.0
    lam = 2.5
    d = np.zeros((t - 2, t))
    for i in range(t - 2):
        d[i, i : i + 3] = (1, -2, 1)
    for j in range(2):
        a = np.diag(w[:, j] + 1e-6) + lam * d.T @ d
        ref = np.linalg.solve(a, w[:, j, None] * y[:, j] + 1e-6 * y[:, j])
        np.testing.assert_allclose(temporal_track(y, w, y, lam)[:, j], ref, atol=1e-10)
    gram = second_difference_gram(7)
    d7 = d[:5, :7]
    np.testing.assert_allclose(gram[0], np.diag(d7.T @ d7))
    np.testing.assert_allclose(gram[1, :6], np.diag(d7.T @ d7, -1))
    np.testing.assert_allclose(gram[2, :5], np.diag(d7.T @ d7, -2))
    # A fully observed sinusoid at the cutoff comes out at half its amplitude (away from the ends).
    n, f = 3000, 4.0
    s = np.sin(2 * np.pi * f * np.arange(n) / FPS)[:, None, None] * np.ones((1, 1, 3))
    z = temporal_track(s, np.ones((n, 1)), s, smoothing_weight(f, FPS), anchor_weight=0.0)
    ratio = np.abs(z[1000:2000, 0, 0]).max() / np.abs(s[1000:2000, 0, 0]).max()
    assert abs(ratio - 0.5) < 1e-3


def _track_kernels():
    return kernels_or_skip(solver.KERNELS)


def _banded_residual(ab, x, b):
    """Normwise backward error of ``A x = b``, ``A`` symmetric in lower band form ``ab``."""
    ax = ab[0] * x
    for k in range(1, ab.shape[0]):
        ax[k:] += ab[k, : len(x) - k] * x[:-k]
        ax[:-k] += ab[k, : len(x) - k] * x[k:]
    norm_a = np.abs(ab[0]) + sum(np.pad(np.abs(ab[k, : len(x) - k]), (k, 0)) + np.pad(np.abs(ab[k, : len(x) - k]), (0, k))
                                 for k in range(1, ab.shape[0]))
    return np.abs(ax - b).max() / (norm_a.max() * np.abs(x).max() + np.abs(b).max())


@pytest.mark.parametrize("t", [1, 2, 3, 4, 9, 300, 5000])
def test_the_compiled_track_solves_as_lapack_does(t, monkeypatch):
    kernels = _track_kernels()
    rng = np.random.default_rng(t)
    y, anchor = rng.normal(size=(t, 5, 3)), rng.normal(size=(t, 5, 3))
    w = rng.uniform(0, 1, (t, 5)) * (rng.random((t, 5)) > 0.2)
    w[:, 3] = 0.0  # a joint no frame observes: the anchor alone
    lam = smoothing_weight(5.0, FPS)
    got = kernels.tracks_compiled(lam * second_difference_gram(t), y, w, anchor, 1e-6)
    monkeypatch.setattr("mocapbench.methods.ik.load", lambda name: None)
    monkeypatch.setattr("mocapbench.methods.ik.loaded", lambda name: None)
    ref = temporal_track(y, w, anchor, lam)  # scipy's solveh_banded, joint by joint
    # Both are backward stable: each solves its system to a few units of rounding.
    for j in range(5):
        ab = lam * second_difference_gram(t)
        ab[0] += w[:, j] + 1e-6
        rhs = w[:, j, None] * y[:, j] + 1e-6 * anchor[:, j]
        for x in (got, ref):
            assert max(_banded_residual(ab, x[:, j, c], rhs[:, c]) for c in range(3)) < 1e-14
    # Forward, they agree to rounding where data conditions the system; the unobserved joint's
    # system (smoothing plus the 1e-6 anchor) has a condition number near 1e9, and the two
    # agree to that times the unit roundoff (the order of the sums differs between BLAS builds).
    seen = [0, 1, 2, 4]
    np.testing.assert_allclose(got[:, seen], ref[:, seen], rtol=0, atol=1e-12 * max(1.0, np.abs(ref).max()))
    np.testing.assert_allclose(got[:, 3], ref[:, 3], rtol=0, atol=1e-6 * max(1.0, np.abs(ref[:, 3]).max()))


def test_the_compiled_tracks_give_the_same_bits_on_any_number_of_threads(monkeypatch):
    """Joints are independent: split over 1, 2 or 3 threads (parts of one joint and more) the
    tracks are the same bits; a singular joint in the last part is still the one named."""
    kernels = _track_kernels()
    rng = np.random.default_rng(8)
    t = 300
    y, anchor = rng.normal(size=(t, 7, 3)), rng.normal(size=(t, 7, 3))
    w = rng.uniform(0, 1, (t, 7)) * (rng.random((t, 7)) > 0.2)
    gram = smoothing_weight(5.0, FPS) * second_difference_gram(t)
    monkeypatch.setattr("mocapbench.methods._ik_kernels.joint_part", lambda n_frames: 1)
    out = []
    for threads in ("1", "2", "3"):
        monkeypatch.setenv("MOCAPBENCH_THREADS", threads)
        out.append(kernels.tracks_compiled(gram, y, w, anchor, 1e-6))
    assert np.array_equal(out[0], out[1]) and np.array_equal(out[0], out[2])
    w = rng.uniform(0.5, 1.0, (t, 7))
    w[:, 6] = 0.0  # no data, no anchor, no smoothing: only the last joint's system is singular
    with pytest.raises(np.linalg.LinAlgError, match="joint 6"):
        kernels.tracks_compiled(0.0 * gram, y, w, y, 0.0)


def test_a_track_that_is_not_positive_definite_is_refused_by_both_paths(monkeypatch):
    kernels = _track_kernels()
    y, w = np.ones((6, 2, 3)), np.ones((6, 2))
    w[:, 1] = 0.0  # no data, no anchor, no smoothing: a singular system
    with pytest.raises(np.linalg.LinAlgError, match="joint 1"):
        kernels.tracks_compiled(0.0 * second_difference_gram(6), y, w, y, 0.0)
    monkeypatch.setattr("mocapbench.methods.ik.load", lambda name: None)
    monkeypatch.setattr("mocapbench.methods.ik.loaded", lambda name: None)
    with pytest.raises(np.linalg.LinAlgError):
        temporal_track(y, w, y, 0.0, anchor_weight=0.0)


def test_robust_weights_known_values():
    r = np.array([0.0, 0.01, 0.02, 0.04])
    np.testing.assert_allclose(robust_weights(r, 0.02, "huber"), [1.0, 1.0, 1.0, 0.5])
    np.testing.assert_allclose(robust_weights(r, 0.02, "cauchy"), [1.0, 0.8, 0.5, 0.2])
    np.testing.assert_allclose(robust_weights(r, 0.02, "geman-mcclure"), [1.0, 0.64, 0.25, 0.04])
    np.testing.assert_allclose(robust_weights(r, 0.02, "l2"), 1.0)
    with pytest.raises(InputError):
        robust_weights(r, 0.02, "tukey")


# -- IK on clean and noisy motion ------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clean_toy_clip_comes_back_exactly(seed):
    clip = toy_clip(seed)
    y = rel(clip)
    rot, pos = solve_ik(y, np.ones(y.shape[:2], bool), clip.skeleton, cutoff_hz=None)
    assert np.abs(pos - y).max() < 1e-6
    np.testing.assert_allclose(bone_lengths(pos, clip.skeleton), np.broadcast_to(clip.skeleton.bone_lengths[clip.skeleton.bones],
                                                                                 (len(y), 8)), rtol=0, atol=1e-12)
    # With the temporal track on, clean motion still comes back closely (the track is a prior).
    _, pos_t = solve_ik(y, np.ones(y.shape[:2], bool), clip.skeleton)
    assert np.abs(pos_t - y).max() < 0.01


def test_clean_synthetic_21_joint_clip_comes_back_exactly():
    clip = synthetic_clip()
    y = rel(clip)
    _, pos = solve_ik(y, np.ones(y.shape[:2], bool), clip.skeleton, cutoff_hz=None)
    assert np.abs(pos - y).max() < 1e-6


def test_clean_shared_clip_comes_back_exactly(bandai_files):
    from mocapbench.datasets import bvh as bvhfile
    from mocapbench.datasets.bvh_dataset import clip_from_bvh

    clip = clip_from_bvh(bvhfile.load(bandai_files[0]), scale=0.01)
    y = rel(clip)
    _, pos = solve_ik(y, np.ones(y.shape[:2], bool), clip.skeleton, cutoff_hz=None)
    assert np.abs(pos - y).max() < 1e-6
    lengths = bone_lengths(pos, clip.skeleton)
    np.testing.assert_allclose(lengths, np.broadcast_to(clip.skeleton.bone_lengths[clip.skeleton.bones], lengths.shape),
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize("cutoff", [None, 5.0])
def test_bone_lengths_are_canonical_on_noisy_input_and_fk_reproduces_positions(cutoff):
    clean, noisy, mask = toy_sample(0)
    sk = toy_skeleton()
    rot, pos = solve_ik(noisy, mask, sk, cutoff_hz=cutoff)
    lengths = bone_lengths(pos, sk)
    np.testing.assert_allclose(lengths, np.broadcast_to(sk.bone_lengths[sk.bones], lengths.shape), rtol=0, atol=1e-12)
    _, fk = solver.forward_kinematics(rot, solver.Topology.of(sk))
    np.testing.assert_allclose(fk, pos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12)
    assert np.all(np.abs(np.linalg.det(rot) - 1.0) < 1e-12)
    leaves = [2, 4, 6, 7, 8]
    np.testing.assert_array_equal(rot[:, leaves], np.broadcast_to(np.eye(3), rot[:, leaves].shape))
    np.testing.assert_array_equal(pos[:, sk.root], 0.0)


def test_init_rotations_supply_the_twist_positions_cannot_tell():
    sk = synthetic_clip(1.0).skeleton
    local, y = random_pose_clip(sk)
    mask = np.ones(y.shape[:2], bool)
    rot, pos = solve_ik(y, mask, sk, init_rotations=local, cutoff_hz=None)
    np.testing.assert_allclose(rot, local, atol=1e-9)
    np.testing.assert_allclose(pos, y, atol=1e-9)
    rot0, pos0 = solve_ik(y, mask, sk, cutoff_hz=None)
    np.testing.assert_allclose(pos0, y, atol=1e-6)
    assert np.abs(rot0 - local).max() > 0.1  # without them the twist is the swing start's, not the truth


def test_a_burst_on_a_joint_the_body_pins_down_is_rejected():
    """Arm_L's place follows from its parent's rotation, which Head and Arm_R fix."""
    clip = toy_clip(7)
    y = rel(clip)
    noisy = y.copy()
    noisy[40:55, 3] += np.random.default_rng(1).normal(0, 0.1, (15, 3))
    burst = np.sqrt(((noisy - y)[40:55, 3] ** 2).sum(-1).mean())
    assert 0.12 < burst < 0.2
    for cutoff in (None, 5.0):
        _, pos = solve_ik(noisy, np.ones(y.shape[:2], bool), clip.skeleton, cutoff_hz=cutoff)
        err = np.sqrt(((pos - y)[40:55, 3] ** 2).sum(-1).mean())
        assert err < 0.1 * burst, (cutoff, err, burst)  # measured 0.005 (per-frame) and 0.008 m


def test_a_burst_on_an_elbow_is_damped_by_the_track():
    """An elbow's swivel about the shoulder-hand line is not pinned by the body; the temporal
    track supplies it."""
    clip = synthetic_clip()
    y = rel(clip)
    j = clip.skeleton.names.index("LowerArm_L")
    noisy = y.copy()
    noisy[100:115, j] += np.random.default_rng(1).normal(0, 0.1, (15, 3))
    burst = np.sqrt(((noisy - y)[100:115, j] ** 2).sum(-1).mean())
    _, pos = solve_ik(noisy, np.ones(y.shape[:2], bool), clip.skeleton)
    err = np.sqrt(((pos - y)[100:115, j] ** 2).sum(-1).mean())
    assert err < 0.4 * burst  # measured 0.036 m against 0.158 m


def test_unobserved_values_never_matter():
    clean, noisy, mask = toy_sample(5)
    sk = toy_skeleton()
    a = solve_ik_full(noisy, mask, sk)
    other = noisy.copy()
    other[~mask] = np.random.default_rng(0).normal(0, 5.0, (int((~mask).sum()), 3))
    b = solve_ik_full(other, mask, sk)
    for key in ("rotations", "positions", "weights"):
        np.testing.assert_array_equal(a[key], b[key])
    assert np.all(a["weights"][~mask] == 0.0) and np.all(a["weights"][:, sk.root] == 0.0)


# -- the method ------------------------------------------------------------------------------------
def test_ik_passes_the_conformance_check():
    check_method("ik")


def test_chain_with_ik_passes_the_conformance_check():
    """``linear-fill+ik``: ik as a later stage sees the earlier output with a full mask."""
    chain = create_method("linear-fill+ik", **{"ik.scale": 0.02, "ik.cutoff_hz": 5.0})
    assert check_method(chain) == ["check_causal"]  # offline: the causality check does not apply
    clean, noisy, mask = toy_sample(0)
    out = chain.denoise_full(noisy, mask, toy_skeleton(), FPS)
    assert set(out) == {"positions", "rotations", "weights"}
    lengths = bone_lengths(out["positions"], toy_skeleton())
    np.testing.assert_allclose(lengths, np.broadcast_to(toy_skeleton().bone_lengths[1:], lengths.shape), atol=1e-12)


def test_chain_params_roundtrip():
    chain = create_method("linear-fill+ik")
    check_params_roundtrip(chain)
    chain.set_params(**{"ik.scale": 0.05})
    assert chain.stages[1].scale == 0.05 and chain.get_params()["ik.scale"] == 0.05


def test_ik_beats_identity_and_linear_fill_on_toy_noise():
    ik = IK()
    for seed in range(3):
        clean, noisy, mask = toy_sample(seed)
        out = ik.denoise(noisy, mask, toy_skeleton(), FPS)
        identity = _mse(clean, np.where(mask[..., None], noisy, 0.0))
        fill = _mse(clean, create_method("linear-fill").denoise(noisy, mask, toy_skeleton(), FPS))
        assert _mse(clean, out) < identity / 50  # measured about 1/300
        assert _mse(clean, out) < fill


def test_denoise_full_and_the_root_row():
    clean, noisy, mask = toy_sample(4)
    mask[30:40, 0] = False
    noisy[30:40, 0] = 0.0
    sk = toy_skeleton()
    out = IK(root="fill").denoise_full(noisy, mask, sk, FPS)
    assert out["positions"].shape == noisy.shape and out["rotations"].shape == noisy.shape[:2] + (3, 3)
    assert out["weights"].shape == mask.shape
    row = out["positions"][:, 0]
    np.testing.assert_array_equal(row[mask[:, 0]], noisy[mask[:, 0], 0])  # passed through
    t = np.arange(len(row))
    seen = mask[:, 0]
    np.testing.assert_allclose(row[30:40, 1], np.interp(t[30:40], t[seen], noisy[seen, 0, 1]))
    # The "track" mode smooths the row robustly instead, and ignores unobserved values.
    spiky = clean[:, 0].copy()
    spiky[50] += 0.5
    tracked = root_row(spiky, np.ones(len(spiky), bool), "track")
    assert abs(tracked[50, 0] - clean[50, 0, 0]) < 0.05 * 0.5
    with pytest.raises(InputError):
        root_row(spiky, np.ones(len(spiky), bool), "smooth")


def test_tuner_chooses_scale_and_cutoff_from_the_search_space():
    train = [toy_clip(s, name=f"train{s}") for s in range(2)]
    val = [toy_clip(10, name="val0")]
    m = tune(IK(), train, val, noise="paper", seed=0)
    assert m.scale in IK.search_space["scale"] and m.cutoff_hz in IK.search_space["cutoff_hz"]
    again = tune(IK(), train, val, noise="paper", seed=0)
    assert (again.scale, again.cutoff_hz) == (m.scale, m.cutoff_hz)
    untuned = tune(IK(), train, [], noise="paper")
    assert (untuned.scale, untuned.cutoff_hz) == (0.02, 5.0)  # param_defaults
    with pytest.raises(RegistryError):
        tune(IK(scale=None), train, val, noise="no-such-noise")  # an unknown noise is an error, as for every method


def test_bad_input_raises_input_error():
    sk = toy_skeleton()
    clean, noisy, mask = toy_sample(0)
    with pytest.raises(InputError):
        solve_ik(noisy[:, :5], mask[:, :5], sk)
    with pytest.raises(InputError):
        solve_ik(noisy, mask[:10], sk)
    with pytest.raises(InputError):
        solve_ik(noisy, mask, sk, init_rotations=np.zeros((3, 3)))
    bad = noisy.copy()
    bad[mask] = np.nan
    with pytest.raises(InputError):
        solve_ik(bad, mask, sk)
    with pytest.raises(InputError):
        solve_ik(noisy, mask, sk, loss="tukey")
    rot, pos = solve_ik(noisy[:0], mask[:0], sk)
    assert rot.shape == (0, 9, 3, 3) and pos.shape == (0, 9, 3)


def test_the_finite_check_sees_one_bad_observed_value_and_no_unobserved_one():
    from mocapbench.methods.ik import _check_inputs

    sk = toy_skeleton()
    clean, noisy, mask = toy_sample(0)
    t, j = np.argwhere(mask)[7]
    for value in (np.inf, -np.inf, np.nan):
        bad = noisy.copy()
        bad[t, j, 1] = value
        with pytest.raises(InputError, match="NaN or inf"):
            _check_inputs(bad, mask, sk, None)
        unseen = noisy.copy()
        unseen[~mask] = value
        _check_inputs(unseen, mask, sk, None)
    huge = noisy.copy()
    huge[t, j] = 1e308  # finite values whose row sum overflows: not refused
    _check_inputs(huge, mask, sk, None)


@pytest.mark.parametrize("kappa", [0.0, 4.0])
def test_the_compiled_targets_are_numpys_to_the_bit(kappa):
    kernels = kernels_or_skip(solver.KERNELS)
    rng = np.random.default_rng(6)
    w = rng.uniform(0.0, 1.0, (400, 7))
    w[rng.random(w.shape) < 0.2] = 0.0  # with kappa 0 these take the track alone
    y, track = rng.normal(size=(400, 7, 3)), rng.normal(size=(400, 7, 3))
    got, total = kernels.blend_targets_compiled(w, y, track, kappa)
    a = w + kappa
    want = (w[..., None] * y + kappa * track) / np.maximum(a, 1e-300)[..., None]
    want[a <= 1e-12] = track[a <= 1e-12]
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(total, a)


def test_temporal_scale_is_the_nanmedian_of_the_observed_frames():
    rng = np.random.default_rng(2)
    for n in (5, 599, 600, 1001):  # np.nanmedian switches methods at 600
        rt2 = rng.random((n, 4)) ** 3
        mask = rng.random((n, 4)) < 0.7
        mask[:, 3] = False  # never observed: the floor
        r = np.where(mask, np.sqrt(rt2), np.nan)
        with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
            med = np.nan_to_num(np.nanmedian(r, axis=0))
        np.testing.assert_array_equal(temporal_scale(rt2, mask, 1e-3), np.maximum(1e-3, 4.0 * 1.4826 * med))
        assert temporal_scale(rt2, mask, 1e-3)[3] == 1e-3


def test_on_shared_clips_with_the_thesis_noise_ik_far_beats_linear_fill(bandai_files):
    from mocapbench.datasets import bvh as bvhfile
    from mocapbench.datasets.bvh_dataset import clip_from_bvh
    from mocapbench.noise import corrupt

    ik, fill = IK(), create_method("linear-fill")
    for path in bandai_files[:2]:
        clip = clip_from_bvh(bvhfile.load(path), scale=0.01)
        s = corrupt(clip, "paper", seed=3)
        out = ik.denoise(s.noisy, s.mask, clip.skeleton, clip.fps)
        lengths = bone_lengths(out, clip.skeleton)
        np.testing.assert_allclose(lengths, np.broadcast_to(clip.skeleton.bone_lengths[clip.skeleton.bones], lengths.shape),
                                   rtol=0, atol=1e-12)
        # measured on validation clips: 0.026 against 0.219 (identity: 0.68)
        assert _mse(s.clean, out) < 0.25 * _mse(s.clean, fill.denoise(s.noisy, s.mask, clip.skeleton, clip.fps))
