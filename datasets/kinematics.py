"""Euler angles, rotation matrices and forward kinematics, in the BVH convention.

Conventions (the ones BVH files use):

* Column vectors. A joint's world position is ``parent_R @ local_translation + parent_pos``
  and its world rotation ``parent_R @ local_R``.
* An Euler ``order`` is the rotation channel order as written in the file: ``"ZXY"`` for
  ``Zrotation Xrotation Yrotation`` means ``R = Rz(z) @ Rx(x) @ Ry(y)`` (intrinsic rotations,
  the same as ``scipy.spatial.transform.Rotation.from_euler("ZXY", ..., degrees=True)``).
  Angles are in degrees and come in the order the axes are named.

Everything is float64 and vectorized over any leading axes (frames, joints); forward
kinematics loops over joints only, never over frames.
"""

from __future__ import annotations

import functools
from typing import Optional, Tuple, Union

import numpy as np

from mocapbench.compiled import MIN_WORK, load, loaded

KERNELS = "mocapbench.datasets._kernels"

_AXIS = {"X": 0, "Y": 1, "Z": 2}

#: Gimbal lock threshold on cos(middle angle) (or sin for proper Euler orders): below it the
#: first and third axes coincide and the third angle is set to zero.
_GIMBAL_EPS = 1e-9


def _check_order(order: str, lengths=(1, 2, 3)) -> str:
    if not isinstance(order, str):
        raise ValueError(f"Euler order must be a string like 'ZXY', got {order!r}")
    up = order.upper()
    if len(up) not in lengths or any(c not in _AXIS for c in up):
        raise ValueError(f"bad Euler order {order!r}: use {'/'.join(map(str, lengths))} letters of X, Y, Z")
    if any(a == b for a, b in zip(up, up[1:])):
        raise ValueError(f"bad Euler order {order!r}: the same axis twice in a row is one rotation")
    return up


def axis_rotation(axis: str, angles, degrees: bool = True) -> np.ndarray:
    """(..., 3, 3) rotations by ``angles`` (..., degrees, or radians with ``degrees=False``)
    about one axis ``"X"``, ``"Y"`` or ``"Z"``."""
    a = np.asarray(angles, dtype=np.float64)
    if degrees:
        a = np.deg2rad(a)
    return _axis_matrix(_AXIS[axis.upper()], np.cos(a), np.sin(a))


