"""Batched inverse kinematics with fixed bone lengths: the numerics behind ``methods/ik.py``.

Convention (the same as BVH's). Every joint ``j`` has a local rotation ``R[j]`` (3x3, acting
on column vectors) and a global rotation ``G[j] = G[parent(j)] @ R[j]`` (``G[root] = R[root]``).
Positions are root-relative, the root at the origin::

    x[root] = 0,    x[c] = x[parent(c)] + G[parent(c)] @ offsets[c]

so a joint's rotation places its children, and a leaf's rotation moves nothing (we keep it at
the identity). Bone lengths are therefore always exactly the canonical ``|offsets[c]|``.

Solver. Per frame the unknowns are the rotations of the joints that have children (the
"solvable" joints, ``S`` of them, ``3 S`` numbers). A Levenberg-Marquardt step perturbs each
one's global rotation by a world-frame rotation vector ``w_j`` (``R[j] <- R[j] @ exp(G[j]^T
w_j)``), under which every strict descendant ``k`` moves by ``w_j x (x_k - x_j)``. The step
minimises ``1/2 sum_k a_k |dx_k + r_k|^2 + 1/2 d |w|^2 - e . w`` (``r`` the residuals, ``d``
the damping, ``e`` a prior's pull), i.e. solves ``(J^T diag(a) J + d I) w = e - J^T diag(a) r``.

That normal matrix is dense on a chain (every joint moves all joints below it), so it is never
formed. Instead the step is the exact tree recursion of articulated-body dynamics: joint ``j``'s
rotation drives a rigid "body" carrying ``j``'s children, whose motion is a twist ``T_j =
(omega, v)`` (point velocities ``v + omega x x``), with ``T_j = T_parent + (w_j, x_j x w_j)``.
Eliminating bodies deepest first leaves every subtree's optimal cost a quadratic in its parent's
twist (a 6x6 articulated inertia and a 6-vector), so each step costs O(J) small 6x6 products
per frame and O(J) memory, whatever the depth; ``solve_step`` is algebraically the dense solve.

All frames are solved together: arrays put frames on the last axis (``(6, 6, S, T)``), so
every numpy operation runs over long contiguous rows. Frames are independent here; the
temporal coupling lives in ``methods/ik.py`` (an exact banded solve over time per joint).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from mocapbench.compiled import MIN_ROUNDING_WORK, load

from ._rotations import kabsch, log_so3, rotation_between

KERNELS = "mocapbench.methods._ik_kernels"  # the compiled fit (numba), loaded on first use
CHUNK = 1024  # frames per batch on a body-sized skeleton: keeps the working arrays in cache
CHUNK_VALUES = 1024 * 32  # frames x solvable joints per batch (fewer frames on huge skeletons)
SMALL_SCATTER = 48  # destinations up to which a sum over joints is a loop of slice additions


# -- small-matrix algebra with the matrix axes first, frames (and joints) last --------------
def _mm(a, b):
    """a @ b for (m, k, ...) and (k, n, ...) stacks."""
    out = a[:, 0:1] * b[0:1]
    tmp = np.empty_like(out)
    for k in range(1, a.shape[1]):
        out += np.multiply(a[:, k:k + 1], b[k:k + 1], out=tmp)
    return out


def _mtm(a, b):
    """a^T @ b for (k, m, ...) and (k, n, ...) stacks."""
    out = a[0][:, None] * b[0][None]
    tmp = np.empty_like(out)
    for k in range(1, a.shape[0]):
        out += np.multiply(a[k][:, None], b[k][None], out=tmp)
    return out


def _mv(a, v):
    """a @ v for a (m, k, ...) and v (k, ...)."""
    out = a[:, 0] * v[0]
    tmp = np.empty_like(out)
    for k in range(1, a.shape[1]):
        out += np.multiply(a[:, k], v[k], out=tmp)
    return out


def _mtv(a, v):
    """a^T @ v for a (k, m, ...) and v (k, ...)."""
    out = a[0] * v[0]
    tmp = np.empty_like(out)
    for k in range(1, a.shape[0]):
        out += np.multiply(a[k], v[k], out=tmp)
    return out


def _cross(u, v):
    """u x v over axis 0 (the other axes broadcast)."""
    out = np.empty(np.broadcast_shapes(u.shape, v.shape))
    tmp = np.empty_like(out[0])
    for c, (a, b) in enumerate(((1, 2), (2, 0), (0, 1))):
        np.multiply(u[a], v[b], out=out[c])
        out[c] -= np.multiply(u[b], v[a], out=tmp)
    return out


def _inv3(a):
    """Inverse of (3, 3, ...) stacks by cofactors (the blocks are symmetric positive definite)."""
    out = np.empty_like(a)
    tmp = np.empty_like(a[0, 0])
    for r, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):  # row r of the adjugate: column i x column j
        for c, (p, q) in enumerate(((1, 2), (2, 0), (0, 1))):
            np.multiply(a[p, i], a[q, j], out=out[r, c])
            out[r, c] -= np.multiply(a[q, i], a[p, j], out=tmp)
    out /= np.einsum("i...,i...->...", a[:, 0], out[0])  # the determinant
    return out


# -- topology ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Scatter:
    """Adds values of n sources into their destinations (``index``) along the joint axis
    (the second to last); several sources may share a destination."""

    index: np.ndarray  # (n,) destination of each source
    order: Optional[np.ndarray]  # sources sorted by destination; None when already in that order
    starts: Optional[np.ndarray]  # where each destination's run starts in that order; None: all distinct
    targets: np.ndarray  # (u,) destinations, once each
    runs: Optional[Tuple[Tuple[int, Tuple[int, ...]], ...]] = None  # (destination, its sources), small scatters

    @staticmethod
    def of(index) -> "_Scatter":
        index = np.asarray(index, dtype=np.int64)
        order = np.argsort(index, kind="stable")
        ranked = index[order]
        starts = np.flatnonzero(np.r_[True, ranked[1:] != ranked[:-1]])
        targets = ranked[starts]
        runs = None
        if targets.size <= SMALL_SCATTER:  # a few slice additions beat any gather or product
            bounds = np.r_[starts, index.size]
            runs = tuple((int(targets[i]), tuple(int(k) for k in order[bounds[i]:bounds[i + 1]]))
                         for i in range(targets.size))
        if targets.size == index.size:
            return _Scatter(index, None, None, index, runs)
        grouped = np.array_equal(order, np.arange(index.size))
        return _Scatter(index, None if grouped else order, starts, targets, runs)

    def add_into(self, dest: np.ndarray, values: np.ndarray) -> None:
        if self.runs is not None:
            for target, sources in self.runs:
                total = values[..., sources[0], :]
                if len(sources) > 1:  # sources summed in ascending order, then added
                    total = total + values[..., sources[1], :]
                    for k in sources[2:]:
                        total += values[..., k, :]
                dest[..., target, :] += total
        elif self.starts is None:
            dest[..., self.targets, :] += values
        else:
            grouped = values if self.order is None else values[..., self.order, :]
            dest[..., self.targets, :] += np.add.reduceat(grouped, self.starts, axis=-2)


@dataclass(frozen=True)
class _Level:
    """One depth level of solvable joints (see ``solve_step``)."""

    joints: np.ndarray  # (n,) solvable slots of this level's joints
    parents: np.ndarray  # (n,) solvable slot of each one's parent
    to_parents: _Scatter  # sums this level's results into the parents' bodies


def _groups(keys: np.ndarray, n_groups: int) -> Tuple[np.ndarray, ...]:
    """Indices with key 0, 1, ..., n_groups - 1 (ascending within a group), in O(n log n)."""
    order = np.argsort(keys, kind="stable")
    bounds = np.cumsum(np.bincount(keys, minlength=n_groups))[:-1]
    return tuple(np.split(order, bounds))


@dataclass(frozen=True)
class Topology:
    """Index tables of a skeleton that the solver needs, computed once per skeleton in
    O(J log J) time and O(J) memory."""

    parents: np.ndarray  # (J,)
    offsets: np.ndarray  # (J, 3)
    root: int
    levels: Tuple[np.ndarray, ...]  # non-root joints grouped by depth, shallow first
    solvable: np.ndarray  # (S,) joints with children, in file (topological) order
    children: Tuple[np.ndarray, ...]  # (S,) children of each solvable joint
    root_slot: int  # solvable index of the root
    points: np.ndarray  # (J - 1,) the non-root joints, grouped by parent
    to_bodies: _Scatter  # sums per-point values into the body of each point's parent
    body_levels: Tuple[_Level, ...]  # solvable joints by depth, deepest first, root excluded
    leaves: np.ndarray  # joints without children (the root is solvable)
    fk_levels: Tuple[Tuple[np.ndarray, ...], ...]  # per level: joints, parents, offsets (3, n, 1),
    # and the same joints and parents restricted to joints with children (whose rotations place joints)

    @staticmethod
    def of(skeleton) -> "Topology":
        parents = np.asarray(skeleton.parents, dtype=np.int64)
        offsets = np.asarray(skeleton.offsets, dtype=np.float64)
        root = int(skeleton.root)
        n = len(parents)
        depth = np.zeros(n, dtype=np.int64)
        for j in range(n):  # parents come before children (Skeleton checks it)
            if parents[j] >= 0:
                depth[j] = depth[parents[j]] + 1
        n_depths = int(depth.max(initial=0)) + 1
        levels = _groups(depth, n_depths)[1:]
        has_child = np.zeros(n, dtype=bool)
        has_child[parents[parents >= 0]] = True
        has_child[root] = True  # the root's rotation is always a parameter (it may be unseen)
        solvable = np.flatnonzero(has_child)
        slot = np.full(n, -1, dtype=np.int64)
        slot[solvable] = np.arange(len(solvable))
        points = np.flatnonzero(parents >= 0)
        points = points[np.argsort(slot[parents[points]], kind="stable")]  # grouped by body
        by_parent = _groups(np.where(parents >= 0, parents, n), n + 1)
        children = tuple(by_parent[j] for j in solvable)
        sdepth = depth[solvable]
        body_levels = []
        for js in reversed(_groups(sdepth, n_depths)[1:]):
            if js.size:
                ps = slot[parents[solvable[js]]]
                body_levels.append(_Level(js, ps, _Scatter.of(ps)))
        fk_levels = tuple((idx, parents[idx], offsets[idx].T[..., None].copy(), idx[has_child[idx]],
                           parents[idx[has_child[idx]]]) for idx in levels)
        return Topology(parents, offsets, root, levels, solvable, children, int(slot[root]),
                        points, _Scatter.of(slot[parents[points]]), tuple(body_levels),
                        np.flatnonzero(~has_child), fk_levels)

    @property
    def n_joints(self) -> int:
        return len(self.parents)

    @functools.cached_property
    def kernel_tables(self) -> tuple:
        """The index tables of the compiled fit (:mod:`mocapbench.methods._ik_kernels`): the
        non-root joints grouped by body and each one's body, the solvable joints and each
        one's parent body (-1 for the root), the non-root bodies by depth (deepest first)
        with each level's start, and the root's body."""
        slot = np.full(self.n_joints, -1, dtype=np.int64)
        slot[self.solvable] = np.arange(len(self.solvable))
        parents_s = self.parents[self.solvable]
        parent_slot = np.where(parents_s >= 0, slot[np.maximum(parents_s, 0)], -1).astype(np.int64)
        levels = [np.asarray(lv.joints, dtype=np.int64) for lv in self.body_levels]
        level_slots = np.concatenate(levels) if levels else np.zeros(0, dtype=np.int64)
        level_starts = np.cumsum([0] + [lv.size for lv in levels]).astype(np.int64)
        return (np.asarray(self.points, dtype=np.int64), np.asarray(self.to_bodies.index, dtype=np.int64),
                np.asarray(self.solvable, dtype=np.int64), parent_slot, level_slots, level_starts,
                int(self.root_slot))

    @property
    def chunk(self) -> int:
        """Frames per batch of ``fit_frames``: ``CHUNK``, fewer on a skeleton so large that
        its per-frame arrays would leave the cache (results do not depend on it)."""
        return max(1, min(CHUNK, CHUNK_VALUES // max(len(self.solvable), 1)))


# -- kinematics -------------------------------------------------------------------------------
def forward_kinematics(local: np.ndarray, topo: Topology) -> Tuple[np.ndarray, np.ndarray]:
    """(T, J, 3, 3) local rotations -> (global rotations (T, J, 3, 3), positions (T, J, 3)),
    root at the origin. Loops over depth levels, vectorised over frames and joints (in the
    solver's frames-last layout, batch by batch)."""
    local = np.asarray(local, dtype=np.float64)
    glob = np.empty_like(local)
    pos = np.empty(local.shape[:2] + (3,))
    for start in range(0, local.shape[0], topo.chunk):
        sl = slice(start, start + topo.chunk)
        g, p = _fk_soa(_to_soa(local[sl], (2, 3, 1, 0)), topo)
        glob[sl] = g.transpose(3, 2, 0, 1)
        pos[sl] = p.transpose(2, 1, 0)
    return glob, pos


def _bones(topo: Topology, s: int) -> np.ndarray:
    """The children of solvable joint ``s`` at a distance from it (those a rotation points)."""
    kids = topo.children[s]
    return kids[np.linalg.norm(topo.offsets[kids], axis=1) > 1e-12]


def analytic_init(targets: np.ndarray, weights: np.ndarray, topo: Topology) -> np.ndarray:
    """Local rotations from bone directions, top-down: a joint with one child gets the swing
    (the smallest rotation) from its rest bone direction to the target one, measured in its
    parent's frame, so its twist is zero; a joint with several children gets the weighted
    Kabsch fit of its rest child offsets to the target child vectors. Children at zero
    distance point nowhere and are left out (a joint with one real bone among them gets its
    swing, not one of the many fits of a rank-one Kabsch). (T, J, 3, 3).

    A loop over joints, vectorised over frames; from
    :data:`mocapbench.compiled.MIN_ROUNDING_WORK` joint-frames the compiled kernel
    (:func:`mocapbench.methods._ik_kernels.swing_compiled`, frame by frame, the same rotations
    to rounding) instead, without the temporaries."""
    t, n = targets.shape[:2]
    kernels = load(KERNELS) if t * n >= MIN_ROUNDING_WORK else None
    if kernels is not None:
        kids = [np.zeros(0, np.int64)] * n
        for s, j in enumerate(topo.solvable):
            kids[j] = _bones(topo, s)
        return kernels.swing_compiled(None, targets,
                                      np.asarray(weights, dtype=np.float64) + 1e-6, topo.parents, topo.offsets,
                                      kids, from_fk=False)
    local = np.broadcast_to(np.eye(3), (t, n, 3, 3)).copy()
    glob = local.copy()
    for s, j in enumerate(topo.solvable):
        kids = _bones(topo, s)
        if len(kids) == 0:
            continue
        p = topo.parents[j]
        gp = glob[:, p] if p >= 0 else np.broadcast_to(np.eye(3), (t, 3, 3))
        vec = targets[:, kids] - targets[:, j][:, None]  # (T, C, 3) world
        vec_p = np.einsum("tba,tcb->tca", gp, vec)  # in the parent's frame: gp^T vec
        if len(kids) == 1:
            r = rotation_between(np.broadcast_to(topo.offsets[kids[0]], (t, 3)), vec_p[:, 0])
        else:
            w = weights[:, kids] + 1e-6  # every child counts a little so the fit stays defined
            r = kabsch(np.broadcast_to(topo.offsets[kids], vec_p.shape), vec_p, w)
        local[:, j] = r
        glob[:, j] = gp @ r
    return local


# -- the damped Gauss-Newton step by tree recursion ------------------------------------------
def _skew_soa(v):
    """(3, ...) -> (3, 3, ...) with ``[v]x @ u == v x u``."""
    z = np.zeros_like(v[0])
    return np.stack([np.stack([z, -v[2], v[1]]), np.stack([v[2], z, -v[0]]), np.stack([-v[1], v[0], z])])


def body_inertias(pos, weights, residual, topo: Topology):
    """Spatial inertia ``I`` (6, 6, S, T) and force ``f`` (6, S, T) of each body's points.

    Body ``s`` (solvable joint ``j``) carries ``j``'s children ``k``; a twist ``(omega, v)``
    moves such a point by ``E_k T = v - x_k x omega``, so ``I = sum_k a_k E_k^T E_k =
    [[tr(M2) I - M2, [M1]x], [-[M1]x, M0 I]]`` with the weighted moments ``M0 = sum a_k``,
    ``M1 = sum a_k x_k``, ``M2 = sum a_k x_k x_k^T``, and ``f = sum_k a_k E_k^T r_k =
    (sum a_k x_k x r_k, sum a_k r_k)``. pos, residual: (3, J, T); weights: (J, T).
    """
    k = topo.points
    a, x, r = weights[k], pos[:, k], residual[:, k]
    # Per point: a, a x, x (a x)^T, x x (a r), a r -- summed per body.
    feats = np.empty((19,) + a.shape)
    feats[0] = a
    ax = np.multiply(a, x, out=feats[1:4])
    np.multiply(x[:, None], ax[None], out=feats[4:13].reshape(3, 3, *a.shape))
    ar = np.multiply(a, r, out=feats[16:19])
    feats[13:16] = _cross(x, ar)
    sums = np.zeros((19, len(topo.solvable), a.shape[-1]))
    topo.to_bodies.add_into(sums, feats)
    m0, m1, m2 = sums[0], sums[1:4], sums[4:13].reshape(3, 3, *sums.shape[1:])
    inertia = np.zeros((6, 6) + sums.shape[1:])
    np.negative(m2, out=inertia[:3, :3])
    tr = m2[0, 0] + m2[1, 1] + m2[2, 2]
    for i, j, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):  # [M1]x above, -[M1]x below
        np.negative(m1[c], out=inertia[i, 3 + j])
        inertia[j, 3 + i] = m1[c]
        inertia[3 + i, j] = m1[c]
        np.negative(m1[c], out=inertia[3 + j, i])
    for c in range(3):
        inertia[c, c] += tr
        inertia[3 + c, 3 + c] = m0
    return inertia, sums[13:19]  # the force (sum a x x r, sum a r)


