"""``ik``: fit the skeleton, bone lengths fixed, to the noisy joints under a robust loss.

Per frame the unknowns are the local rotations of the joints that have children (the root's
is its orientation); positions come out of forward kinematics, so every bone keeps its
canonical length exactly. The rotation convention (BVH's) is documented in
:mod:`mocapbench.methods._ik_solver`::

    G[root] = R[root],   G[j] = G[parent(j)] @ R[j],
    x[root] = 0,         x[c] = x[parent(c)] + G[parent(c)] @ offsets[c]

The estimate, all frames at once (``solve_ik``; ``y`` the observations, ``m`` the mask):

1. *Temporal evidence* (skipped when ``cutoff_hz`` is None). Each joint's *bone vector*
   (the joint minus its parent's linearly filled observation) gets a robust temporal track:
   the exact minimiser over time of ``sum_t w_t |z_t - b_t|^2 + lam |z_{t-1} - 2 z_t +
   z_{t+1}|^2`` (a banded Cholesky solve per joint), ``lam`` set by ``cutoff_hz``, the
   frequency at which the track halves a fully observed signal. ``pre`` rounds of
   reweighting give each observation a temporal residual ``u_t = |z - b| / s_t``, where
   ``s_t = max(scale, 4 * 1.4826 * median |z - b|)`` per joint (the track's own typical
   miss, larger for fast joints). Bone vectors rather than positions, so that a limb's fast
   swing is not taken for noise; a noise burst on one joint is still rough in its bones.
2. *Start*: rotations from bone directions of the targets below (the swing from each rest
   bone direction, so zero twist; Kabsch where a joint has several children), or the
   caller's ``init_rotations``.
3. *Skeleton fit*, ``iterations`` rounds of one damped Gauss-Newton step per frame on
   ``sum_j w_j |x_j - y_j|^2 + prior_weight |x_j - z_j|^2`` (``z`` the position track,
   the same banded smoother on positions), then reweighting with
   ``w = m * rho'(u) / u``, ``u^2 = |x - y|^2 / scale^2 + u_t^2``, where ``u_t`` counts for
   leaves only: every other joint is checked by the rest of the body (its children and
   parent), better than by its track during fast motion. ``rho`` is the Huber, Cauchy or
   Geman-McClure loss. Joints the body pins down follow the body; the others (and unobserved
   joints, whose weight is 0 throughout, so their values never enter) fall back on the
   track.
4. ``polish`` more Gauss-Newton steps at the final weights.

Fixed numbers (documented rule, not tuned per clip): the temporal scale factor 4 (a normal
distribution's 2.7 sigma), the damping floor of the Gauss-Newton steps
(:data:`mocapbench.methods._ik_solver.MIN_DAMPING`). The tuner chooses ``scale`` and
``cutoff_hz`` on validation clips (see :class:`IK`).

The root's row of the benchmark representation (its displacement from the previous frame)
gets the row's robust temporal track (step 1 on that row, ``root="track"``, the default);
``root="fill"`` passes it through with unobserved entries filled linearly. The track is the
default because the ``paper`` noise puts bursts on that row too; the two are compared on the
validation clips of bandai-namco-1 by ``bench/test_bench_design.py::test_ik_root_track``.
"""

from __future__ import annotations

from typing import Any, Dict, Optional

import numpy as np
from scipy.linalg import solveh_banded

from mocapbench.compiled import MIN_WORK, load, loaded
from mocapbench.errors import InputError

from . import _ik_solver as solver
from .base import Method, register_method
from .baselines import fill_linear

LOSSES = ("huber", "cauchy", "geman-mcclure", "l2")