def _axis_matrix(i: int, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    # Rotation about axis i: identity on i, the 2-D rotation [[c, -s], [s, c]] on (j, k)
    # where (i, j, k) is a cyclic permutation of (0, 1, 2).
    return _assemble(_sparse_axis(i, c, s), np.shape(c))


def _sparse_axis(i: int, c, s):
    """An axis rotation as a 3x3 nested list whose entries are arrays or the constants 0, 1."""
    j, k = (i + 1) % 3, (i + 2) % 3
    m = [[0, 0, 0], [0, 0, 0], [0, 0, 0]]
    m[i][i] = 1
    m[j][j] = m[k][k] = c
    m[j][k] = -s
    m[k][j] = s
    return m


def _sparse_matmul(A, B):
    """3x3 product of nested lists, skipping the constant zeros and ones: composing axis
    rotations this way costs a fraction of a dense (..., 3, 3) matmul."""
    out = [[0, 0, 0], [0, 0, 0], [0, 0, 0]]
    for r in range(3):
        for q in range(3):
            acc = 0
            for p in range(3):
                a, b = A[r][p], B[p][q]
                if isinstance(a, int) and a == 0 or isinstance(b, int) and b == 0:
                    continue
                term = b if isinstance(a, int) else (a if isinstance(b, int) else a * b)
                acc = term if isinstance(acc, int) and acc == 0 else acc + term
            out[r][q] = acc
    return out


def _assemble(m, shape) -> np.ndarray:
    out = np.empty(tuple(shape) + (3, 3))
    for r in range(3):
        for q in range(3):
            out[..., r, q] = m[r][q]
    return out


def euler_entries(radians_by_axis: np.ndarray, order: str):
    """The 3x3 entries (nested lists of arrays or the constants 0, 1) of the rotation for
    angles in radians given axis-first, ``radians_by_axis[k]`` for ``order[k]``."""
    return _euler_entries(np.cos(radians_by_axis), np.sin(radians_by_axis), order)


def _euler_entries(c, s, order: str):
    m = _sparse_axis(_AXIS[order[0]], c[0], s[0])
    for n in range(1, len(order)):
        m = _sparse_matmul(m, _sparse_axis(_AXIS[order[n]], c[n], s[n]))
    return m


def euler_columns(radians_by_axis: np.ndarray, order: str, joints: np.ndarray, local: np.ndarray) -> None:
    """Write the rotations of ``radians_by_axis`` (n_axes, G, n), axis-first in ``order``, into
    ``local[:3, :3, joints]`` of a frames-last block of local transforms (3, 4, J, n), in place:
    :func:`euler_entries`' values, by the compiled kernel for blocks of at least
    :data:`mocapbench.compiled.MIN_WORK` joint-frames (or any once it is loaded), else numpy.
    The cosines and sines are numpy's either way, so both give the same bits."""
    c, s = np.cos(radians_by_axis), np.sin(radians_by_axis)
    kernels = load(KERNELS) if c.shape[1] * c.shape[2] >= MIN_WORK else loaded(KERNELS)
    if kernels is not None:
        kernels.euler_columns_compiled(c, s, [_AXIS[a] for a in order], joints, local)
        return
    m = _euler_entries(c, s, order)
    where = slice(None) if len(joints) == local.shape[2] else joints
    for r in range(3):
        for q in range(3):
            local[r, q, where] = m[r][q]


def euler_to_matrix(angles, order: str, degrees: bool = True) -> np.ndarray:
    """(..., n) angles in degrees (radians with ``degrees=False``) -> (..., 3, 3) rotation
    ``R_order[0] @ R_order[1] @ ...``.

    ``order`` has one letter per angle (normally 3: any of the 6 Tait-Bryan orders such as
    ``"ZXY"``, or a repeated-axis order such as ``"ZXZ"``).
    """
    order = _check_order(order)
    a = np.asarray(angles, dtype=np.float64)
    if a.shape[-1:] != (len(order),):
        raise ValueError(f"order {order!r} needs angles of shape (..., {len(order)}), got {a.shape}")
    # Angle-major copy: each angle's values contiguous for the elementwise work.
    by_axis = np.moveaxis(a, -1, 0)
    return _assemble(euler_entries(np.deg2rad(by_axis) if degrees else by_axis, order), a.shape[:-1])


def matrix_to_euler(R, order: str) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 3) angles in degrees, the inverse of :func:`euler_to_matrix`.

    Angles come back in the principal range: the first and third in (-180, 180], the middle
    in [-90, 90] for Tait-Bryan orders (``"ZXY"``) and [0, 180] for repeated-axis orders
    (``"ZXZ"``). At gimbal lock (middle angle +-90, resp. 0 or 180) the first and third axes
    coincide; the third angle is then set to 0 and the first carries the whole rotation, so
    ``euler_to_matrix(matrix_to_euler(R))`` still equals ``R``.
    """
    order = _check_order(order, lengths=(3,))
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3), got {R.shape}")
    i, j = _AXIS[order[0]], _AXIS[order[1]]
    proper = order[2] == order[0]
    k = 3 - i - j  # the axis not among the first two
    # +1 when (i, j, k) is a cyclic permutation of (0, 1, 2); flips signs for the other three.
    s = 1.0 if (j - i) % 3 == 1 else -1.0
    r = lambda a, b: R[..., a, b]  # noqa: E731

    if not proper:
        # R = Ri(a) Rj(b) Rk(c): R[i,k] = s sin b, R[j,k] = -s sin a cos b, R[k,k] = cos a cos b,
        # R[i,j] = -s cos b sin c, R[i,i] = cos b cos c.
        cb = np.hypot(r(i, i), r(i, j))
        b = np.arctan2(s * r(i, k), cb)
        a = np.arctan2(-s * r(j, k), r(k, k))
        c = np.arctan2(-s * r(i, j), r(i, i))
        lock = cb < _GIMBAL_EPS
        if np.any(lock):
            # c = 0: R = Ri(a) Rj(+-90), whose column j is Ri(a) e_j.
            a = np.where(lock, np.arctan2(s * r(k, j), r(j, j)), a)
            c = np.where(lock, 0.0, c)
    else:
        # R = Ri(a) Rj(b) Ri(c): R[i,i] = cos b, R[i,j] = sin b sin c, R[i,k] = s sin b cos c,
        # R[j,i] = sin a sin b, R[k,i] = -s cos a sin b.
        sb = np.hypot(r(i, j), r(i, k))
        b = np.arctan2(sb, r(i, i))
        a = np.arctan2(r(j, i), -s * r(k, i))
        c = np.arctan2(r(i, j), s * r(i, k))
        lock = sb < _GIMBAL_EPS
        if np.any(lock):
            # c = 0: R = Ri(a) Rj(0 or 180); Rj leaves e_j alone either way, so column j
            # of R is Ri(a) e_j.
            a = np.where(lock, np.arctan2(s * r(k, j), r(j, j)), a)
            c = np.where(lock, 0.0, c)
    return np.rad2deg(np.stack([a, b, c], axis=-1))


def check_tree(parents) -> np.ndarray:
    """``parents`` as an int64 (J,) array, checked: every parent comes before its child."""
    parents = np.asarray(parents, dtype=np.int64).reshape(-1)
    idx = np.arange(parents.size)
    if np.any((parents >= 0) & (parents >= idx)):
        raise ValueError("every joint's parent must come before it (file order)")
    return parents


#: Frames per block in forward kinematics: a block's arrays stay in cache, and memory stays
#: bounded on long files.
FK_BLOCK = 1024
#: ... when the compiled kernels run: their arrays then stay in the L2 cache (a quarter of
#: the time per frame again on the shared clips; numpy's per-call cost wants longer blocks).
COMPILED_FK_BLOCK = 256


def frame_blocks(n_frames: int, block: Optional[int] = None):
    """``(start, stop)`` of consecutive blocks of at most ``block`` frames (by default
    :data:`COMPILED_FK_BLOCK` where the kernels are loaded, else :data:`FK_BLOCK`)."""
    if block is None:
        block = COMPILED_FK_BLOCK if loaded(KERNELS) is not None else FK_BLOCK
    return [(s0, min(n_frames, s0 + block)) for s0 in range(0, n_frames, block)]


def fk_columns(parents, local: np.ndarray) -> np.ndarray:
    """World transforms (3, 4, J, T) ``[R | p]`` from local ones ``[R | t]`` laid out frames-last:
    ``local[a, b, j]`` is entry (a, b) of joint j's local transform over the frames.

    Blocks of at least :data:`mocapbench.compiled.MIN_WORK` joint-frames take the compiled
    kernel of :mod:`mocapbench.datasets._kernels` (where it loads), smaller ones too once it
    is loaded, others :func:`fk_columns_numpy`; both give the same values bit for bit."""
    kernels = load(KERNELS) if local.shape[2] * local.shape[3] >= MIN_WORK else loaded(KERNELS)
    if kernels is not None:
        return kernels.fk_columns_compiled(parents, local)
    return fk_columns_numpy(parents, local)


def fk_columns_numpy(parents, local: np.ndarray) -> np.ndarray:
    """:func:`fk_columns` in numpy.

    One loop over joints; each step is a few whole-array multiplications and additions over
    the frames. The arithmetic is fixed: entry (a, c) of ``parent_R @ local_R`` is
    ``(p[a,0] l[0,c] + p[a,1] l[1,c]) + p[a,2] l[2,c]`` and a position is
    ``((p[a,0] t[0] + p[a,1] t[1]) + p[a,2] t[2]) + parent_pos``, so the result is the same on
    every machine (no BLAS kernel is involved) and equals the plain loop of
    :func:`mocapbench.testing.kinematics.forward_kinematics_reference` bit for bit.
    """
    world = np.empty_like(local)
    for js, ps in _levels(tuple(np.asarray(parents).tolist())):
        if ps is None:  # roots
            world[:, :, js] = local[:, :, js]
            continue
        A, L = world[:, :, ps], local[:, :, js]
        out = world[:, :, js] if isinstance(js, slice) else np.empty(L.shape)
        np.multiply(A[:, 0, None], L[0], out=out)
        out += A[:, 1, None] * L[1]
        out += A[:, 2, None] * L[2]
        out[:, 3] += A[:, 3]
        if not isinstance(js, slice):
            world[:, :, js] = out
    return world


@functools.lru_cache(maxsize=64)
def _levels(parents: Tuple[int, ...]):
    """The joints by depth: [(joints, their parents)], roots first (parents None). Consecutive
    joints are a slice (written in place), one parent for all a slice of one (broadcast)."""
    depth = []
    for p in parents:
        depth.append(0 if p < 0 else depth[p] + 1)
    depth = np.array(depth, dtype=np.int64)
    out = []
    for d in range(int(depth.max(initial=-1)) + 1):
        js = np.flatnonzero(depth == d)
        ps = None if d == 0 else np.array([parents[j] for j in js])
        if js.size and js[-1] - js[0] == js.size - 1:
            js = slice(int(js[0]), int(js[-1]) + 1)
        if ps is not None and ps.size and np.all(ps == ps[0]):
            ps = slice(int(ps[0]), int(ps[0]) + 1)
        out.append((js, ps))
    return out


def forward_kinematics(parents, local_rotations, local_translations, return_rotations: bool = False
                       ) -> Union[np.ndarray, Tuple[np.ndarray, np.ndarray]]:
    """World positions (T, J, 3) from local rotations (T, J, 3, 3) and translations (T, J, 3).

    ``parents`` (J,) holds each joint's parent index (-1 for a root); a parent comes before
    its children. A root's translation is its world position. With ``return_rotations`` the
    world rotations (T, J, 3, 3) come back too. Blocks of :data:`FK_BLOCK` frames through
    :func:`fk_columns` (the same values as the plain reference loop, bit for bit).
    """
    parents = check_tree(parents)
    R = np.asarray(local_rotations, dtype=np.float64)
    t = np.asarray(local_translations, dtype=np.float64)
    J = parents.size
    if R.ndim != 4 or R.shape[1:] != (J, 3, 3) or t.shape != R.shape[:2] + (3,):
        raise ValueError(f"need rotations (T, {J}, 3, 3) and translations (T, {J}, 3), got {R.shape} and {t.shape}")
    T = R.shape[0]
    pos = np.empty((T, J, 3))
    rot = np.empty((T, J, 3, 3)) if return_rotations else None
    for s0, s1 in frame_blocks(T):
        local = np.empty((3, 4, J, s1 - s0))
        local[:, :3] = R[s0:s1].transpose(2, 3, 1, 0)
        local[:, 3] = t[s0:s1].transpose(2, 1, 0)
        world = fk_columns(parents, local)
        pos[s0:s1] = world[:, 3].transpose(2, 1, 0)
        if rot is not None:
            rot[s0:s1] = world[:, :3].transpose(3, 2, 0, 1)
    return (pos, rot) if return_rotations else pos