def _eliminate(ia, pa, x, diag, extra):
    """One joint's rotation eliminated from its subtree's quadratic (articulated inertia
    ``ia`` (6, 6, n, T), bias ``pa`` (6, n, T), joint positions ``x`` (3, n, T)). With
    ``S = [I; [x]x]`` (a rotation ``w`` about ``x`` is the twist ``(w, x x w)``):
    ``Phi = S^T ia``, ``U = Phi S + diag I``; the optimum is ``w = y - Psi tau`` for the
    parent's twist ``tau``, ``Psi = U^-1 Phi``, ``y = U^-1 (extra - S^T pa)``."""
    phi = ia[:3] - _cross(x[:, None], ia[3:])  # (3, 6, n, T)
    u = np.empty((3, 3) + phi.shape[2:])
    tmp = np.empty((3,) + phi.shape[2:])
    for c, (p, q) in enumerate(((1, 2), (2, 0), (0, 1))):  # u = Phi_w + Phi_v [x]x, column by column
        np.multiply(phi[:, 3 + p], x[q], out=tmp)
        tmp -= phi[:, 3 + q] * x[p]
        np.add(phi[:, c], tmp, out=u[:, c])
    for c in range(3):
        u[c, c] += diag
    uinv = _inv3(u)
    beta = _cross(x, pa[3:]) - pa[:3]
    if extra is not None:
        beta += extra
    return _mm(uinv, phi), _mv(uinv, beta), phi


