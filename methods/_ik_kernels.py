"""The IK solver's Levenberg-Marquardt fit as compiled loops over frames (numba).

:func:`fit_frames_compiled` is :func:`mocapbench.methods._ik_solver.fit_frames` one frame at
a time: the frame's forward kinematics, its damped Gauss-Newton step by the tree recursion
(:func:`_solve_frame`: the bodies' moments, their elimination deepest level first, a level's
results summed per parent in ascending order and then added, the twists pushed down from the
root), the rotation update, the trial's cost, the accept-or-reject and the damping, for up to
``iterations`` steps before the next frame. Frames are independent in this fit, so no frame
waits for another, and a frame's few hundred small products stay in cache instead of passing
over (6, 6, S, T) arrays. The arithmetic is the numpy code's, operation for operation (the
results agree to rounding; the tests compare them).

Loaded through :func:`mocapbench.compiled.load`: this module imports numba.
"""

from __future__ import annotations

from typing import Optional

import numba
import numpy as np

from mocapbench.compiled import JIT, joint_part, split
from mocapbench.metrics._kernels import kabsch_into


@numba.njit(**JIT)
def _solve_frame(pos, weights, residual, diag, extra, has_extra, points, point_body, solvable, parent_slot,
                 level_slots, level_starts, root_slot, mom, inertia, force, acc_i, acc_f, psi, ys, twist, step):
    """One frame's step ``step`` (S, 3) from positions and residuals (J, 3), weights (J,) and
    ``extra`` (S, 3): ``solve_step`` for one frame. ``points`` (P,) the non-root joints
    grouped by body, ``point_body`` (P,) their bodies; ``solvable`` (S,) the joints with
    children, ``parent_slot`` (S,) each one's parent body (-1 for the root); ``level_slots``
    the non-root bodies by depth, deepest first, level ``i`` from ``level_starts[i]`` to
    ``level_starts[i + 1]``. The arrays after ``root_slot`` are scratch."""
    n_s = solvable.size
    phi = np.empty((3, 6))
    u = np.empty((3, 3))
    ui = np.empty((3, 3))
    beta = np.empty(3)
    # Moments of each body's points: a, a x, x (a x)^T, x x (a r), a r.
    mom[:] = 0.0
    for i in range(points.size):
        k = points[i]
        b = point_body[i]
        a = weights[k]
        x0, x1, x2 = pos[k, 0], pos[k, 1], pos[k, 2]
        ax0, ax1, ax2 = a * x0, a * x1, a * x2
        ar0, ar1, ar2 = a * residual[k, 0], a * residual[k, 1], a * residual[k, 2]
        mom[b, 0] += a
        mom[b, 1] += ax0
        mom[b, 2] += ax1
        mom[b, 3] += ax2
        mom[b, 4] += x0 * ax0
        mom[b, 5] += x0 * ax1
        mom[b, 6] += x0 * ax2
        mom[b, 7] += x1 * ax0
        mom[b, 8] += x1 * ax1
        mom[b, 9] += x1 * ax2
        mom[b, 10] += x2 * ax0
        mom[b, 11] += x2 * ax1
        mom[b, 12] += x2 * ax2
        mom[b, 13] += x1 * ar2 - x2 * ar1
        mom[b, 14] += x2 * ar0 - x0 * ar2
        mom[b, 15] += x0 * ar1 - x1 * ar0
        mom[b, 16] += ar0
        mom[b, 17] += ar1
        mom[b, 18] += ar2
    # Spatial inertia [[tr(M2) I - M2, [M1]x], [-[M1]x, M0 I]] and force of each body.
    for b in range(n_s):
        inertia[b] = 0.0
        for r in range(3):
            for c in range(3):
                inertia[b, r, c] = -mom[b, 4 + 3 * r + c]
        tr = mom[b, 4] + mom[b, 8] + mom[b, 12]
        for cyc in range(3):
            i, j, c = cyc, (cyc + 1) % 3, (cyc + 2) % 3
            m1 = mom[b, 1 + c]
            inertia[b, i, 3 + j] = -m1
            inertia[b, j, 3 + i] = m1
            inertia[b, 3 + i, j] = m1
            inertia[b, 3 + j, i] = -m1
        for c in range(3):
            inertia[b, c, c] += tr
            inertia[b, 3 + c, 3 + c] = mom[b, 0]
        for r in range(6):
            force[b, r] = mom[b, 13 + r]
    # Elimination, deepest level first; then the root.
    n_levels = level_starts.size - 1
    for lv in range(n_levels + 1):
        last = lv == n_levels
        lo = 0 if last else level_starts[lv]
        hi = 1 if last else level_starts[lv + 1]
        for li in range(lo, hi):
            s = root_slot if last else level_slots[li]
            j = solvable[s]
            x0, x1, x2 = pos[j, 0], pos[j, 1], pos[j, 2]
            # Phi = S^T ia: the rows w of ia minus x cross its rows v.
            for c in range(6):
                v0, v1, v2 = inertia[s, 3, c], inertia[s, 4, c], inertia[s, 5, c]
                phi[0, c] = inertia[s, 0, c] - (x1 * v2 - x2 * v1)
                phi[1, c] = inertia[s, 1, c] - (x2 * v0 - x0 * v2)
                phi[2, c] = inertia[s, 2, c] - (x0 * v1 - x1 * v0)
            # U = Phi_w + Phi_v [x]x + diag I, column by column.
            for r in range(3):
                u[r, 0] = phi[r, 0] + (phi[r, 4] * x2 - phi[r, 5] * x1)
                u[r, 1] = phi[r, 1] + (phi[r, 5] * x0 - phi[r, 3] * x2)
                u[r, 2] = phi[r, 2] + (phi[r, 3] * x1 - phi[r, 4] * x0)
            for c in range(3):
                u[c, c] += diag
            # Inverse by cofactors: row r of the adjugate is column i x column j.
            for r in range(3):
                ii, jj = (r + 1) % 3, (r + 2) % 3
                for c in range(3):
                    p, q = (c + 1) % 3, (c + 2) % 3
                    ui[r, c] = u[p, ii] * u[q, jj] - u[q, ii] * u[p, jj]
            det = u[0, 0] * ui[0, 0] + u[1, 0] * ui[0, 1] + u[2, 0] * ui[0, 2]
            for r in range(3):
                for c in range(3):
                    ui[r, c] /= det
            f0, f1, f2 = force[s, 3], force[s, 4], force[s, 5]
            beta[0] = (x1 * f2 - x2 * f1) - force[s, 0]
            beta[1] = (x2 * f0 - x0 * f2) - force[s, 1]
            beta[2] = (x0 * f1 - x1 * f0) - force[s, 2]
            if has_extra:
                for r in range(3):
                    beta[r] += extra[s, r]
            for r in range(3):
                ys[s, r] = ui[r, 0] * beta[0] + ui[r, 1] * beta[1] + ui[r, 2] * beta[2]
            if last:
                break
            for r in range(3):
                for c in range(6):
                    psi[s, r, c] = ui[r, 0] * phi[0, c] + ui[r, 1] * phi[1, c] + ui[r, 2] * phi[2, c]
            # The subtree's quadratic in the parent's twist, summed per parent: its upper
            # triangle (the matrix is symmetric; the lower one is mirrored when it is added).
            par = parent_slot[s]
            for m in range(6):
                for n in range(m, 6):
                    acc_i[par, m, n] += inertia[s, m, n] - (phi[0, m] * psi[s, 0, n] + phi[1, m] * psi[s, 1, n]
                                                            + phi[2, m] * psi[s, 2, n])
                acc_f[par, m] += force[s, m] + (phi[0, m] * ys[s, 0] + phi[1, m] * ys[s, 1] + phi[2, m] * ys[s, 2])
        if not last:  # each parent's sum added once (a second child of it finds zeros)
            for li in range(lo, hi):
                par = parent_slot[level_slots[li]]
                for m in range(6):
                    inertia[par, m, m] += acc_i[par, m, m]
                    acc_i[par, m, m] = 0.0
                    for n in range(m + 1, 6):
                        v = acc_i[par, m, n]
                        inertia[par, m, n] += v
                        inertia[par, n, m] += v
                        acc_i[par, m, n] = 0.0
                    force[par, m] += acc_f[par, m]
                    acc_f[par, m] = 0.0
    # The twists, pushed down from the root (file order: parents first).
    r = root_slot
    j = solvable[r]
    x0, x1, x2 = pos[j, 0], pos[j, 1], pos[j, 2]
    for c in range(3):
        step[r, c] = ys[r, c]
        twist[r, c] = ys[r, c]
    twist[r, 3] = x1 * ys[r, 2] - x2 * ys[r, 1]
    twist[r, 4] = x2 * ys[r, 0] - x0 * ys[r, 2]
    twist[r, 5] = x0 * ys[r, 1] - x1 * ys[r, 0]
    for s in range(n_s):
        if s == root_slot:
            continue
        par = parent_slot[s]
        j = solvable[s]
        x0, x1, x2 = pos[j, 0], pos[j, 1], pos[j, 2]
        for c in range(3):
            acc = psi[s, c, 0] * twist[par, 0]
            for k in range(1, 6):
                acc += psi[s, c, k] * twist[par, k]
            beta[c] = ys[s, c] - acc
            step[s, c] = beta[c]
        t0 = x1 * beta[2] - x2 * beta[1]
        t1 = x2 * beta[0] - x0 * beta[2]
        t2 = x0 * beta[1] - x1 * beta[0]
        for c in range(3):
            twist[s, c] = twist[par, c] + beta[c]
        twist[s, 3] = twist[par, 3] + t0
        twist[s, 4] = twist[par, 4] + t1
        twist[s, 5] = twist[par, 5] + t2


