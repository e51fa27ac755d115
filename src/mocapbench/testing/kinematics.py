"""A plain-loop forward kinematics: the reference :func:`mocapbench.datasets.kinematics.forward_kinematics`
is tested against (slow, obviously right)."""

from __future__ import annotations

import numpy as np

from mocapbench.datasets.kinematics import check_tree

__all__ = ["forward_kinematics_reference"]


def forward_kinematics_reference(parents, local_rotations, local_translations, return_rotations: bool = False):
    """The same as :func:`mocapbench.datasets.kinematics.forward_kinematics`, as a plain float64 loop over frames and joints
    (slow; the reference the vectorized version is tested against)."""
    parents = check_tree(parents)
    R = np.asarray(local_rotations, dtype=np.float64)
    t = np.asarray(local_translations, dtype=np.float64)
    T, J = R.shape[:2]
    pos = np.zeros((T, J, 3))
    glob = np.zeros((T, J, 3, 3))
    for f in range(T):
        for j in range(J):
            p = parents[j]
            if p < 0:
                glob[f, j] = R[f, j]
                pos[f, j] = t[f, j]
            else:
                for a in range(3):
                    pos[f, j, a] = pos[f, p, a] + sum(glob[f, p, a, b] * t[f, j, b] for b in range(3))
                    for c in range(3):
                        glob[f, j, a, c] = sum(glob[f, p, a, b] * R[f, j, b, c] for b in range(3))
    return (pos, glob) if return_rotations else pos
