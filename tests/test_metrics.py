"""Metrics: hand-worked values, a slow float64 loop reference, invariances, the calling convention."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocapbench.datasets.skeleton import Skeleton
from mocapbench.errors import InputError
from mocapbench.metrics import (
    METRICS,
    accel,
    ble,
    grad,
    grad_ratio,
    metric_info,
    mpjpe,
    mpjpe_worst1,
    mse,
    pa_mpjpe,
    register_metric,
    score,
)
from mocapbench.metrics import core
from mocapbench.registry import Registry, RegistryError

ALL = ["accel", "ble", "drift_final", "drift_max", "grad", "grad_ratio", "lag", "mpjpe", "mpjpe_worst1", "mse",
       "pa_mpjpe", "peak_speed", "wmpjpe"]


def chain_skeleton(n: int = 3) -> Skeleton:
    parents = np.arange(-1, n - 1)
    offsets = np.zeros((n, 3))
    offsets[1:, 1] = 0.3
    return Skeleton(tuple(f"j{i}" for i in range(n)), parents, offsets, root=0)


def tree_skeleton() -> Skeleton:
    # Hips - Spine - Head, Spine - Arm_L - Hand_L, Hips - Leg_L, Hips - Leg_R
    names = ("Hips", "Spine", "Head", "Arm_L", "Hand_L", "Leg_L", "Leg_R")
    parents = np.array([-1, 0, 1, 1, 3, 0, 0])
    offsets = np.array([[0, 0, 0], [0, .3, 0], [0, .25, 0], [.2, 0, 0], [.25, 0, 0], [.1, -.45, 0], [-.1, -.45, 0]])
    return Skeleton(names, parents, offsets, root=0)


def random_pair(seed: int, t: int = 40, j: int = 7):
    rng = np.random.default_rng(seed)
    a = rng.normal(0, 0.3, (t, j, 3))
    b = a + rng.normal(0, 0.02, (t, j, 3))
    return a, b


# -- values worked by hand -----------------------------------------------------------------
def test_mse_by_hand():
    y = np.zeros((2, 2, 3))
    p = np.zeros((2, 2, 3))
    p[0, 0] = [1, 0, 0]  # the root's displacement row counts: 1^2
    p[0, 1] = [0, 2, 0]  # 2^2 -> frame 0: 1 + 4 = 5
    p[1, 1] = [0, 0, 3]  # frame 1: 3^2 = 9
    assert mse(y, p) == pytest.approx((5 + 9) / 2, rel=1e-15)  # = 7


def test_ble_by_hand_root_relative():
    # chain root(0) -> 1 -> 2; root row is a displacement and is ignored with root=0
    y = np.zeros((2, 3, 3))
    y[:, 0] = [5, 5, 5]
    y[:, 1] = [0, 1, 0]  # bone 0-1: |(0,1,0) - origin| = 1
    y[:, 2] = [0, 1, 1]  # bone 1-2: |(0,0,1)| = 1
    p = y.copy()
    p[:, 0] = [9, -9, 9]  # a different root displacement changes nothing
    p[0, 1] = [0, 2, 0]  # frame 0: bone 0-1 length 2 -> (1-2)^2 = 1
    p[0, 2] = [0, 2, 0]  # frame 0: bone 1-2 length 0 -> (1-0)^2 = 1
    # frame 1 is exact. mean over frames: bone 0-1: 0.5, bone 1-2: 0.5; sum = 1.0
    assert ble(y, p, parents=[-1, 0, 1], root=0) == pytest.approx(1.0, rel=1e-15)


def test_ble_by_hand_world_positions():
    # root=None: every row is a position, the bone from the root starts at the root's row
    y = np.array([[[1, 1, 1], [4, 5, 1], [4, 5, 13]]], dtype=float)  # lengths 5 and 12
    p = np.array([[[1, 1, 1], [7, 9, 1], [7, 9, 1]]], dtype=float)  # lengths 10 and 0
    # (5-10)^2 + (12-0)^2 = 25 + 144 = 169
    assert ble(y, p, parents=[-1, 0, 1]) == pytest.approx(169.0, rel=1e-15)
    # the same arrays read root-relative: bone 0-1 is now |(4,5,1)| vs |(7,9,1)|
    expected = (math.sqrt(42) - math.sqrt(131)) ** 2 + 144
    assert ble(y, p, parents=[-1, 0, 1], root=0) == pytest.approx(expected, rel=1e-14)


def test_grad_and_ratio_by_hand():
    y = np.zeros((3, 1, 3))
    y[:, 0, 0] = [0, 1, 3]  # g_true = [|1-0|, |3-1|] = [1, 2]
    p = np.zeros((3, 1, 3))
    p[1, 0] = [1, -1, 0]  # g_pred_1 = |1| + |-1| = 2
    p[2, 0] = [1, -1, 0]  # g_pred_2 = 0
    # |g_pred - g_true| = [|2-1|, |0-2|] = [1, 2] -> mean 1.5
    assert grad(y, p) == pytest.approx(1.5, rel=1e-15)
    # mean(g_pred) / mean(g_true) = 1 / 1.5
    assert grad_ratio(y, p) == pytest.approx(2 / 3, rel=1e-15)


def test_mpjpe_and_worst_by_hand():
    y = np.zeros((2, 3, 3))
    p = np.zeros((2, 3, 3))
    p[0, 0] = [100, 0, 0]  # the root row is excluded
    p[0, 1] = [0.003, 0.004, 0]  # 5 mm
    p[0, 2] = [0, 0, 0.001]  # 1 mm
    p[1, 2] = [0, 0.012, 0.005]  # 13 mm; joint 1 of frame 1 exact: 0 mm
    assert mpjpe(y, p, root=0) == pytest.approx((5 + 1 + 0 + 13) / 4, rel=1e-12)  # 4.75
    # per-frame MPJPE: (5+1)/2 = 3 and (0+13)/2 = 6.5; 1% of 2 frames rounds to one frame
    assert mpjpe_worst1(y, p, root=0) == pytest.approx(6.5, rel=1e-12)


def test_mpjpe_worst1_takes_one_percent():
    # 300 frames -> worst 3 frames. Per-frame errors 1 mm, except 10, 20, 30, 40 mm on four frames.
    y = np.zeros((300, 2, 3))
    p = np.zeros((300, 2, 3))
    p[:, 1, 0] = 0.001
    p[[5, 50, 150, 250], 1, 0] = [0.010, 0.020, 0.030, 0.040]
    assert mpjpe_worst1(y, p) == pytest.approx((20 + 30 + 40) / 3, rel=1e-12)  # = 30
    # 99 frames: floor(0.99) = 0, so the single worst frame
    assert mpjpe_worst1(y[:99], p[:99]) == pytest.approx(20.0, rel=1e-12)


def test_pa_mpjpe_by_hand():
    # Target (non-root joints): a square (+-1, 0, 0), (0, +-1, 0). Prediction: the y-pair
    # squashed to +-0.5. Centroids are both 0; H = Y0^T X0 = diag(2, 1, 0) so R = I, and
    # s = trace(S) / |Y0|^2 = 3 / 2.5 = 1.2. Aligned: (+-1.2, 0, 0), (0, +-0.6, 0);
    # errors 0.2, 0.2, 0.4, 0.4 m -> mean 0.3 m = 300 mm.
    y = np.zeros((1, 5, 3))
    y[0, 1:] = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]]
    p = y.copy()
    p[0, 3:] = [[0, 0.5, 0], [0, -0.5, 0]]
    p[0, 0] = [3, 2, 1]  # the root row is excluded
    assert pa_mpjpe(y, p) == pytest.approx(300.0, rel=1e-12)
    # plain MPJPE of the same: errors 0, 0, 0.5, 0.5 -> 250 mm
    assert mpjpe(y, p) == pytest.approx(250.0, rel=1e-12)


def test_accel_by_hand():
    y = np.zeros((4, 2, 3))
    p = np.zeros((4, 2, 3))
    p[:, 0] = np.random.default_rng(0).normal(size=(4, 3))  # root row excluded
    p[1, 1, 0] = 0.001  # x of joint 1: 0, 1, 0, 0 mm
    # second differences: x2 - 2 x1 + x0 = -2 mm; x3 - 2 x2 + x1 = +1 mm -> mean of norms 1.5
    assert accel(y, p) == pytest.approx(1.5, rel=1e-12)


# -- a slow float64 loop reference -----------------------------------------------------------
def ref_mse(a, b):
    total = 0.0
    for t in range(a.shape[0]):
        for j in range(a.shape[1]):
            for c in range(3):
                total += (a[t, j, c] - b[t, j, c]) ** 2
    return total / a.shape[0]


def ref_ble(a, b, parents, root):
    def length(x, t, j):
        p = parents[j]
        start = np.zeros(3) if (root is not None and p == root) else x[t, p]
        return math.sqrt(sum((x[t, j, c] - start[c]) ** 2 for c in range(3)))

    total = 0.0
    for j in range(a.shape[1]):
        if parents[j] < 0:
            continue
        s = sum((length(a, t, j) - length(b, t, j)) ** 2 for t in range(a.shape[0]))
        total += s / a.shape[0]
    return total


def ref_grads(x):
    return [sum(abs(x[t, j, c] - x[t - 1, j, c]) for j in range(x.shape[1]) for c in range(3)) for t in range(1, x.shape[0])]


def ref_grad(a, b):
    ga, gb = ref_grads(a), ref_grads(b)
    return sum(abs(p - q) for p, q in zip(gb, ga)) / len(ga)


def ref_grad_ratio(a, b):
    ga, gb = ref_grads(a), ref_grads(b)
    return (sum(gb) / len(gb)) / (sum(ga) / len(ga))


def ref_frame_errors(a, b, root):
    out = []
    for t in range(a.shape[0]):
        errs = [math.dist(a[t, j], b[t, j]) for j in range(a.shape[1]) if j != root]
        out.append(errs)
    return out


def ref_mpjpe(a, b, root):
    errs = ref_frame_errors(a, b, root)
    return 1000 * sum(sum(e) for e in errs) / sum(len(e) for e in errs)


def ref_worst1(a, b, root):
    per = sorted((1000 * sum(e) / len(e) for e in ref_frame_errors(a, b, root)), reverse=True)
    k = max(1, len(per) // 100)
    return sum(per[:k]) / k


def ref_pa_mpjpe(a, b, root):
    # An independent route: scipy's Kabsch (proper rotation) then the least-squares scale.
    keep = [j for j in range(a.shape[1]) if j != root]
    total, n = 0.0, 0
    for t in range(a.shape[0]):
        x, y = a[t, keep], b[t, keep]
        x0, y0 = x - x.mean(axis=0), y - y.mean(axis=0)
        rot, _ = Rotation.align_vectors(x0, y0)
        ry = rot.apply(y0)
        s = float(np.sum(x0 * ry)) / float(np.sum(y0 * y0))
        for i in range(len(keep)):
            total += math.dist(s * ry[i] + x.mean(axis=0), x[i])
            n += 1
    return 1000 * total / n


def ref_accel(a, b, root):
    total, n = 0.0, 0
    for t in range(1, a.shape[0] - 1):
        for j in range(a.shape[1]):
            if j == root:
                continue
            acc_a = a[t + 1, j] - 2 * a[t, j] + a[t - 1, j]
            acc_b = b[t + 1, j] - 2 * b[t, j] + b[t - 1, j]
            total += math.dist(acc_a, acc_b)
            n += 1
    return 1000 * total / n


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_loop_reference(seed):
    skel = tree_skeleton()
    a, b = random_pair(seed, t=40 + seed * 150, j=skel.n_joints)  # 40, 190, 340 frames
    parents = skel.parents.tolist()
    expected = {
        "mse": ref_mse(a, b),
        "ble": ref_ble(a, b, parents, 0),
        "grad": ref_grad(a, b),
        "grad_ratio": ref_grad_ratio(a, b),
        "mpjpe": ref_mpjpe(a, b, 0),
        "pa_mpjpe": ref_pa_mpjpe(a, b, 0),
        "accel": ref_accel(a, b, 0),
        "mpjpe_worst1": ref_worst1(a, b, 0),
    }
    got = score(a, b, skel, names=list(expected))  # the world metrics have their own loop references
    assert set(got) == set(expected)
    for name, value in expected.items():
        assert got[name] == pytest.approx(value, rel=1e-10), name
    assert ble(a, b, parents) == pytest.approx(ref_ble(a, b, parents, None), rel=1e-10)


def test_a_root_inside_the_joint_order_matches_the_loop_reference():
    """The root need not be a clip's first joint: here joint 3 of a tree rooted there."""
    parents = [3, 0, 1, -1, 3, 4, 3]
    a, b = random_pair(7, t=60, j=len(parents))
    assert mpjpe(a, b, 3) == pytest.approx(ref_mpjpe(a, b, 3), rel=1e-10)
    assert mpjpe_worst1(a, b, 3) == pytest.approx(ref_worst1(a, b, 3), rel=1e-10)
    assert pa_mpjpe(a, b, 3) == pytest.approx(ref_pa_mpjpe(a, b, 3), rel=1e-10)
    assert accel(a, b, 3) == pytest.approx(ref_accel(a, b, 3), rel=1e-10)
    assert ble(a, b, parents, 3) == pytest.approx(ref_ble(a, b, parents, 3), rel=1e-10)
    last = [1, 2, 6, 6, 3, 6, -1]  # and the last joint
    assert ble(a, b, last, 6) == pytest.approx(ref_ble(a, b, last, 6), rel=1e-10)
    assert mpjpe(a, b, 6) == pytest.approx(ref_mpjpe(a, b, 6), rel=1e-10)