@numba.njit(**JIT)
def _steps(pos, weights, residual, diag, extra, has_extra, points, point_body, solvable, parent_slot,
           level_slots, level_starts, root_slot, step):
    """``solve_step`` over frames: pos, residual (T, J, 3), weights (T, J), diag (T,), extra
    (T, S, 3); fills step (T, S, 3)."""
    n_s = solvable.size
    mom, inertia, force = np.empty((n_s, 19)), np.empty((n_s, 6, 6)), np.empty((n_s, 6))
    acc_i, acc_f = np.zeros((n_s, 6, 6)), np.zeros((n_s, 6))
    psi, ys, twist = np.empty((n_s, 3, 6)), np.empty((n_s, 3)), np.empty((n_s, 6))
    for t in range(pos.shape[0]):
        _solve_frame(pos[t], weights[t], residual[t], diag[t], extra[t if has_extra else 0], has_extra, points,
                     point_body, solvable, parent_slot, level_slots, level_starts, root_slot, mom, inertia,
                     force, acc_i, acc_f, psi, ys, twist, step[t])


@numba.njit(**JIT)
def _rodrigues(theta2):
    """``(sin(t) / t, (1 - cos(t)) / t^2)`` for ``t^2 = theta2``, by their series where t is
    tiny, as ``_rotations.exp_so3`` has them: ``exp([w]x) = I + a [w]x + b [w]x^2``."""
    theta = np.sqrt(theta2)
    if theta < 1e-4:
        return 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0, 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0
    return np.sin(theta) / theta, (1.0 - np.cos(theta)) / (theta * theta)


