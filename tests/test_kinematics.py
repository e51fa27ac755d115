"""Euler angles and forward kinematics: known answers, scipy as a reference, and the
vectorized FK against the plain float64 loop (synthetic, CMU-style and shared data)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocapbench.datasets import bvh
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.datasets.kinematics import (
    axis_rotation,
    euler_to_matrix,
    forward_kinematics,
    matrix_to_euler,
)
from mocapbench.testing.kinematics import forward_kinematics_reference

TAIT_BRYAN = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]
PROPER = ["XYX", "XZX", "YXY", "YZY", "ZXZ", "ZYZ"]
ALL_ORDERS = TAIT_BRYAN + PROPER
X, Y, Z = np.eye(3)


# -- euler_to_matrix: worked by hand ------------------------------------------
def test_90_degrees_about_each_axis():
    np.testing.assert_allclose(euler_to_matrix([90, 0, 0], "ZXY") @ X, Y, atol=1e-15)  # Rz: x -> y
    np.testing.assert_allclose(euler_to_matrix([90, 0, 0], "ZXY") @ Y, -X, atol=1e-15)
    np.testing.assert_allclose(euler_to_matrix([0, 90, 0], "ZXY") @ Y, Z, atol=1e-15)  # Rx: y -> z
    np.testing.assert_allclose(euler_to_matrix([0, 0, 90], "ZXY") @ Z, X, atol=1e-15)  # Ry: z -> x
    np.testing.assert_allclose(axis_rotation("y", 90) @ X, -Z, atol=1e-15)


def test_order_is_the_channel_order_as_written():
    # "ZXY" with Z=90, X=90: R = Rz(90) @ Rx(90). x: Rx keeps x, Rz sends it to y.
    # y: Rx sends y to z, Rz keeps z. z: Rx sends z to -y, Rz sends -y to x.
    R = euler_to_matrix([90, 90, 0], "ZXY")
    np.testing.assert_allclose(R @ X, Y, atol=1e-15)
    np.testing.assert_allclose(R @ Y, Z, atol=1e-15)
    np.testing.assert_allclose(R @ Z, X, atol=1e-15)
    # The other way round ("XZY" with X=90, Z=90: Rx(90) @ Rz(90)) sends x to z instead.
    np.testing.assert_allclose(euler_to_matrix([90, 90, 0], "XZY") @ X, Z, atol=1e-15)


@pytest.mark.parametrize("order", ALL_ORDERS)
def test_euler_to_matrix_matches_scipy_intrinsic(order):
    rng = np.random.default_rng(1)
    angles = rng.uniform(-180, 180, size=(4, 5, 3))
    ours = euler_to_matrix(angles, order)
    ref = Rotation.from_euler(order, angles.reshape(-1, 3), degrees=True).as_matrix().reshape(4, 5, 3, 3)
    np.testing.assert_allclose(ours, ref, atol=1e-14)
    assert ours.shape == (4, 5, 3, 3) and ours.dtype == np.float64


def test_fewer_than_three_axes_compose_the_same_way():
    a = np.array([[30.0, -50.0]])
    np.testing.assert_allclose(euler_to_matrix(a, "YX")[0], axis_rotation("Y", 30) @ axis_rotation("X", -50), atol=1e-15)
    np.testing.assert_allclose(euler_to_matrix([[10.0]], "z")[0], axis_rotation("Z", 10), atol=1e-15)


@pytest.mark.parametrize("bad", ["ZXQ", "", "ZXYZ", "ZZX", 3])
def test_bad_orders_are_refused(bad):
    with pytest.raises(ValueError):
        euler_to_matrix(np.zeros(3), bad)


def test_angle_count_must_match_order():
    with pytest.raises(ValueError, match="needs angles"):
        euler_to_matrix(np.zeros((2, 2)), "ZXY")


# -- matrix_to_euler ---------------------------------------------------------
def _principal_angles(order, n, rng):
    a = rng.uniform(-179.9, 179.9, size=(n, 3))
    a[:, 1] = rng.uniform(1, 179, n) if order[0] == order[2] else rng.uniform(-89, 89, n)
    return a


@pytest.mark.parametrize("order", ALL_ORDERS)
def test_matrix_to_euler_round_trips(order):
    rng = np.random.default_rng(2)
    angles = _principal_angles(order, 2000, rng)
    R = euler_to_matrix(angles, order)
    back = matrix_to_euler(R, order)
    np.testing.assert_allclose(back, angles, atol=1e-9)
    np.testing.assert_allclose(euler_to_matrix(back, order), R, atol=1e-12)


@pytest.mark.parametrize("order", ALL_ORDERS)
def test_matrix_to_euler_any_rotation_reconstructs(order):
    R = Rotation.random(500, random_state=3).as_matrix()
    np.testing.assert_allclose(euler_to_matrix(matrix_to_euler(R, order), order), R, atol=1e-12)


@pytest.mark.parametrize("order", ALL_ORDERS)
def test_gimbal_lock_is_handled(order):
    rng = np.random.default_rng(4)
    angles = rng.uniform(-180, 180, size=(40, 3))
    locked = [90.0, -90.0] if order[0] != order[2] else [0.0, 180.0]
    angles[:20, 1], angles[20:, 1] = locked
    angles[::5, 1] += 1e-8  # next to the lock, not on it
    R = euler_to_matrix(angles, order)
    back = matrix_to_euler(R, order)
    assert np.all(np.isfinite(back))
    np.testing.assert_allclose(euler_to_matrix(back, order), R, atol=1e-9)
    exact = np.abs(angles[:, 1] - np.round(angles[:, 1])) == 0
    np.testing.assert_array_equal(back[exact, 2], 0.0)  # the documented choice at the lock


def test_matrix_to_euler_known_answer():
    R = axis_rotation("Z", 30) @ axis_rotation("X", 45) @ axis_rotation("Y", -60)
    np.testing.assert_allclose(matrix_to_euler(R, "ZXY"), [30, 45, -60], atol=1e-12)
    np.testing.assert_allclose(matrix_to_euler(np.eye(3), "ZYX"), [0, 0, 0], atol=1e-15)


# -- forward kinematics ----------------------------------------------------------
def test_two_joint_fk_by_hand():
    # Root at (1, 2, 3) turned 90 deg about Z; child 1 unit along the root's x;
    # grandchild 1 unit along the child's x, the child turned 90 deg about Y.
    parents = [-1, 0, 1]
    R = np.stack([axis_rotation("Z", 90), axis_rotation("Y", 90), np.eye(3)])[None]
    t = np.array([[[1.0, 2.0, 3.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    pos, glob = forward_kinematics(parents, R, t, return_rotations=True)
    # child: (1,2,3) + Rz(90) x = (1,3,3); grandchild: + Rz(90) Ry(90) x = + Rz(90)(0,0,-1) = (1,3,2)
    np.testing.assert_allclose(pos[0], [[1, 2, 3], [1, 3, 3], [1, 3, 2]], atol=1e-15)
    np.testing.assert_allclose(glob[0, 2], axis_rotation("Z", 90) @ axis_rotation("Y", 90), atol=1e-15)


def _random_tree(rng, J):
    parents = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, J)])
    return parents


def test_fk_matches_reference_on_random_trees():
    rng = np.random.default_rng(5)
    for J in (1, 2, 9, 25):
        parents = _random_tree(rng, J)
        R = Rotation.random(7 * J, random_state=int(rng.integers(1 << 30))).as_matrix().reshape(7, J, 3, 3)
        t = rng.normal(size=(7, J, 3)) * 10
        pos, glob = forward_kinematics(parents, R, t, return_rotations=True)
        ref_pos, ref_glob = forward_kinematics_reference(parents, R, t, return_rotations=True)
        np.testing.assert_allclose(pos, ref_pos, atol=1e-12)
        np.testing.assert_allclose(glob, ref_glob, atol=1e-12)
        np.testing.assert_allclose(forward_kinematics(parents, R, t), ref_pos, atol=1e-12)


def test_fk_invariance_to_a_global_rigid_motion():
    # Turning and shifting the root turns and shifts every joint the same way.
    rng = np.random.default_rng(6)
    parents = _random_tree(rng, 12)
    R = Rotation.random(5 * 12, random_state=7).as_matrix().reshape(5, 12, 3, 3)
    t = rng.normal(size=(5, 12, 3))
    G = axis_rotation("Y", 37.0)
    shift = np.array([3.0, -1.0, 2.0])
    R2, t2 = R.copy(), t.copy()
    R2[:, 0] = G @ R[:, 0]
    t2[:, 0] = t[:, 0] @ G.T + shift
    np.testing.assert_allclose(forward_kinematics(parents, R2, t2),
                               forward_kinematics(parents, R, t) @ G.T + shift, atol=1e-12)


def test_fk_refuses_parent_after_child():
    with pytest.raises(ValueError, match="parent"):
        forward_kinematics([-1, 2, 0], np.tile(np.eye(3), (1, 3, 1, 1)), np.zeros((1, 3, 3)))


def test_fk_of_zero_frames():
    assert forward_kinematics([-1, 0], np.zeros((0, 2, 3, 3)), np.zeros((0, 2, 3))).shape == (0, 2, 3)


def _check_file_fk(b):
    R, t = b.local_rotations(), b.local_translations()
    ref = forward_kinematics_reference(b.skeleton.parents, R, t)
    np.testing.assert_allclose(b.positions(), ref, atol=1e-9, rtol=0)


def test_fk_matches_reference_on_cmu_style_file():
    b = bvh.loads(cmu_style_bvh(n_frames=240, fps=120), path="cmu.bvh")
    assert b.fps == 120
    _check_file_fk(b)


@pytest.mark.data
def test_fk_matches_reference_on_shared_clips(bandai_files):
    picks = [f for f in bandai_files if "walk_normal_002" in f.name or "bow_active" in f.name][:2]
    picks.append(bandai_files[len(bandai_files) // 2])
    for f in picks:
        b = bvh.load(f)
        assert b.n_frames > 0
        _check_file_fk(b)
