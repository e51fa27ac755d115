"""Gap filling and edge padding shared by the filtering denoisers.

Every filler takes ``x`` (T, J, 3) in the benchmark representation and ``mask`` (T, J) bool
(True = observed) and returns a new float64 array in which observed entries are unchanged
and unobserved ones are estimated from observed entries only, so values the mask marks
unobserved never reach the output.

* :func:`fill_linear` (from :mod:`mocapbench.methods.baselines`, reused here): linear
  interpolation, edges hold the nearest observation. Offline.
* :func:`fill_pchip`: shape-preserving piecewise cubic (PCHIP) interpolation, edges hold the
  nearest observation. Offline.
* :func:`fill_hold`: hold the last observation. Causal: before a joint's first observation
  nothing about it is known yet, so those frames take ``before`` (zeros by default; the
  filters pass the skeleton's rest pose from :func:`rest_pose`).
* :func:`fill_gaps`: one of the above by name, plus a value for joints never observed.

Entries that are observed but distrusted (an outlier detector's rejects) can do better than
be thrown away: in bursts of zero-mean noise they still carry the motion, only noisily.

* :func:`fill_smooth` (offline): a weighted penalised least-squares smoother (Whittaker-
  Eilers; a discrete cubic smoothing spline, the classic of biomechanics gap filling) with
  weight 1 on trusted entries, ``outlier_weight`` on distrusted ones and 0 on unobserved
  ones; trusted entries are kept, the rest take the smoother's values.
* :func:`fill_track` (causal): a distrusted entry moves the estimate towards itself by a
  first-order low-pass at ``cutoff`` Hz, starting from the last trusted value; unobserved
  entries hold.

:func:`pad_edges` extends a signal at both ends (odd reflection by default) so that a filter
run over it starts and ends on a continuation of the motion rather than on a step.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.linalg import solveh_banded

from mocapbench.compiled import MIN_ROUNDING_WORK, load
from mocapbench.errors import InputError

from mocapbench.validation import check_positions

from ._ik_solver import KERNELS as BANDED_KERNELS  # the banded track solve, compiled
from .baselines import fill_linear

FILLS = ("linear", "pchip", "hold")  # fillers that need nothing but the mask


def rest_pose(skeleton) -> np.ndarray:
    """(J, 3) the skeleton's rest pose (its offsets chained from the root) in the benchmark
    representation: every joint relative to the root, the root's row a zero displacement."""
    offsets = np.asarray(skeleton.offsets, dtype=np.float64)
    pose = np.zeros_like(offsets)
    for j, p in enumerate(skeleton.parents):  # parents come before children (file order)
        if p >= 0:
            pose[j] = pose[p] + offsets[j]
    pose[skeleton.root] = 0.0
    return pose


def last_observed_index(mask: np.ndarray) -> np.ndarray:
    """(T, J) index of the latest observed frame <= t for each joint, -1 before the first."""
    t = np.arange(mask.shape[0])[:, None]
    return np.maximum.accumulate(np.where(mask, t, -1), axis=0)


def fill_hold(x: np.ndarray, mask: np.ndarray, before: Optional[np.ndarray] = None) -> np.ndarray:
    """Causal fill: an unobserved entry takes the joint's last observation.

    Frames before a joint's first observation take ``before`` ((J, 3), or zeros when None):
    a causal filler cannot use an observation before it is made. Vectorized over frames.
    """
    x, mask = check_positions(x, mask)
    n_joints = x.shape[1]
    last = last_observed_index(mask)
    out = x[np.maximum(last, 0), np.arange(n_joints)[None, :]]
    fallback = np.zeros((n_joints, 3)) if before is None else np.broadcast_to(np.asarray(before, dtype=np.float64), (n_joints, 3))
    unseen = last < 0
    if unseen.any():
        out[unseen] = np.broadcast_to(fallback, out.shape)[unseen]
    return out


