"""The Kalman core's linear recursions as a compiled loop over time (numba).

:func:`linear_recursion_compiled` runs ``x_t = A_t x_{t-1} + b_t`` frame after frame, each
joint's three coordinates through that joint's (n, n) matrix: the forward filter once its
gains are known and the RTS smoother's backward pass (:func:`mocapbench.methods._kalman_core.linear_scan`,
whose numpy code reaches the same states by stepping chunks of frames at once). A frame's
work is a few dozen products per joint, so the loop is bound by reading ``A`` and ``b`` once,
where the chunked numpy scan passes over them three times with temporaries in between. The
states are the sequential recursion's own; the numpy scan's agree with them to rounding (the
tests compare them).

Loaded through :func:`mocapbench.compiled.load`: this module imports numba.
"""

from __future__ import annotations

import numba
import numpy as np

from mocapbench.compiled import JIT, joint_part, split


def _c64(a) -> np.ndarray:
    """``a`` as the C-ordered float64 array the kernels take (no copy when it is one)."""
    return np.ascontiguousarray(a, dtype=np.float64)


@numba.njit(**JIT)
def _recursion(A, b, x0, out):
    """``out[t] = A[t] out[t-1] + b[t]`` from ``out[-1] = x0``: A (T, J, n*n) row-major,
    b and out (T, J, 3, n), x0 (J, 3, n). Each entry is summed as numpy's ``_apply_flat(A,
    x) + b`` sums it: the products in order, then ``b``."""
    n_t, n_j, n_c, n = b.shape
    for t in range(n_t):
        prev = x0 if t == 0 else out[t - 1]
        for j in range(n_j):
            for c in range(n_c):
                for i in range(n):
                    acc = A[t, j, i * n] * prev[j, c, 0]
                    for k in range(1, n):
                        acc += A[t, j, i * n + k] * prev[j, c, k]
                    out[t, j, c, i] = acc + b[t, j, c, i]