def solve_step(pos, weights, residual, diag, extra, topo: Topology) -> np.ndarray:
    """The damped Gauss-Newton step: ``w`` (3, S, T) solving ``(J^T diag(a) J + diag I) w =
    extra - J^T diag(a) r`` exactly, in O(J) per frame (module docstring).

    Batches of at least :data:`mocapbench.compiled.MIN_ROUNDING_WORK` joint-frames take the
    compiled kernel of :mod:`mocapbench.methods._ik_kernels` (the same recursion frame by frame),
    others :func:`solve_step_numpy`."""
    kernels = load(KERNELS) if pos.shape[1] * pos.shape[-1] >= MIN_ROUNDING_WORK else None
    if kernels is not None:
        return kernels.solve_step_compiled(pos, weights, residual, diag, extra, topo)
    return solve_step_numpy(pos, weights, residual, diag, extra, topo)


_UPPER = np.triu_indices(6, 1)
_LOWER = _UPPER[::-1]


def solve_step_numpy(pos, weights, residual, diag, extra, topo: Topology) -> np.ndarray:
    """:func:`solve_step` in numpy, all frames of a batch in each operation.

    pos, residual: (3, J, T) positions and residuals ``x - y``; weights: (J, T) (the root's
    is ignored); diag: (T,) damping of every joint; extra: (3, S, T) or None. Bodies are
    eliminated deepest first (each subtree's optimal cost is a quadratic in its parent's
    twist: ``K = ia - Phi^T Psi``, ``h = pa + Phi^T y``), then the twists are pushed down
    from the root.
    """
    inertia, force = body_inertias(pos, weights, residual, topo)
    xs = pos[:, topo.solvable]
    saved = []
    for lv in topo.body_levels:
        ia, pa = inertia[:, :, lv.joints], force[:, lv.joints]
        psi, y, phi = _eliminate(ia, pa, xs[:, lv.joints], diag, None if extra is None else extra[:, lv.joints])
        ia -= _mtm(phi, psi)  # ia and pa are copies (gathered by index)
        ia[_LOWER] = ia[_UPPER]  # symmetric: the lower triangle is the upper one's mirror
        pa += _mtv(phi, y)
        lv.to_parents.add_into(inertia, ia)
        lv.to_parents.add_into(force, pa)
        saved.append((lv, psi, y))
    r = slice(topo.root_slot, topo.root_slot + 1)
    _, y, _ = _eliminate(inertia[:, :, r], force[:, r], xs[:, r], diag, None if extra is None else extra[:, r])
    step = np.empty_like(xs)
    twist = np.empty((6,) + xs.shape[1:])
    step[:, r] = y
    twist[:3, r], twist[3:, r] = y, _cross(xs[:, r], y)
    for lv, psi, y in reversed(saved):  # shallow levels first
        tau = twist[:, lv.parents]
        w = y - _mv(psi, tau)
        step[:, lv.joints] = w
        twist[:3, lv.joints] = tau[:3] + w
        twist[3:, lv.joints] = tau[3:] + _cross(xs[:, lv.joints], w)
    return step