@numba.njit(**JIT)
def _fk_frame(local, parents, offsets, has_child, glob, pos):
    """One frame's forward kinematics: local (J, 3, 3) -> global rotations of the joints with
    children (and the root) and positions (J, 3), root at the origin, as ``_fk_soa`` with
    ``leaves=False``."""
    for j in range(parents.size):
        p = parents[j]
        if p < 0:
            for r in range(3):
                pos[j, r] = 0.0
                for c in range(3):
                    glob[j, r, c] = local[j, r, c]
            continue
        for a in range(3):
            pos[j, a] = pos[p, a] + glob[p, a, 0] * offsets[j, 0] + glob[p, a, 1] * offsets[j, 1] \
                + glob[p, a, 2] * offsets[j, 2]
        if has_child[j]:
            for r in range(3):
                for c in range(3):
                    glob[j, r, c] = glob[p, r, 0] * local[j, 0, c] + glob[p, r, 1] * local[j, 1, c] \
                        + glob[p, r, 2] * local[j, 2, c]


@numba.njit(**JIT)
def _log_into(r, out):
    """``log_so3`` of one rotation r (3, 3) into out (3,), operation for operation."""
    cos = ((r[0, 0] + r[1, 1] + r[2, 2]) - 1.0) / 2.0
    cos = min(max(cos, -1.0), 1.0)
    v0 = 0.5 * (r[2, 1] - r[1, 2])
    v1 = 0.5 * (r[0, 2] - r[2, 0])
    v2 = 0.5 * (r[1, 0] - r[0, 1])
    sin = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    theta = np.arctan2(sin, cos)
    if theta < 1e-4:
        ratio = 1.0 + theta * theta / 6.0
    else:
        ratio = theta / max(sin, 1e-12)
    out[0], out[1], out[2] = ratio * v0, ratio * v1, ratio * v2
    if theta > 2.5:  # the axis from the symmetric part (the module docstring of _rotations)
        best, col = -np.inf, 0
        for k in range(3):
            d = 0.5 * (r[k, k] + r[k, k]) - cos
            if d > best:
                best, col = d, k
        a0 = 0.5 * (r[0, col] + r[col, 0]) - (cos if col == 0 else 0.0)
        a1 = 0.5 * (r[1, col] + r[col, 1]) - (cos if col == 1 else 0.0)
        a2 = 0.5 * (r[2, col] + r[col, 2]) - (cos if col == 2 else 0.0)
        norm = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        a0, a1, a2 = a0 / norm, a1 / norm, a2 / norm
        sign = -1.0 if a0 * v0 + a1 * v1 + a2 * v2 < 0 else 1.0
        st = sign * theta
        out[0], out[1], out[2] = st * a0, st * a1, st * a2


