"""The few verbs a notebook needs, re-exported lazily as ``mocapbench.<verb>``::

    import mocapbench as mb

    clip = mb.load_bvh("walk.bvh", units="cm")        # a Clip, metres, benchmark representation
    sample = mb.corrupt(clip, "jitter", seed=0)        # .clean, .noisy, .mask
    method = mb.create_method("butterworth")
    estimate = method.denoise(sample.noisy, sample.mask, clip.skeleton, clip.fps)
    mb.score(sample.clean, estimate, clip.skeleton, ["mpjpe", "accel"])
    mb.save_bvh(clip, "walk.clean.bvh", positions=estimate)

``create_method``, ``corrupt``, ``score`` and ``evaluate`` are the library's own functions
(:func:`mocapbench.methods.create_method`, :func:`mocapbench.noise.corrupt`,
:func:`mocapbench.metrics.score`, :func:`mocapbench.evaluation.evaluate`); this module adds
reading and writing a single BVH file as a clip.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional, Union

import numpy as np

from mocapbench.datasets import bvh as bvhfile
from mocapbench.datasets.bvh_dataset import clip_from_bvh, units_to_scale
from mocapbench.datasets.representation import to_world
from mocapbench.datasets.skeleton import Clip
from mocapbench.errors import MocapbenchError
from mocapbench.retarget import positions_to_bvh

PathLike = Union[str, os.PathLike]


def load_bvh(path: PathLike, units=None) -> Clip:
    """Read one BVH file as a benchmark :class:`~mocapbench.datasets.skeleton.Clip`.

    ``units``: the file's unit (``"m"``, ``"cm"``, ``"mm"``, ``"in"``) or metres per file unit;
    ``None`` guesses it from the body's size and warns. The clip's ``positions`` (T, J, 3) are
    in metres in the benchmark representation (root row: displacement from the previous
    frame; other rows relative to the root), Y up; ``clip.skeleton`` holds the body joints.
    The clip keeps what :func:`save_bvh` needs to write positions back onto the file's skeleton.
    """
    return clip_from_bvh(bvhfile.load(path), scale=units_to_scale(units))


def save_bvh(clip: Clip, path: PathLike, positions: Optional[np.ndarray] = None, *,
             overwrite: bool = False) -> Path:
    """Write ``positions`` (T, J, 3, metres, benchmark representation: what a method's
    ``denoise`` returns; default the clip's own) as a BVH with the skeleton, joint order,
    channel layout and frame rate of the file ``clip`` was read from, its rotations solved by
    bone-length-constrained IK (as ``mocapbench denoise`` writes). The file is written through
    a temporary file and a rename; an existing ``path`` is replaced only with ``overwrite``.
    Returns the path written."""
    source = getattr(clip, "bvh", None)
    if source is None:
        raise MocapbenchError(f"clip {clip.name!r} was not read from a BVH file (use load_bvh); "
                              "there is no skeleton to write it onto")
    rep = clip.positions if positions is None else np.asarray(positions, dtype=np.float64)
    if rep.shape != clip.positions.shape:
        raise MocapbenchError(f"positions have shape {rep.shape}, clip {clip.name!r} has {clip.positions.shape}")
    if not np.all(np.isfinite(rep)):
        raise MocapbenchError("positions have NaN or inf values")
    world = to_world(rep, 0, clip.origin) / clip.scale  # file units
    out, _ = positions_to_bvh(source, world, clip.skeleton, clip.bvh_offsets, clip.scale)
    return bvhfile.save(out, path, overwrite=overwrite)