# -- Levenberg-Marquardt over all frames ------------------------------------------------------
def _exp_soa(w):
    """Rodrigues' formula for (3, ...) rotation vectors -> (3, 3, ...) matrices."""
    theta2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0, (1.0 - np.cos(safe)) / (safe * safe))
    # R = I + a [w]x + b [w]x^2 with [w]x^2 = w w^T - theta^2 I.
    r = b * w[:, None] * w[None]
    d = 1.0 - b * theta2
    for k in range(3):
        r[k, k] += d
    aw = a * w
    r[0, 1] -= aw[2]
    r[1, 0] += aw[2]
    r[0, 2] += aw[1]
    r[2, 0] -= aw[1]
    r[1, 2] -= aw[0]
    r[2, 1] += aw[0]
    return r


# The solver's own FK, not datasets.kinematics.forward_kinematics: it works in the frames-last
# (3, 3, J, T) layout of the solver's Jacobian products, one step per depth level, for speed.
def _fk_soa(local, topo, leaves=True):
    """forward_kinematics with rotations (3, 3, J, T) and positions (3, J, T). ``leaves=False``
    leaves the global rotations of leaves unset (the solver never reads them)."""
    glob = np.empty_like(local)
    pos = np.zeros((3,) + local.shape[2:])
    glob[:, :, topo.root] = local[:, :, topo.root]
    for idx, par, off, rot, rot_par in topo.fk_levels:
        gp = glob[:, :, par]
        if leaves:
            glob[:, :, idx] = _mm(gp, local[:, :, idx])
        elif rot.size:
            glob[:, :, rot] = _mm(glob[:, :, rot_par], local[:, :, rot])
        pos[:, idx] = pos[:, par] + gp[:, 0] * off[0] + gp[:, 1] * off[1] + gp[:, 2] * off[2]
    return glob, pos