@numba.njit(**JIT)
def _prior_logs(local, prior, solvable, out):
    """log(P_j^T R_j) of every solvable joint: local, prior (J, 3, 3) -> out (S, 3)."""
    rel = np.empty((3, 3))
    for s in range(solvable.size):
        j = solvable[s]
        for m in range(3):
            for n in range(3):
                rel[m, n] = prior[j, 0, m] * local[j, 0, n] + prior[j, 1, m] * local[j, 1, n] \
                    + prior[j, 2, m] * local[j, 2, n]
        _log_into(rel, out[s])


@numba.njit(**JIT)
def _cost(pos, targets, weights, plog, has_prior, alpha):
    c = 0.0
    for j in range(pos.shape[0]):
        d0, d1, d2 = pos[j, 0] - targets[j, 0], pos[j, 1] - targets[j, 1], pos[j, 2] - targets[j, 2]
        term = weights[j] * (d0 * d0 + d1 * d1 + d2 * d2)
        c = term if j == 0 else c + term
    if has_prior:
        pp = 0.0
        first = True
        for k in range(3):
            for s in range(plog.shape[0]):
                sq = plog[s, k] * plog[s, k]
                pp = sq if first else pp + sq
                first = False
        c = c + alpha * pp
    return c


@numba.njit(**JIT)
def _fit(local, targets, weights, prior, has_prior, alpha, iterations, rtol, mu, positions, parents, offsets,
         has_child, leaves, root, points, point_body, solvable, parent_slot, level_slots, level_starts, root_slot,
         min_damping, atol2):
    """``fit_frames`` in place: local (T, J, 3, 3) and mu (T,) updated, positions (T, J, 3) set."""
    n_t, n_j = local.shape[0], local.shape[1]
    n_s = solvable.size
    mom, inertia, force = np.empty((n_s, 19)), np.empty((n_s, 6, 6)), np.empty((n_s, 6))
    acc_i, acc_f = np.zeros((n_s, 6, 6)), np.zeros((n_s, 6))
    psi, ys, twist = np.empty((n_s, 3, 6)), np.empty((n_s, 3)), np.empty((n_s, 6))
    loc, trial = np.empty((n_j, 3, 3)), np.empty((n_j, 3, 3))
    glob, tglob = np.empty((n_j, 3, 3)), np.empty((n_j, 3, 3))
    pos, tpos = np.empty((n_j, 3)), np.empty((n_j, 3))
    plog, tplog = np.zeros((n_s, 3)), np.zeros((n_s, 3))
    w, res = np.empty(n_j), np.empty((n_j, 3))
    extra, step = np.zeros((n_s, 3)), np.empty((n_s, 3))
    e = np.empty((3, 3))
    for t in range(n_t):
        loc[:] = local[t]
        w[:] = weights[t]
        w[root] = 0.0
        tg = targets[t]
        _fk_frame(loc, parents, offsets, has_child, glob, pos)
        if has_prior:
            _prior_logs(loc, prior[t], solvable, plog)
        cost = _cost(pos, tg, w, plog, has_prior, alpha)
        total = w[0]
        for j in range(1, n_j):
            total += w[j]
        unit = total / n_j + 1e-12
        floor = max(atol2 * total, 1e-30)
        m = mu[t]
        # a start already solved to rounding takes no step: every step would fail on noise
        for _ in range(iterations if cost > floor else 0):
            diag = m * unit
            if has_prior:
                diag = diag + alpha
                for s in range(n_s):
                    g = glob[solvable[s]]
                    for r in range(3):
                        extra[s, r] = -alpha * (g[r, 0] * plog[s, 0] + g[r, 1] * plog[s, 1] + g[r, 2] * plog[s, 2])
            for j in range(n_j):
                for a in range(3):
                    res[j, a] = pos[j, a] - tg[j, a]
            _solve_frame(pos, w, res, diag, extra, has_prior, points, point_body, solvable, parent_slot, level_slots,
                         level_starts, root_slot, mom, inertia, force, acc_i, acc_f, psi, ys, twist, step)
            for k in range(leaves.size):
                trial[leaves[k]] = loc[leaves[k]]
            for s in range(n_s):
                j = solvable[s]
                g = glob[j]
                # R <- R exp(G^T w), Rodrigues as _exp_soa has it
                w0 = g[0, 0] * step[s, 0] + g[1, 0] * step[s, 1] + g[2, 0] * step[s, 2]
                w1 = g[0, 1] * step[s, 0] + g[1, 1] * step[s, 1] + g[2, 1] * step[s, 2]
                w2 = g[0, 2] * step[s, 0] + g[1, 2] * step[s, 1] + g[2, 2] * step[s, 2]
                theta2 = w0 * w0 + w1 * w1 + w2 * w2
                ea, eb = _rodrigues(theta2)
                ww = (w0, w1, w2)
                for r in range(3):
                    bw = eb * ww[r]
                    for c in range(3):
                        e[r, c] = bw * ww[c]
                d = 1.0 - eb * theta2
                for k in range(3):
                    e[k, k] += d
                aw0, aw1, aw2 = ea * w0, ea * w1, ea * w2
                e[0, 1] -= aw2
                e[1, 0] += aw2
                e[0, 2] += aw1
                e[2, 0] -= aw1
                e[1, 2] -= aw0
                e[2, 1] += aw0
                for r in range(3):
                    for c in range(3):
                        trial[j, r, c] = loc[j, r, 0] * e[0, c] + loc[j, r, 1] * e[1, c] + loc[j, r, 2] * e[2, c]
            _fk_frame(trial, parents, offsets, has_child, tglob, tpos)
            if has_prior:
                _prior_logs(trial, prior[t], solvable, tplog)
            tcost = _cost(tpos, tg, w, tplog, has_prior, alpha)
            old = cost
            better = tcost < old
            if better:
                loc, trial = trial, loc
                glob, tglob = tglob, glob
                pos, tpos = tpos, pos
                plog, tplog = tplog, plog
                cost = tcost
                m = max(m / 3.0, min_damping)
            else:
                m = m * 10.0
            if (better and old - tcost <= rtol * old) or m > 1e8 or old <= floor:
                break
        mu[t] = m
        local[t] = loc
        positions[t] = pos


