"""Denoise a user's capture: a noisy BVH in, a cleaned BVH (and a summary) out.

The pipeline behind ``mocapbench denoise``, as functions:

1. :func:`load_capture`: the file, its *body* (the reference joint of
   :func:`~mocapbench.datasets.bvh_dataset.reference_joint` and everything below it), its
   skeleton in the benchmark's terms (:func:`~mocapbench.datasets.bvh_dataset.clip_from_bvh`
   with the file's own hierarchy OFFSETs as the canonical ones, so bone lengths are the
   file's), its units (given, or detected from the body's size as the data sets do) and the
   observed world positions: the file's own forward kinematics, position channels included
   (a file whose joints have per-frame position channels carries its noise there).
2. What is missing (:func:`missing_masks`): with ``missing_zero``, a body joint whose world
   position is at the origin (within ``zero_tol`` metres, 1 um by default, so that a value
   written with finitely many digits still counts) is unobserved, as solvers write lost
   markers; a joint at the origin in *every* frame is a convention (root-centred data), not
   a lost marker, and is left alone. With ``detect`` the shared outlier detector
   (:func:`mocapbench.methods._robust.detect_outliers`: bones broken by more than
   ``bone_tol`` metres, confirmed by the temporal test at ``jump_tol`` metres) marks more
   entries unobserved before denoising.
3. The benchmark representation (:func:`observed_representation`): where the reference joint
   itself is missing its world position is interpolated linearly from the frames that see it
   (the other joints of that frame are relative to it), and its displacement row is marked
   unobserved there.
4. The method (:func:`prepare_method`: fitted on a data set's train/validation splits, or
   loaded from a checkpoint, or run with its documented defaults) denoises the clip.
5. :func:`positions_to_bvh`: the denoised world positions onto the file's skeleton. Local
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

Reconstruction tolerance (``reconstruction_mm`` of the summary: max and mean over body
joints and frames of the distance between the written file, loaded again, and the method's
denoised positions). Where the method's output has the file's bone lengths (``ik``, chains
ending in ``ik``) the file reproduces it to the precision of the text (10 significant
digits): on the shared clip ``dataset-1_walk_normal_001`` (Bandai-Namco, 195 frames, 21 body
joints, the paper noise written in by :mod:`mocapbench.noisy_bvh`, ``--missing-zero``)
``linear-fill+ik`` came back within 1.3e-6 mm (max; mean 3e-7 mm), and within 7e-7 mm on the
3-channel CMU-style sample (240 frames, 31 joints). A method that changes bone lengths cannot be written exactly by a
skeleton; the error is then the distance from its output to the skeleton's least-squares
pose: on that clip ``kalman`` (defaults) breaks bones by 12.8 mm on average and 430 mm at
worst (a toe during a burst) and is written within 12.9 mm mean, 228 mm max;
``butterworth`` (defaults) within 12.2 mm mean, 244 mm max. Every run measures and reports
its own figures. Against the clean clip (root-relative joint error) the noisy file is off by
53.1 mm on the entries it observes, the written ``linear-fill+ik`` file by 29.1 mm,
``kalman`` 32.7 mm, ``butterworth`` 26.4 mm, over all entries.

Outputs are written all or nothing (:func:`mocapbench.io.write_all`): each through a
temporary file and a rename, so an output is complete or absent, and when one of a run's
outputs fails (an error, Ctrl-C) the new ones are removed and every replaced one restored.
An existing output is replaced only with ``force``, the input never.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from mocapbench import io as outio
from mocapbench.datasets import bvh as bvhfile
from mocapbench.datasets.bvh_dataset import (
    body_joints, clip_from_bvh, detect_scale, reference_joint, units_to_scale,
)
from mocapbench.datasets.kinematics import matrix_to_euler
from mocapbench.datasets.representation import to_representation, to_world
from mocapbench.datasets.skeleton import Skeleton
from mocapbench.errors import InputError, MocapbenchError
from mocapbench.tuning import tune

__all__ = [
    "Capture", "Denoised", "load_capture", "missing_masks", "fill_root", "observed_representation",
    "prepare_method", "denoise_capture", "positions_to_bvh", "reconstruction_error", "write_outputs",
    "sidecar_document", "denoise_file", "format_summary", "swing_towards", "collect_inputs",
    "positions_payload", "DEFAULT_ZERO_TOL", "DEFAULT_BONE_TOL",
    "DEFAULT_JUMP_TOL", "WRITER_IK",
]

DEFAULT_ZERO_TOL = 1e-6  # metres: "at the origin", allowing for the digits a file keeps
DEFAULT_BONE_TOL = 0.04  # metres: a bone longer or shorter than this is broken
DEFAULT_JUMP_TOL = 0.04  # metres: the detector's temporal test
#: The IK that writes the file: per frame (no temporal track: the method has smoothed
#: already), plain least squares (every denoised joint counts), a prior towards the input's
#: rotations weak enough to move the fit by micrometres but decide the twist, and 10
#: Levenberg-Marquardt steps (from the swung start, more change the error by < 1%).
WRITER_IK: Dict[str, Any] = {"loss": "l2", "cutoff_hz": None, "iterations": 0, "polish": 10,
                             "twist_weight": 1e-6}


# --------------------------------------------------------------------------------------
# The capture
# --------------------------------------------------------------------------------------
@dataclass(eq=False)
class Capture:
    """A loaded capture: the parsed ``bvh``; ``body`` (its body joints' BVH indices, the
    reference joint first); ``skeleton`` (the body in metres, root 0, the file's offsets);
    ``offsets`` (J_bvh, 3) file units; ``scale`` (metres per file unit) and ``units`` (how it
    was decided); ``world`` (T, J_body, 3) the body's world positions from the file's own
    forward kinematics, file units; ``notes`` worth telling the user."""

    bvh: bvhfile.BVH
    body: np.ndarray
    skeleton: Skeleton
    offsets: np.ndarray
    scale: float
    units: str
    world: np.ndarray
    notes: List[str] = field(default_factory=list)

    @property
    def path(self) -> Optional[str]:
        return None if self.bvh.path is None else str(self.bvh.path)

    @property
    def n_frames(self) -> int:
        return self.bvh.n_frames

    @property
    def fps(self) -> float:
        return self.bvh.fps

    @property
    def names(self) -> List[str]:
        return list(self.skeleton.names)


def _file_offsets(b: bvhfile.BVH, body: np.ndarray) -> Tuple[np.ndarray, List[str]]:
    """The hierarchy OFFSETs, and notes where a body joint's position channels disagree with
    its OFFSET. A joint whose OFFSET is zero while its channels hold a bone takes the median
    of its channels (exporters that write ``OFFSET 0 0 0`` next to position channels)."""
    sk = b.skeleton
    offsets = sk.offsets.copy()
    notes: List[str] = []
    moving = sk.has_position_channels()
    below = [int(j) for j in body[1:] if moving[j]]
    if not below:
        return offsets, notes
    trans = b.local_translations()[:, below]
    median = np.median(trans, axis=0)
    worst, worst_name = 0.0, ""
    for k, j in enumerate(below):
        off, med = offsets[j], median[k]
        med_len = float(np.linalg.norm(med))
        if not np.any(off) and med_len > 0:
            offsets[j] = med
            notes.append(f"joint {sk.names[j]!r} has OFFSET 0 0 0; its bone is the median of its position channels")
            continue
        rel = float(np.linalg.norm(med - off)) / max(float(np.linalg.norm(off)), 1e-12)
        if rel > worst:
            worst, worst_name = rel, sk.names[j]
    if worst > 0.25:
        notes.append(f"position channels differ from the OFFSETs (by up to {100 * worst:.0f}% of the bone, "
                     f"joint {worst_name!r}, median over frames); bone lengths are the OFFSETs")
    return offsets, notes


def load_capture(source: Union[str, os.PathLike, bvhfile.BVH], units=None) -> Capture:
    """Read a capture (a path or a parsed BVH); ``units``: None (detect), a unit name
    (``m``, ``cm``, ``mm``, ``in``) or metres per file unit."""
    b = source if isinstance(source, bvhfile.BVH) else bvhfile.load(source)
    where = None if b.path is None else str(b.path)
    if b.n_frames == 0:
        raise InputError("the file has no frames to denoise", path=where)
    ref = reference_joint(b.skeleton)
    body = body_joints(b.skeleton, ref)
    offsets, notes = _file_offsets(b, body)
    scale = units_to_scale(units)
    if scale is None:
        scale, unit = detect_scale(b.skeleton, offsets, name=where or "capture")
        unit_text = f"{unit} (detected)"
    else:
        unit_text = str(units) if isinstance(units, str) else f"{scale:g} m per unit"
    clip = clip_from_bvh(b, offsets=offsets, scale=scale, name=Path(where).stem if where else "capture")
    world = b.positions()[:, body]
    return Capture(b, body, clip.skeleton, offsets, float(scale), unit_text, world, notes)


# --------------------------------------------------------------------------------------
# Missing data
# --------------------------------------------------------------------------------------
def _frames_and_entries(m: np.ndarray) -> Dict[str, int]:
    return {"joint_frames": int(m.sum()), "frames": int(m.any(axis=1).sum())}


def missing_masks(capture: Capture, *, missing_zero: bool = False, detect: bool = True,
                  zero_tol: float = DEFAULT_ZERO_TOL, bone_tol: float = DEFAULT_BONE_TOL,
                  jump_tol: float = DEFAULT_JUMP_TOL) -> Dict[str, Any]:
    """What is treated as missing, (T, J_body) bool each: ``zero`` (at the origin, with
    ``missing_zero``), ``detected`` (by the detector, with ``detect``; its ``bone`` and
    ``temporal`` parts), ``missing`` (their union); plus the representation ``rep`` and
    ``mask`` the method sees and ``notes``."""
    from mocapbench.methods._robust import detect_outliers

    t, n = capture.world.shape[:2]
    notes: List[str] = []
    zero = np.zeros((t, n), dtype=bool)
    if missing_zero:
        zero = np.all(np.abs(capture.world) * capture.scale <= zero_tol, axis=-1)
        always = zero.all(axis=0)
        if always.any():
            zero[:, always] = False
            names = ", ".join(capture.names[j] for j in np.flatnonzero(always))
            notes.append(f"--missing-zero: {names} sits at the origin in every frame (a convention, "
                         f"not a lost marker); kept as observed")
    else:
        at_origin = np.all(np.abs(capture.world) * capture.scale <= zero_tol, axis=-1)
        at_origin[:, at_origin.all(axis=0)] = False
        if at_origin.any():
            notes.append(f"{int(at_origin.sum())} joint-frames sit at the world origin; --missing-zero "
                         f"would treat them as unobserved")
    rep, mask = observed_representation(capture.world * capture.scale, zero)
    detected = np.zeros_like(zero)
    bone = temporal = np.zeros_like(zero)
    if detect:
        parts = detect_outliers(rep, mask, capture.skeleton, capture.fps, bone_tol=bone_tol, jump_tol=jump_tol,
                                return_parts=True)
        detected = mask & ~parts["mask"]
        bone, temporal = parts["bone"] & detected, parts["temporal"] & detected
        mask = parts["mask"]
        rep = np.where(mask[..., None], rep, 0.0)
    return {"zero": zero, "detected": detected, "bone": bone, "temporal": temporal,
            "missing": zero | detected, "rep": rep, "mask": mask, "notes": notes}


def fill_root(world: np.ndarray, root_seen: np.ndarray) -> np.ndarray:
    """``world`` (T, J, 3) with the reference joint (row 0) interpolated linearly over the
    frames where ``root_seen`` is False (edges hold the nearest seen frame)."""
    from mocapbench.methods.baselines import fill_linear

    root_seen = np.asarray(root_seen, dtype=bool)
    if not root_seen.any():
        raise InputError("the reference joint is missing in every frame: no trajectory to denoise")
    out = np.array(world, dtype=np.float64, copy=True)
    out[:, 0] = fill_linear(out[:, :1], root_seen[:, None])[:, 0]
    return out


def observed_representation(world_m: np.ndarray, missing: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """The benchmark representation (T, J, 3) and mask (T, J) of world positions in metres
    with ``missing`` (T, J) entries unobserved (zeros in the representation, as the thesis's
    noise has them). A missing reference joint is interpolated (:func:`fill_root`) so that
    the other joints of its frames have a root to be relative to."""
    missing = np.asarray(missing, dtype=bool)
    filled = fill_root(world_m, ~missing[:, 0])
    rep = to_representation(filled, 0)
    mask = ~missing
    rep[missing] = 0.0
    return rep, mask


# --------------------------------------------------------------------------------------
# The method
# --------------------------------------------------------------------------------------
def _stages(method) -> list:
    from mocapbench.methods.base import Chain

    return list(method.stages) if isinstance(method, Chain) else [method]


def _fitted_values(method) -> Dict[str, Any]:
    """The values the tuner chose, per stage (``stage.param`` in a chain): what the summary reports."""
    out: Dict[str, Any] = {}
    stages = _stages(method)
    names = getattr(method, "name", "").split("+") if len(stages) > 1 else [""]
    records = (getattr(method, "tuning_", None) or {}).get("stages", [])
    for stage_name, record in zip(names, records):
        for key, value in (record.get("chosen") or {}).items():
            out[f"{stage_name}.{key}" if stage_name else key] = value
    return out


def _body_topology_error(capture_skeleton, data_skeleton, data_name: str) -> Optional[str]:
    if capture_skeleton.same_topology(data_skeleton):
        return None
    from mocapbench.hints import skeleton_difference

    what = skeleton_difference(data_skeleton, capture_skeleton, "the data set", "the capture")
    return (f"the capture's skeleton does not match data set {data_name!r}'s ({what}); a method fitted on "
            f"a data set serves its skeleton only")


def prepare_method(name: str, params: Optional[Dict[str, Any]] = None, *, dataset: Optional[str] = None,
                   checkpoint: Optional[str] = None, noise: str = "train-mix", seed: int = 0,
                   skeleton: Optional[Skeleton] = None, dataset_options: Optional[Dict[str, Any]] = None):
    """The method ``name`` (``a+b`` chains too) with ``params``, ready to denoise, and a
    description of how it was fitted (a dict with ``how`` and ``text``).

    With ``dataset`` (a registered name or a folder of BVH files) it is fitted and tuned
    (:func:`mocapbench.tuning.tune`) on that data set's train and validation splits (``noise``
    and ``seed`` are what the tuner corrupts its validation clips with: by default the blind
    protocol's training mix, since a capture's noise is not known; ``dataset_options`` go to the data set, e.g. the ``units`` of a
    folder); ``skeleton`` (the capture's), if given, must match the data set's.
    With ``checkpoint`` it goes to the method's ``checkpoint`` parameter and the stages that
    take it load it. Otherwise a method that learns nothing runs with its documented
    defaults, and one with ``needs_fit`` is an error.
    """
    from mocapbench.evaluation import get_dataset
    from mocapbench.methods import create_method

    params = dict(params or {})
    if checkpoint is not None:
        params["checkpoint"] = str(checkpoint)
    method = create_method(name, **params)
    if dataset is not None:
        ds = get_dataset(dataset, dataset_options)
        if skeleton is not None:
            err = _body_topology_error(skeleton, ds.skeleton, dataset)
            if err:
                raise InputError(err)
        train, validation = ds.clips("train"), ds.clips("validation")
        if not train:
            raise MocapbenchError(f"data set {dataset!r} has no training clips")
        tune(method, train, validation, noise=noise, seed=seed)
        info = {"how": "dataset", "dataset": dataset, "train_clips": len(train),
                "validation_clips": len(validation), "noise": str(noise), "seed": int(seed),
                "text": f"fitted on {dataset} ({len(train)} train, {len(validation)} validation clips, "
                        f"noise {noise}, seed {seed})"}
        info["skeleton"] = ds.skeleton
    elif checkpoint is not None:
        for stage in _stages(method):
            if "checkpoint" in stage.get_params():
                stage.fit([], [], noise=noise, seed=seed)  # a checkpointed stage loads in fit
            elif stage.needs_fit:
                raise MocapbenchError(f"{type(stage).__name__} in {name!r} learns from data and takes no "
                                      f"checkpoint: give --dataset D")
        info = {"how": "checkpoint", "checkpoint": str(checkpoint), "text": f"loaded from {checkpoint}"}
    elif method.needs_fit:
        raise MocapbenchError(f"method {name!r} learns from data: give --dataset D (fitted on its train and "
                              f"validation splits) or --checkpoint CKPT")
    else:
        info = {"how": "defaults", "text": "not fitted: the method's documented defaults (give --dataset D "
                                           "to tune it on a data set's validation clips)"}
    return method, info


# --------------------------------------------------------------------------------------
# Positions onto the file's skeleton
# --------------------------------------------------------------------------------------
def _rotation_columns(sk: bvhfile.BVHSkeleton, j: int) -> List[int]:
    start = int(sk.channel_starts[j])
    return [start + n for n, c in enumerate(sk.channels[j]) if c in bvhfile.ROTATION_CHANNELS]


def _position_columns(sk: bvhfile.BVHSkeleton, j: int) -> Dict[int, int]:
    start = int(sk.channel_starts[j])
    return {bvhfile.POSITION_CHANNELS.index(c): start + n for n, c in enumerate(sk.channels[j])
            if c in bvhfile.POSITION_CHANNELS}


def _carrier(sk: bvhfile.BVHSkeleton, ref: int) -> int:
    """The joint whose translation channels carry the root trajectory: the reference joint,
    or the nearest ancestor with all three position channels."""
    j = ref
    while j >= 0:
        if len(_position_columns(sk, j)) == 3:
            return j
        j = int(sk.parents[j])
    raise InputError(f"no joint at or above {sk.names[ref]!r} has all three position channels to carry the "
                     f"body's trajectory")


def swing_towards(local: np.ndarray, targets: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Local rotations (T, J, 3, 3) turned, top-down, to point each joint's bones at the
    ``targets`` (T, J, 3, root-relative metres): a joint with one child by the smallest
    rotation from its bone as ``local`` has it to the target direction (no twist is added:
    the twist stays ``local``'s), one with several by the Kabsch rotation of its bones onto
    the targets. Zero-length bones point nowhere and leave their joint's rotation alone. The
    start of the IK that writes a file: close to the answer, so a few steps finish it. A loop
    over joints, vectorised over frames."""
    from mocapbench.methods._rotations import kabsch, rotation_between

    parents = np.asarray(skeleton.parents)
    offsets = np.asarray(skeleton.offsets, dtype=np.float64)
    t, n = targets.shape[:2]
    out = np.array(local, dtype=np.float64, copy=True)
    glob = np.empty_like(out)
    pos = np.zeros((t, n, 3))
    for j in range(n):  # parents come before children
        p = int(parents[j])
        kids = np.flatnonzero((parents == j) & (np.linalg.norm(offsets, axis=1) > 1e-12))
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

    ``skeleton``: the body in metres (as :func:`load_capture` builds it) with bone lengths
    ``offsets`` (J_bvh, 3, file units) times ``scale``; ``mask`` (T, J_body): the entries
    the IK fits (default all); ``ik_options`` override :data:`WRITER_IK`. Returns the BVH and
    ``{"ik_positions": (T, J_body, 3) file units, "notes": [...]}``.
    """
    from mocapbench.methods.ik import solve_ik

    sk = b.skeleton
    ref = reference_joint(sk)
    body = body_joints(sk, ref)
    world_body = np.asarray(world_body, dtype=np.float64)
    t = b.n_frames
    if world_body.shape != (t, len(body), 3):
        raise ValueError(f"positions must be ({t}, {len(body)}, 3), got {world_body.shape}")
    mask = np.ones((t, len(body)), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    notes: List[str] = []

    local_in = b.local_rotations()
    world_in, glob_in = b.fk()
    parent = int(sk.parents[ref])
    if parent >= 0:  # the ancestors are kept as they are: their world transform is the input's
        anc_rot, anc_pos = glob_in[:, parent], world_in[:, parent]
    else:
        anc_rot, anc_pos = np.broadcast_to(np.eye(3), (t, 3, 3)), np.zeros((t, 3))

    # IK in the benchmark's terms: root-relative metres; the root's rotation is its world one.
    rel = (world_body - world_body[:, :1]) * scale
    init = local_in[:, body].copy()
    init[:, 0] = glob_in[:, ref]
    options = {**WRITER_IK, **(ik_options or {}), "fps": b.fps}
    # Where an entry is not to be fitted the swing aims at the input's own pose instead.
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
    for k, j in enumerate(body.tolist()):
        cols = _rotation_columns(sk, j)
        if not cols:
            continue
        order = sk.rotation_orders[j]
        if len(order) != 3:
            notes.append(f"joint {sk.names[j]!r} has {len(order)} rotation channel(s); kept as in the input")
            continue
        angles = matrix_to_euler(local[:, k], order)
        before = b.motion[:, cols]
        motion[:, cols] = before + (np.mod(angles - before + 180.0, 360.0) - 180.0)
    # Translations: the trajectory on the carrier, OFFSETs on the other body joints.
    root_world = world_body[:, 0]
    carrier = _carrier(sk, ref)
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
    for axis, col in _position_columns(sk, carrier).items():
        motion[:, col] = target[:, axis]
    for j in body.tolist():
        if j == carrier or j == ref:
            continue
        for axis, col in _position_columns(sk, j).items():
            motion[:, col] = offsets[j, axis]
    if carrier != ref:
        for axis, col in _position_columns(sk, ref).items():  # partial position channels: keep OFFSET
            motion[:, col] = offsets[ref, axis]
    out = bvhfile.BVH(sk.copy(), motion, b.frame_time, path=None)
    out.skeleton.offsets[:] = offsets
    ik_world = pos_rel / scale + world_body[:, :1]
    return out, {"ik_positions": ik_world, "notes": notes}


def reconstruction_error(b: bvhfile.BVH, target_body: np.ndarray, scale: float) -> Dict[str, float]:
    """Max and mean distance (mm) over body joints and frames between ``b``'s joint positions
    and ``target_body`` (T, J_body, 3, file units)."""
    body = body_joints(b.skeleton)
    d = np.linalg.norm(b.positions()[:, body] - target_body, axis=-1) * (scale * 1000.0)
    return {"max": float(d.max()) if d.size else 0.0, "mean": float(d.mean()) if d.size else 0.0}


# --------------------------------------------------------------------------------------
# One capture, end to end
# --------------------------------------------------------------------------------------
@dataclass(eq=False)
class Denoised:
    """The result of :func:`denoise_capture`: the ``bvh`` to write (and its ``text``), the
    method's denoised world positions ``positions`` (T, J_body, 3, file units), the
    representation ``rep`` it returned, the ``masks`` of :func:`missing_masks` and the
    reconstruction ``error`` (mm) of the written text against ``positions``."""

    capture: Capture
    bvh: bvhfile.BVH
    text: str
    positions: np.ndarray
    rep: np.ndarray
    masks: Dict[str, Any]
    error: Dict[str, float]
    notes: List[str]


def denoise_capture(capture: Capture, method, *, missing_zero: bool = False, detect: bool = True,
                    zero_tol: float = DEFAULT_ZERO_TOL, bone_tol: float = DEFAULT_BONE_TOL,
                    jump_tol: float = DEFAULT_JUMP_TOL, digits: int = 10) -> Denoised:
    """Denoise a loaded capture with a prepared method and build the output file."""
    masks = missing_masks(capture, missing_zero=missing_zero, detect=detect, zero_tol=zero_tol,
                          bone_tol=bone_tol, jump_tol=jump_tol)
    rep, mask, sk = masks["rep"], masks["mask"], capture.skeleton
    out = np.asarray(method.denoise(rep.copy(), mask.copy(), sk, capture.fps), dtype=np.float64)
    if out.shape != rep.shape:
        raise MocapbenchError(f"the method returned shape {out.shape}, expected {rep.shape}")
    if not np.all(np.isfinite(out)):
        raise MocapbenchError("the method returned NaN or inf")
    out[0, 0] = 0.0  # frame 0's displacement is zero by definition of the representation
    origin = fill_root(capture.world * capture.scale, ~masks["zero"][:, 0])[0, 0]
    positions = to_world(out, 0, origin) / capture.scale
    b, info = positions_to_bvh(capture.bvh, positions, sk, capture.offsets, capture.scale)
    text = bvhfile.dumps(b, digits=digits)
    written = bvhfile.loads(text, path="<output>")
    error = reconstruction_error(written, positions, capture.scale)
    notes = list(capture.notes) + list(masks["notes"]) + list(info["notes"])
    return Denoised(capture, b, text, positions, out, masks, error, notes)


def sidecar_document(result: Denoised) -> Dict[str, Any]:
    """The viewer's missing-joint sidecar (:mod:`mocapbench.viewer`): the body joints' names
    and every (frame, joint) treated as missing."""
    frames, joints = np.nonzero(result.masks["missing"])
    return {"joint_names": result.capture.names,
            "missing": [[int(f), int(j)] for f, j in zip(frames.tolist(), joints.tolist())]}


def positions_payload(result: Denoised, path: Path) -> Union[str, bytes]:
    """The ``--positions`` file: every BVH joint's world position (T, J, 3, file units),
    body joints as the method denoised them (before the IK onto the skeleton), joints above
    the body as the input has them; ``.npy`` or ``.csv`` (``joint_x, joint_y, ...``)."""
    from mocapbench.cli.convert import csv_text, npy_bytes

    b = result.capture.bvh
    world = b.positions()
    world[:, result.capture.body] = result.positions
    if path.suffix.lower() == ".npy":
        return npy_bytes(world)
    if path.suffix.lower() == ".csv":
        return csv_text(world, b.names)
    raise MocapbenchError(f"--positions {path} must end in .npy or .csv")


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.abspath(a) == os.path.abspath(b)


def write_outputs(files: Dict[Path, Union[str, bytes]], *, force: bool = False,
                  protect: Sequence[Path] = ()) -> List[Path]:
    """Write every ``{path: data}`` atomically; all or none (:func:`mocapbench.io.write_all`).
    Refuses a path among ``protect`` (the inputs) always and an existing one without
    ``force``, before writing anything; when a write fails (or is interrupted) every file
    replaced is restored and every new one removed."""
    paths = [Path(p) for p in files]
    for p in paths:
        for q in protect:
            if _same_file(p, Path(q)):
                raise MocapbenchError(f"{p} is an input; it is never overwritten")
        if p.exists() and not force:
            raise MocapbenchError(f"{p} already exists; pass --force to replace it")
    return outio.write_all({p: files[p] for p in paths}, overwrite=force)


def _missing_summary(masks: Dict[str, Any]) -> Dict[str, Any]:
    return {"zero": _frames_and_entries(masks["zero"]),
            "detected": {**_frames_and_entries(masks["detected"]),
                         "bone": int(masks["bone"].sum()), "temporal": int(masks["temporal"].sum())},
            "total": _frames_and_entries(masks["missing"])}


def denoise_file(source, output, method, method_name: str, *, params: Optional[Dict[str, Any]] = None,
                 fit: Optional[Dict[str, Any]] = None, units=None, positions=None, missing_zero: bool = False,
                 detect: bool = True, zero_tol: float = DEFAULT_ZERO_TOL, bone_tol: float = DEFAULT_BONE_TOL,
                 jump_tol: float = DEFAULT_JUMP_TOL, force: bool = False, sidecar: bool = True,
                 capture: Optional[Capture] = None, protect: Sequence = (),
                 on_result: Optional[Callable[[Denoised], None]] = None) -> Dict[str, Any]:
    """Denoise one file into ``output`` (its sidecar ``OUTPUT.missing.json`` next to it, and
    ``positions`` if given) and return the summary (see :func:`format_summary`). ``method``
    is prepared (:func:`prepare_method`), ``fit`` the description it returned; ``capture``:
    ``source`` already loaded by :func:`load_capture`; ``protect``: more paths never to write
    (the other inputs of a run); ``on_result``: called with the :class:`Denoised` result
    before anything is written."""
    from mocapbench.viewer import sidecar_path

    start = time.perf_counter()
    source, output = Path(source), Path(output)
    if output.suffix.lower() != ".bvh":
        raise MocapbenchError(f"output {output} must end in .bvh")
    planned = [output] + ([sidecar_path(output)] if sidecar else []) + ([Path(positions)] if positions else [])
    inputs = [source] + [Path(q) for q in protect]
    for p in planned:  # fail before the work, not after it
        if any(_same_file(p, q) for q in inputs):
            raise MocapbenchError(f"{p} is an input; it is never overwritten")
        if p.exists() and not force:
            raise MocapbenchError(f"{p} already exists; pass --force to replace it")
    if capture is None:
        capture = load_capture(source, units=units)
    data_skeleton = (fit or {}).get("skeleton")
    if data_skeleton is not None:
        err = _body_topology_error(capture.skeleton, data_skeleton, (fit or {}).get("dataset", ""))
        if err:
            raise InputError(err, path=str(source))
    result = denoise_capture(capture, method, missing_zero=missing_zero, detect=detect, zero_tol=zero_tol,
                             bone_tol=bone_tol, jump_tol=jump_tol)
    if on_result is not None:
        on_result(result)
    files: Dict[Path, Union[str, bytes]] = {}
    if sidecar:
        files[sidecar_path(output)] = json.dumps(sidecar_document(result)) + "\n"
    if positions:
        files[Path(positions)] = positions_payload(result, Path(positions))
    files[output] = result.text  # last: the BVH appears once everything else is in place
    write_outputs(files, force=force, protect=inputs)
    return {
        "input": str(source),
        "output": str(output),
        "sidecar": str(sidecar_path(output)) if sidecar else None,
        "positions": str(positions) if positions else None,
        "method": method_name,
        "params": {k: v for k, v in (params or {}).items()},
        "fit": (fit or {}).get("text", ""),
        "fitted": _fitted_values(method),
        "frames": capture.n_frames,
        "fps": capture.fps,
        "joints": len(capture.body),
        "bvh_joints": capture.bvh.skeleton.n_joints,
        "units": capture.units,
        "missing_zero": bool(missing_zero),
        "detect": bool(detect),
        "missing": _missing_summary(result.masks),
        "reconstruction_mm": result.error,
        "notes": result.notes,
        "wall_time_s": time.perf_counter() - start,
    }


def format_summary(s: Dict[str, Any]) -> str:
    """The printed summary of one file (``--json`` prints the dict itself)."""
    m = s["missing"]
    params = ", ".join(f"{k}={v!r}" for k, v in s["params"].items()) or "defaults"
    lines = [
        f"{s['input']} -> {s['output']}",
        f"  method      {s['method']} ({params}); {s['fit']}",
    ]
    if s.get("fitted"):
        lines.append("  fitted      " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                                  for k, v in s["fitted"].items()))
    lines += [
        f"  clip        {s['frames']} frames at {s['fps']:g} fps, {s['joints']} body joints "
        f"({s['bvh_joints']} in the file), units {s['units']}",
        f"  missing     {m['total']['joint_frames']} joint-frames in {m['total']['frames']} frames "
        f"(at the origin: {m['zero']['joint_frames']} in {m['zero']['frames']} frames"
        + ("" if s["missing_zero"] else ", not checked") + f"; detected: {m['detected']['joint_frames']} in "
        f"{m['detected']['frames']} frames" + ("" if s["detect"] else ", detector off") + ")",
        f"  written     IK reconstruction error {s['reconstruction_mm']['mean']:.3g} mm mean, "
        f"{s['reconstruction_mm']['max']:.3g} mm max (file vs the method's positions)",
    ]
    extra = [p for p in (s.get("sidecar"), s.get("positions")) if p]
    if extra:
        lines.append("  also        " + ", ".join(extra))
    for note in s.get("notes", []):
        lines.append(f"  note        {note}")
    lines.append(f"  time        {s['wall_time_s']:.2f} s")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# Several files
# --------------------------------------------------------------------------------------
def collect_inputs(inputs: Sequence[Union[str, os.PathLike]]) -> Tuple[List[Tuple[Path, Path]], bool]:
    """``[(file, name relative to its run), ...]`` and whether the run is a multi-file one
    (several inputs or a folder). A folder contributes every ``*.bvh`` below it."""
    out: List[Tuple[Path, Path]] = []
    multi = len(inputs) > 1
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            multi = True
            files = sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() == ".bvh")
            if not files:
                raise MocapbenchError(f"no .bvh files under {p}")
            out.extend((f, f.relative_to(p)) for f in files)
        else:
            out.append((p, Path(p.name)))
    names = [str(r) for _, r in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise MocapbenchError(f"several inputs would write the same output: {', '.join(dup)}")
    return out, multi