# -- building blocks ------------------------------------------------------------------------
def robust_weights(r: np.ndarray, scale: float, loss: str) -> np.ndarray:
    """IRLS weights ``rho'(r) / r`` for residual norms ``r`` (metres) at ``scale`` (metres)."""
    u = np.asarray(r, dtype=np.float64) / scale
    if loss == "huber":
        return np.minimum(1.0, 1.0 / np.maximum(u, 1e-300))
    if loss == "cauchy":
        return 1.0 / (1.0 + u * u)
    if loss == "geman-mcclure":
        return 1.0 / (1.0 + u * u) ** 2
    if loss == "l2":
        return np.ones_like(u)
    raise InputError(f"unknown robust loss {loss!r}; use one of {', '.join(LOSSES)}")


def smoothing_weight(cutoff_hz: float, fps: float) -> float:
    """``lam`` of the second-difference penalty whose response ``1 / (1 + lam (2 - 2 cos w)^2)``
    is 1/2 at ``cutoff_hz``."""
    omega = min(2.0 * np.pi * float(cutoff_hz) / float(fps), np.pi)
    return 1.0 / (2.0 - 2.0 * np.cos(omega)) ** 2


def second_difference_gram(n: int) -> np.ndarray:
    """Lower banded form (3, n) of ``D^T D``, ``D`` the (n-2, n) second-difference matrix."""
    ab = np.zeros((3, n))
    if n < 3:
        return ab
    for shift, coef in enumerate((1.0, -2.0, 1.0)):
        ab[0, shift : shift + n - 2] += coef * coef
    ones = np.ones(n - 2)
    ab[1, : n - 2] += -2.0 * ones  # rows s: (s, s+1) pairs of coefficients 1 * -2
    ab[1, 1 : n - 1] += -2.0 * ones  # (s+1, s+2): -2 * 1
    ab[2, : n - 2] = 1.0
    return ab


def temporal_track(y: np.ndarray, weights: np.ndarray, anchor: np.ndarray, lam: float,
                   anchor_weight: float = 1e-6) -> np.ndarray:
    """Per joint, ``argmin_z sum_t w_t |z_t - y_t|^2 + lam |z_{t-1} - 2 z_t + z_{t+1}|^2
    + anchor_weight |z_t - anchor_t|^2``, an exact banded Cholesky solve over time.

    Entries with w = 0 are filled by the smooth interpolation of their neighbours; the tiny
    anchor only matters for a joint that no frame observes. y, anchor: (T, J, 3); weights
    (T, J). Loops over joints, not frames; where the compiled kernels load
    (:func:`mocapbench.methods._ik_kernels.tracks_compiled`), LAPACK's band Cholesky written
    out over frames, without the copies per joint.
    """
    t, n = weights.shape
    gram = lam * second_difference_gram(t)
    kernels = load(solver.KERNELS) if t * n >= MIN_WORK else loaded(solver.KERNELS)
    if kernels is not None:  # the same solve, compiled (tests compare the two)
        return kernels.tracks_compiled(gram, y, weights, anchor, anchor_weight)
    out = np.empty_like(y)
    for j in range(n):
        ab = gram.copy()
        ab[0] += weights[:, j] + anchor_weight
        rhs = weights[:, j, None] * y[:, j] + anchor_weight * anchor[:, j]
        out[:, j] = solveh_banded(ab, rhs, lower=True, check_finite=False)
    return out


def _squared_distances(a, b):
    """(T, J) squared distances of (T, J, 3) points, the difference formed once."""
    d = a - b
    return np.einsum("tja,tja->tj", d, d)


TEMPORAL_K = 4.0  # the track's typical distance to the data is k * 1.4826 * its median


def temporal_scale(rt2, mask, floor, k=TEMPORAL_K):
    """Per joint, ``max(floor, k * 1.4826 * median |z - y|)`` over its observed frames: the
    track's own typical distance to the data (larger for fast joints), robust to bursts."""
    # Each joint's observed frames gathered from contiguous rows: np.median of the same values
    # np.nanmedian would take, without its per-column passes.
    r, seen = np.sqrt(rt2).T.copy(), np.asarray(mask, dtype=bool).T
    med = np.array([np.median(r[j][seen[j]]) if seen[j].any() else 0.0 for j in range(r.shape[0])])
    return np.maximum(floor, k * 1.4826 * med)