def solve_step_compiled(pos, weights, residual, diag, extra, topo) -> np.ndarray:
    """``solve_step`` (frames-last arrays, as it takes them) by the compiled kernel."""
    n_t = pos.shape[-1]
    has_extra = extra is not None
    ex = np.ascontiguousarray(np.transpose(extra, (2, 1, 0))) if has_extra else np.zeros((1, 1, 3))
    step = np.empty((n_t, len(topo.solvable), 3))
    _steps(np.ascontiguousarray(np.transpose(pos, (2, 1, 0))), np.ascontiguousarray(np.asarray(weights).T),
           np.ascontiguousarray(np.transpose(residual, (2, 1, 0))),
           np.ascontiguousarray(np.broadcast_to(diag, (n_t,)), dtype=np.float64), ex, has_extra,
           *topo.kernel_tables, step)
    return np.ascontiguousarray(step.transpose(2, 1, 0))


def fit_frames_compiled(local, targets, weights, topo, iterations, prior, alpha, rtol, mu, min_damping, atol):
    """``fit_frames``'s work in place on ``local`` (T, J, 3, 3, float64, C order) and ``mu``;
    returns the positions (T, J, 3)."""
    has_prior = prior is not None
    pri = np.ascontiguousarray(prior, dtype=np.float64) if has_prior else np.zeros((1, 1, 3, 3))
    positions = np.empty(local.shape[:2] + (3,))
    has_child = np.zeros(topo.n_joints, dtype=np.bool_)
    has_child[topo.solvable] = True
    targets = np.ascontiguousarray(targets, dtype=np.float64)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    tables = (np.asarray(topo.parents, np.int64), np.ascontiguousarray(topo.offsets, dtype=np.float64), has_child,
              np.asarray(topo.leaves, np.int64), int(topo.root), *topo.kernel_tables, float(min_damping),
              float(atol) ** 2)

    def part(lo, hi):  # frames are independent: parts on threads give the same bits
        _fit(local[lo:hi], targets[lo:hi], weights[lo:hi], pri[lo:hi] if has_prior else pri, has_prior, float(alpha),
             int(iterations), float(rtol), mu[lo:hi], positions[lo:hi], *tables)

    split(part, local.shape[0])
    return positions


