"""The exact linear scan and the covariance recursion behind the ungated Kalman paths."""

import numpy as np
import pytest

from mocapbench.methods import _kalman_core as core


def _sequential(A, b, x0):
    n = b.shape[-1]
    x, out = x0, np.empty_like(b)
    for t in range(b.shape[0]):
        M = A[t].reshape(A.shape[1], 1, n, n)
        x = np.einsum("jcik,jck->jci", np.broadcast_to(M, x.shape[:2] + (n, n)), x) + b[t]
        out[t] = x
    return out


@pytest.mark.parametrize("T, chunk", [(1, None), (7, None), (500, None), (500, 7), (500, 500), (501, 16)])
@pytest.mark.parametrize("n", [2, 3])
def test_linear_scan_equals_the_sequential_loop(T, chunk, n):
    rng = np.random.default_rng(T + n)
    J = 4
    A = rng.uniform(-0.6, 0.6, (T, J, n * n)) / n + np.eye(n).ravel() * 0.5
    b = rng.normal(size=(T, J, 3, n))
    x0 = rng.normal(size=(J, 3, n))
    np.testing.assert_allclose(core.linear_scan(A, b, x0, chunk=chunk), _sequential(A, b, x0), rtol=0, atol=1e-12)


def test_linear_scan_is_causal():
    rng = np.random.default_rng(0)
    A = rng.uniform(-0.5, 0.5, (300, 2, 4))
    b = rng.normal(size=(300, 2, 3, 2))
    x0 = np.zeros((2, 3, 2))
    full = core.linear_scan(A, b, x0)
    short = core.linear_scan(A[:123], b[:123], x0, chunk=18)
    np.testing.assert_array_equal(short, core.linear_scan(A, b, x0, chunk=18)[:123])
    np.testing.assert_allclose(core.linear_scan(A[:123], b[:123], x0), full[:123], rtol=0, atol=1e-12)


@pytest.mark.parametrize("min_chunk", [None, 64], ids=["plain-covariance-loop", "chunked-covariances"])
@pytest.mark.parametrize("smoother", [True, False])
@pytest.mark.parametrize("model", ["cv", "ca"])
def test_ungated_paths_equal_the_sequential_recursion_on_slowly_forgetting_tracks(model, smoother, min_chunk,
                                                                                  monkeypatch):
    """Tiny process noise at 120 fps: the filter forgets its start over thousands of frames,
    where the iterative chunks never merge; the exact scan does not care."""
    if min_chunk is not None:  # a short input through the chunked covariance recursion
        monkeypatch.setattr(core, "COV_MIN_CHUNK", min_chunk)
    rng = np.random.default_rng(1)
    T, J = 3001, 5
    t = np.arange(T)[:, None, None] / 120.0
    z = 0.2 * np.sin(2 * np.pi * rng.uniform(0.1, 0.5, (1, J, 3)) * t) + rng.normal(0, 0.01, (T, J, 3))
    mask = rng.random((T, J)) > 0.1
    flagged = mask & (rng.random((T, J)) < 0.2)
    q = np.array([1e-5, 1e-4, 1e-3, 1e-2, 1.0]) * (100.0 if model == "ca" else 1.0)
    kw = dict(smoother=smoother, flagged=flagged, outlier_noise=0.05)
    fast = core.kalman(z, mask, 120.0, q, 0.01, model, **kw)
    seq = core.kalman(z, mask, 120.0, q, 0.01, model, chunk=T, **kw)  # one chunk: the plain loop
    np.testing.assert_allclose(fast, seq, rtol=0, atol=1e-9)
    res = core.kalman_forward(z, mask, model, 1 / 120.0, q, 0.01, flagged=flagged, outlier_noise=0.05)
    np.testing.assert_array_equal(res.used, mask & ~flagged)
    assert res.P.shape == (T, J, core.state_dim(model) ** 2)


def test_chunked_covariances_equal_the_plain_loop(monkeypatch):
    """Fast-forgetting tracks merge early, slow ones never do (the chunk is run again in
    full); both give the loop's covariances and gains."""
    rng = np.random.default_rng(3)
    T, J = 4000, 6
    mod = core._Model("cv", 1 / 120.0, np.array([1e-6, 1e-4, 1e-2, 1.0, 10.0, 100.0]), np.full(J, 1e-4), J)
    use = rng.random((T, J)) > 0.2
    R = np.where(rng.random((T, J)) < 0.2, 0.05 ** 2, 1e-4)
    P0 = np.broadcast_to(np.eye(2).ravel() * 100.0, (J, 4)).copy()
    plain = core._covariance_recursion(mod, P0, use, R)
    monkeypatch.setattr(core, "COV_MIN_CHUNK", 100)
    chunked = core._covariance_recursion(mod, P0, use, R)
    scale = np.sqrt(np.abs(plain[0][..., [0, 0, 3, 3]] * plain[0][..., [0, 3, 0, 3]]))
    assert np.all(np.abs(chunked[0] - plain[0]) <= 1e-12 * scale)
    np.testing.assert_allclose(chunked[1], plain[1], rtol=0, atol=1e-12)
