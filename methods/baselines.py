"""The reference points every leaderboard needs: do nothing, and fill gaps linearly."""

from __future__ import annotations

import numpy as np

from .base import check_frame, register_method


@register_method("identity", causal=True)
def identity(noisy, mask, skeleton, fps):
    """The noisy input as a system with no denoiser reports it, unobserved joints at zero
    (as the thesis's data has them): the leaderboard's 'noise' row."""
    return np.where(np.asarray(mask, dtype=bool)[..., None], noisy, 0.0)


class _IdentityStream:
    """``identity`` one frame at a time: the frame, unobserved joints at zero."""

    def __init__(self, skeleton, fps: float):
        self.J = skeleton.n_joints

    def reset(self) -> None:
        pass

    def step(self, frame: np.ndarray, mask: np.ndarray) -> np.ndarray:
        frame, mask = check_frame(frame, mask, self.J)
        return np.where(mask[:, None], frame, 0.0)


#: the per-frame stepper of live mode: a plain function's ``stream(skeleton, fps, **params)``
identity.stream = _IdentityStream


def fill_linear(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Linear interpolation over unobserved frames, per joint coordinate; edges hold the
    nearest observation; a joint never observed stays as it is.

    x: (T, J, 3), mask: (T, J). Vectorised over frames and joints: each unobserved entry's
    previous and next observed frames come from running maxima and minima of frame indices,
    and its value is ``np.interp``'s formula, ``slope * (t - t0) + x0`` with ``slope = (x1 -
    x0) / (t1 - t0)``, so the same bits as ``np.interp`` per joint coordinate (tests compare).
    """
    out = np.array(x, dtype=np.float64, copy=True)
    n, n_joints = out.shape[:2]
    if n == 0:
        return out
    seen = np.ascontiguousarray(np.asarray(mask, dtype=bool).T)  # (J, T): each joint's frames contiguous
    frames = np.arange(n)
    prev = np.maximum.accumulate(np.where(seen, frames, -1), axis=1)  # last observed frame <= t
    nxt = np.minimum.accumulate(np.where(seen, frames, n)[:, ::-1], axis=1)[:, ::-1]  # first >= t
    gap_j, gap_t = np.nonzero(~seen & (prev[:, -1:] >= 0))  # unobserved entries of observed joints
    if gap_t.size == 0:
        return out
    t0, t1 = prev[gap_j, gap_t], nxt[gap_j, gap_t]
    before, after = t0 < 0, t1 >= n  # edges: the nearest observation
    t0 = np.where(before, t1, t0)
    t1 = np.where(after, t0, t1)
    rows = out.reshape(n * n_joints, -1)
    x0, x1 = rows.take(t0 * n_joints + gap_j, axis=0), rows.take(t1 * n_joints + gap_j, axis=0)
    inside = ~(before | after)
    span = np.where(inside, t1 - t0, 1).astype(np.float64)[:, None]
    value = (x1 - x0) / span * (gap_t - t0).astype(np.float64)[:, None] + x0
    rows[gap_t * n_joints + gap_j] = np.where(inside[:, None], value, x0)
    return out


@register_method("linear-fill", causal=False)
def linear_fill(noisy, mask, skeleton, fps):
    """Mask-aware baseline: unobserved joints are interpolated linearly from their
    neighbouring observed frames; observed joints pass through untouched."""
    return fill_linear(noisy, np.asarray(mask, dtype=bool))