@numba.njit(**JIT)
def _tracks(gram, y, weights, anchor, anchor_weight, has_anchor, out, j0, j1):
    """Per joint j of ``j0 <= j < j1``, the banded system ``(gram + diag(w_j + anchor_weight)) z = w_j y_j +
    anchor_weight anchor_j`` (without ``has_anchor`` the anchor's term is left out) solved
    into ``out[:, j]``; ``y`` is not read where its weight is 0: LAPACK's ``pbsv`` for a band of two
    (``dpbtf2``'s column Cholesky, its reciprocal scaling and rank-one update, then the two
    triangular solves with the transposed one's dot product as OpenBLAS sums it), each value
    by the same operations: scipy's ``solveh_banded`` values where OpenBLAS sums in that order,
    and otherwise agreement to the system's conditioning (both backward stable; the dot
    product's order depends on the CPU's OpenBLAS kernel). Truly sequential over frames, so
    the frames are the outer loop and the joints, independent, the inner one (their chains
    of square roots and divisions overlap); the factor's column t and the forward solve's
    frame t in one pass. Returns the first joint whose matrix is not positive definite, or -1."""
    T = weights.shape[0]
    nj = j1 - j0
    d0 = np.empty((T, nj))  # column i: joint j0 + i
    d1 = np.empty((T, nj))
    d2 = np.empty((T, nj))
    for t in range(T):
        for i in range(nj):
            j = j0 + i
            d0[t, i] = gram[0, t] + (weights[t, j] + anchor_weight)
            d1[t, i] = gram[1, t]
            d2[t, i] = gram[2, t]
            for k in range(3):
                v = weights[t, j] * y[t, j, k] if weights[t, j] != 0.0 else 0.0
                out[t, j, k] = v + anchor_weight * anchor[t, j, k] if has_anchor else v
    for t in range(T):
        for i in range(nj):
            j = j0 + i
            if not d0[t, i] > 0.0:
                return j
            a = np.sqrt(d0[t, i])
            d0[t, i] = a
            r = 1.0 / a
            if t + 1 < T:
                l1 = d1[t, i] * r
                d1[t, i] = l1
                d0[t + 1, i] += l1 * -l1
                if t + 2 < T:
                    l2 = d2[t, i] * r
                    d2[t, i] = l2
                    d1[t + 1, i] += l2 * -l1
                    d0[t + 2, i] += l2 * -l2
            for k in range(3):  # L x = b, frame t
                x = out[t, j, k] / a
                out[t, j, k] = x
                if t + 1 < T:
                    out[t + 1, j, k] -= x * d1[t, i]
                    if t + 2 < T:
                        out[t + 2, j, k] -= x * d2[t, i]
    for t in range(T - 1, -1, -1):  # L^T z = x
        for i in range(nj):
            j = j0 + i
            for k in range(3):
                if t + 2 < T:  # minus the dot product, summed from the diagonal out
                    out[t, j, k] -= d1[t, i] * out[t + 1, j, k] + d2[t, i] * out[t + 2, j, k]
                elif t + 1 < T:
                    out[t, j, k] -= d1[t, i] * out[t + 1, j, k]
                out[t, j, k] /= d0[t, i]
    return -1


def tracks_compiled(gram: np.ndarray, y: np.ndarray, weights: np.ndarray, anchor: Optional[np.ndarray] = None,
                    anchor_weight: float = 0.0) -> np.ndarray:
    """``ik.temporal_track`` by :func:`_tracks`; ``gram`` the lower band (3, T) of
    ``lam D^T D``; without ``anchor`` the system has no anchor term (``anchor_weight`` must
    then be 0)."""
    out = np.empty(y.shape)
    has_anchor = anchor is not None
    if not has_anchor and anchor_weight != 0.0:
        raise ValueError("an anchor weight needs an anchor")
    anchor = np.ascontiguousarray(anchor, dtype=np.float64) if has_anchor else np.zeros((1, 1, 3))
    gram, y = np.ascontiguousarray(gram), np.ascontiguousarray(y, dtype=np.float64)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    bad: list = []

    def part(lo, hi):  # joints are independent: parts on threads give the same bits
        j = _tracks(gram, y, weights, anchor, float(anchor_weight), has_anchor, out, lo, hi)
        if j >= 0:
            bad.append(j)

    split(part, weights.shape[1], joint_part(weights.shape[0]))
    if bad:
        raise np.linalg.LinAlgError(f"the track of joint {min(bad)} is not positive definite")
    return out