def fill_pchip(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """PCHIP interpolation over unobserved frames, per joint coordinate.

    Shape-preserving: between two observations the fill never overshoots them, so a long gap
    in a monotone stretch stays monotone. Frames before a joint's first (after its last)
    observation hold that observation; a joint seen once is held constant; a joint never
    observed stays as it is (see :func:`fill_gaps`). The loop runs over joints, not frames;
    each joint's three coordinates share one interpolator.
    """
    x, mask = check_positions(x, mask)
    out = np.array(x, dtype=np.float64, copy=True)
    t = np.arange(x.shape[0], dtype=np.float64)
    for j in range(x.shape[1]):
        seen = mask[:, j]
        if seen.all() or not seen.any():
            continue
        ts = t[seen]
        gaps = ~seen
        if ts.size == 1:
            out[gaps, j] = x[seen, j][0]
            continue
        inside = gaps & (t > ts[0]) & (t < ts[-1])
        if inside.any():
            out[inside, j] = PchipInterpolator(ts, x[seen, j], axis=0, extrapolate=False)(t[inside])
        out[gaps & (t < ts[0]), j] = x[seen, j][0]
        out[gaps & (t > ts[-1]), j] = x[seen, j][-1]
    return out


def fill_gaps(x: np.ndarray, mask: np.ndarray, method: str = "pchip", never: Optional[np.ndarray] = None) -> np.ndarray:
    """Fill unobserved entries with ``method`` (``"linear"``, ``"pchip"`` or ``"hold"``).

    Joints never observed in the clip take ``never`` ((J, 3), zeros when None) on every frame,
    so the output never depends on values the mask marks unobserved.
    """
    x, mask = check_positions(x, mask)
    if method == "linear":
        out = fill_linear(x, mask)
    elif method == "pchip":
        out = fill_pchip(x, mask)
    elif method == "hold":
        out = fill_hold(x, mask, before=never)
    else:
        raise InputError(f"unknown gap fill {method!r}; use one of {FILLS}")
    blind = ~mask.any(axis=0)
    if blind.any():
        fallback = np.zeros((x.shape[1], 3)) if never is None else np.asarray(never, dtype=np.float64)
        out[:, blind] = fallback[blind]
    return out


def smoothing_lambda(cutoff: float, fps: float) -> float:
    """The penalty of :func:`smooth_weighted` whose response with uniform weights,
    1 / (1 + lam (2 sin(pi f / fps))^4), is 1/sqrt(2) at ``cutoff`` Hz."""
    if not cutoff > 0:
        raise InputError(f"the smoother's cutoff must be a positive number of Hz, got {cutoff!r}")
    s = 2.0 * np.sin(np.pi * min(float(cutoff), 0.49 * float(fps)) / float(fps))
    return (np.sqrt(2.0) - 1.0) / s**4


def smooth_weighted(x: np.ndarray, weights: np.ndarray, cutoff: float, fps: float) -> np.ndarray:
    """Whittaker-Eilers smoother: per joint coordinate, y minimising
    ``sum_t w_t (x_t - y_t)^2 + lam sum_t (y_{t+1} - 2 y_t + y_{t-1})^2``, ``lam`` from
    ``cutoff`` (:func:`smoothing_lambda`). One banded (pentadiagonal) solve per joint, its three
    coordinates as right-hand sides.

    ``weights`` (T, J) >= 0; entries of weight 0 are never read. Lines pass unchanged (the
    penalty is blind to them). Before a joint's first (after its last) weighted frame the
    value there is held, rather than the line the penalty would extrapolate; a joint with
    fewer than two weighted frames is held constant at its one value (left as it is with none).

    From :data:`~mocapbench.compiled.MIN_ROUNDING_WORK` joint-frames, where the compiled kernels
    load, every joint's system is solved in one compiled pass (the IK track's banded Cholesky,
    :func:`mocapbench.methods._ik_kernels.tracks_compiled`: LAPACK's operations, agreeing
    with ``solveh_banded`` to rounding); otherwise one ``solveh_banded`` per joint.
    """
    x = np.asarray(x, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != x.shape[:2] or np.any(w < 0) or not np.all(np.isfinite(w)):
        raise InputError(f"weights must be finite, >= 0 and of shape {x.shape[:2]}")
    n = x.shape[0]
    lam = smoothing_lambda(cutoff, fps)
    # D'D of the second difference, upper banded form: rows are the 2nd, 1st and main diagonals.
    main = np.full(n, 6.0)
    off1 = np.full(n, -4.0)
    off2 = np.ones(n)
    if n >= 3:
        main[[0, -1]] = 1.0
        main[[1, -2]] = 5.0
        off1[[1, -1]] = -2.0
    off1[0] = 0.0
    off2[:2] = 0.0
    # (joint, first, last) of the joints with two weighted frames or more; (joint, frame) of
    # those with one, held there
    solve, held = [], []
    for j in range(x.shape[1]):
        seen = np.flatnonzero(w[:, j] > 0)
        if seen.size == 1 or (n < 3 and seen.size):
            held.append((j, seen[0]))
        elif seen.size:
            solve.append((j, seen[0], seen[-1]))
    kernels = load(BANDED_KERNELS) if n * len(solve) >= MIN_ROUNDING_WORK else None
    if kernels is not None and len(solve) == x.shape[1]:
        out = None  # every joint solved: the solution is the output
    else:
        out = np.array(x, dtype=np.float64, copy=True)
        for j, t in held:
            out[:, j] = x[t, j]
    if kernels is not None:
        cols = [j for j, _, _ in solve]
        gram = np.zeros((3, n))  # the penalty's lower band: main, first and second subdiagonals
        gram[0], gram[1, :-1], gram[2, :-2] = lam * main, lam * off1[1:], lam * off2[2:]
        solved = kernels.tracks_compiled(gram, x if out is None else x[:, cols], w if out is None else w[:, cols])
        for i, (j, lo, hi) in enumerate(solve):
            solved[:lo, i] = solved[lo, i]
            solved[hi + 1 :, i] = solved[hi, i]
        if out is None:
            return solved
        out[:, cols] = solved
        return out
    for j, lo, hi in solve:
        wj = w[:, j]
        rhs = np.where(wj[:, None] > 0, x[:, j], 0.0) * wj[:, None]
        ab = np.vstack([lam * off2, lam * off1, lam * main + wj])
        y = solveh_banded(ab, rhs, check_finite=False)
        y[:lo] = y[lo]
        y[hi + 1 :] = y[hi]
        out[:, j] = y
    return out


def fill_smooth(
    x: np.ndarray,
    mask: np.ndarray,
    trusted: Optional[np.ndarray] = None,
    fps: float = 30.0,
    cutoff: float = 3.5,
    outlier_weight: float = 0.03,
) -> np.ndarray:
    """Offline fill: trusted entries kept, the others from :func:`smooth_weighted` with weight
    1 on trusted, ``outlier_weight`` on observed-but-distrusted and 0 on unobserved entries.

    ``trusted`` defaults to ``mask``; it must lie inside ``mask``. With ``outlier_weight=0`` the
    distrusted entries are interpolated over like gaps. A joint with no trusted entry but
    distrusted ones is estimated from those alone; one never observed stays as it is.
    """
    x, mask = check_positions(x, mask)
    trusted = mask if trusted is None else (np.asarray(trusted, dtype=bool) & mask)
    w = np.where(trusted, 1.0, np.where(mask, float(outlier_weight), 0.0))
    y = smooth_weighted(x, w, cutoff, fps)
    return np.where(trusted[..., None], x, y)


def fill_track(
    x: np.ndarray,
    mask: np.ndarray,
    trusted: Optional[np.ndarray] = None,
    fps: float = 30.0,
    cutoff: float = 1.5,
    before: Optional[np.ndarray] = None,
) -> np.ndarray:
    """Causal fill: a trusted entry is kept; a distrusted (observed, not trusted) entry moves
    the estimate from its previous value towards itself by ``alpha = 1 / (1 + fps / (2 pi
    cutoff))`` (a first-order low-pass at ``cutoff`` Hz; 0 holds); an unobserved entry holds.
    Before a joint's first trusted entry: ``before`` ((J, 3), zeros when None).

    The recursion is linear, so it runs as :func:`first_order_scan` (exact; vectorized over
    joints and over chunks of frames).
    """
    x, mask = check_positions(x, mask)
    trusted = mask if trusted is None else (np.asarray(trusted, dtype=bool) & mask)
    n_joints = x.shape[1]
    if cutoff <= 0:
        return fill_hold(x, trusted, before=before)
    alpha = 1.0 / (1.0 + float(fps) / (2.0 * np.pi * float(cutoff)))
    est = np.zeros((n_joints, 3)) if before is None else np.array(np.broadcast_to(before, (n_joints, 3)), dtype=np.float64)
    # est_t = a_t est_{t-1} + b_t: (a, b) = (0, x) trusted, (1 - alpha, alpha x) distrusted
    # after the first trusted entry, (1, 0) otherwise. Coefficients at once, then the scan.
    started = np.cumsum(trusted, axis=0) > 0
    move = mask & ~trusted & started
    a = np.where(trusted, 0.0, np.where(move, 1.0 - alpha, 1.0))[..., None]
    b = np.where(trusted[..., None], x, np.where(move[..., None], alpha * x, 0.0))
    return first_order_scan(a, b, est)


def first_order_scan(a: np.ndarray, b: np.ndarray, start: np.ndarray) -> np.ndarray:
    """(T, ...) states of ``x_t = a_t x_{t-1} + b_t`` from ``start``; ``a`` broadcasts
    against ``b`` (T, ...). Exact, not iterative, and causal: time is cut into chunks stepped
    all at once from zero with the running product of their ``a``; each chunk's true start
    then follows from the one before (one step per chunk), and every state is its zero-start
    value plus that product times the start. Rounding aside this is the sequential loop."""
    b = np.asarray(b, dtype=np.float64)
    a = np.broadcast_to(np.asarray(a, dtype=np.float64), b.shape[:1] + np.shape(a)[1:])
    T = b.shape[0]
    if T == 0:
        return np.empty_like(b)
    L = max(16, int(np.ceil(np.sqrt(T))))
    L = min(L, T)
    C = -(-T // L)
    pad = C * L - T
    if pad:  # steps after the end change nothing that is kept
        a = np.concatenate([a, np.ones((pad,) + a.shape[1:])])
        b = np.concatenate([b, np.zeros((pad,) + b.shape[1:])])
    ac = np.ascontiguousarray(a.reshape((C, L) + a.shape[1:]).swapaxes(0, 1))  # (L, C, ...)
    bc = np.ascontiguousarray(b.reshape((C, L) + b.shape[1:]).swapaxes(0, 1))
    p = np.empty(bc.shape)
    prod = np.empty(ac.shape)
    p[0], prod[0] = bc[0], ac[0]
    for i in range(1, L):  # every chunk at once
        np.multiply(ac[i], p[i - 1], out=p[i])
        p[i] += bc[i]
        np.multiply(ac[i], prod[i - 1], out=prod[i])
    starts = np.empty((C,) + b.shape[1:])
    starts[0] = start
    for c in range(1, C):
        starts[c] = p[-1, c - 1] + prod[-1, c - 1] * starts[c - 1]
    x = p + prod * starts[None]
    return x.swapaxes(0, 1).reshape((C * L,) + b.shape[1:])[:T]


def pad_edges(x: np.ndarray, n: int, mode: str = "odd") -> np.ndarray:
    """``x`` extended by ``n`` samples at both ends of axis 0.

    ``mode="odd"`` reflects the signal through its end point (``2 x[0] - x[k]``), which
    continues a line as the same line, so a low-pass filter run over the padded signal passes
    a constant or linear signal unchanged to its very first and last samples. ``n`` may exceed
    the signal's length: the reflection is repeated (a line still stays a line). ``"even"``
    mirrors without negation, ``"edge"`` repeats the end values. A single sample is repeated.
    """
    x = np.asarray(x, dtype=np.float64)
    n = int(n)
    if n < 0:
        raise ValueError(f"pad length must be >= 0, got {n}")
    if n == 0 or x.shape[0] == 0:
        return x.copy()
    if mode not in ("odd", "even", "edge"):
        raise ValueError(f"unknown pad mode {mode!r}; use 'odd', 'even' or 'edge'")
    if mode == "edge" or x.shape[0] == 1:
        return np.concatenate([np.repeat(x[:1], n, axis=0), x, np.repeat(x[-1:], n, axis=0)], axis=0)
    out = x
    left = right = n
    while left > 0 or right > 0:  # each round at most doubles the length
        k_left = min(left, out.shape[0] - 1)
        k_right = min(right, out.shape[0] - 1)
        head = out[k_left:0:-1]
        tail = out[-2 : -k_right - 2 : -1]
        if mode == "odd":
            head = 2.0 * out[0] - head
            tail = 2.0 * out[-1] - tail
        out = np.concatenate([head, out, tail], axis=0)
        left -= k_left
        right -= k_right
    return out


def crop_edges(x: np.ndarray, n: int, length: int) -> np.ndarray:
    """The inverse of :func:`pad_edges`: the ``length`` samples after the first ``n``."""
    return x[n : n + length]
