"""PCA-subspace denoisers: a noisy pose is replaced by its robust projection onto a
low-dimensional subspace of clean poses learnt in ``fit``.

``pca`` (causal)
    The subspace is of body shapes: the pose vector is every non-root row of one frame
    (positions relative to the root, metres), flattened. A noisy pose is fitted by weighted
    least squares over its observed coordinates only (an unobserved joint has weight exactly
    zero, and its values are never read), with iteratively re-weighted least squares
    (IRLS): each observed joint's weight comes from its residual to the subspace through a
    Huber or Tukey function of a scale in metres, so that a joint far from the subspace is
    down-weighted and rebuilt from the others. A ridge term (the components' Gaussian
    prior) keeps poses with few trusted joints near the data. All frames are solved at
    once: per-frame normal equations (T, k, k) built by one product per iteration, each
    solved by Cholesky in a compiled loop over frames (:mod:`mocapbench.methods._pca_kernels`;
    numpy's batched LU where numba is absent).
``pca-window`` (offline)
    The same over windows of ``window`` consecutive poses flattened into one vector, applied
    in sliding windows whose reconstructions are overlap-added. On the Bandai-Namco data
    with the paper noise its validation mse is about a seventh of ``pca``'s: a joint missing
    in one frame or noisy for a few is rebuilt from its own neighbouring frames.

Observed joints within ``keep_threshold`` metres of their reconstruction keep their observed
value (``keep_observed=True``, chosen on validation data); the others, and every unobserved
joint, take the reconstruction.

The benchmark's noise turns each clip about the vertical axis by a uniform random angle and
mirrors half of them, so the training poses are augmented with 4 turns and their mirror
images (:func:`augmented_positions`).

The root row (the root's displacement from the previous frame) is not a body shape and has
no place in the subspace; :func:`clean_root_displacement` handles it on its own: an observed
displacement is rejected as an outlier when it is more than ``root_threshold`` metres from
the median of the observed displacements of the previous ``root_window`` frames (a
displacement changes by millimetres from one frame to the next, so a burst of noise stands
out), and rejected or unobserved frames hold the last accepted displacement. That uses past
frames only, so ``pca`` is causal.

``fit`` learns the subspace (every component of the clean training poses); the number of
components kept, the robust scale, the ridge, the keep threshold and the root threshold are
inference settings, chosen by the tuner (:mod:`mocapbench.tuning`) from ``search_space`` when
left at ``None``.
"""

from __future__ import annotations

import copy
import weakref
from typing import Dict, Optional, Tuple

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from sklearn.decomposition import PCA

from mocapbench.compiled import MIN_ROUNDING_WORK, load
from mocapbench.errors import InputError, MocapbenchError

from .base import Method, register_method

WEIGHTS = ("huber", "tukey")
# Tukey's biweight rejects a joint outright beyond this many scales; Huber down-weights
# beyond one. Both keep an observed joint's value when its residual is within one scale.
TUKEY_CUTOFF = 3.0
# Added to the diagonal of every normal matrix: keeps a frame with too few observed joints
# solvable (its coefficients go to zero, i.e. the mean pose) without visibly biasing others.
JITTER = 1e-12
# Entries (rows x k x k) of the normal matrices :func:`robust_project` builds at once.
PROJECT_BLOCK = 1 << 18
# The normal equations' compiled solve (numba), taken from MIN_ROUNDING_WORK entries whatever
# the process loaded before: it agrees with numpy's LU to rounding, not to the bit, so the
# choice depends on the input's size alone and a result does not depend on what ran earlier.
KERNELS = "mocapbench.methods._pca_kernels"


# -- the robust projection -------------------------------------------------------------
def robust_weights(residual: np.ndarray, scale: float, weight: str) -> np.ndarray:
    """IRLS weights in [0, 1] from residuals in metres."""
    u = residual / scale
    if weight == "huber":
        return 1.0 / np.maximum(u, 1.0)
    if weight == "tukey":
        v = u / TUKEY_CUTOFF
        return np.where(v < 1.0, (1.0 - v * v) ** 2, 0.0)
    raise ValueError(f"unknown weight {weight!r}; use one of {WEIGHTS}")


