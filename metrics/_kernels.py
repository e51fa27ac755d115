"""Compiled kernels of the metrics (numba): PA-MPJPE's per-frame Procrustes alignment, and
the Kabsch rotation it shares with the IK solver's start
(:mod:`mocapbench.methods._ik_kernels`).

:func:`pa_error_sum` is :func:`mocapbench.metrics.extra.procrustes_align` and the error sum of
:func:`mocapbench.metrics.extra.pa_mpjpe` one frame at a time, the rotation from a one-sided
Jacobi SVD (:func:`kabsch_into`) instead of LAPACK's: the same alignment to rounding wherever
the frame's points determine it (the tests compare the two), without numpy's batched 3 x 3
SVD, which costs about half the metrics' time on a clip.

Loaded through :func:`mocapbench.compiled.load`: this module imports numba.
"""

from __future__ import annotations

import numba
import numpy as np

from mocapbench.compiled import JIT


@numba.njit(**JIT)
def kabsch_into(h, a, v, u, vs, out):
    """The rotation ``U diag(1, 1, d) V^T`` of ``h``'s singular value decomposition, ``d`` the
    sign of ``det(U V^T)``: ``_rotations.kabsch`` of one 3x3 cross-covariance, by one-sided
    Jacobi (columns orthogonalised by plane rotations until none is left to make, each
    rotation accumulated in V), the third left vector the cross product of the first two
    (unique all the same where h has rank 2); where h has rank 1 the
    rotation is one of the many that fit, as LAPACK's is; h = 0 gives the identity. The same
    rotation as LAPACK's SVD to rounding wherever the data determine it. a, v, u, vs (3, 3):
    scratch."""
    a[:] = h
    v[:] = 0.0
    v[0, 0], v[1, 1], v[2, 2] = 1.0, 1.0, 1.0
    for _ in range(60):
        turned = False
        for pair in range(3):
            p, q = (0, 1) if pair == 0 else ((0, 2) if pair == 1 else (1, 2))
            alpha = a[0, p] * a[0, p] + a[1, p] * a[1, p] + a[2, p] * a[2, p]
            beta = a[0, q] * a[0, q] + a[1, q] * a[1, q] + a[2, q] * a[2, q]
            gamma = a[0, p] * a[0, q] + a[1, p] * a[1, q] + a[2, p] * a[2, q]
            if abs(gamma) <= 1e-15 * np.sqrt(alpha * beta):  # orthogonal to rounding
                continue
            turned = True
            zeta = (beta - alpha) / (2.0 * gamma)
            t = (1.0 if zeta >= 0 else -1.0) / (abs(zeta) + np.sqrt(1.0 + zeta * zeta))
            c = 1.0 / np.sqrt(1.0 + t * t)
            s = c * t
            for i in range(3):
                ap, aq = a[i, p], a[i, q]
                a[i, p], a[i, q] = c * ap - s * aq, s * ap + c * aq
                vp, vq = v[i, p], v[i, q]
                v[i, p], v[i, q] = c * vp - s * vq, s * vp + c * vq
        if not turned:
            break
    s0 = np.sqrt(a[0, 0] * a[0, 0] + a[1, 0] * a[1, 0] + a[2, 0] * a[2, 0])
    s1 = np.sqrt(a[0, 1] * a[0, 1] + a[1, 1] * a[1, 1] + a[2, 1] * a[2, 1])
    s2 = np.sqrt(a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2] + a[2, 2] * a[2, 2])
    # The columns by singular value, largest first.
    o0, o1, o2 = 0, 1, 2
    sg0, sg1, sg2 = s0, s1, s2
    if sg1 > sg0:
        o0, o1, sg0, sg1 = o1, o0, sg1, sg0
    if sg2 > sg1:
        o1, o2, sg1, sg2 = o2, o1, sg2, sg1
    if sg1 > sg0:
        o0, o1, sg0, sg1 = o1, o0, sg1, sg0
    if sg0 == 0.0:
        out[:] = 0.0
        out[0, 0], out[1, 1], out[2, 2] = 1.0, 1.0, 1.0
        return
    tiny = 1e-14 * sg0
    for i in range(3):
        u[i, 0] = a[i, o0] / sg0
        u[i, 1] = a[i, o1] / sg1 if sg1 > tiny else 0.0
        vs[i, 0], vs[i, 1], vs[i, 2] = v[i, o0], v[i, o1], v[i, o2]
    if sg1 <= tiny:  # rank one: any unit vector perpendicular to the first
        k = 0
        if abs(u[1, 0]) < abs(u[0, 0]):
            k = 1
        if abs(u[2, 0]) < abs(u[k, 0]):
            k = 2
        e0, e1, e2 = (1.0 if k == 0 else 0.0), (1.0 if k == 1 else 0.0), (1.0 if k == 2 else 0.0)
        p0, p1, p2 = u[1, 0] * e2 - u[2, 0] * e1, u[2, 0] * e0 - u[0, 0] * e2, u[0, 0] * e1 - u[1, 0] * e0
        norm = np.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
        u[0, 1], u[1, 1], u[2, 1] = p0 / norm, p1 / norm, p2 / norm
    # The third left vector as the cross product of the first two (det U = 1): the direction
    # of the smallest column is noise where h has rank 2, and d u3 v3^T is the same for
    # either sign of u3, so d is the sign of det V alone.
    u[0, 2] = u[1, 0] * u[2, 1] - u[2, 0] * u[1, 1]
    u[1, 2] = u[2, 0] * u[0, 1] - u[0, 0] * u[2, 1]
    u[2, 2] = u[0, 0] * u[1, 1] - u[1, 0] * u[0, 1]
    det_v = (vs[0, 0] * (vs[1, 1] * vs[2, 2] - vs[1, 2] * vs[2, 1])
             - vs[0, 1] * (vs[1, 0] * vs[2, 2] - vs[1, 2] * vs[2, 0])
             + vs[0, 2] * (vs[1, 0] * vs[2, 1] - vs[1, 1] * vs[2, 0]))
    d = 1.0 if det_v >= 0 else -1.0
    for r in range(3):
        for c in range(3):
            out[r, c] = u[r, 0] * vs[c, 0] + u[r, 1] * vs[c, 1] + d * u[r, 2] * vs[c, 2]