# -- the solve ----------------------------------------------------------------------------------
def _check_inputs(positions_rel, mask, skeleton, init_rotations):
    y = np.asarray(positions_rel, dtype=np.float64)
    n = skeleton.n_joints
    if y.ndim != 3 or y.shape[1:] != (n, 3):
        raise InputError(f"positions must be (T, {n}, 3) for this skeleton, got {y.shape}")
    m = np.asarray(mask, dtype=bool)
    if m.shape != y.shape[:2]:
        raise InputError(f"mask must be {y.shape[:2]}, got {m.shape}")
    if init_rotations is not None:
        r = np.asarray(init_rotations, dtype=np.float64)
        if r.shape != y.shape[:2] + (3, 3):
            raise InputError(f"init_rotations must be {y.shape[:2] + (3, 3)}, got {r.shape}")
    # A sum of finite values is finite unless it overflows, so the exact check (a gather of
    # every observed value) runs only where the sums of some observed joint are not.
    if not np.isfinite(np.einsum("tja->tj", y)[m]).all() and not np.isfinite(y[m]).all():
        raise InputError("observed positions contain NaN or inf")
    return y, m


def solve_ik_full(
    positions_rel: np.ndarray,
    mask: np.ndarray,
    skeleton,
    init_rotations: Optional[np.ndarray] = None,
    *,
    loss: str = "cauchy",
    scale: float = 0.02,
    cutoff_hz: Optional[float] = 5.0,
    fps: float = 30.0,
    prior_weight: float = 4.0,
    iterations: int = 2,
    polish: int = 5,
    twist_weight: float = 1e-4,
    pre: int = 2,
) -> Dict[str, np.ndarray]:
    """``solve_ik`` returning ``{"rotations", "positions", "weights", "track"}``: the final
    robust weights (T, J) (0 at unobserved joints and on the root's row) and the position
    track (T, J, 3) besides what ``solve_ik`` returns."""
    y, m = _check_inputs(positions_rel, mask, skeleton, init_rotations)
    if y.shape[0] == 0:
        empty = np.zeros((0, skeleton.n_joints))
        return {"rotations": np.zeros((0, skeleton.n_joints, 3, 3)), "positions": np.zeros_like(y),
                "weights": empty, "track": np.zeros_like(y)}
    if loss not in LOSSES:
        raise InputError(f"unknown robust loss {loss!r}; use one of {', '.join(LOSSES)}")
    topo = solver.Topology.of(skeleton)
    root = topo.root
    t, n = m.shape
    m = m.copy()
    m[:, root] = False  # the root's row is a displacement, never a position to fit
    y = np.where(m[..., None], y, 0.0)  # unobserved values are never read
    weights = m.astype(np.float64)
    filled = fill_linear(y, m)
    temporal = cutoff_hz is not None and cutoff_hz > 0 and t >= 3
    lam = smoothing_weight(cutoff_hz, fps) if temporal else 0.0
    kappa = prior_weight if temporal else 0.0
    leaves = np.setdiff1d(np.arange(n), topo.solvable)

    # Temporal evidence, decided before the skeleton fit (banded solves only, cheap): each
    # observed bone vector (joint minus its parent's filled observation) against its robust
    # track. Bone vectors, not positions, so that a limb's fast swing is not taken for noise.
    track, ut2 = filled, np.zeros((t, n))
    if temporal:
        parent = np.where(topo.parents < 0, root, topo.parents)
        base = filled[:, parent]
        base[:, root] = 0.0
        bones, bones_filled = y - base, filled - base
        for _ in range(max(pre, 1)):
            zb = temporal_track(bones, weights, bones_filled, lam)
            rt2 = _squared_distances(zb, bones)
            ut2 = rt2 / temporal_scale(rt2, m, scale) ** 2
            weights = m * robust_weights(np.sqrt(ut2), 1.0, loss)
        track = temporal_track(y, weights, filled, lam)
        # In the skeleton fit only leaves keep this evidence: the rest of the body checks
        # every other joint better than its track can during fast motion.
        ut2[:, topo.solvable] = 0.0

    def targets_of(weights, track):
        """Observations blended with the track; the track alone where nothing is trusted."""
        kernels = load(solver.KERNELS) if t * n >= MIN_WORK else loaded(solver.KERNELS)
        if kernels is not None:  # the same operations in one pass (numpy's bits)
            return kernels.blend_targets_compiled(weights, y, track, kappa)
        a = weights + kappa
        blend = weights[..., None] * y  # (w y + kappa track) / a, in place: the same values
        blend += kappa * track
        blend /= np.maximum(a, 1e-300)[..., None]
        untrusted = a <= 1e-12
        blend[untrusted] = track[untrusted]
        return blend, a

    if init_rotations is not None:
        local = np.array(init_rotations, dtype=np.float64, copy=True)
        local[:, leaves] = np.eye(3)
        prior, alpha = local.copy(), twist_weight
        first = None
    else:
        first = targets_of(weights, track)  # the first round's targets too: the same arguments
        local = solver.analytic_init(*first, topo)
        prior, alpha = None, 0.0

    damping = None
    for it in range(iterations + 1):
        final = it == iterations
        targets, a = first if it == 0 and first is not None else targets_of(weights, track)
        local, damping, pos = solver.fit_frames(local, targets, a, topo, iterations=polish if final else 1,
                                                prior=prior, alpha=alpha, damping=damping, with_positions=True,
                                                overwrite=True)  # local is this loop's own
        if final:
            break
        us2 = _squared_distances(pos, y) / scale**2
        weights = m * robust_weights(np.sqrt(us2 + ut2), 1.0, loss)
        if temporal:
            track = temporal_track(y, weights, pos, lam)
    return {"rotations": local, "positions": pos, "weights": weights, "track": track}


