"""Positions onto a BVH file's skeleton: the writer behind ``mocapbench denoise``, ``stream``
and :func:`mocapbench.api.save_bvh`.

:func:`positions_to_bvh` writes denoised world positions onto the file's skeleton. Local
rotations come from the bone-length-constrained IK of :func:`mocapbench.methods.ik.solve_ik`
(per frame, least squares, bone lengths = the file's OFFSETs). Its ``init_rotations``, the
start and the prior it is regularised towards, are the input's local rotations, each
turned by the smallest rotation that points its bones at the targets
(:func:`swing_towards`): that adds no twist, so the twist about each bone, which positions
cannot tell, is the input's, and it puts the solver next to the answer (a target the
skeleton can reach exactly is reached before the first step). Leaves keep the input's
rotations (they move End Sites only). Joints above the reference keep their channels; the
reference joint's translation channels carry the denoised root trajectory through its
ancestors' transforms; other joints' position channels hold their OFFSETs. Channel order,
3- or 6-channel joints, End Sites and frame rate are the input's; Euler angles are chosen
within 180 degrees of the input's, so curves stay continuous where the input's are.

Where the positions have the file's bone lengths the written file reproduces them to the
precision of the text; a method that changes bone lengths cannot be written exactly by a
skeleton, and the file then holds the skeleton's least-squares pose. Every ``denoise`` run
measures and reports its own reconstruction error (``reconstruction_mm``); the figures on
the shared clips are measured by ``bench/test_bench_design.py::test_writer_reconstruction``.

This module sits above :mod:`mocapbench.methods` (it runs the IK solver), which is why it is
not in :mod:`mocapbench.datasets.capture` with the rest of the capture's BVH layout.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from mocapbench.compiled import MIN_ROUNDING_WORK, joint_part, load, split
from mocapbench.datasets import bvh as bvhfile
from mocapbench.datasets.bvh_dataset import body_joints, reference_joint
from mocapbench.datasets.capture import position_columns, rotation_columns, trajectory_carrier
from mocapbench.datasets.kinematics import matrix_to_euler
from mocapbench.datasets.skeleton import Skeleton
from mocapbench.methods._rotations import kabsch, rotation_between
from mocapbench.methods._ik_solver import KERNELS as IK_KERNELS
from mocapbench.methods.ik import solve_ik

__all__ = ["WRITER_IK", "swing_towards", "positions_to_bvh"]

#: The IK that writes the file: per frame (no temporal track: the method has smoothed
#: already), plain least squares (every denoised joint counts), a prior towards the input's
#: rotations weak enough to move the fit by micrometres but decide the twist, and 10
#: Levenberg-Marquardt steps (from the swung start, more change the error by < 1%).
WRITER_IK: Dict[str, Any] = {"loss": "l2", "cutoff_hz": None, "iterations": 0, "polish": 10,
                             "twist_weight": 1e-6}


def swing_towards(local: np.ndarray, targets: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Local rotations (T, J, 3, 3) turned, top-down, to point each joint's bones at the
    ``targets`` (T, J, 3, root-relative metres): a joint with one child by the smallest
    rotation from its bone as ``local`` has it to the target direction (no twist is added:
    the twist stays ``local``'s), one with several by the Kabsch rotation of its bones onto
    the targets. Zero-length bones point nowhere and leave their joint's rotation alone. The
    start of the IK that writes a file: close to the answer, so a few steps finish it. A loop
    over joints, vectorised over frames; from :data:`mocapbench.compiled.MIN_ROUNDING_WORK`
    joint-frames the compiled kernel (:func:`mocapbench.methods._ik_kernels.swing_compiled`,
    frame by frame, the same rotations to rounding) instead."""
    parents = np.asarray(skeleton.parents)
    offsets = np.asarray(skeleton.offsets, dtype=np.float64)
    t, n = targets.shape[:2]
    bones = np.linalg.norm(offsets, axis=1) > 1e-12
    kernels = load(IK_KERNELS) if t * n >= MIN_ROUNDING_WORK else None
    if kernels is not None:
        kids = [np.flatnonzero((parents == j) & bones) for j in range(n)]
        return kernels.swing_compiled(local, targets, np.ones((t, n)), parents, offsets, kids, from_fk=True)
    out = np.array(local, dtype=np.float64, copy=True)
    glob = np.empty_like(out)
    pos = np.zeros((t, n, 3))
    # Not datasets.kinematics.forward_kinematics: each joint's turn needs its parent's world
    # rotation after the parent's own turn, so the swing and the FK share one pass.
    for j in range(n):  # parents come before children
        p = int(parents[j])
        kids = np.flatnonzero((parents == j) & bones)
        if kids.size:
            gp = glob[:, p] if p >= 0 else np.broadcast_to(np.eye(3), (t, 3, 3))
            cur = np.einsum("tab,cb->tca", out[:, j], offsets[kids])  # bones in the parent's frame
            want = np.einsum("tba,tcb->tca", gp, targets[:, kids] - pos[:, j][:, None])
            if kids.size == 1:
                turn = rotation_between(cur[:, 0], want[:, 0])
            else:
                turn = kabsch(cur, want, np.ones(want.shape[:2]))
            out[:, j] = turn @ out[:, j]
        glob[:, j] = (glob[:, p] @ out[:, j]) if p >= 0 else out[:, j]
        every = np.flatnonzero(parents == j)
        pos[:, every] = pos[:, j][:, None] + np.einsum("tab,cb->tca", glob[:, j], offsets[every])
    return out