def test_compiled_pa_mpjpe_is_the_numpy_alignment(monkeypatch):
    """The compiled loop (a Jacobi SVD per frame) against numpy's batched LAPACK SVD: random
    frames, mirrored ones (the reflection refused), one whose points all coincide (scale 0)
    and one with the prediction scaled and turned (error zero)."""
    pytest.importorskip("numba")
    a, b = random_pair(3, t=120, j=9)
    b[10] = a[10] * np.array([-1.0, 1.0, 1.0])  # a mirror image
    b[11] = 0.25  # every point in one place
    b[12] = 2.0 * a[12] @ Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix()
    compiled = pa_mpjpe(a, b, 0)
    monkeypatch.setenv("MOCAPBENCH_NUMBA", "0")
    assert compiled == pytest.approx(pa_mpjpe(a, b, 0), rel=1e-12)
    monkeypatch.delenv("MOCAPBENCH_NUMBA")
    a, b = np.delete(a, 11, axis=0), np.delete(b, 11, axis=0)  # scipy's reference needs a spread
    assert pa_mpjpe(a, b, 0) == pytest.approx(ref_pa_mpjpe(a, b, 0), rel=1e-10)


def test_lengths_are_numpys_norm_to_the_bit():
    rng = np.random.default_rng(5)
    for scale in (1e-150, 1e-6, 1.0, 1e6, 1e150):
        v = rng.normal(0, scale, (50, 7, 3))
        v[0, 0] = 0.0
        assert np.array_equal(core.lengths(v), np.linalg.norm(v, axis=-1))
    assert core.lengths(np.array([3.0, 4.0, 12.0])) == 13.0