def _to_soa(a, axes):
    return np.ascontiguousarray(np.transpose(a, axes))


def _cost(pos, targets, weights, plog, alpha):
    d = pos - targets
    c = (weights * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2])).sum(axis=0)
    if plog is not None:
        c = c + alpha * (plog * plog).sum(axis=(0, 1))
    return c


def _prior_log(local_s, prior_s):
    """log(P_j^T R_j) of the solvable joints' rotations ``local_s`` (3, 3, S, T) against
    ``prior_s``, (3, S, T), or None without a prior."""
    if prior_s is None:
        return None
    rel = _mtm(prior_s, local_s)  # (3, 3, S, T)
    return log_so3(np.moveaxis(rel, (0, 1), (-2, -1))).transpose(2, 0, 1)


def fit_frames(local, targets, weights, topo, *, iterations=5, prior=None, alpha=0.0, rtol=1e-6,
               damping=None, with_positions=False, overwrite=False):
    """Damped Gauss-Newton (Levenberg) on ``sum_k a_k |x_k - y_k|^2 (+ alpha sum_j
    |log(P_j^T R_j)|^2)`` for every frame at once.

    Each frame has its own damping ``mu * mean(a)`` on the rotation-vector step (so large
    rotations in weakly determined directions cost something), accepts only steps that lower
    its own cost (mu / 3 after a success, down to ``MIN_DAMPING``; mu * 10 after a failure),
    and leaves the batch once a step gains less than ``rtol`` of its cost, or once its cost
    is below ``FIT_ATOL**2`` times its summed weight (solved to rounding; a start already
    there takes no step).

    local: (T, J, 3, 3) start; targets: (T, J, 3); weights: (T, J) (the root's is ignored:
    it sits at the origin); prior: (T, J, 3, 3) or None; damping: the (T,) state an earlier
    call returned (to warm-start a sequence of fits), or None.
    Returns ``(local (T, J, 3, 3), damping (T,))``, and with ``with_positions`` the positions
    of the result (T, J, 3) as :func:`forward_kinematics` gives them as a third item. With
    ``overwrite`` a C-ordered float64 ``local`` is updated in place and returned (no copy).

    Fits of at least :data:`mocapbench.compiled.MIN_ROUNDING_WORK` joint-frames run in the
    compiled kernel of :mod:`mocapbench.methods._ik_kernels` (the same iteration, frame by frame),
    others in numpy batches of :attr:`Topology.chunk` frames.
    """
    owned = overwrite and isinstance(local, np.ndarray) and local.dtype == np.float64 and local.flags.c_contiguous
    out = local if owned else np.array(local, dtype=np.float64, copy=True, order="C")
    t = out.shape[0]
    mu = np.full(t, MIN_DAMPING) if damping is None else np.array(damping, dtype=np.float64, copy=True)
    kernels = load(KERNELS) if t * topo.n_joints >= MIN_ROUNDING_WORK else None
    if kernels is not None:
        positions = kernels.fit_frames_compiled(out, targets, weights, topo, iterations, prior, alpha, rtol, mu,
                                                MIN_DAMPING, FIT_ATOL)
        return (out, mu, positions) if with_positions else (out, mu)
    positions = np.empty(out.shape[:2] + (3,)) if with_positions else None
    chunk = topo.chunk
    for start in range(0, t, chunk):
        sl = slice(start, start + chunk)
        loc = _to_soa(out[sl], (2, 3, 1, 0))
        pri = None if prior is None else _to_soa(prior[sl], (2, 3, 1, 0))
        loc, pos = _fit_chunk(loc, _to_soa(targets[sl], (2, 1, 0)), _to_soa(weights[sl], (1, 0)), topo,
                              iterations, pri, alpha, rtol, mu[sl])
        out[sl] = loc.transpose(3, 2, 0, 1)
        if with_positions:
            positions[sl] = pos.transpose(2, 1, 0)
    return (out, mu, positions) if with_positions else (out, mu)


