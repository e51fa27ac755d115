"""The PCA-subspace denoisers: known answers on exact subspaces, a float64 reference loop,
robustness to a planted error, mask invariance, the root filter, the conformance check."""

import pickle

import numpy as np
import pytest

from mocapbench.datasets.skeleton import Clip, Skeleton
from mocapbench.errors import InputError, MocapbenchError
from mocapbench.methods import create_method
from mocapbench.tuning import Budget, tune
from mocapbench.noise import corrupt
from mocapbench.methods.conformance import check_method, toy_clip, toy_sample, toy_skeleton
from mocapbench.methods.pca import (
    PCADenoiser,
    PCAWindowDenoiser,
    augmented_positions,
    clean_root_displacement,
    KERNELS,
    robust_project,
    robust_weights,
    solve_normal,
    subspace_grams,
)
from mocapbench.testing.kernels import kernels_or_skip
from mocapbench.noise import NOISE, NoiseModel, NoisySample


class StandInPaperNoise(NoiseModel):
    """The brief's description of the paper noise: 10% of entries zeroed and unobserved,
    bursts of 0.1 m Gaussian noise on single joints for 5-20 frames (observed)."""

    def __init__(self, std=0.1):
        self.std = std

    def __call__(self, clean, skeleton, fps, rng):
        clean = np.asarray(clean, dtype=np.float64)
        t, j, _ = clean.shape
        noisy = clean.copy()
        for _ in range(max(1, t // 30)):
            length = int(rng.integers(5, 21))
            start = int(rng.integers(0, max(1, t - length)))
            noisy[start : start + length, int(rng.integers(j))] += rng.normal(0, self.std, (min(length, t - start), 3))
        mask = rng.random((t, j)) >= 0.1
        noisy[~mask] = 0.0
        return NoisySample(clean, noisy, mask)


@pytest.fixture(autouse=True)
def paper_noise(monkeypatch):
    """Use the real ``paper`` noise when it is registered, a stand-in while it is not."""
    if "paper" not in NOISE:
        monkeypatch.setitem(NOISE._items, "paper", StandInPaperNoise)
        monkeypatch.setitem(NOISE._meta, "paper", {})


# -- exact-subspace data -------------------------------------------------------------
N_JOINTS = 8  # root + 7 pose joints: pose vectors of 21 coordinates


def chain_skeleton(n_joints=N_JOINTS):
    names = tuple(f"J{i}" for i in range(n_joints))
    parents = np.arange(-1, n_joints - 1)
    offsets = np.zeros((n_joints, 3))
    offsets[1:, 1] = 0.2
    return Skeleton(names, parents, offsets, root=0)


def subspace(k, seed=0, n_joints=N_JOINTS):
    """A random affine k-dimensional subspace of pose vectors: mean (U, 3), basis (D, k)."""
    rng = np.random.default_rng(seed)
    d = 3 * (n_joints - 1)
    basis, _ = np.linalg.qr(rng.normal(size=(d, k)))
    mean = rng.normal(0, 0.3, size=(n_joints - 1, 3))
    return mean, basis


def subspace_clip(mean, basis, n_frames, seed, name="sub"):
    """A clip whose every pose lies exactly in the subspace (coefficients i.i.d. per frame)."""
    rng = np.random.default_rng(seed)
    z = rng.normal(0, 0.2, size=(n_frames, basis.shape[1]))
    pos = np.zeros((n_frames, N_JOINTS, 3))
    pos[:, 1:] = mean + (z @ basis.T).reshape(n_frames, N_JOINTS - 1, 3)
    pos[1:, 0] = rng.normal(0, 0.01, size=(n_frames - 1, 3))
    return Clip(name, pos, chain_skeleton(), 30.0)


def exact(cls=PCADenoiser, **params):
    """A method fitted without augmentation (a turned subspace is another subspace)."""
    base = dict(rotations=1, mirror=False, ridge=0.0, scale=0.05, root_threshold=0.05)
    return cls(**{**base, **params})


def masked_frames(rng, n_frames, n_drop):
    mask = np.ones((n_frames, N_JOINTS), dtype=bool)
    for t in range(n_frames):
        mask[t, 1 + rng.choice(N_JOINTS - 1, size=n_drop, replace=False)] = False
    return mask


# -- known answers ---------------------------------------------------------------------
def test_pca_recovers_an_exact_subspace():
    k = 4
    mean, basis = subspace(k)
    m = exact(n_components=k).fit([subspace_clip(mean, basis, 300, seed=1)])
    # The learnt components span the planted subspace: nothing of them lies outside it.
    learnt = m.basis_[: m.n_components_].T  # (D, k)
    outside = learnt - basis @ (basis.T @ learnt)
    assert np.abs(outside).max() < 1e-10
    np.testing.assert_allclose(m.mean_.ravel() @ (np.eye(len(basis)) - basis @ basis.T),
                               mean.ravel() @ (np.eye(len(basis)) - basis @ basis.T), atol=1e-10)


@pytest.mark.parametrize("keep_observed", [True, False])
def test_held_out_subspace_poses_return_exactly_even_masked(keep_observed):
    k = 4
    mean, basis = subspace(k)
    m = exact(n_components=k, keep_observed=keep_observed).fit([subspace_clip(mean, basis, 300, seed=1)])
    held = subspace_clip(mean, basis, 50, seed=2)
    rng = np.random.default_rng(3)
    mask = masked_frames(rng, 50, n_drop=3)  # 4 of 7 joints left: 12 coordinates >= k
    noisy = np.where(mask[..., None], held.positions, 0.0)
    out = m.denoise(noisy, mask, held.skeleton, 30.0)
    np.testing.assert_allclose(out[:, 1:], held.positions[:, 1:], atol=1e-10)


def test_pca_window_recovers_held_out_subspace_sequences():
    k, w = 2, 3
    mean, basis = subspace(k, seed=4)
    m = exact(PCAWindowDenoiser, window=w, hop=1, train_hop=1, n_components=w * k)
    m.fit([subspace_clip(mean, basis, 400, seed=5)])
    assert m.explained_variance_[m.n_components_ - 1] > 1e-6  # the window subspace is all w * k dimensions
    held = subspace_clip(mean, basis, 40, seed=6)
    mask = masked_frames(np.random.default_rng(7), 40, n_drop=4)
    noisy = np.where(mask[..., None], held.positions, 0.0)
    out = m.denoise(noisy, mask, held.skeleton, 30.0)
    np.testing.assert_allclose(out[:, 1:], held.positions[:, 1:], atol=1e-10)


def reference_irls(x, observed, mean, basis, scale, n_iter, weight):
    """A float64 loop: per row, weighted least squares by np.linalg.lstsq on the observed
    coordinates, re-weighted ``n_iter`` times."""
    n, u, _ = x.shape
    flat = basis.reshape(3 * u, -1)
    out = np.empty_like(x)
    for i in range(n):
        w = observed[i].astype(float)
        for it in range(n_iter + 1):
            sw = np.repeat(np.sqrt(w), 3)
            z = np.linalg.lstsq(flat * sw[:, None], sw * (x[i] - mean).ravel(), rcond=None)[0]
            rec = mean + (flat @ z).reshape(u, 3)
            r = np.linalg.norm(x[i] - rec, axis=1)
            w = observed[i] * robust_weights(r, scale, weight)
        out[i] = rec
    return out


@pytest.mark.parametrize("weight", ["huber", "tukey"])
def test_batched_irls_matches_a_per_frame_loop(weight):
    rng = np.random.default_rng(8)
    u, k = 7, 5
    basis, _ = np.linalg.qr(rng.normal(size=(3 * u, k)))
    basis = basis.reshape(u, 3, k)
    mean = rng.normal(0, 0.3, (u, 3))
    x = mean + np.einsum("uck,nk->nuc", basis, rng.normal(0, 0.3, (40, k))) + rng.normal(0, 0.02, (40, u, 3))
    x[::5, 2] += 0.4  # outliers to re-weight
    observed = rng.random((40, u)) > 0.15
    x = np.where(observed[..., None], x, 0.0)
    got, _ = robust_project(x, observed, mean, basis, scale=0.05, weight=weight, n_iter=4, tol=0.0)
    want = reference_irls(x, observed, mean, basis, 0.05, 4, weight)
    np.testing.assert_allclose(got, want, atol=1e-9)



def _normal_systems(rng, n, k, units):
    """Normal matrices of random weights on an orthonormal basis, as robust_project builds them."""
    basis = np.linalg.qr(rng.normal(size=(3 * units, k)))[0].reshape(units, 3, k)
    gram, full = subspace_grams(basis)
    w = (rng.random((n, units)) > 0.1) * rng.uniform(0.05, 1.0, (n, units))
    return w @ gram, full.ravel(), 1e-12 + 3e-4 / np.geomspace(1.0, 1e-4, k), rng.normal(size=(n, k))


@pytest.mark.parametrize("k, units", [(1, 2), (5, 7), (32, 20), (96, 40)])
def test_compiled_normal_solve_is_lapack_lu_to_rounding(k, units):
    kernels = kernels_or_skip(KERNELS)
    packed, full, prior, rhs = _normal_systems(np.random.default_rng(k), 50, k, units)
    a = np.take(packed, full, axis=1).reshape(-1, k, k) + np.diag(prior)
    want = np.linalg.solve(a, rhs[..., None])[..., 0]
    got, ok = kernels.spd_solve_packed(packed, prior, rhs)
    assert ok.all()
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())
    np.testing.assert_array_equal(solve_normal(packed, prior, rhs, full, None), want)  # the numpy path is LU


def test_a_row_without_cholesky_factor_is_solved_by_lu():
    kernels = kernels_or_skip(KERNELS)
    packed, full, prior, rhs = _normal_systems(np.random.default_rng(3), 6, 4, 5)
    upper = np.triu_indices(4)
    packed[2] = -np.eye(4)[upper]  # negative definite: no Cholesky factor, LU solves it
    _, ok = kernels.spd_solve_packed(packed, prior, rhs)
    assert ok.tolist() == [True, True, False, True, True, True]
    got = solve_normal(packed, prior, rhs, full, kernels)
    np.testing.assert_allclose(got[2], rhs[2] / (prior - 1.0), rtol=1e-14)
    lu = solve_normal(packed, prior, rhs, full, None)
    np.testing.assert_allclose(got, lu, rtol=0, atol=1e-12 * np.abs(lu).max())


def test_projection_is_the_same_with_the_kernels_off(monkeypatch):
    kernels_or_skip(KERNELS)
    rng = np.random.default_rng(12)
    u, k, n = 30, 24, 400  # n k^2 above MIN_ROUNDING_WORK: the compiled solve is taken
    basis = np.linalg.qr(rng.normal(size=(3 * u, k)))[0].reshape(u, 3, k)
    mean = rng.normal(0, 0.3, (u, 3))
    x = mean + np.einsum("uck,nk->nuc", basis, rng.normal(0, 0.3, (n, k))) + rng.normal(0, 0.02, (n, u, 3))
    x[::7, 4] += 0.3
    observed = rng.random((n, u)) > 0.1
    opts = dict(scale=0.05, weight="huber", n_iter=3, ridge=1e-3, variance=np.geomspace(1.0, 1e-3, k))
    fast = robust_project(x, observed, mean, basis, **opts)
    monkeypatch.setenv("MOCAPBENCH_NUMBA", "0")
    slow = robust_project(x, observed, mean, basis, **opts)
    np.testing.assert_allclose(fast[0], slow[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast[1], slow[1], rtol=0, atol=1e-12)

def test_ridge_is_the_gaussian_map_estimate():
    """With ridge s2 the fit is the posterior mean of z ~ N(0, diag(var)) given the observed
    coordinates with noise variance s2 (worked in closed form)."""
    rng = np.random.default_rng(9)
    u, k = 6, 3
    basis, _ = np.linalg.qr(rng.normal(size=(3 * u, k)))
    var = np.array([0.5, 0.1, 0.02])
    x = rng.normal(0, 0.3, (5, u, 3))
    observed = np.ones((5, u), dtype=bool)
    observed[:, :2] = False
    got, _ = robust_project(x, observed, np.zeros((u, 3)), basis.reshape(u, 3, k), scale=1.0, n_iter=0,
                            ridge=0.01, variance=var)
    rows = np.repeat(observed[0], 3)
    b = basis[rows]
    cov = np.diag(var) - np.diag(var) @ b.T @ np.linalg.solve(b @ np.diag(var) @ b.T + 0.01 * np.eye(len(b)), b @ np.diag(var))
    for i in range(5):
        z = cov @ b.T @ x[i].ravel()[rows] / 0.01
        np.testing.assert_allclose(got[i].ravel(), basis @ z, atol=1e-10)


# -- robustness ---------------------------------------------------------------------------
def planted(error=0.5, joint=3):
    mean, basis = subspace(4, seed=10)
    m_train = subspace_clip(mean, basis, 300, seed=11)
    held = subspace_clip(mean, basis, 30, seed=12)
    noisy = held.positions.copy()
    noisy[:, joint] += error * np.array([0.6, 0.0, 0.8])  # 0.5 m off, every frame
    return mean, basis, m_train, held, noisy


def test_planted_error_on_one_joint_is_rebuilt_from_the_others():
    _, _, train, held, noisy = planted()
    mask = np.ones(noisy.shape[:2], dtype=bool)
    joint = 3
    others = np.delete(np.arange(1, N_JOINTS), joint - 1)
    errors = {}
    for name, params in {"ls": dict(n_iter=0), "huber": dict(weight="huber", n_iter=20),
                         "tukey": dict(weight="tukey", n_iter=20)}.items():
        # The projection everywhere, so that the figures are the subspace fit's own.
        m = exact(n_components=4, scale=0.02, keep_observed=False, **params).fit([train])
        out = m.denoise(noisy, mask, held.skeleton, 30.0)
        err = np.linalg.norm(out - held.positions, axis=-1)
        errors[name] = (err[:, joint].max(), err[:, others].max())
    # Plain least squares leaves 12 cm of the 50 cm on the joint and spreads 9 cm over the
    # others; Huber's bounded pull leaves 7.5 mm; Tukey rejects the joint and rebuilds it.
    assert errors["ls"][0] > 0.1 and errors["ls"][1] > 0.05
    assert errors["huber"][0] < 0.01 and errors["huber"][1] < 0.01
    assert errors["tukey"][0] < 1e-8 and errors["tukey"][1] < 1e-8


def test_kept_joints_are_the_observed_values():
    _, _, train, held, noisy = planted()
    mask = np.ones(noisy.shape[:2], dtype=bool)
    m = exact(n_components=4, scale=0.02, weight="huber", keep_threshold=0.05).fit([train])
    out = m.denoise(noisy, mask, held.skeleton, 30.0)
    others = [1, 2, 4, 5, 6, 7]
    np.testing.assert_array_equal(out[:, others], noisy[:, others])  # fit well: kept as observed
    assert np.linalg.norm(out[:, 3] - held.positions[:, 3], axis=-1).max() < 0.01  # rebuilt


def test_robust_weights_values():
    r = np.array([0.0, 0.05, 0.1, 0.15, 0.2])
    np.testing.assert_allclose(robust_weights(r, 0.05, "huber"), [1, 1, 0.5, 1 / 3, 0.25])
    np.testing.assert_allclose(robust_weights(r, 0.05, "tukey"), [1, (1 - 1 / 9) ** 2, (1 - 4 / 9) ** 2, 0, 0],
                               atol=1e-15)
    with pytest.raises(ValueError):
        robust_weights(r, 0.05, "cauchy")


# -- mask invariance and input handling ------------------------------------------------------
def fitted_toy(name="pca", **params):
    train = [toy_clip(s, name=f"train{s}") for s in range(3)]
    return create_method(name, n_components=8, scale=0.05, ridge=1e-3, keep_threshold=0.05,
                         root_threshold=0.03, **params).fit(train)


@pytest.mark.parametrize("name", ["pca", "pca-window"])
def test_unobserved_values_never_matter(name):
    m = fitted_toy(name)
    _, noisy, mask = toy_sample(5)
    a = m.denoise(noisy, mask, toy_skeleton(), 30.0)
    other = noisy.copy()
    other[~mask] = np.random.default_rng(1).normal(0, 100.0, (int((~mask).sum()), 3))
    some = np.argwhere(~mask)[::3]
    other[some[:, 0], some[:, 1]] = np.nan
    b = m.denoise(other, mask, toy_skeleton(), 30.0)
    np.testing.assert_array_equal(a, b)


def test_bad_input_raises_input_error():
    m = fitted_toy()
    _, noisy, mask = toy_sample(0)
    with pytest.raises(InputError, match="joints|as fitted"):
        m.denoise(noisy[:, :5], mask[:, :5], toy_skeleton(), 30.0)
    with pytest.raises(InputError, match="mask"):
        m.denoise(noisy, mask[:-1], toy_skeleton(), 30.0)
    bad = noisy.copy()
    bad[np.nonzero(mask)[0][0], np.nonzero(mask)[1][0]] = np.nan
    with pytest.raises(InputError, match="NaN"):
        m.denoise(bad, mask, toy_skeleton(), 30.0)
    with pytest.raises(MocapbenchError, match="fitted"):
        PCADenoiser().denoise(noisy, mask, toy_skeleton(), 30.0)
    with pytest.raises(InputError, match="skeleton"):
        PCADenoiser().fit([toy_clip(0), subspace_clip(*subspace(2), 40, seed=0)])
    with pytest.raises(InputError, match="weight"):
        PCADenoiser(weight="cauchy").fit([toy_clip(0)])
    with pytest.raises(InputError, match="training clip"):
        PCADenoiser().fit([])


# -- heading augmentation ------------------------------------------------------------------
def test_four_turns_make_the_learnt_covariance_heading_invariant():
    """Turning the training data leaves the augmented training covariance unchanged (4
    equally spaced turns average second moments exactly as a uniform turn does); without
    augmentation the covariance turns with the data."""
    clips = [toy_clip(s, name=f"c{s}") for s in range(2)]
    a = 0.7
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    turned = [Clip(c.name, c.positions @ rot.T, c.skeleton, c.fps) for c in clips]

    def moments(data, rotations, mirror):
        m = PCADenoiser(n_components=23, rotations=rotations, mirror=mirror).fit(data)
        rows = m._training_vectors(data)
        return rows.mean(axis=0), np.cov(rows.T), m.explained_variance_

    for mirror in (False, True):
        mean_a, cov_a, var_a = moments(clips, 4, mirror)
        mean_b, cov_b, var_b = moments(turned, 4, mirror)
        np.testing.assert_allclose(mean_b, mean_a, atol=1e-12)
        np.testing.assert_allclose(cov_b, cov_a, atol=1e-12)
        np.testing.assert_allclose(var_b, var_a, rtol=1e-9, atol=1e-14)
    _, cov_a, _ = moments(clips, 1, False)
    _, cov_b, _ = moments(turned, 1, False)
    assert np.abs(cov_b - cov_a).max() > 1e-3


def test_mirrored_variant_swaps_sides_and_negates_x():
    c = toy_clip(0)
    variants = augmented_positions(c, 1, True)
    assert len(variants) == 2
    names = c.skeleton.names
    left, right = names.index("Hand_L"), names.index("Hand_R")
    np.testing.assert_allclose(variants[1][:, left], c.positions[:, right] * [-1, 1, 1])


# -- the root row -------------------------------------------------------------------------------
def test_root_filter_rejects_outliers_and_holds_gaps():
    t = 60
    disp = np.tile([0.03, 0.0, 0.01], (t, 1))
    noisy = disp.copy()
    noisy[20:28] += np.random.default_rng(0).normal(0, 0.1, (8, 3)) + 0.2  # a burst, all > threshold
    observed = np.ones(t, dtype=bool)
    observed[[0, 5, 40, 41]] = False
    out = clean_root_displacement(noisy, observed, window=15, threshold=0.05)
    want = disp.copy()
    want[0] = 0.0  # nothing seen yet
    np.testing.assert_allclose(out, want, atol=1e-15)
    small = disp.copy()
    small[30] += 0.01  # within the threshold: passes as observed
    np.testing.assert_allclose(clean_root_displacement(small, np.ones(t, bool), window=15, threshold=0.05)[30], small[30])


def test_root_filter_is_causal():
    rng = np.random.default_rng(1)
    disp = rng.normal(0, 0.05, (80, 3))
    observed = rng.random(80) > 0.2
    a = clean_root_displacement(disp, observed)
    disp2, obs2 = disp.copy(), observed.copy()
    disp2[40:] = rng.normal(0, 1, (40, 3))
    obs2[40:] = ~obs2[40:]
    b = clean_root_displacement(disp2, obs2)
    np.testing.assert_array_equal(a[:40], b[:40])


# -- fitting on validation data ---------------------------------------------------------------------
def test_tuner_chooses_the_validation_minimum():
    train = [toy_clip(s, name=f"train{s}") for s in range(3)]
    val = [toy_clip(10 + s, name=f"val{s}") for s in range(2)]
    m = tune(PCADenoiser(), train, val, noise="paper", seed=0, budget=Budget(rounds=2, candidates=200))
    record = m.tuning_["stages"][0]
    best = min(record["scores"], key=lambda ps: ps[1])
    assert best[0] == {k: m.get_params()[k] for k in PCADenoiser.search_space}
    assert m.components_.shape == (toy_skeleton().n_joints - 1, 3, m.n_components_)
    # The fast path (a projection reused across keep and root thresholds) equals a plain denoise.
    s = corrupt(val[0], "paper", 0)
    est = PCADenoiser().fit(train).candidate_estimator(s.noisy, s.mask, toy_skeleton(), 30.0)
    for p in (best[0], {**best[0], "keep_threshold": 0.08}, {**best[0], "root_threshold": 0.02}):
        plain = PCADenoiser(**p).fit(train).denoise(s.noisy, s.mask, toy_skeleton(), 30.0)
        np.testing.assert_array_equal(est(p), plain)


def test_fit_without_validation_uses_the_defaults():
    m = tune(PCADenoiser(), [toy_clip(s) for s in range(2)], [])
    d = PCADenoiser.param_defaults
    assert (m.scale_, m.ridge_, m.keep_threshold_, m.root_threshold_) == (
        d["scale"], d["ridge"], d["keep_threshold"], d["root_threshold"])
    untuned = PCADenoiser().fit([toy_clip(s) for s in range(2)])
    ratio = np.cumsum(untuned.explained_variance_ratio_)
    k = untuned.n_components_
    assert ratio[k - 1] >= PCADenoiser.DEFAULT_VARIANCE > (ratio[k - 2] if k > 1 else 0)
    assert PCADenoiser(keep_observed=False).fit([toy_clip(0)]).keep_threshold_ is None


def test_short_clip_with_pca_window():
    m = fitted_toy("pca-window")
    clean = toy_clip(50, n_frames=5).positions  # shorter than a window
    mask = np.random.default_rng(0).random(clean.shape[:2]) > 0.1
    noisy = np.where(mask[..., None], clean, 0.0)
    out = m.denoise(noisy, mask, toy_skeleton(), 30.0)
    assert out.shape == noisy.shape and np.all(np.isfinite(out))


def mse(a, b):
    """The thesis's mse: squared error summed over joints and coordinates, mean over frames."""
    return float(np.mean(np.sum((a - b) ** 2, axis=(1, 2))))


# -- conformance and toy data -------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["pca", "pca-window"])
def test_conformance(name):
    check_method(name)


def test_declared_causality():
    assert create_method("pca").causal and not create_method("pca-window").causal


@pytest.mark.parametrize("name", ["pca", "pca-window"])
def test_beats_identity_on_toy_data(name):
    train = [toy_clip(s, name=f"train{s}") for s in range(3)]
    val = [toy_clip(10, name="val0")]
    m = tune(create_method(name), train, val, noise="paper", seed=0)
    ratios = []
    for seed in range(3):
        clean, noisy, mask = toy_sample(seed)
        ident = create_method("identity").denoise(noisy, mask, toy_skeleton(), 30.0)
        out = m.denoise(noisy, mask, toy_skeleton(), 30.0)
        ratios.append(mse(clean, out) / mse(clean, ident))
    assert max(ratios) < 0.1, ratios  # measured: about 0.03 (pca), 0.01 (pca-window)


def test_window_nanmedian_matches_numpy():
    import warnings

    from mocapbench.methods.pca import window_nanmedian

    rng = np.random.default_rng(2)
    v = rng.normal(size=(200, 3, 9))
    v[rng.random(v.shape) < 0.4] = np.nan
    v[:5] = np.nan  # all-NaN windows
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        want = np.nanmedian(v, axis=-1)
    np.testing.assert_array_equal(window_nanmedian(v), want)


@pytest.mark.parametrize("name", ["pca", "pca-window"])
def test_fitted_state_restores_the_same_method(name):
    """What a checkpoint carrying the method as a stage keeps: the restored method denoises
    bit for bit as the fitted one, and a state of the wrong shape is refused."""
    params = {"n_components": 6} if name == "pca" else {"n_components": 6, "window": 4, "hop": 2}
    train = [toy_clip(s, name=f"t{s}") for s in range(3)]
    fitted = create_method(name, **params).fit(train)
    state = fitted.fitted_state()
    assert state["basis"].shape[0] == 6 and state["variance"].shape == (6,)
    back = create_method(name, **params).restore(state, toy_skeleton())
    _, noisy, mask = toy_sample(2)
    np.testing.assert_array_equal(back.denoise(noisy, mask, toy_skeleton(), 30.0),
                                  fitted.denoise(noisy, mask, toy_skeleton(), 30.0))
    with pytest.raises(MocapbenchError, match="does not fit"):
        create_method(name, **params).restore({**state, "mean": state["mean"][1:]}, toy_skeleton())
    with pytest.raises(MocapbenchError, match="must be fitted"):
        create_method(name, **params).fitted_state()


def test_gram_blocks_are_kept_per_component_count_beside_the_method():
    train = [toy_clip(s, name=f"t{s}") for s in range(3)]
    m = create_method("pca-window", n_components=6, window=4, hop=2).fit(train)
    _, noisy, mask = toy_sample(2)
    first = m.denoise(noisy, mask, toy_skeleton(), 30.0)
    grams = m._grams()
    assert m._grams() is grams  # kept
    np.testing.assert_array_equal(grams[0], subspace_grams(m.components_)[0])
    m.set_params(n_components=5)
    assert m._grams()[0].shape[1] == 5 * 6 // 2  # rebuilt for the new count
    m.set_params(n_components=6)
    # nothing of it on the method: its state (what the fit cache and pickle store) is unchanged
    assert set(vars(m)) == set(vars(create_method("pca-window", n_components=6, window=4, hop=2).fit(train)))
    copy = pickle.loads(pickle.dumps(m))
    np.testing.assert_array_equal(copy.denoise(noisy, mask, toy_skeleton(), 30.0), first)
    m.fit(train[:2])  # a new fit drops the kept blocks
    assert not np.array_equal(m._grams()[0], grams[0])
