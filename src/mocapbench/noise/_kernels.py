"""Compiled kernels of the noise models (numba).

:func:`compose_swaps`: the swap noise's composition of transpositions (each active pair
exchanges the two joints' rows, the pairs in their order), one entry at a time. The numpy
code in :mod:`mocapbench.noise.realistic` applies the pairs in layers of disjoint pairs, a few
array operations per layer; on a skeleton with many close joints (fingers, or bodies whose
joints wander) the layers are many and small, and their Python overhead is most of a training
batch's noise. The same permutations (tests compare them).

Loaded through :func:`mocapbench.compiled.load`: this module imports numba.
"""

from __future__ import annotations

import numba
import numpy as np

from mocapbench.compiled import JIT


@numba.njit(**JIT)
def _compose(perm, active, pairs):
    n_batch, n_pairs, n_frames = active.shape
    for b in range(n_batch):
        for p in range(n_pairs):
            i, k = pairs[p, 0], pairs[p, 1]
            for t in range(n_frames):
                if active[b, p, t]:
                    perm[b, t, i], perm[b, t, k] = perm[b, t, k], perm[b, t, i]


def compose_swaps(perm: np.ndarray, active: np.ndarray, pairs: np.ndarray) -> None:
    """Apply, in place on ``perm`` (B, T, J) int64, the transposition of each pair ``pairs[p]``
    (P, 2) wherever ``active[:, p]`` (B, P, T) is set, the pairs in their order."""
    _compose(perm, np.ascontiguousarray(active), np.ascontiguousarray(pairs, dtype=np.int64))