def solve_ik(positions_rel, mask, skeleton, init_rotations=None, **options):
    """Fit the skeleton to root-relative joint positions; returns ``(rotations, positions)``.

    positions_rel: (T, J, 3) joints relative to the root (the root's own row is ignored; in
    the benchmark representation it holds a displacement). mask: (T, J) bool, True where
    observed; unobserved joints get zero weight. init_rotations: optional (T, J, 3, 3) local
    rotations to start from and to regularise towards (weight ``twist_weight``), which fixes
    the twist about each bone that positions cannot tell; without it the twist stays where
    the bone-direction start put it (zero relative to the parent). Returns local rotations
    (T, J, 3, 3), leaves at the identity, and FK positions (T, J, 3), root at the origin.
    ``options`` are those of :func:`solve_ik_full`.
    """
    out = solve_ik_full(positions_rel, mask, skeleton, init_rotations, **options)
    return out["rotations"], out["positions"]


# -- the method ---------------------------------------------------------------------------------
@register_method("ik")
class IK(Method):
    """Robust inverse kinematics with canonical bone lengths and a light temporal track.

    Parameters (see the module docstring): ``loss`` (``cauchy``, ``huber``,
    ``geman-mcclure``, ``l2``), ``scale`` (metres), ``cutoff_hz`` (Hz; None: per-frame IK
    only), ``prior_weight`` (weight of the position track against a trusted observation's 1),
    ``iterations`` (reweighting rounds), ``polish`` (final Gauss-Newton steps),
    ``twist_weight`` (pull towards ``init_rotations``, used by ``solve_ik`` callers), ``pre``
    (temporal reweighting rounds), ``root`` (``fill`` or ``track``, the root's displacement
    row). ``scale`` and ``cutoff_hz`` left at ``None`` are chosen by the tuner
    (:mod:`mocapbench.tuning`) from ``search_space``; untuned, ``param_defaults``.
    ``cutoff_hz=0`` turns the temporal track off (per-frame IK only).

    Defaults (scale 0.02 m, cutoff 5 Hz, prior 4, 2 + 5 iterations) were chosen on 25
    Bandai-Namco clips of the train split under the ``paper`` noise
    (``bench/test_bench_design.py::test_ik_defaults`` scores them against ``linear-fill``);
    ``fit`` refines the first two. That noise puts many observed entries in bursts, so the
    track carries much of the estimate.
    """

    causal = False  # the temporal track and the linear fill look at future frames

    search_space = {"scale": (0.015, 0.02, 0.03), "cutoff_hz": (4.0, 5.0, 6.5)}
    param_defaults = {"scale": 0.02, "cutoff_hz": 5.0}

    def __init__(self, loss: str = "cauchy", scale: Optional[float] = None, cutoff_hz: Optional[float] = None,
                 prior_weight: float = 4.0, iterations: int = 2, polish: int = 5,
                 twist_weight: float = 1e-4, pre: int = 2, root: str = "track"):
        self.loss = loss
        self.scale = scale
        self.cutoff_hz = cutoff_hz
        self.prior_weight = prior_weight
        self.iterations = iterations
        self.polish = polish
        self.twist_weight = twist_weight
        self.pre = pre
        self.root = root

    def _options(self, fps: float) -> Dict[str, Any]:
        return dict(loss=self.loss, scale=float(self.resolved("scale")),
                    cutoff_hz=float(self.resolved("cutoff_hz")), fps=fps,
                    prior_weight=self.prior_weight, iterations=self.iterations,
                    polish=self.polish, twist_weight=self.twist_weight, pre=self.pre,
                    root=self.root)

    def denoise(self, noisy, mask, skeleton, fps):
        return self.denoise_full(noisy, mask, skeleton, fps)["positions"]

    def denoise_full(self, noisy, mask, skeleton, fps) -> Dict[str, np.ndarray]:
        """``{"positions": (T, J, 3) benchmark representation, "rotations": (T, J, 3, 3)
        local rotations (module docstring convention), "weights": (T, J) final robust
        weights}``."""
        return _denoise_full(noisy, mask, skeleton, self._options(fps))


