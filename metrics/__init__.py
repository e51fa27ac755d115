"""Shared metrics: the thesis's mse, bone-length and joint-gradient errors plus the field's
usual MPJPE family, all behind one registry (see :mod:`mocapbench.metrics.core` for the
calling convention).

    from mocapbench.metrics import score
    score(clean, estimate, skeleton)  # {"accel": ..., "ble": ..., "grad": ..., "mse": ...}
"""

from .core import (
    METRICS,
    badness,
    ble,
    bone_vectors,
    check_pair,
    grad,
    grad_ratio,
    joint_gradient,
    metric_info,
    mse,
    register_metric,
    score,
)
from .extra import accel, mpjpe, mpjpe_worst1, pa_mpjpe, per_frame_mpjpe, procrustes_align
from .world import lag, peak_speed, root_drift_final, root_drift_max, world_mpjpe

__all__ = [
    "METRICS",
    "badness",
    "register_metric",
    "metric_info",
    "score",
    "check_pair",
    "mse",
    "ble",
    "bone_vectors",
    "grad",
    "grad_ratio",
    "joint_gradient",
    "mpjpe",
    "pa_mpjpe",
    "accel",
    "mpjpe_worst1",
    "per_frame_mpjpe",
    "procrustes_align",
    "world_mpjpe",
    "root_drift_final",
    "root_drift_max",
    "lag",
    "peak_speed",
]