# -- invariances -----------------------------------------------------------------------------
def random_rotations(t, seed):
    return Rotation.random(t, random_state=seed).as_matrix()  # (T, 3, 3)


def test_pa_mpjpe_invariant_to_similarity_of_prediction():
    a, b = random_pair(3, t=60)
    base = pa_mpjpe(a, b)
    assert base > 1.0  # a real error, not a trivial zero
    rng = np.random.default_rng(4)
    rot = random_rotations(60, 5)
    scale = rng.uniform(0.5, 2.0, size=(60, 1, 1))
    shift = rng.normal(0, 1.0, size=(60, 1, 3))
    moved = scale * np.einsum("tij,tkj->tki", rot, b) + shift  # per frame a different transform
    assert pa_mpjpe(a, moved) == pytest.approx(base, rel=1e-9)
    # ... and a prediction that is exactly a similarity of the truth scores zero
    exact = scale * np.einsum("tij,tkj->tki", rot, a) + shift
    assert pa_mpjpe(a, exact) == pytest.approx(0.0, abs=1e-9)
    assert mpjpe(a, exact) > 10.0


def test_pa_mpjpe_allows_no_reflection():
    # A chiral (non-planar) point set and its mirror image: a reflection would align them
    # exactly; a rotation cannot.
    y = np.zeros((1, 5, 3))
    y[0, 1:] = [[1, 0, 0], [0, 2, 0], [0, 0, 3], [1, 1, 1]]
    p = y * np.array([-1.0, 1.0, 1.0])
    assert pa_mpjpe(y, p) > 100.0


