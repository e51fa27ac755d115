"""Metrics that see what a user sees: where the body is in the world, lag, and fast motion.

The benchmark representation scores the pose relative to the root and the root's per-frame
displacement, so a prediction whose root slides away a little every frame looks nearly
perfect there. These metrics integrate the displacement row back to world positions
(:func:`mocapbench.datasets.representation.to_world`, both clips from the same origin) and
score the drift it accumulates, and they measure the two failures users of smoothers report
most: lag (causal filters) and flattened fast moves (over-smoothing).
"""

from __future__ import annotations

import numpy as np

from mocapbench.datasets.representation import root_trajectory, to_world

from .core import check_pair, lengths, register_metric
from .extra import MM, _non_root

#: the largest lag :func:`lag` looks for, in frames (and at most a quarter of the clip)
MAX_LAG = 30


@register_metric("wmpjpe", better="lower", unit="mm", needs=("root",),
                 doc="World MPJPE: mean joint error (root included) after integrating the root's path, mm")
def world_mpjpe(y_true, y_pred, root: int = 0) -> float:
    """Mean Euclidean error over frames and all joints of the world positions, the root's
    displacement row integrated from the same origin for both clips (mm). A root that drifts
    moves every joint, so drift counts here in full."""
    a, b = check_pair(y_true, y_pred)
    return float(MM * lengths(to_world(a, root) - to_world(b, root)).mean())


def _drift(y_true, y_pred, root: int) -> np.ndarray:
    a, b = check_pair(y_true, y_pred)
    return MM * lengths(root_trajectory(a, root) - root_trajectory(b, root))


@register_metric("drift_final", better="lower", unit="mm", needs=("root",),
                 doc="Root position error on the last frame (integrated root path), mm")
def root_drift_final(y_true, y_pred, root: int = 0) -> float:
    """Distance between the predicted and true root positions on the clip's last frame, both
    integrated from the same origin (mm): where the body ends up."""
    return float(_drift(y_true, y_pred, root)[-1])


@register_metric("drift_max", better="lower", unit="mm", needs=("root",),
                 doc="Largest root position error over the clip (integrated root path), mm")
def root_drift_max(y_true, y_pred, root: int = 0) -> float:
    """The largest distance between predicted and true root positions over the clip (mm)."""
    return float(_drift(y_true, y_pred, root).max())


def _velocities(x: np.ndarray, root: int) -> np.ndarray:
    """(T-1, 3(J-1)) frame-to-frame velocities of the non-root joints (root-relative)."""
    v = np.diff(_non_root(x, root), axis=0)
    return v.reshape(v.shape[0], -1)


@register_metric("lag", better="zero", unit="frames", needs=("root",),
                 doc="Delay (frames) maximising the cross-correlation of predicted and true velocity")
def lag(y_true, y_pred, root: int = 0) -> float:
    """The delay ``k`` (frames, positive: the prediction is late) that maximises
    ``sum_t v_true[t] . v_pred[t + k]`` over the non-root joints' velocities, refined to a
    fraction of a frame by a parabola through the peak and its neighbours. Searched within
    +-``MAX_LAG`` frames and a quarter of the clip; 0 for clips too short or too still."""
    a, b = check_pair(y_true, y_pred)
    vt, vp = _velocities(a, root), _velocities(b, root)
    n = vt.shape[0]
    limit = min(MAX_LAG, n // 4)
    if limit < 1 or not np.any(vt) or not np.any(vp):
        return 0.0
    # Zero padding of ``limit`` frames keeps the searched lags free of the circular wrap.
    size = 1 << int(np.ceil(np.log2(n + limit)))
    spec = np.conj(np.fft.rfft(vt, size, axis=0)) * np.fft.rfft(vp, size, axis=0)
    corr = np.fft.irfft(spec.sum(axis=1), size)  # corr[k] = sum_t vt[t] vp[t + k] (circular)
    lags = np.arange(-limit, limit + 1)
    values = corr[lags % size]
    i = int(np.argmax(values))
    shift = 0.0
    if 0 < i < len(values) - 1:
        y0, y1, y2 = values[i - 1], values[i], values[i + 1]
        denom = y0 - 2.0 * y1 + y2
        if denom < 0:
            shift = 0.5 * (y0 - y2) / denom
    return float(lags[i] + shift)


@register_metric("peak_speed", better="one", unit="1", needs=("root",),
                 doc="Predicted / true peak joint speed, mean over joints (1 = fast moves kept)")
def peak_speed(y_true, y_pred, root: int = 0) -> float:
    """Mean over non-root joints of each joint's peak speed in the prediction, divided by the
    same mean in the truth: below 1 a method flattens fast moves, above 1 it adds spikes."""
    a, b = check_pair(y_true, y_pred)
    if a.shape[0] < 2:
        return 1.0
    st = lengths(np.diff(_non_root(a, root), axis=0)).max(axis=0).mean()
    sp = lengths(np.diff(_non_root(b, root), axis=0)).max(axis=0).mean()
    return float(sp / st) if st > 0 else 1.0