def linear_recursion_compiled(A: np.ndarray, b: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """(T, J, 3, n) states of ``x_t = A_t x_{t-1} + b_t`` from ``x0`` (J, 3, n); ``A`` (T, J,
    n*n) row-major, ``b`` (T, J, 3, n)."""
    b = _c64(b)
    out = np.empty_like(b)
    _recursion(_c64(A), b, _c64(x0), out)
    return out


@numba.njit(**JIT)
def _covariances(FF, Q, P0, used, R, Ps, Ks):
    """``_kalman_core._cov_loop`` frame after frame: the predict (``vec(P) @ FF + Q``) and
    the update of every joint's covariance, into ``Ps`` (T, J, n*n) and the gains into ``Ks``
    (T, J, n); ``used`` and ``R`` (T, J)."""
    n_t, n_j = used.shape
    n = Ks.shape[2]
    nn = n * n
    Pp = np.empty(nn)
    for t in range(n_t):
        for j in range(n_j):
            prev = P0[j] if t == 0 else Ps[t - 1, j]
            for e in range(nn):
                acc = prev[0] * FF[0, e]
                for f in range(1, nn):
                    acc += prev[f] * FF[f, e]
                Pp[e] = acc + Q[j, e]
            w = used[t, j] / (Pp[0] + R[t, j])
            for a in range(n):
                for b in range(n):
                    Ps[t, j, a * n + b] = Pp[a * n + b] - Pp[a] * Pp[b] * w
                Ks[t, j, a] = Pp[a] * w


def covariance_recursion_compiled(FF, Q, P0, used, R):
    """(T, J, n*n) filtered covariances and (T, J, n) gains of the data-independent recursion
    (``_kalman_core._covariance_recursion``), sequential: ``P0`` (J, n*n) the prior, ``used``
    (T, J) 1 where the measurement is used, ``R`` (T, J) its variances."""
    used = _c64(used)
    T, J = used.shape
    nn = FF.shape[0]
    n = int(round(nn ** 0.5))
    Ps, Ks = np.empty((T, J, nn)), np.empty((T, J, n))
    _covariances(_c64(FF), _c64(np.broadcast_to(Q, (J, nn))), _c64(np.broadcast_to(P0, (J, nn))), used,
                 _c64(np.broadcast_to(R, (T, J))), Ps, Ks)
    return Ps, Ks


@numba.njit(**JIT)
def _gated(z, mask, ok, flagged, has_flags, FT, FF, Q, R, thr, L, P_init, R_out, has_out, x0, P0,
           xs, Ps, used, lost):
    """The gated forward filter (``_kalman_core._forward_step``'s ``gated`` step) frame after
    frame: states into ``xs`` (T, J, 3, n), covariances into ``Ps`` (T, J, n*n), the
    measurements used and the re-initialisations into ``used`` / ``lost`` (T, J)."""
    n_t, n_j = mask.shape
    n = FT.shape[0]
    nn = n * n
    x = x0.copy()
    P = P0.copy()
    run = np.zeros(n_j, dtype=np.bool_)
    seen = np.zeros(n_j, dtype=np.int64)
    hist = np.zeros((n_j, 3, max(n - 1, 1)))
    xp = np.empty((3, n))
    Pp = np.empty(nn)
    nu = np.empty(3)
    for t in range(n_t):
        for j in range(n_j):
            for c in range(3):  # predict_state: x @ F'
                for i in range(n):
                    acc = x[j, c, 0] * FT[0, i]
                    for k in range(1, n):
                        acc += x[j, c, k] * FT[k, i]
                    xp[c, i] = acc
            for e in range(nn):  # predict_cov: vec(P) @ kron(F, F)' + Q
                acc = P[j, 0] * FF[0, e]
                for f in range(1, nn):
                    acc += P[j, f] * FF[f, e]
                Pp[e] = acc + Q[j, e]
            m = mask[t, j]
            for c in range(3):
                nu[c] = z[t, j, c] - xp[c, 0]
            nis = (nu[0] * nu[0] + nu[1] * nu[1] + nu[2] * nu[2]) / (Pp[0] + R[j])
            ready = seen[j] >= n
            passed = nis <= thr
            good = m and ((not ready) or (passed and (ok[t, j] or not run[j])))
            if has_flags and flagged[t, j]:
                good = False
            gone = m and ready and run[j] and ok[t, j] and not passed
            outlier = m and not good
            # update_cov: gain 0 where the measurement is not used
            if has_out:
                r_eff = R_out if outlier else R[j]
                w = (1.0 if (good or outlier) else 0.0) / (Pp[0] + r_eff)
            else:
                w = (1.0 if good else 0.0) / (Pp[0] + R[j])
            for a in range(n):
                for b in range(n):
                    P[j, a * n + b] = Pp[a * n + b] - Pp[a] * Pp[b] * w
            for c in range(3):
                for i in range(n):
                    x[j, c, i] = xp[c, i] + Pp[i] * w * nu[c]
            if gone:  # re-initialised from the last n measurements (z_t first)
                for c in range(3):
                    for i in range(n):
                        acc = z[t, j, c] * L[i, 0]
                        for k in range(1, n):
                            acc += hist[j, c, k - 1] * L[i, k]
                        x[j, c, i] = acc
                for e in range(nn):
                    P[j, e] = P_init[j, e]
                good = True
            if m:
                run[j] = not good
            seen[j] = min(seen[j] + (1 if good else 0), n)
            for c in range(3):
                for k in range(n - 2, 0, -1):
                    hist[j, c, k] = hist[j, c, k - 1]
                if n > 1:
                    hist[j, c, 0] = z[t, j, c]
            used[t, j] = good
            lost[t, j] = gone
        xs[t] = x
        Ps[t] = P


def gated_forward_compiled(z, mask, ok, flagged, FT, FF, Q, R, thr, L, P_init, R_out, x0, P0):
    """``kalman_forward``'s gated recursion, sequential: (x (T, J, 3, n), P (T, J, n*n), used,
    lost (T, J)). ``flagged`` (T, J) or None, ``R_out`` the outliers' variance or None."""
    T, J = mask.shape
    n = FT.shape[0]
    xs, Ps = np.empty((T, J, 3, n)), np.empty((T, J, n * n))
    used, lost = np.empty((T, J), dtype=np.bool_), np.empty((T, J), dtype=np.bool_)
    _gated(_c64(z), np.ascontiguousarray(mask, dtype=np.bool_), np.ascontiguousarray(ok, dtype=np.bool_),
           np.ascontiguousarray(flagged if flagged is not None else np.zeros((1, 1)), dtype=np.bool_),
           flagged is not None, _c64(FT), _c64(FF), _c64(Q), _c64(np.broadcast_to(R, (J,))), float(thr), _c64(L),
           _c64(P_init), 0.0 if R_out is None else float(R_out), R_out is not None, _c64(x0), _c64(P0),
           xs, Ps, used, lost)
    return xs, Ps, used, lost


@numba.njit(**JIT)
def _inverse(m, n, out):
    """``_kalman_core._inv_flat`` of one (n*n,) row-major matrix, n <= 3, into ``out``."""
    if n == 1:
        out[0] = 1.0 / m[0]
    elif n == 2:
        det = m[0] * m[3] - m[1] * m[2]
        out[0], out[1], out[2], out[3] = m[3] / det, -m[1] / det, -m[2] / det, m[0] / det
    else:
        for i in range(3):  # adjugate: entry (i, j) is the cofactor of entry (j, i)
            for j in range(3):
                a, b = (j + 1) % 3, (j + 2) % 3
                c, d = (i + 1) % 3, (i + 2) % 3
                out[i * 3 + j] = m[a * 3 + c] * m[b * 3 + d] - m[a * 3 + d] * m[b * 3 + c]
        det = m[0] * out[0] + m[1] * out[3] + m[2] * out[6]
        for e in range(9):
            out[e] = out[e] / det


@numba.njit(**JIT)
def _rts(x, P_table, index, FT, FF, Q, xs, j0, j1):
    """The RTS smoother's backward pass (``_kalman_core.rts_smooth``) for the joints ``j0 <= j
    < j1``: the gains ``G = P F' (F P F' + Q)^-1`` once per covariance table entry, then ``xs_t
    = G_t xs_{t+1} + (x_t - G_t F x_t)`` from the last frame (where G = 0) back to the first."""
    n_t, n_j, _, n = x.shape
    n_k = P_table.shape[0]
    nn = n * n
    G = np.empty((n_k, n_j, nn))  # only the rows j0:j1 are filled and read
    Pp, inv, pft = np.empty(nn), np.empty(nn), np.empty(nn)
    fx, gfx = np.empty(n), np.empty(n)
    for k in range(n_k):
        for j in range(j0, j1):
            P = P_table[k, j]
            for e in range(nn):  # predict_cov
                acc = P[0] * FF[0, e]
                for f in range(1, nn):
                    acc += P[f] * FF[f, e]
                Pp[e] = acc + Q[j, e]
            _inverse(Pp, n, inv)
            for a in range(n):  # P F'
                for b in range(n):
                    acc = P[a * n] * FT[0, b]
                    for c in range(1, n):
                        acc += P[a * n + c] * FT[c, b]
                    pft[a * n + b] = acc
            for a in range(n):  # (P F') inv
                for b in range(n):
                    acc = pft[a * n] * inv[b]
                    for c in range(1, n):
                        acc += pft[a * n + c] * inv[c * n + b]
                    G[k, j, a * n + b] = acc
    xs[n_t - 1, j0:j1] = x[n_t - 1, j0:j1]
    for t in range(n_t - 2, -1, -1):
        g = G[index[t]]
        for j in range(j0, j1):
            for c in range(3):
                for i in range(n):  # F x_t
                    acc = x[t, j, c, 0] * FT[0, i]
                    for k in range(1, n):
                        acc += x[t, j, c, k] * FT[k, i]
                    fx[i] = acc
                for i in range(n):  # G F x_t
                    acc = g[j, i * n] * fx[0]
                    for k in range(1, n):
                        acc += g[j, i * n + k] * fx[k]
                    gfx[i] = acc
                for i in range(n):
                    acc = g[j, i * n] * xs[t + 1, j, c, 0]
                    for k in range(1, n):
                        acc += g[j, i * n + k] * xs[t + 1, j, c, k]
                    xs[t, j, c, i] = acc + (x[t, j, c, i] - gfx[i])


def rts_compiled(x, P_table, index, FT, FF, Q) -> np.ndarray:
    """``rts_smooth``'s smoothed states (T, J, 3, n) from the forward states ``x``, the
    covariance table (K, J, n*n) with each frame's ``index`` (T,), and the model's F', kron(F,
    F)' and Q (J, n*n)."""
    x = _c64(x)
    xs = np.empty_like(x)
    tables = (_c64(P_table), np.ascontiguousarray(index, dtype=np.int64), _c64(FT), _c64(FF), _c64(Q))

    def part(lo, hi):  # joints are independent: parts on threads give the same bits
        _rts(x, *tables, xs, lo, hi)

    split(part, x.shape[1], joint_part(x.shape[0]))
    return xs