def test_identical_arrays_score_zero():
    a, _ = random_pair(6)
    s = score(a, a.copy(), tree_skeleton())
    for name in ALL:
        if metric_info(name)["better"] == "lower":
            assert s[name] == pytest.approx(0.0, abs=1e-9), name
    assert s["grad_ratio"] == pytest.approx(1.0, rel=1e-15)
    assert mpjpe(a, a) == 0.0


def test_ble_zero_for_rigid_rotation_about_root():
    a, _ = random_pair(7, t=50)
    rot = random_rotations(50, 8)
    rotated = np.einsum("tij,tkj->tki", rot, a)  # every row rotated about the root (origin)
    rotated[:, 0] = np.random.default_rng(9).normal(size=(50, 3))  # root displacement: any
    skel = tree_skeleton()
    assert ble(a, rotated, skel.parents, root=0) == pytest.approx(0.0, abs=1e-20)
    assert mpjpe(a, rotated) > 10.0  # while the positions really differ


def test_ble_sees_a_bone_from_the_root():
    # only the bone root->Spine changes length; with root=0 the root row is the origin
    a, _ = random_pair(10, t=5)
    b = a.copy()
    b[:, 1] *= 1.1
    b[:, 2] += b[:, 1] - a[:, 1]  # keep Spine->Head and Spine->Arm_L unchanged
    b[:, 3] += b[:, 1] - a[:, 1]
    b[:, 4] += b[:, 1] - a[:, 1]
    expected = np.mean((0.1 * np.linalg.norm(a[:, 1], axis=1)) ** 2)
    assert ble(a, b, tree_skeleton().parents, root=0) == pytest.approx(expected, rel=1e-10)