def positions_to_bvh(b: bvhfile.BVH, world_body: np.ndarray, skeleton: Skeleton, offsets: np.ndarray,
                     scale: float, mask: Optional[np.ndarray] = None,
                     ik_options: Optional[Dict[str, Any]] = None) -> Tuple[bvhfile.BVH, Dict[str, Any]]:
    """A BVH with ``b``'s skeleton and channel layout whose body follows ``world_body``
    (T, J_body, 3, file units) as closely as its bones allow (see the module docstring).

    ``skeleton``: the body in metres (as :func:`~mocapbench.datasets.capture.load_capture` builds it) with bone lengths
    ``offsets`` (J_bvh, 3, file units) times ``scale``; ``mask`` (T, J_body): the entries
    the IK fits (default all); ``ik_options`` override :data:`WRITER_IK`. Returns the BVH and
    ``{"ik_positions": (T, J_body, 3) file units, "notes": [...]}``.
    """
    sk = b.skeleton
    ref = reference_joint(sk)
    body = body_joints(sk, ref)
    world_body = np.asarray(world_body, dtype=np.float64)
    t = b.n_frames
    if world_body.shape != (t, len(body), 3):
        raise ValueError(f"positions must be ({t}, {len(body)}, 3), got {world_body.shape}")
    fit_all = mask is None
    mask = np.ones((t, len(body)), dtype=bool) if fit_all else np.asarray(mask, dtype=bool)
    notes: List[str] = []

    world_in, glob_in, local_in = b.fk(with_local=True)
    parent = int(sk.parents[ref])
    if parent >= 0:  # the ancestors are kept as they are: their world transform is the input's
        anc_rot, anc_pos = glob_in[:, parent], world_in[:, parent]
    else:
        anc_rot, anc_pos = np.broadcast_to(np.eye(3), (t, 3, 3)), np.zeros((t, 3))

    # IK in the benchmark's terms: root-relative metres; the root's rotation is its world one.
    rel = (world_body - world_body[:, :1]) * scale
    every = np.array_equal(body, np.arange(sk.n_joints))
    init = local_in if every else local_in[:, body]  # this function's own either way
    init[:, 0] = glob_in[:, ref]
    options = {**WRITER_IK, **(ik_options or {}), "fps": b.fps}
    # Where an entry is not to be fitted the swing aims at the input's own pose instead.
    if fit_all:
        start = swing_towards(init, rel, skeleton)
    else:
        own = (world_in[:, body] - world_in[:, body[:1]]) * scale
        start = swing_towards(init, np.where(mask[..., None], rel, own), skeleton)
    rot, pos_rel = solve_ik(rel, mask, skeleton, init_rotations=start, **options)
    has_child = np.zeros(len(body), dtype=bool)
    has_child[skeleton.parents[skeleton.parents >= 0]] = True
    leaves = ~has_child
    leaves[0] = False
    rot[:, leaves] = init[:, leaves]  # positions cannot tell a leaf's rotation: keep the input's
    local = rot.copy()
    local[:, 0] = np.einsum("tba,tbc->tac", anc_rot, rot[:, 0])  # A^T G_root

    motion = b.motion.copy()
    # Rotations: Euler angles in each joint's channel order, within 180 degrees of the input's.
    turned = []
    for k, j in enumerate(body.tolist()):
        cols = rotation_columns(sk, j)
        if not cols:
            continue
        order = sk.rotation_orders[j]
        if len(order) != 3:
            notes.append(f"joint {sk.names[j]!r} has {len(order)} rotation channel(s); kept as in the input")
            continue
        turned.append((k, cols, order))

    def angles_of(lo, hi):  # joints are independent (numpy releases the GIL): on threads
        for k, cols, order in turned[lo:hi]:
            angles = matrix_to_euler(local[:, k], order)
            before = b.motion[:, cols]
            motion[:, cols] = before + (np.mod(angles - before + 180.0, 360.0) - 180.0)

    split(angles_of, len(turned), joint_part(t))
    # Translations: the trajectory on the carrier, OFFSETs on the other body joints.
    root_world = world_body[:, 0]
    carrier = trajectory_carrier(sk, ref)
    if carrier == ref:
        target = np.einsum("tba,tb->ta", anc_rot, root_world - anc_pos)
    else:
        # Everything between the carrier and the reference is kept: the reference sits at a
        # fixed world vector from the carrier, and the carrier moves to put it on the target.
        cp = int(sk.parents[carrier])
        between = world_in[:, ref] - world_in[:, carrier]
        prot = glob_in[:, cp] if cp >= 0 else np.broadcast_to(np.eye(3), (t, 3, 3))
        ppos = world_in[:, cp] if cp >= 0 else np.zeros((t, 3))
        target = np.einsum("tba,tb->ta", prot, root_world - between - ppos)
        notes.append(f"the reference joint {sk.names[ref]!r} has no position channels; the trajectory is "
                     f"carried by {sk.names[carrier]!r}")
    for axis, col in position_columns(sk, carrier).items():
        motion[:, col] = target[:, axis]
    for j in body.tolist():
        if j == carrier or j == ref:
            continue
        for axis, col in position_columns(sk, j).items():
            motion[:, col] = offsets[j, axis]
    if carrier != ref:
        for axis, col in position_columns(sk, ref).items():  # partial position channels: keep OFFSET
            motion[:, col] = offsets[ref, axis]
    out = bvhfile.BVH(sk.copy(), motion, b.frame_time, path=None)
    out.skeleton.offsets[:] = offsets
    ik_world = pos_rel / scale + world_body[:, :1]
    return out, {"ik_positions": ik_world, "notes": notes}