@numba.njit(**JIT)
def _blend(weights, y, track, kappa, out, total):
    """``ik.solve_ik_full``'s targets in one pass: ``(w y + kappa track) / max(w + kappa,
    1e-300)``, the track where ``w + kappa <= 1e-12``; the weights ``w + kappa`` into ``total``."""
    T, J = weights.shape
    for t in range(T):
        for j in range(J):
            w = weights[t, j]
            a = w + kappa
            total[t, j] = a
            if a <= 1e-12:
                for k in range(3):
                    out[t, j, k] = track[t, j, k]
            else:
                d = max(a, 1e-300)
                for k in range(3):
                    out[t, j, k] = (w * y[t, j, k] + kappa * track[t, j, k]) / d


def blend_targets_compiled(weights: np.ndarray, y: np.ndarray, track: np.ndarray, kappa: float):
    """(targets (T, J, 3), their weights (T, J)) by :func:`_blend`, numpy's operations."""
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    out, total = np.empty(y.shape), np.empty(weights.shape)
    _blend(weights, np.ascontiguousarray(y, dtype=np.float64), np.ascontiguousarray(track, dtype=np.float64),
           float(kappa), out, total)
    return out, total


# -- the swing start: bones turned onto targets, top-down ---------------------------------------
@numba.njit(**JIT)
def _rotation_between_into(a0, a1, a2, b0, b1, b2, out):
    """``_rotations.rotation_between`` of one pair of directions into out (3, 3), its steps
    in scalars (the same rotation to rounding)."""
    eps = 1e-12
    na = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    nb = np.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    ok = na > eps and nb > eps
    if na > eps:
        a0, a1, a2 = a0 / na, a1 / na, a2 / na
    if nb > eps:
        b0, b1, b2 = b0 / nb, b1 / nb, b2 / nb
    x0, x1, x2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    sin = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    cos = a0 * b0 + a1 * b1 + a2 * b2
    angle = np.arctan2(sin, cos)
    if sin > eps:
        x0, x1, x2 = x0 / sin, x1 / sin, x2 / sin
    if sin <= 1e-9 and cos < 0:
        # Any axis perpendicular to a: a crossed with the coordinate axis it is least aligned to.
        k = 0
        if abs(a1) < abs(a0):
            k = 1
        if abs(a2) < abs(a0 if k == 0 else a1):
            k = 2
        r0, r1, r2 = (1.0 if k == 0 else 0.0), (1.0 if k == 1 else 0.0), (1.0 if k == 2 else 0.0)
        x0, x1, x2 = a1 * r2 - a2 * r1, a2 * r0 - a0 * r2, a0 * r1 - a1 * r0
        norm = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        x0, x1, x2 = x0 / norm, x1 / norm, x2 / norm
        angle = np.pi
    scale = angle if ok else 0.0
    w0, w1, w2 = x0 * scale, x1 * scale, x2 * scale
    theta2 = w0 * w0 + w1 * w1 + w2 * w2
    ea, eb = _rodrigues(theta2)
    # I + ea [w]x + eb [w]x^2, the square written out: [w]x^2 = w w^T - |w|^2 I.
    out[0, 0] = 1.0 + eb * (-w2 * w2 - w1 * w1)
    out[0, 1] = -ea * w2 + eb * (w1 * w0)
    out[0, 2] = ea * w1 + eb * (w2 * w0)
    out[1, 0] = ea * w2 + eb * (w0 * w1)
    out[1, 1] = 1.0 + eb * (-w2 * w2 - w0 * w0)
    out[1, 2] = -ea * w0 + eb * (w2 * w1)
    out[2, 0] = -ea * w1 + eb * (w0 * w2)
    out[2, 1] = ea * w0 + eb * (w1 * w2)
    out[2, 2] = 1.0 + eb * (-w1 * w1 - w0 * w0)


