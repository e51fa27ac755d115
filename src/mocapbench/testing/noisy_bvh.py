"""Synthetic noise written into a BVH file: the test captures of ``mocapbench denoise``.

:func:`make_noisy` corrupts a clean file the way the benchmark corrupts its clips and writes
the result back as a BVH with the file's own skeleton and channel layout:

1. The clip in the benchmark representation (:func:`~mocapbench.datasets.bvh_dataset.clip_from_bvh`
   with the file's own hierarchy OFFSETs as the canonical ones) is corrupted with
   :func:`mocapbench.noise.corrupt`. The ``paper`` noise turns and mirrors the body; both are
   switched off here (``rotate=False, mirror=0.0``) so that the noisy file lines up with the
   clean one.
2. World positions: :func:`~mocapbench.datasets.representation.to_world` with the clip's
   origin, metres back to file units. Zeroed (unobserved) joints are put at the world origin,
   as motion-capture solvers write lost markers. (The paper noise also corrupts the root's
   displacement row, so the noisy body's trajectory wanders: that is the thesis's noise.)
3. Into the file:

   * *exact*, when every body joint (the reference joint and below) has all three position
     channels (the Bandai-Namco layout: 6 channels each): each joint's local translation
     channels carry its noisy position relative to its parent, in the parent's frame, with
     the clean file's rotations kept; the reference joint's carry its noisy world position
     through its ancestors' transforms. Loading the file gives the noisy world positions
     back to the precision of the text (10 significant digits; measured below 1e-6 file units).
   * *lossy*, otherwise (3 rotation channels per joint, as in CMU files): rotations solved
     by the bone-length-constrained IK of :func:`mocapbench.retarget.positions_to_bvh` from
     the observed noisy positions, the twist taken from the clean file. Fixed bones cannot
     hold the noise that changes bone lengths, and a joint cannot leave its parent to sit at
     the origin, so zeroed joints are not in the file (the IK treats them as unobserved) and
     the remaining noise is only what a rigid skeleton can show. ``NoisyCapture.exact`` says
     which way a file was made, and ``NoisyCapture.max_error`` how far its positions are from
     the noisy ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Union

import numpy as np

from mocapbench.datasets import bvh as bvhfile
from mocapbench.datasets.bvh_dataset import body_joints, clip_from_bvh, detect_scale, units_to_scale
from mocapbench.datasets.representation import to_world
from mocapbench.datasets.skeleton import Clip
from mocapbench.errors import InputError
from mocapbench.missing import fill_root
from mocapbench.noise import corrupt, create_noise
from mocapbench.retarget import positions_to_bvh

__all__ = ["NoisyCapture", "make_noisy", "write_noisy", "world_to_translations", "with_position_channels"]


@dataclass(eq=False)
class NoisyCapture:
    """What :func:`make_noisy` made: the noisy ``bvh``, the ``clean`` clip it came from (the
    benchmark representation, metres), the noise ``sample`` (``sample.mask``: True where
    observed), the noisy world positions ``world`` (T, J_body, 3, file units, zeroed joints
    at the origin) that were meant to go into the file, ``zeroed`` (T, J_body) where the noise
    left a joint unobserved, ``exact`` (the file reproduces ``world``) and ``max_error`` (file
    units: the largest distance between the file's joint positions and ``world``, over the
    entries the file can hold; zeroed entries are left out in a lossy file)."""

    bvh: bvhfile.BVH
    clean: Clip
    sample: Any
    world: np.ndarray
    zeroed: np.ndarray
    exact: bool
    max_error: float
    body: np.ndarray
    scale: float


def _load(source) -> bvhfile.BVH:
    if isinstance(source, bvhfile.BVH):
        return source
    return bvhfile.load(source)


def world_to_translations(b: bvhfile.BVH, world_body: np.ndarray) -> np.ndarray:
    """(T, J, 3) local translations that put the body joints at ``world_body`` (T, J_body, 3,
    file units) under the file's own rotations: ``t_j = G_p^T (w_j - w_p)``, ``G_p`` the
    parent's world rotation (rotations do not depend on translations, so the input's serve).
    Joints above the reference keep theirs."""
    sk = b.skeleton
    body = body_joints(sk)
    world_body = np.asarray(world_body, dtype=np.float64)
    if world_body.shape != (b.n_frames, len(body), 3):
        raise ValueError(f"positions must be ({b.n_frames}, {len(body)}, 3) for the file's {len(body)} body "
                         f"joints, got {world_body.shape}")
    trans = b.local_translations()
    world_in, glob = b.fk()
    world = world_in.copy()
    world[:, body] = world_body
    kids = body  # every body joint, the reference included; its parent is an ancestor or -1
    par = sk.parents[kids]
    has_parent = par >= 0
    k, p = kids[has_parent], par[has_parent]
    trans[:, k] = np.einsum("tjba,tjb->tja", glob[:, p], world[:, k] - world[:, p])
    if not has_parent.all():  # the reference joint is the BVH root: its translation is its place
        trans[:, kids[~has_parent]] = world[:, kids[~has_parent]]
    return trans


def with_position_channels(b: bvhfile.BVH) -> bvhfile.BVH:
    """The same motion with ``Xposition Yposition Zposition`` channels (holding the OFFSET)
    added in front of every joint that lacks any, so that noise can be written into it
    exactly (the Bandai-Namco layout). Joints that have some position channels keep their
    list; loading the result gives the same positions as ``b``."""
    sk = b.skeleton
    channels, columns = [], []
    trans = b.local_translations()
    for j, chans in enumerate(sk.channels):
        start = int(sk.channel_starts[j])
        if any(c in bvhfile.POSITION_CHANNELS for c in chans):
            channels.append(tuple(chans))
            columns.extend(b.motion[:, start + n] for n in range(len(chans)))
        else:
            channels.append(bvhfile.POSITION_CHANNELS + tuple(chans))
            columns.extend(trans[:, j, a] for a in range(3))
            columns.extend(b.motion[:, start + n] for n in range(len(chans)))
    new = bvhfile.BVHSkeleton(list(sk.names), sk.parents.copy(), sk.offsets.copy(), channels,
                              [(p, o.copy()) for p, o in sk.end_sites])
    motion = np.stack(columns, axis=1) if columns else np.zeros((b.n_frames, 0))
    return bvhfile.BVH(new, motion.reshape(b.n_frames, new.n_channels), b.frame_time, path=None)


def _set_translations(b: bvhfile.BVH, trans: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """A copy of ``b.motion`` with the position channels of ``joints`` set from ``trans``."""
    sk = b.skeleton
    motion = b.motion.copy()
    for j in joints.tolist():
        start = int(sk.channel_starts[j])
        for n, c in enumerate(sk.channels[j]):
            if c in bvhfile.POSITION_CHANNELS:
                motion[:, start + n] = trans[:, j, bvhfile.POSITION_CHANNELS.index(c)]
    return motion


def _full_position_channels(sk: bvhfile.BVHSkeleton, joints: np.ndarray) -> bool:
    return all(set(bvhfile.POSITION_CHANNELS) <= set(sk.channels[j]) for j in joints.tolist())


def make_noisy(clean_bvh, noise: Union[str, Any] = "paper", seed: int = 0, units=None,
               name: Optional[str] = None, **noise_params) -> NoisyCapture:
    """Corrupt a clean BVH (a path or a parsed :class:`~mocapbench.datasets.bvh.BVH`) with a
    noise model and express the result as a BVH (see the module docstring).

    ``noise``: a registered name or a model instance; for ``"paper"``, ``rotate`` and
    ``mirror`` default to off here (pass them to override). ``seed`` and the clip's name
    (``name``, default the file's stem) make the draw reproducible. ``units``: the file's
    units (None: detected from the body's size, as the data sets do).
    """
    b = _load(clean_bvh)
    if b.n_frames == 0:
        raise InputError("the file has no frames to corrupt", path=str(b.path))
    sk = b.skeleton
    offsets = sk.offsets.copy()
    scale = units_to_scale(units)
    if scale is None:
        scale = detect_scale(sk, offsets, name=str(b.path))[0]
    if isinstance(noise, str):
        if noise == "paper":
            noise_params = {"rotate": False, "mirror": 0.0, **noise_params}
        noise = create_noise(noise, **noise_params)
    elif noise_params:
        raise InputError("noise parameters go with a noise name, not with a model instance")
    clip = clip_from_bvh(b, offsets=offsets, scale=scale, name=name)
    sample = corrupt(clip, noise, seed)
    world_m = to_world(sample.noisy, clip.skeleton.root, clip.origin)
    zeroed = ~np.asarray(sample.mask, dtype=bool)
    world_m[zeroed] = 0.0
    world = world_m / scale
    body = body_joints(sk)

    if _full_position_channels(sk, body):
        trans = world_to_translations(b, world)
        out = bvhfile.BVH(sk.copy(), _set_translations(b, trans, body), b.frame_time, path=None)
        exact = True
        keep = np.ones_like(zeroed)
    else:
        seen = ~zeroed
        target = fill_root(world, seen[:, 0])
        out, _ = positions_to_bvh(b, target, clip.skeleton, offsets, scale, mask=seen)
        exact = False
        keep = seen
    got = bvhfile.loads(bvhfile.dumps(out)).positions()[:, body]
    err = np.linalg.norm(got - world, axis=-1)
    max_error = float(err[keep].max()) if keep.any() else 0.0
    return NoisyCapture(out, clip, sample, world, zeroed, exact, max_error, body, float(scale))


def write_noisy(clean_bvh, noise: Union[str, Any] = "paper", seed: int = 0, **options) -> bvhfile.BVH:
    """The noisy BVH of :func:`make_noisy` (save it with :func:`mocapbench.datasets.bvh.save`)."""
    return make_noisy(clean_bvh, noise, seed, **options).bvh
