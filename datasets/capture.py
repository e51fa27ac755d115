"""A user's capture: a BVH file read as the body the benchmark sees, and the BVH layout
facts a writer needs to put positions back on it.

:func:`load_capture` reads the file, its *body* (the reference joint of
:func:`~mocapbench.datasets.bvh_dataset.reference_joint` and everything below it), its
skeleton in the benchmark's terms (:func:`~mocapbench.datasets.bvh_dataset.body_skeleton`,
as :func:`~mocapbench.datasets.bvh_dataset.clip_from_bvh` builds it, with the file's own
hierarchy OFFSETs as the canonical ones, so bone lengths are the file's), its units (given, or detected from the body's size as the data sets do) and the
observed world positions: the file's own forward kinematics, position channels included
(a file whose joints have per-frame position channels carries its noise there).

The positions-onto-the-skeleton writer that uses these (IK, then the channels) is
:func:`mocapbench.retarget.positions_to_bvh`; it sits above the methods because it runs the
IK solver of :mod:`mocapbench.methods.ik`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple, Union

import numpy as np

from mocapbench.errors import InputError

from . import bvh as bvhfile
from .bvh_dataset import body_joints, body_skeleton, detect_scale, reference_joint, units_to_scale
from .skeleton import Skeleton

__all__ = ["Capture", "load_capture", "reconstruction_error", "rotation_columns", "position_columns",
           "trajectory_carrier"]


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
    world = b.positions()[:, body]
    return Capture(b, body, body_skeleton(b.skeleton, offsets, scale), offsets, float(scale), unit_text, world, notes)




# --------------------------------------------------------------------------------------
# The layout a writer fills
# --------------------------------------------------------------------------------------
def rotation_columns(sk: bvhfile.BVHSkeleton, j: int) -> List[int]:
    """The motion columns of joint ``j``'s rotation channels, in channel order."""
    start = int(sk.channel_starts[j])
    return [start + n for n, c in enumerate(sk.channels[j]) if c in bvhfile.ROTATION_CHANNELS]


def position_columns(sk: bvhfile.BVHSkeleton, j: int) -> Dict[int, int]:
    """``{axis: motion column}`` of joint ``j``'s position channels (0 x, 1 y, 2 z)."""
    start = int(sk.channel_starts[j])
    return {bvhfile.POSITION_CHANNELS.index(c): start + n for n, c in enumerate(sk.channels[j])
            if c in bvhfile.POSITION_CHANNELS}


def trajectory_carrier(sk: bvhfile.BVHSkeleton, ref: int) -> int:
    """The joint whose translation channels carry the root trajectory: the reference joint,
    or the nearest ancestor with all three position channels."""
    j = ref
    while j >= 0:
        if len(position_columns(sk, j)) == 3:
            return j
        j = int(sk.parents[j])
    raise InputError(f"no joint at or above {sk.names[ref]!r} has all three position channels to carry the "
                     f"body's trajectory")



def reconstruction_error(b: Union[bvhfile.BVH, np.ndarray], target_body: np.ndarray, scale: float) -> Dict[str, float]:
    """Max and mean distance (mm) over body joints and frames between ``b``'s joint positions
    (a BVH, or its body joints' positions (T, J_body, 3) already computed) and ``target_body``
    (T, J_body, 3, file units)."""
    got = b.positions()[:, body_joints(b.skeleton)] if isinstance(b, bvhfile.BVH) else np.asarray(b)
    d = np.linalg.norm(got - target_body, axis=-1) * (scale * 1000.0)
    return {"max": float(d.max()) if d.size else 0.0, "mean": float(d.mean()) if d.size else 0.0}