@numba.njit(**JIT)
def pa_error_sum(x, y):
    """The sum over frames and points of ``|s (y0 R) + mean x - x|``, ``y`` (T, N, 3) aligned
    to ``x`` per frame by scale, rotation (no reflection) and translation, as
    :func:`mocapbench.metrics.extra.procrustes_align` does; a frame whose ``y`` points all
    coincide has scale 0 (its points go to the centroid of ``x``)."""
    t_count, n, _ = x.shape
    h = np.empty((3, 3))
    a, v, u, vs, rot = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    mx, my = np.empty(3), np.empty(3)
    total = 0.0
    for t in range(t_count):
        for c in range(3):
            sx, sy = 0.0, 0.0
            for i in range(n):
                sx += x[t, i, c]
                sy += y[t, i, c]
            mx[c], my[c] = sx / n, sy / n
        h[:] = 0.0
        var_y = 0.0
        for i in range(n):
            y0, y1, y2 = y[t, i, 0] - my[0], y[t, i, 1] - my[1], y[t, i, 2] - my[2]
            x0, x1, x2 = x[t, i, 0] - mx[0], x[t, i, 1] - mx[1], x[t, i, 2] - mx[2]
            h[0, 0] += y0 * x0
            h[0, 1] += y0 * x1
            h[0, 2] += y0 * x2
            h[1, 0] += y1 * x0
            h[1, 1] += y1 * x1
            h[1, 2] += y1 * x2
            h[2, 0] += y2 * x0
            h[2, 1] += y2 * x1
            h[2, 2] += y2 * x2
            var_y += y0 * y0 + y1 * y1 + y2 * y2
        kabsch_into(h, a, v, u, vs, rot)
        # trace(R^T H) = the singular values summed, the smallest's sign flipped with R's
        trace = 0.0
        for r in range(3):
            for c in range(3):
                trace += rot[r, c] * h[r, c]
        scale = trace / var_y if var_y > 0 else 0.0
        for i in range(n):
            y0, y1, y2 = y[t, i, 0] - my[0], y[t, i, 1] - my[1], y[t, i, 2] - my[2]
            e0 = scale * (y0 * rot[0, 0] + y1 * rot[1, 0] + y2 * rot[2, 0]) + mx[0] - x[t, i, 0]
            e1 = scale * (y0 * rot[0, 1] + y1 * rot[1, 1] + y2 * rot[2, 1]) + mx[1] - x[t, i, 1]
            e2 = scale * (y0 * rot[0, 2] + y1 * rot[1, 2] + y2 * rot[2, 2]) + mx[2] - x[t, i, 2]
            total += np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    return total
