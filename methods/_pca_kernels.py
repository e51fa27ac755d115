"""The PCA denoisers' normal equations solved as a compiled loop over rows (numba).

:func:`spd_solve_packed` solves one small symmetric positive definite system per row, its
matrix given as the upper triangle the normal equations are built in: each row's matrix is
unpacked into one scratch array, factored by LAPACK's Cholesky (numba's
``np.linalg.cholesky``, which calls it) and solved by the two triangular substitutions.
numpy's batched ``np.linalg.solve`` does an LU factorisation per matrix behind a copy in and
out of each; for the 32- to 96-component subspaces of ``pca`` and ``pca-window`` that
machinery cost more than the arithmetic (``bench/test_bench_pca.py`` measures both). The
solution is the LU one's to rounding; a row whose matrix is not numerically positive
definite is reported, and the caller solves it by LU as before.

Loaded through :func:`mocapbench.compiled.load`: this module imports numba.
"""

from __future__ import annotations

import numba
import numpy as np

from mocapbench.compiled import JIT


@numba.njit(**JIT)
def _solve_rows(packed, diag, rhs, out, ok):
    n, k = rhs.shape
    a = np.empty((k, k))
    y = np.empty(k)
    for r in range(n):
        p = 0
        for i in range(k):
            for j in range(i, k):
                v = packed[r, p]
                a[i, j] = v
                a[j, i] = v
                p += 1
            a[i, i] += diag[i]
        try:
            low = np.linalg.cholesky(a)
        except Exception:  # not positive definite to rounding: the caller takes LU
            ok[r] = False
            continue
        ok[r] = True
        for i in range(k):  # L y = rhs
            s = rhs[r, i]
            for j in range(i):
                s -= low[i, j] * y[j]
            y[i] = s / low[i, i]
        for i in range(k - 1, -1, -1):  # L^T z = y
            s = y[i]
            for j in range(i + 1, k):
                s -= low[j, i] * out[r, j]
            out[r, i] = s / low[i, i]


def spd_solve_packed(packed: np.ndarray, diag: np.ndarray, rhs: np.ndarray):
    """Per row ``r``, z of ``(A_r + diag(diag)) z = rhs[r]``: ``packed`` (N, k(k+1)/2) the
    upper triangles of the symmetric A_r, row by row as :func:`numpy.triu_indices` orders
    them; ``diag`` (k,), ``rhs`` (N, k). Returns ``(z (N, k), ok (N,) bool)``; where ``ok`` is
    False the row's matrix has no Cholesky factor and its ``z`` is undefined."""
    rhs = np.ascontiguousarray(rhs, dtype=np.float64)
    out = np.empty_like(rhs)
    ok = np.empty(rhs.shape[0], dtype=np.bool_)
    _solve_rows(np.ascontiguousarray(packed, dtype=np.float64), np.ascontiguousarray(diag, dtype=np.float64), rhs,
                out, ok)
    return out, ok