def robust_project(
    x: np.ndarray,
    observed: np.ndarray,
    mean: np.ndarray,
    basis: np.ndarray,
    *,
    scale: float,
    weight: str = "tukey",
    n_iter: int = 10,
    ridge: float = 0.0,
    variance: Optional[np.ndarray] = None,
    tol: float = 1e-3,
    grams: Optional[Tuple[np.ndarray, np.ndarray]] = None,
) -> Tuple[np.ndarray, np.ndarray]:
    """Robust weighted least-squares fit of points to an affine subspace, one per row.

    x: (N, U, 3) points made of U units (joints) of 3 coordinates; observed: (N, U) bool;
    mean: (U, 3); basis: (U, 3, k) with orthonormal columns once flattened to (3U, k).
    Unobserved units carry zero weight, so their values never enter. ``ridge`` > 0 adds the
    Gaussian prior of the principal components (``variance``, (k,)) with that noise variance
    in square metres: a MAP fit that stays sane when few units are observed.

    A row stops re-weighting once no weight of it moves by more than ``tol``; every row is
    solved at least once with its observed units at full weight.

    ``grams``: :func:`subspace_grams` of ``basis``, when the caller keeps them.

    Returns the reconstruction (N, U, 3) and the final weights (N, U).
    """
    n, u_count, _ = x.shape
    k = basis.shape[-1]
    observed = np.asarray(observed, dtype=bool)
    xc = np.where(observed[..., None], x - mean, 0.0).reshape(n, 3 * u_count)
    flat_basis = np.ascontiguousarray(basis.reshape(3 * u_count, k))
    gram, full = subspace_grams(basis) if grams is None else grams
    prior = np.full(k, JITTER)  # the prior's precision is diagonal
    if ridge > 0.0:
        prior = prior + ridge / np.maximum(np.asarray(variance, dtype=np.float64), 1e-300)
    recon = np.empty((n, 3 * u_count))
    w = observed.astype(np.float64)
    kernels = load(KERNELS) if n * k * k >= MIN_ROUNDING_WORK else None
    # Rows are independent: blocks whose normal matrices stay in cache (a whole long clip's
    # (N, k, k) would not fit in memory bandwidth, let alone cache).
    rows = max(64, PROJECT_BLOCK // (k * k))
    for lo in range(0, n, rows):
        hi = min(n, lo + rows)
        _irls_rows(xc[lo:hi], observed[lo:hi], w[lo:hi], recon[lo:hi], flat_basis, gram, full.ravel(), prior, scale,
                   weight, n_iter, tol, kernels)
    return recon.reshape(n, u_count, 3) + mean, w


def subspace_grams(basis: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Per-unit Gram blocks of ``basis`` (U, 3, k): the normal matrix of a row is
    ``sum_u w_u B_u^T B_u``, a matmul over these. The blocks are symmetric, so only their
    upper triangles are kept: ``(gram (U, k(k+1)/2), full (k, k))``, ``full`` giving each
    entry of a block its place in the triangle. They depend on the basis alone."""
    k = basis.shape[-1]
    upper = np.triu_indices(k)
    gram = np.einsum("uck,ucl->ukl", basis, basis)[:, upper[0], upper[1]]
    full = np.empty((k, k), dtype=np.intp)
    full[upper] = full[upper[::-1]] = np.arange(upper[0].size)
    return gram, full


def solve_normal(packed: np.ndarray, prior: np.ndarray, rhs: np.ndarray, full: np.ndarray, kernels=None) -> np.ndarray:
    """Per row, z of ``(A + diag(prior)) z = rhs``: ``packed`` (N, m) the upper triangle of
    each symmetric positive definite A as :func:`subspace_grams` orders it, ``full`` (k * k,)
    the place in it of every entry. ``kernels``: :mod:`mocapbench.methods._pca_kernels`
    (Cholesky per row), or None for numpy's batched LU; a row without a Cholesky factor is
    solved by LU."""
    k = rhs.shape[1]
    if kernels is not None:
        z, ok = kernels.spd_solve_packed(packed, prior, rhs)
        if ok.all():
            return z
        rows = np.flatnonzero(~ok)
    else:
        z, rows = np.empty_like(rhs), slice(None)
    a = np.take(packed[rows], full, axis=1).reshape(-1, k, k)  # the triangles, mirrored (C order)
    a[:, np.arange(k), np.arange(k)] += prior
    z[rows] = np.linalg.solve(a, rhs[rows][..., None])[..., 0]
    return z


def _irls_rows(xc, observed, w, recon, flat_basis, gram, full, prior, scale, weight, n_iter, tol, kernels) -> None:
    """IRLS for the rows of one block, in place: ``xc`` (N, 3U) centred points, ``w`` (N, U)
    starting weights, ``recon`` (N, 3U) receives the centred reconstruction; ``gram`` (U, m)
    holds the upper triangles of the per-unit Gram blocks, ``full`` (k * k,) the place in
    that triangle of every entry of a block, ``prior`` (k,) the prior's diagonal precision."""
    u_count = w.shape[1]
    active = None  # None: every row (its weights changed since its last solve)
    for it in range(n_iter + 1):
        wa = w if active is None else w[active]
        xa = xc if active is None else xc[active]
        b = (np.repeat(wa, 3, axis=1) * xa) @ flat_basis
        z = solve_normal(wa @ gram, prior, b, full, kernels)
        ra = z @ flat_basis.T
        if active is None:
            recon[:] = ra
        else:
            recon[active] = ra
        if it == n_iter:
            break
        d = (xa - ra).reshape(-1, u_count, 3)
        residual = np.sqrt(np.einsum("nuc,nuc->nu", d, d))
        oa = observed if active is None else observed[active]
        w_new = np.where(oa, robust_weights(residual, scale, weight), 0.0)
        moved = np.max(np.abs(w_new - wa), axis=1, initial=0.0) > tol
        if active is None:
            w[:] = w_new
            active = np.flatnonzero(moved)
        else:
            w[active] = w_new
            active = active[moved]
        if active.size == 0:
            break


# -- the root row ---------------------------------------------------------------------------
def window_nanmedian(v: np.ndarray) -> np.ndarray:
    """``np.nanmedian(v, axis=-1)`` without its warnings, 4x faster on short windows: sort
    (NaNs go last) and average the middle one or two of each window's finite entries. An
    all-NaN window gives NaN."""
    s = np.sort(v, axis=-1)
    count = np.count_nonzero(~np.isnan(v), axis=-1)
    lo = np.maximum(count - 1, 0) // 2
    hi = np.minimum(count // 2, v.shape[-1] - 1)
    med = 0.5 * (np.take_along_axis(s, lo[..., None], -1)[..., 0] + np.take_along_axis(s, hi[..., None], -1)[..., 0])
    med[count == 0] = np.nan
    return med


def clean_root_displacement(
    disp: np.ndarray, observed: np.ndarray, *, window: int = 31, threshold: float = 0.05
) -> np.ndarray:
    """Causal outlier rejection and gap filling of the root's per-frame displacement.

    disp: (T, 3) metres, observed: (T,) bool. An observed displacement is accepted when it is
    within ``threshold`` metres (Euclidean) of the coordinate-wise median of the observed
    displacements of the previous ``window`` frames (or when there are none yet to judge by);
    every other frame holds the last accepted displacement (zero before the first). Uses
    frames <= t only for frame t.
    """
    disp = np.asarray(disp, dtype=np.float64)
    observed = np.asarray(observed, dtype=bool)
    t_count = disp.shape[0]
    if t_count == 0:
        return disp.copy()
    seen = np.where(observed[:, None], disp, np.nan)
    padded = np.concatenate([np.full((window, 3), np.nan), seen[:-1]], axis=0)
    past = sliding_window_view(padded, window, axis=0)  # (T, 3, window): frames t-window .. t-1
    reference = window_nanmedian(past)
    distance = np.linalg.norm(disp - reference, axis=-1)
    accept = observed & ~(distance > threshold)  # NaN distance (no reference) accepts
    # Forward fill: index of the last accepted frame at or before t.
    last = np.maximum.accumulate(np.where(accept, np.arange(t_count), -1))
    out = np.zeros_like(disp)
    have = last >= 0
    out[have] = disp[last[have]]
    return out


# -- training poses ---------------------------------------------------------------------------
def _rotate_y(x: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return x @ rot.T


def augmented_positions(clip, rotations: int, mirror: bool):
    """The clip's positions turned about the vertical axis by ``rotations`` equally spaced
    angles, each also mirrored (X negated, left and right swapped) when ``mirror``.

    The benchmark's noise turns every clip by a uniform random angle, so the subspace must
    hold every heading; the second moments of 3 or more equally spaced turns are exactly
    those of a uniform turn (they contain only harmonics of order <= 2 in the angle), so 4
    turns make the learnt covariance heading-invariant at 4x the data, not more.
    """
    x = clip.positions
    variants = [x]
    if mirror:
        perm, _ = clip.skeleton.mirror_permutation()
        root = clip.skeleton.root
        if perm[root] == root and sorted(perm.tolist()) == list(range(len(perm))):
            flipped = x[:, perm].copy()
            flipped[..., 0] *= -1.0
            variants.append(flipped)
    out = []
    for v in variants:
        for i in range(max(1, int(rotations))):
            out.append(_rotate_y(v, 2.0 * np.pi * i / max(1, int(rotations))) if i else v)
    return out


# -- the denoisers ----------------------------------------------------------------------------


#: each fitted PCA method's Gram blocks (see ``PCADenoiser._grams``), dropped with the method
_GRAMS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


@register_method("pca", causal=True)
class PCADenoiser(Method):
    """Robust projection of every frame's pose onto a PCA subspace of clean poses.

    Parameters; those that are ``None`` are chosen by the tuner from ``search_space`` (or take
    ``param_defaults`` untuned):

    n_components: principal components kept.
    scale: robust scale in metres. Huber weights are ``min(1, scale / r)`` for a joint whose
        residual to the subspace is ``r``; Tukey's biweight rejects a joint beyond
        ``3 * scale``.
    ridge: noise variance (square metres) of a MAP fit under the components' Gaussian
        prior (variance = explained variance): it keeps a pose with few trusted joints from
        wandering along weakly determined directions. 0 is plain least squares.
    keep_threshold: with ``keep_observed``, an observed joint within this many metres of
        its reconstruction keeps its observed value; every other joint takes the
        reconstruction. ``keep_observed=False`` outputs the projection everywhere.
    weight: ``"huber"`` (default, chosen on validation) or ``"tukey"``.
    n_iter: IRLS re-weighting steps (0: the plain masked least-squares projection).
    rotations, mirror: training poses are augmented with ``rotations`` equally spaced turns
        about the vertical axis, each also mirrored (see :func:`augmented_positions`).
    root_window, root_threshold: the root row's outlier test (frames, metres; see
        :func:`clean_root_displacement`).

    Untuned, ``n_components`` is the fewest components explaining ``DEFAULT_VARIANCE`` of the
    training variance.

    Fitted attributes: ``basis_`` ((K, U * 3), every principal axis), ``explained_variance_``
    and ``explained_variance_ratio_`` ((K,)), ``mean_`` ((U, 3)) with U the pose's units
    (joints, or window frames x joints), ``n_joints_``, ``root_``; the settings in use are
    ``n_components_``, ``components_`` ((U, 3, n_components_)), ``variance_``, ``scale_``,
    ``ridge_``, ``keep_threshold_`` (None when not keeping) and ``root_threshold_``.
    """

    causal = True  # the pose part is per frame; the root filter looks back only
    needs_fit = True

    search_space = {
        "n_components": (8, 16, 24, 32, 40, 48),
        "scale": (0.03, 0.05, 0.08, 0.12),
        "ridge": (3e-4, 1e-3, 3e-3),
        "keep_threshold": (0.02, 0.03, 0.05, 0.08),
        "root_threshold": (0.02, 0.03, 0.05, 0.08),
    }
    # Untuned values, and where the search starts (n_components: the variance rule below).
    param_defaults = {"scale": 0.08, "ridge": 1e-3, "keep_threshold": 0.03, "root_threshold": 0.03}
    DEFAULT_VARIANCE = 0.999

    def __init__(
        self,
        n_components: Optional[int] = None,
        scale: Optional[float] = None,
        ridge: Optional[float] = None,
        keep_threshold: Optional[float] = None,
        keep_observed: bool = True,
        weight: str = "huber",
        n_iter: int = 3,
        rotations: int = 4,
        mirror: bool = True,
        root_window: int = 31,
        root_threshold: Optional[float] = None,
    ):
        self.n_components = n_components
        self.scale = scale
        self.ridge = ridge
        self.keep_threshold = keep_threshold
        self.keep_observed = keep_observed
        self.weight = weight
        self.n_iter = n_iter
        self.rotations = rotations
        self.mirror = mirror
        self.root_window = root_window
        self.root_threshold = root_threshold

    @classmethod
    def conformance_params(cls):
        return {"n_components": 4}

    # -- shapes --------------------------------------------------------------
    def _pose_joints(self, n_joints: int, root: int) -> np.ndarray:
        return np.array([j for j in range(n_joints) if j != root], dtype=np.int64)

    def _training_vectors(self, clips) -> np.ndarray:
        """(N, D) training rows for the PCA: every pose of every augmented clip."""
        return np.concatenate([
            x[:, self._joints_].reshape(x.shape[0], -1)
            for c in clips for x in augmented_positions(c, self.rotations, self.mirror)
        ])

    @property
    def _units(self) -> int:
        return len(self._joints_)

    # -- the settings in use (resolved from the parameters) --------------------------------
    def resolved(self, name):
        value = super().resolved(name)
        if name == "n_components" and value is None and hasattr(self, "explained_variance_ratio_"):
            ratio = np.cumsum(self.explained_variance_ratio_)
            value = int(np.searchsorted(ratio, self.DEFAULT_VARIANCE)) + 1
        return value

    def _grams(self) -> Tuple[np.ndarray, np.ndarray]:
        """:func:`subspace_grams` of ``components_``, kept per component count: a clip's
        projection would otherwise rebuild them on every call (a short clip's main cost).
        Kept beside the method, not in it: derived, large, and no part of its fitted state."""
        k = self.n_components_
        cache = _GRAMS.get(self)
        if cache is None or cache[0] != k:
            cache = _GRAMS[self] = (k, subspace_grams(self.components_))
        return cache[1]

    @property
    def n_components_(self) -> int:
        return max(1, min(int(self.resolved("n_components")), len(self.explained_variance_)))

    @property
    def components_(self) -> np.ndarray:
        k = self.n_components_
        return self.basis_[:k].T.reshape(self._units, 3, k)

    @property
    def variance_(self) -> np.ndarray:
        return self.explained_variance_[: self.n_components_]

    @property
    def scale_(self) -> float:
        return float(self.resolved("scale"))

    @property
    def ridge_(self) -> float:
        return float(self.resolved("ridge"))

    @property
    def keep_threshold_(self) -> Optional[float]:
        return float(self.resolved("keep_threshold")) if self.keep_observed else None

    @property
    def root_threshold_(self) -> float:
        return float(self.resolved("root_threshold"))

    # -- fit -------------------------------------------------------------------
    def _check_params(self) -> None:
        if self.weight not in WEIGHTS:
            raise InputError(f"weight must be one of {WEIGHTS}, not {self.weight!r}")
        if int(self.n_iter) < 0 or int(self.rotations) < 1 or int(self.root_window) < 1:
            raise InputError("n_iter must be >= 0, rotations and root_window >= 1")
        if self.n_components is not None and (isinstance(self.n_components, bool) or int(self.n_components) < 1):
            raise InputError(f"n_components must be a positive integer or None, got {self.n_components!r}")
        for name in ("scale", "ridge", "keep_threshold", "root_threshold"):
            value = getattr(self, name)
            if value is None:
                continue
            if not np.isfinite(float(value)) or float(value) < 0 or (name == "scale" and float(value) == 0):
                raise InputError(f"{name} must be finite and >= 0 (scale > 0), got {value!r}")

    def fit(self, train, validation=(), *, noise="paper", seed=0):
        """Learns the subspace: every principal axis of the clean (augmented) training poses."""
        train = list(train)
        if not train:
            raise InputError(f"{type(self).__name__}.fit needs at least one training clip")
        self._check_params()
        skeleton = train[0].skeleton
        for clip in train + list(validation):
            if not clip.skeleton.same_topology(skeleton) or clip.skeleton.root != skeleton.root:
                raise InputError(
                    f"clip {clip.name!r} has a skeleton unlike {train[0].name!r}'s; "
                    "a subspace is learnt for one skeleton"
                )
        self.n_joints_ = skeleton.n_joints
        self.root_ = skeleton.root
        self._joints_ = self._pose_joints(self.n_joints_, self.root_)
        rows = self._training_vectors(train)
        # One fewer than the dimension: a full-dimensional "subspace" projects nothing.
        max_k = min(rows.shape[0], rows.shape[1] - 1)
        if max_k < 1:
            raise InputError(f"{type(self).__name__}.fit needs at least two training poses, got {rows.shape[0]}")
        pca = PCA(n_components=max_k, svd_solver="full").fit(rows)
        _GRAMS.pop(self, None)
        self.basis_ = pca.components_
        self.explained_variance_ = pca.explained_variance_
        self.explained_variance_ratio_ = pca.explained_variance_ratio_
        self.mean_ = pca.mean_.reshape(self._units, 3)
        return self

    def fitted_state(self) -> Dict[str, np.ndarray]:
        """What ``denoise`` needs of the fit, as arrays (for a checkpoint that carries this
        method as a stage): the first ``n_components_`` axes, their variances and variance
        ratios, and the mean. :meth:`restore` takes it back."""
        if not hasattr(self, "basis_"):
            raise MocapbenchError(f"{type(self).__name__} must be fitted before its state is taken")
        k = self.n_components_
        return {"basis": self.basis_[:k], "variance": self.explained_variance_[:k],
                "ratio": self.explained_variance_ratio_[:k], "mean": self.mean_}

    def restore(self, state: Dict[str, np.ndarray], skeleton) -> "PCADenoiser":
        """This method fitted from :meth:`fitted_state`'s arrays, for ``skeleton``."""
        self._check_params()
        self.n_joints_, self.root_ = skeleton.n_joints, skeleton.root
        self._joints_ = self._pose_joints(self.n_joints_, self.root_)
        basis, mean = np.asarray(state["basis"], dtype=np.float64), np.asarray(state["mean"], dtype=np.float64)
        if mean.shape != (self._units, 3) or basis.ndim != 2 or basis.shape[1] != 3 * self._units:
            raise MocapbenchError(f"{type(self).__name__}: a fitted state of shape {basis.shape} / {mean.shape} "
                                  f"does not fit {self._units} units")
        _GRAMS.pop(self, None)
        self.basis_, self.mean_ = basis, mean
        self.explained_variance_ = np.asarray(state["variance"], dtype=np.float64)
        self.explained_variance_ratio_ = np.asarray(state["ratio"], dtype=np.float64)
        return self

    def candidate_estimator(self, noisy, mask, skeleton, fps):
        # The projection depends on (n_components, scale, ridge) only: the keep and root
        # thresholds reuse the last projection made.
        noisy, mask = self._check_input(noisy, mask, skeleton)
        last: Dict[str, Tuple] = {}

        def estimate(params):
            trial = copy.copy(self).set_params(**params)
            key = (trial.n_components_, trial.scale_, trial.ridge_)
            if last.get("key") != key:
                last["key"], last["pose"] = key, trial._reconstruct_pose(noisy, mask)
            return trial._assemble(noisy, mask, *last["pose"])

        return estimate

    # -- denoise ---------------------------------------------------------------------
    def _check_input(self, noisy, mask, skeleton):
        if not hasattr(self, "basis_"):
            raise MocapbenchError(f"{type(self).__name__} must be fitted before denoise (call fit)")
        noisy = np.asarray(noisy, dtype=np.float64)
        mask = np.asarray(mask)
        if noisy.ndim != 3 or noisy.shape[1:] != (self.n_joints_, 3):
            raise InputError(f"noisy must be (T, {self.n_joints_}, 3) as fitted, got {noisy.shape}")
        if mask.shape != noisy.shape[:2]:
            raise InputError(f"mask must be {noisy.shape[:2]}, got {mask.shape}")
        mask = mask.astype(bool)
        if skeleton is not None and getattr(skeleton, "root", self.root_) != self.root_:
            raise InputError(f"skeleton root {skeleton.root} differs from the fitted root {self.root_}")
        if not np.all(np.isfinite(noisy[mask])):
            raise InputError("noisy has NaN or inf at joints the mask marks observed")
        return noisy, mask

    def _project(self, x, observed):
        """(T, U, 3) pose rows -> their robust reconstruction (T, U, 3)."""
        recon, _ = robust_project(
            x, observed, self.mean_, self.components_, scale=self.scale_, weight=self.weight,
            n_iter=int(self.n_iter), ridge=self.ridge_, variance=self.variance_, grams=self._grams(),
        )
        return recon

    def _reconstruct_pose(self, noisy, mask):
        observed = mask[:, self._joints_]
        x = np.where(observed[..., None], noisy[:, self._joints_], 0.0)
        return x, observed, self._project(x, observed)

    @staticmethod
    def _keep(x, observed, recon, keep):
        if keep is None:
            return recon
        fits = observed & (np.linalg.norm(x - recon, axis=-1) <= keep)
        return np.where(fits[..., None], x, recon)

    def denoise(self, noisy, mask, skeleton, fps):
        noisy, mask = self._check_input(noisy, mask, skeleton)
        return self._assemble(noisy, mask, *self._reconstruct_pose(noisy, mask))

    def stream(self, skeleton, fps):
        """A stepper (``step(frame (J, 3), mask (J,)) -> (J, 3)``, ``reset()``) equal to
        ``denoise`` frame by frame (:class:`_PCAStream`); ``pca-window`` needs later frames."""
        if not self.causal:
            raise MocapbenchError(f"{type(self).__name__} reads whole windows of frames: it cannot stream "
                                  f"(use pca, or a look-ahead)")
        self._check_input(np.zeros((0, self.n_joints_, 3)), np.zeros((0, self.n_joints_), bool), skeleton)
        return _PCAStream(self)

    def _assemble_pose(self, noisy, mask):
        """The output's pose rows (the root row left as it is in ``noisy``)."""
        out = np.array(noisy, dtype=np.float64, copy=True)
        out[:, self._joints_] = self._keep(*self._reconstruct_pose(noisy, mask), self.keep_threshold_)
        return out

    def _assemble(self, noisy, mask, x, observed, recon):
        """The output from a pose reconstruction: kept observed joints, and the root row."""
        out = np.empty_like(noisy)
        out[:, self._joints_] = self._keep(x, observed, recon, self.keep_threshold_)
        r = self.root_
        out[:, r] = clean_root_displacement(
            np.where(mask[:, r, None], noisy[:, r], 0.0), mask[:, r],
            window=int(self.root_window), threshold=self.root_threshold_,
        )
        return out


class _PCAStream:
    """``pca`` one frame at a time: the pose is per frame already; the root's outlier test
    (:func:`clean_root_displacement`) reads the observed displacements of the previous
    ``root_window`` frames and holds the last accepted one, which is all the state it keeps."""

    def __init__(self, method: PCADenoiser):
        self.method = method
        self.reset()

    def reset(self) -> None:
        self.past = np.full((int(self.method.root_window), 3), np.nan)  # oldest first; NaN: unobserved
        self.accepted = np.zeros(3)

    def step(self, frame: np.ndarray, mask: np.ndarray) -> np.ndarray:
        m = self.method
        noisy, mask = m._check_input(np.asarray(frame)[None], np.asarray(mask)[None], None)
        out = m._assemble_pose(noisy, mask)[0]
        r = m.root_
        disp = np.where(mask[0, r], noisy[0, r], 0.0)
        if self.past.shape[0]:
            reference = window_nanmedian(self.past.T)
            if mask[0, r] and not np.linalg.norm(disp - reference) > m.root_threshold_:
                self.accepted = disp
            self.past = np.concatenate([self.past[1:], np.where(mask[0, r], disp, np.nan)[None]])
        elif mask[0, r]:
            self.accepted = disp
        out[r] = self.accepted
        return out


@register_method("pca-window", causal=False)
class PCAWindowDenoiser(PCADenoiser):
    """PCA over windows of ``window`` consecutive poses flattened into one vector.

    Training windows start every ``train_hop`` frames of every augmented training clip. At
    denoise time windows start every ``hop`` frames; each is fitted robustly as in ``pca``
    (a unit is one joint in one frame of the window) and the reconstructions are averaged
    per frame with a triangular taper (overlap-add). Frames beyond the clip's ends are
    padded as unobserved, so the first and last frames lie in as many windows as the
    others and clips shorter than a window work. Offline: a frame's estimate uses up to
    ``window - 1`` frames after it. Other parameters and attributes as ``pca``.
    """

    causal = False
    search_space = {
        "n_components": (32, 48, 64, 96),
        "scale": (0.015, 0.02, 0.03, 0.05),
        "ridge": (3e-4, 1e-3, 3e-3),
        "keep_threshold": (0.02, 0.03, 0.05, 0.08),
        "root_threshold": (0.02, 0.03, 0.05, 0.08),
    }
    param_defaults = {"scale": 0.02, "ridge": 3e-4, "keep_threshold": 0.05, "root_threshold": 0.03}

    def __init__(
        self,
        window: int = 12,
        hop: int = 6,
        train_hop: int = 6,
        n_components: Optional[int] = None,
        scale: Optional[float] = None,
        ridge: Optional[float] = None,
        keep_threshold: Optional[float] = None,
        keep_observed: bool = True,
        weight: str = "huber",
        n_iter: int = 3,
        rotations: int = 4,
        mirror: bool = True,
        root_window: int = 31,
        root_threshold: Optional[float] = None,
    ):
        self.window = window
        self.hop = hop
        self.train_hop = train_hop
        super().__init__(
            n_components=n_components, scale=scale, ridge=ridge, keep_threshold=keep_threshold,
            keep_observed=keep_observed, weight=weight, n_iter=n_iter, rotations=rotations,
            mirror=mirror, root_window=root_window, root_threshold=root_threshold,
        )

    @classmethod
    def conformance_params(cls):
        return {"window": 4, "hop": 2, "n_components": 8}

    def _pose_joints(self, n_joints, root):
        if int(self.window) < 1 or int(self.hop) < 1 or int(self.train_hop) < 1:
            raise InputError("window, hop and train_hop must be positive")
        if int(self.hop) > int(self.window):
            raise InputError(f"hop ({self.hop}) must not exceed window ({self.window}): frames would be skipped")
        return super()._pose_joints(n_joints, root)

    @property
    def _units(self) -> int:
        return len(self._joints_) * int(self.window)

    def _training_vectors(self, clips):
        w = int(self.window)
        rows = []
        for c in clips:
            if c.n_frames < w:
                continue
            for x in augmented_positions(c, self.rotations, self.mirror):
                win = sliding_window_view(x[:, self._joints_], w, axis=0)[:: int(self.train_hop)]  # (N, U, 3, w)
                rows.append(np.moveaxis(win, -1, 1).reshape(win.shape[0], -1))
        if not rows:
            raise InputError(f"no training clip has the {w} frames a window needs")
        return np.concatenate(rows)

    def _project(self, x, observed):
        t_count, u_count, _ = x.shape
        w, hop = int(self.window), int(self.hop)
        # Window starts run from frame -(w - hop), so the first frames lie in as many
        # windows as the middle ones; frames outside the clip are padded as unobserved.
        lead = w - hop
        n_win = int(np.ceil((t_count + lead) / hop))
        total = lead + n_win * hop + lead
        xp = np.zeros((total, u_count, 3))
        op = np.zeros((total, u_count), dtype=bool)
        xp[lead : lead + t_count] = x
        op[lead : lead + t_count] = observed
        starts = np.arange(n_win) * hop
        idx = starts[:, None] + np.arange(w)  # (N, w) padded frame of each window entry
        xw = xp[idx].reshape(n_win, w * u_count, 3)
        ow = op[idx].reshape(n_win, w * u_count)
        recon, _ = robust_project(
            xw, ow, self.mean_, self.components_, scale=self.scale_, weight=self.weight,
            n_iter=int(self.n_iter), ridge=self.ridge_, variance=self.variance_, grams=self._grams(),
        )
        taper = np.bartlett(w + 2)[1:-1]  # positive at both ends
        recon = recon.reshape(n_win, w, u_count, 3)
        acc = np.zeros((total, u_count, 3))
        norm = np.zeros(total)
        for i in range(w):  # over offsets within a window; frames starts + i are distinct
            acc[starts + i] += taper[i] * recon[:, i]
            norm[starts + i] += taper[i]
        real = slice(lead, lead + t_count)  # every real frame lies in at least one window
        return acc[real] / norm[real, None, None]
