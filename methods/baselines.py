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

    x: (T, J, 3), mask: (T, J). The loop runs over joints, not frames.
    """
    out = np.array(x, dtype=np.float64, copy=True)
    t = np.arange(x.shape[0])
    for j in range(x.shape[1]):
        seen = mask[:, j]
        if seen.all() or not seen.any():
            continue
        for c in range(x.shape[2]):
            out[~seen, j, c] = np.interp(t[~seen], t[seen], x[seen, j, c])
    return out


@register_method("linear-fill", causal=False)
def linear_fill(noisy, mask, skeleton, fps):
    """Mask-aware baseline: unobserved joints are interpolated linearly from their
    neighbouring observed frames; observed joints pass through untouched."""
    return fill_linear(noisy, np.asarray(mask, dtype=bool))