@numba.njit(**JIT)
def _swing(local, identity, targets, weights, parents, offsets, kid_ptr, kid_idx, from_fk, out):
    """Per frame, joints in file order (parents first): each joint with kids (``kid_idx[
    kid_ptr[j]:kid_ptr[j + 1]]``) turned by the rotation that takes its bones as ``local``
    points them (in its parent's frame) onto the targets' bones, the smallest rotation for
    one kid, the weighted Kabsch fit for several; a bone's target starts at the joint as the
    turned skeleton places it (``from_fk``) or at the joint's own target. ``identity``: every
    start is the identity (``local`` is not read). out (T, J, 3, 3)."""
    n_t, n_j = out.shape[0], out.shape[1]
    eye = np.eye(3)
    glob = np.empty((n_j, 3, 3))
    pos = np.zeros((n_j, 3))
    turn = np.empty((3, 3))
    h = np.empty((3, 3))
    sa, sv, su, svs = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    cur = np.empty(3)
    want = np.empty(3)
    for t in range(n_t):
        for j in range(n_j):
            p = parents[j]
            if p >= 0:
                for a in range(3):
                    pos[j, a] = pos[p, a] + glob[p, a, 0] * offsets[j, 0] + glob[p, a, 1] * offsets[j, 1] \
                        + glob[p, a, 2] * offsets[j, 2]
            else:
                pos[j, 0], pos[j, 1], pos[j, 2] = 0.0, 0.0, 0.0
            lj = eye if identity else local[t, j]
            lo, hi = kid_ptr[j], kid_ptr[j + 1]
            if hi > lo:
                o0, o1, o2 = (pos[j, 0], pos[j, 1], pos[j, 2]) if from_fk else \
                    (targets[t, j, 0], targets[t, j, 1], targets[t, j, 2])
                h[:] = 0.0
                for i in range(lo, hi):
                    k = kid_idx[i]
                    for a in range(3):
                        cur[a] = lj[a, 0] * offsets[k, 0] + lj[a, 1] * offsets[k, 1] + lj[a, 2] * offsets[k, 2]
                    d0, d1, d2 = targets[t, k, 0] - o0, targets[t, k, 1] - o1, targets[t, k, 2] - o2
                    for a in range(3):
                        want[a] = (glob[p, 0, a] * d0 + glob[p, 1, a] * d1 + glob[p, 2, a] * d2) if p >= 0 else \
                            (d0 if a == 0 else (d1 if a == 1 else d2))
                    if hi - lo == 1:
                        _rotation_between_into(cur[0], cur[1], cur[2], want[0], want[1], want[2], turn)
                    else:
                        wk = weights[t, k]
                        for r in range(3):
                            for c in range(3):
                                h[r, c] += wk * want[r] * cur[c]
                if hi - lo > 1:
                    kabsch_into(h, sa, sv, su, svs, turn)
                for r in range(3):
                    for c in range(3):
                        out[t, j, r, c] = turn[r, 0] * lj[0, c] + turn[r, 1] * lj[1, c] + turn[r, 2] * lj[2, c]
            else:
                out[t, j] = lj
            oj = out[t, j]
            for r in range(3):
                for c in range(3):
                    glob[j, r, c] = (glob[p, r, 0] * oj[0, c] + glob[p, r, 1] * oj[1, c] + glob[p, r, 2] * oj[2, c]) \
                        if p >= 0 else oj[r, c]


def swing_compiled(local, targets: np.ndarray, weights: np.ndarray, parents: np.ndarray,
                   offsets: np.ndarray, kids: list, from_fk: bool) -> np.ndarray:
    """:func:`_swing` on numpy inputs: local (T, J, 3, 3), or None for the identity start;
    targets (T, J, 3); weights (T, J) (the Kabsch weights of each kid); ``kids[j]`` the bones
    of joint j that are turned."""
    ptr = np.zeros(len(parents) + 1, dtype=np.int64)
    ptr[1:] = np.cumsum([len(k) for k in kids])
    idx = np.concatenate([np.asarray(k, dtype=np.int64) for k in kids]) if ptr[-1] else np.zeros(0, np.int64)
    t, n = np.shape(targets)[:2]
    out = np.empty((t, n, 3, 3))
    identity = local is None
    start = np.zeros((1, 1, 3, 3)) if identity else np.ascontiguousarray(local, dtype=np.float64)
    targets = np.ascontiguousarray(targets, dtype=np.float64)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    parents, offsets = np.asarray(parents, dtype=np.int64), np.ascontiguousarray(offsets, dtype=np.float64)

    def part(lo, hi):  # frames are independent: parts on threads give the same bits
        _swing(start if identity else start[lo:hi], identity, targets[lo:hi], weights[lo:hi], parents, offsets, ptr,
               idx, bool(from_fk), out[lo:hi])

    split(part, t)
    return out