MIN_DAMPING = 1e-5  # m^2 per rad^2 per unit weight: a 3 mm lever's worth
#: metres: a frame whose weighted rms miss is below this is solved to rounding and leaves the
#: batch (a start the skeleton reaches exactly, such as the writer's swung start on an IK
#: method's output, would otherwise fail every step on rounding noise and run them all)
FIT_ATOL = 1e-10


def _fit_chunk(local, targets, weights, topo, iterations, prior, alpha, rtol, mu):
    """One chunk of ``fit_frames``, frames on the last axis; returns the new local rotations
    and their positions, and updates ``mu`` in place."""
    s = topo.solvable
    weights = weights.copy()
    weights[topo.root] = 0.0
    glob, pos = _fk_soa(local, topo, leaves=False)
    prior_s = None if prior is None else prior[:, :, s]
    plog = _prior_log(local[:, :, s], prior_s)
    cost = _cost(pos, targets, weights, plog, alpha)
    n = local.shape[-1]
    unit = weights.mean(axis=0) + 1e-12  # (T,) damping unit
    floor = np.maximum(FIT_ATOL ** 2 * weights.sum(axis=0), 1e-30)  # (T,) cost solved to rounding
    active = np.flatnonzero(cost > floor)  # a start solved to rounding takes no step
    for _ in range(iterations):
        if active.size == 0:
            break
        if active.size == n:  # every frame: no gathers
            loc, gl, ps, tg, wt = local, glob, pos, targets, weights
        else:
            loc, gl, ps = local[..., active], glob[..., active], pos[..., active]
            tg, wt = targets[..., active], weights[..., active]
        full = active.size == n
        diag = mu[active] * unit[active]
        gls = gl[:, :, s]
        extra = None
        if plog is not None:
            # The prior residual log(P^T R) moves by G^T w to first order.
            diag = diag + alpha
            extra = -alpha * _mv(gls, plog if full else plog[..., active])
        step = solve_step(ps, wt, ps - tg, diag, extra, topo)  # (3, S, t) world-frame rotation vectors
        trial = np.empty_like(loc)
        trial[:, :, topo.leaves] = loc[:, :, topo.leaves]
        rot = _mm(loc[:, :, s], _exp_soa(_mtv(gls, step)))  # R <- R exp(G^T w)
        trial[:, :, s] = rot
        tglob, tpos = _fk_soa(trial, topo, leaves=False)
        tplog = _prior_log(rot, prior_s if prior_s is None or full else prior_s[..., active])
        tcost = _cost(tpos, tg, wt, tplog, alpha)
        old = cost[active]
        better = tcost < old
        take = active[better]
        if take.size == n:  # every frame improved: keep the trial arrays as they are
            local, glob, pos = trial, tglob, tpos
            if plog is not None:
                plog = tplog
        elif full:  # no gathers: copy the improved frames over
            for dst, src in ((local, trial), (glob, tglob), (pos, tpos)) + (((plog, tplog),) if plog is not None else ()):
                np.copyto(dst, src, where=better)
        else:
            local[..., take], glob[..., take], pos[..., take] = trial[..., better], tglob[..., better], tpos[..., better]
            if plog is not None:
                plog[..., take] = tplog[..., better]
        cost[take] = tcost[better]
        mu[active] = np.where(better, np.maximum(mu[active] / 3.0, MIN_DAMPING), mu[active] * 10.0)
        done = (better & (old - tcost <= rtol * old)) | (mu[active] > 1e8) | (old <= floor[active])
        active = active[~done]
    return local, pos
