"""The field's usual pose metrics, in millimetres, on root-relative joints.

All of them work on the non-root joints only: in the benchmark representation every joint's
row is relative to the root of the same frame, while the root's own row is a displacement,
not a position, so it is left out (the thesis's ``mse`` and ``grad`` cover it).
"""

from __future__ import annotations

import math

import numpy as np

from mocapbench.compiled import MIN_ROUNDING_WORK, load

from .core import check_pair, lengths, register_metric

MM = 1000.0  # metres -> millimetres
# PA-MPJPE's alignment as a compiled loop over frames (numba), taken from MIN_ROUNDING_WORK
# joint-frames whatever the process loaded before: its rotation agrees with LAPACK's SVD to
# rounding, not to the bit, so the choice depends on the input's size alone.
KERNELS = "mocapbench.metrics._kernels"


def _non_root(x: np.ndarray, root: int) -> np.ndarray:
    """The joints but the root: a view where the root is the first or the last joint (as
    BVH's order puts it), a copy otherwise."""
    root = int(root) % x.shape[1]
    if root == 0:
        return x[:, 1:, :]
    if root == x.shape[1] - 1:
        return x[:, :-1, :]
    keep = np.ones(x.shape[1], dtype=bool)
    keep[root] = False
    return x[:, keep, :]


def per_frame_mpjpe(y_true, y_pred, root: int = 0) -> np.ndarray:
    """(T,) mean Euclidean joint error of each frame over the non-root joints, in mm."""
    a, b = check_pair(y_true, y_pred)
    return MM * lengths(_non_root(a, root) - _non_root(b, root)).mean(axis=1)


@register_metric("mpjpe", better="lower", unit="mm", needs=("root",))
def mpjpe(y_true, y_pred, root: int = 0) -> float:
    """Mean per-joint position error: Euclidean distance, mean over frames and non-root joints.

    Root-relative coordinates (the representation's own), the root's displacement row excluded.
    """
    return float(per_frame_mpjpe(y_true, y_pred, root).mean())


def procrustes_align(target: np.ndarray, source: np.ndarray) -> np.ndarray:
    """``source`` (T, N, 3) aligned to ``target`` per frame by the similarity transform
    (scale, rotation without reflection, translation) that minimises the squared error.

    Batched over frames (one SVD of T 3x3 matrices). Row-vector convention: the aligned
    frame is ``s * (Y - mean Y) @ R + mean X`` with ``R = U D V^T`` from the SVD of
    ``H = (Y - mean Y)^T (X - mean X)`` and ``D`` flipping the last axis when ``det(U V^T) < 0``
    (Umeyama 1991). A source frame with all points equal gets scale 0 (the target's centroid).
    """
    n = target.shape[1]
    mu_x = np.einsum("tnc->tc", target)[:, None, :] / n  # the means over points, a strided sum
    mu_y = np.einsum("tnc->tc", source)[:, None, :] / n
    x0, y0 = target - mu_x, source - mu_y
    h = np.matmul(y0.transpose(0, 2, 1), x0)  # (T, 3, 3)
    u, sv, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    d[d == 0] = 1.0
    u[:, :, 2] *= d[:, None]  # U D: flip the last singular direction where needed
    sv[:, 2] *= d
    rot = u @ vt
    var_y = np.einsum("tni,tni->t", y0, y0)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(var_y > 0, sv.sum(axis=1) / np.where(var_y > 0, var_y, 1.0), 0.0)
    return scale[:, None, None] * (y0 @ rot) + mu_x


@register_metric("pa_mpjpe", better="lower", unit="mm", needs=("root",))
def pa_mpjpe(y_true, y_pred, root: int = 0) -> float:
    """MPJPE after per-frame Procrustes alignment (scale, rotation without reflection, translation).

    Over the same non-root, root-relative joints as :func:`mpjpe`; the alignment is fitted
    to those joints of each frame by least squares. From
    :data:`~mocapbench.compiled.MIN_ROUNDING_WORK` joint-frames a compiled loop over frames
    aligns them (:func:`mocapbench.metrics._kernels.pa_error_sum`, the same value to rounding).
    """
    a, b = check_pair(y_true, y_pred)
    x, y = _non_root(a, root), _non_root(b, root)
    kernels = load(KERNELS) if x.shape[0] * x.shape[1] >= MIN_ROUNDING_WORK else None
    if kernels is not None:
        return float(MM * kernels.pa_error_sum(x, y) / (x.shape[0] * x.shape[1]))
    aligned = procrustes_align(x, y)
    return float(MM * lengths(aligned - x).mean())


@register_metric("accel", better="lower", unit="mm/frame^2", needs=("root",))
def accel(y_true, y_pred, root: int = 0) -> float:
    """Acceleration error: norm of the difference of second differences, mean over frames and non-root joints.

    Second difference ``x[t+1] - 2 x[t] + x[t-1]`` per frame (no division by the frame
    interval, hence mm per frame^2), for t = 1 .. T-2. NaN for fewer than three frames.
    """
    a, b = check_pair(y_true, y_pred)
    if a.shape[0] < 3:
        return math.nan
    d = _non_root(b, root) - _non_root(a, root)
    acc = d[2:] - 2.0 * d[1:-1] + d[:-2]  # second difference is linear: diff of errors
    return float(MM * lengths(acc).mean())


def worst_count(n_frames: int, fraction: float = 0.01) -> int:
    """How many frames the worst ``fraction`` is: floor(fraction * T), at least one."""
    return max(1, int(math.floor(fraction * n_frames + 1e-9)))


@register_metric("mpjpe_worst1", better="lower", unit="mm", needs=("root",))
def mpjpe_worst1(y_true, y_pred, root: int = 0) -> float:
    """Mean per-frame MPJPE over the worst 1% of frames (floor(T/100), at least one frame).

    A tail measure: a method that is good on average but fails badly on a few frames
    (a swapped limb, a lost track) shows here.
    """
    per = per_frame_mpjpe(y_true, y_pred, root)
    k = worst_count(per.shape[0])
    return float(np.partition(per, per.shape[0] - k)[per.shape[0] - k :].mean())


__all__ = ["mpjpe", "pa_mpjpe", "accel", "mpjpe_worst1", "per_frame_mpjpe", "procrustes_align", "worst_count"]