ROOT_MODES = ("fill", "track")


def root_row(noisy_row, seen, mode="fill", *, cutoff_hz=5.0, fps=30.0, scale=0.02, loss="cauchy", pre=2):
    """The root's displacement row (T, 3) of the output. ``fill``: the input, unobserved
    frames filled linearly (zero when no frame is observed); ``track``: its robust temporal
    track (the reweighting of step 1 in the module docstring, on this one row)."""
    if mode not in ROOT_MODES:
        raise InputError(f"unknown root mode {mode!r}; use one of {', '.join(ROOT_MODES)}")
    row = np.where(seen[:, None], noisy_row, 0.0)[:, None]  # (T, 1, 3)
    m = seen[:, None]
    filled = fill_linear(row, m)
    if mode == "fill" or cutoff_hz is None or cutoff_hz <= 0 or len(row) < 3:
        return filled[:, 0]
    lam = smoothing_weight(cutoff_hz, fps)
    weights = m.astype(np.float64)
    for _ in range(max(pre, 1)):
        z = temporal_track(row, weights, filled, lam)
        rt2 = _squared_distances(z, row)
        weights = m * robust_weights(np.sqrt(rt2) / temporal_scale(rt2, m, scale), 1.0, loss)
    return temporal_track(row, weights, filled, lam)[:, 0]


def _denoise_full(noisy, mask, skeleton, options):
    noisy = np.asarray(noisy, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    options = dict(options)
    mode = options.pop("root", "fill")
    out = solve_ik_full(noisy, mask, skeleton, **options)
    root = skeleton.root
    positions = out["positions"].copy()
    positions[:, root] = root_row(noisy[:, root], mask[:, root], mode, cutoff_hz=options.get("cutoff_hz"),
                                  fps=options.get("fps", 30.0), scale=options.get("scale", 0.02),
                                  loss=options.get("loss", "cauchy"), pre=options.get("pre", 2))
    return {"positions": positions, "rotations": out["rotations"], "weights": out["weights"]}