def test_mpjpe_and_accel_ignore_root_row_mse_and_grad_do_not():
    a, b = random_pair(11)
    c = b.copy()
    c[:, 0] += np.random.default_rng(12).normal(0, 0.1, (a.shape[0], 3))
    for f in (mpjpe, pa_mpjpe, accel, mpjpe_worst1):
        assert f(a, c) == pytest.approx(f(a, b), rel=1e-12), f.__name__
    assert mse(a, c) > mse(a, b)
    assert grad(a, c) != pytest.approx(grad(a, b), rel=1e-3)


def test_grad_ratio_reads_smoothing():
    t = np.arange(200) / 30.0
    a = np.zeros((200, 2, 3))
    a[:, 1, 0] = np.sin(2 * np.pi * t)
    jumpy = a + np.random.default_rng(13).normal(0, 0.01, a.shape)
    assert grad_ratio(a, jumpy) > 1.0
    assert grad_ratio(a, 0.5 * a) == pytest.approx(0.5, rel=1e-12)  # half the motion


# -- the calling convention, the registry and bad input --------------------------------------
def test_registered_names_and_metadata():
    assert METRICS.list() == ALL
    for name in ALL:
        info = metric_info(name)
        assert info["better"] in ("lower", "one", "zero")
        assert info["unit"] and info["doc"]
        assert "\n" not in info["doc"]
    assert metric_info("grad_ratio")["better"] == "one"
    assert metric_info("mse")["unit"] == "m^2"
    assert metric_info("mpjpe")["unit"] == "mm"
    assert metric_info("ble")["needs"] == ("parents", "root")
    assert metric_info("mse")["needs"] == ()


def test_score_passes_needs_from_the_skeleton(monkeypatch):
    fresh = Registry("metric")
    monkeypatch.setattr(core, "METRICS", fresh)
    seen = {}

    def probe(y_true, y_pred, n_joints, root):
        seen.update(n_joints=n_joints, root=root)
        return 42

    register_metric("probe", better="higher", unit="1", needs=("n_joints", "root"))(probe)
    out = score(np.zeros((2, 7, 3)), np.ones((2, 7, 3)), tree_skeleton())
    assert out == {"probe": 42.0} and isinstance(out["probe"], float)
    assert seen == {"n_joints": 7, "root": 0}


def test_score_selects_names_and_wildcards():
    a, b = random_pair(14)
    skel = tree_skeleton()
    assert list(score(a, b, skel, names=["mse", "ble"])) == ["mse", "ble"]
    assert list(score(a, b, skel, names="mpjpe*")) == ["mpjpe", "mpjpe_worst1"]
    assert score(a, b, skel, names="mse")["mse"] == mse(a, b)
    with pytest.raises(RegistryError, match="unknown metric 'msee'"):
        score(a, b, skel, names=["msee"])


def test_bad_input_raises_input_error():
    a = np.zeros((5, 3, 3))
    with pytest.raises(InputError, match="must match"):
        mse(a, np.zeros((5, 4, 3)))
    with pytest.raises(InputError, match=r"\(T, J, 3\)"):
        mpjpe(np.zeros((5, 3)), np.zeros((5, 3)))
    with pytest.raises(InputError, match="no frames"):
        grad(np.zeros((0, 3, 3)), np.zeros((0, 3, 3)))
    with pytest.raises(InputError, match="parents"):
        ble(a, a, parents=[-1, 0])
    with pytest.raises(InputError, match="skeleton"):
        score(a, a, tree_skeleton())
    with pytest.raises(ValueError, match="better"):
        register_metric("bad", better="smaller", unit="m")


def test_too_few_frames_give_nan_not_an_error():
    a, b = random_pair(15, t=2)
    assert math.isnan(accel(a, b))
    assert math.isnan(grad(a[:1], b[:1])) and math.isnan(grad_ratio(a[:1], b[:1]))
    assert math.isfinite(grad(a, b)) and math.isfinite(mpjpe(a[:1], b[:1]))
    still = np.zeros((3, 2, 3))
    assert math.isnan(grad_ratio(still, still))
    assert grad_ratio(still, still + np.arange(3)[:, None, None]) == math.inf
