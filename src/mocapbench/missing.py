"""What a capture is missing, and the benchmark representation a method sees of it.

With ``missing_zero``, a body joint whose world position is at the origin (within
``zero_tol`` metres, 1 um by default, so that a value written with finitely many digits
still counts) is unobserved, as solvers write lost markers; a joint at the origin in
*every* frame is a convention (root-centred data), not a lost marker, and is left alone.
With ``detect`` the shared outlier detector (:func:`mocapbench.methods._robust.detect_outliers`:
bones broken by more than ``bone_tol`` metres, confirmed by the temporal test at
``jump_tol`` metres) marks more entries unobserved before denoising.

In the representation (:func:`observed_representation`), where the reference joint itself
is missing its world position is interpolated linearly from the frames that see it (the
other joints of that frame are relative to it), and its displacement row is marked
unobserved there.
"""

from __future__ import annotations

from typing import Any, Dict, List, Tuple

import numpy as np

from mocapbench.datasets.capture import Capture
from mocapbench.datasets.representation import to_representation
from mocapbench.errors import InputError
from mocapbench.methods._robust import detect_outliers
from mocapbench.methods.baselines import fill_linear

__all__ = ["DEFAULT_ZERO_TOL", "DEFAULT_BONE_TOL", "DEFAULT_JUMP_TOL", "missing_masks", "fill_root",
           "observed_representation", "frames_and_entries"]

DEFAULT_ZERO_TOL = 1e-6  # metres: "at the origin", allowing for the digits a file keeps
DEFAULT_BONE_TOL = 0.04  # metres: a bone longer or shorter than this is broken
DEFAULT_JUMP_TOL = 0.04  # metres: the detector's temporal test


def frames_and_entries(m: np.ndarray) -> Dict[str, int]:
    """How many entries of a (T, J) mask are set, and in how many frames."""
    return {"joint_frames": int(m.sum()), "frames": int(m.any(axis=1).sum())}


def missing_masks(capture: Capture, *, missing_zero: bool = False, detect: bool = True,
                  zero_tol: float = DEFAULT_ZERO_TOL, bone_tol: float = DEFAULT_BONE_TOL,
                  jump_tol: float = DEFAULT_JUMP_TOL) -> Dict[str, Any]:
    """What is treated as missing, (T, J_body) bool each: ``zero`` (at the origin, with
    ``missing_zero``), ``detected`` (by the detector, with ``detect``; its ``bone`` and
    ``temporal`` parts), ``missing`` (their union); plus the representation ``rep`` and
    ``mask`` the method sees and ``notes``."""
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

