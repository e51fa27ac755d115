"""The exact linear scan and the covariance recursion behind the ungated Kalman paths."""

import numpy as np
import pytest

from mocapbench.methods import _kalman_core as core
from mocapbench.testing.kernels import kernels_or_skip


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



@pytest.mark.parametrize("n", [2, 3])
def test_compiled_recursion_is_the_sequential_loop_and_the_numpy_scan(n, monkeypatch):
    kernels = kernels_or_skip(core.KERNELS)
    rng = np.random.default_rng(n)
    T, J = 2000, 5  # T J above MIN_ROUNDING_WORK: linear_scan takes the kernel
    A = rng.uniform(-0.6, 0.6, (T, J, n * n)) / n + np.eye(n).ravel() * 0.5
    b = rng.normal(size=(T, J, 3, n))
    x0 = rng.normal(size=(J, 3, n))
    got = kernels.linear_recursion_compiled(A, b, x0)
    np.testing.assert_allclose(got, _sequential(A, b, x0), rtol=0, atol=1e-12)
    # its first step by hand: A_0 x0 + b_0, joint by joint
    first = np.einsum("jik,jck->jci", A[0].reshape(J, n, n), x0) + b[0]
    np.testing.assert_allclose(got[0], first, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(core.linear_scan(A, b, x0), got)
    monkeypatch.setenv("MOCAPBENCH_NUMBA", "0")
    np.testing.assert_allclose(core.linear_scan(A, b, x0), got, rtol=0, atol=1e-12)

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
    monkeypatch.setenv("MOCAPBENCH_NUMBA", "0")  # the numpy code, whatever the size
    plain = core._covariance_recursion(mod, P0, use, R)
    monkeypatch.setattr(core, "COV_MIN_CHUNK", 100)
    chunked = core._covariance_recursion(mod, P0, use, R)
    scale = np.sqrt(np.abs(plain[0][..., [0, 0, 3, 3]] * plain[0][..., [0, 3, 0, 3]]))
    assert np.all(np.abs(chunked[0] - plain[0]) <= 1e-12 * scale)
    np.testing.assert_allclose(chunked[1], plain[1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("outlier_noise", [None, 0.1])
@pytest.mark.parametrize("model", ["cv", "ca"])
def test_compiled_gated_filter_is_the_sequential_numpy_loop(model, outlier_noise):
    """Bursts the gate rejects, a jump that loses the track, flagged and missing entries: the
    compiled recursion makes the numpy loop's decisions and reaches its states."""
    kernels_or_skip(core.KERNELS)
    rng = np.random.default_rng(7)
    T, J, fps = 1500, 4, 120.0  # T J above MIN_ROUNDING_WORK: the compiled filter is taken
    t = np.arange(T)[:, None, None] / fps
    z = 0.2 * np.sin(2 * np.pi * rng.uniform(0.2, 0.8, (1, J, 3)) * t) + rng.normal(0, 0.002, (T, J, 3))
    z[300:320, 1] += rng.normal(0, 0.1, (20, 3))  # a burst
    z[800:, 2] += 0.5  # a jump: the track is lost and re-initialised
    mask = rng.random((T, J)) > 0.05
    flagged = mask & (rng.random((T, J)) < 0.02)
    q = 2.0 if model == "cv" else 300.0
    args = (z, mask, model, 1 / fps, q, 0.002)
    kw = dict(gate=0.999, flagged=flagged, outlier_noise=outlier_noise)
    fast = core.kalman_forward(*args, **kw)
    seq = core.kalman_forward(*args, chunk=T, **kw)  # one chunk: the numpy step, frame after frame
    assert seq.reset.any() and not seq.used[300:320, 1].all()  # the case exercises the gate and the reset
    np.testing.assert_array_equal(fast.used, seq.used)
    np.testing.assert_array_equal(fast.reset, seq.reset)
    np.testing.assert_allclose(fast.x, seq.x, rtol=0, atol=1e-10 * np.abs(seq.x).max())
    n = core.state_dim(model)  # covariances to 1e-10 of each entry's sqrt(P_ii P_jj)
    ii, jj = np.divmod(np.arange(n * n), n)
    scale = np.sqrt(np.abs(seq.P[..., ii * n + ii] * seq.P[..., jj * n + jj]))
    assert np.all(np.abs(fast.P - seq.P) <= 1e-10 * scale)
    for smoother in (False, True):
        a = core.kalman(z, mask, fps, q, 0.002, model, smoother=smoother, **kw)
        b = core.kalman(z, mask, fps, q, 0.002, model, smoother=smoother, chunk=T, **kw)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)


@pytest.mark.parametrize("gate", [None, 0.999])
@pytest.mark.parametrize("model", ["cv", "ca"])
def test_compiled_smoother_pass_is_the_numpy_one(model, gate, monkeypatch):
    kernels_or_skip(core.KERNELS)
    rng = np.random.default_rng(11)
    T, J, fps = 1500, 4, 60.0
    t = np.arange(T)[:, None, None] / fps
    z = 0.3 * np.sin(2 * np.pi * rng.uniform(0.2, 0.8, (1, J, 3)) * t) + rng.normal(0, 0.003, (T, J, 3))
    mask = rng.random((T, J)) > 0.1
    q = 2.0 if model == "cv" else 300.0
    res = core.kalman_forward(z, mask, model, 1 / fps, q, 0.003, gate=gate)
    fast = core.rts_smooth(res, model, 1 / fps, q)
    monkeypatch.setenv("MOCAPBENCH_NUMBA", "0")
    slow = core.rts_smooth(res, model, 1 / fps, q)
    # Per state component (position, velocity, ...) relative to its largest value. The gains of
    # the first frames invert covariances dominated by the wide prior, where the two
    # computations' rounding (BLAS products against a loop) parts by up to about 1e-10 of a
    # derivative and 2e-12 of a position; from frame 10 on they agree to rounding.
    err = np.abs(fast - slow) / np.abs(slow).max(axis=(0, 1, 2))
    assert err.max() <= 1e-9 and err[..., 0].max() <= 1e-11, (err.max(), err[..., 0].max())
    assert err[10:].max() <= 1e-13, err[10:].max()
    # the last frame is the filter's own; one step back by hand is x + G (xs_next - F x)
    np.testing.assert_array_equal(fast[-1], res.x[-1])
    n = core.state_dim(model)
    F, Q = core.transition(model, 1 / fps), core.process_cov(model, 1 / fps, q)
    P = res.P[-2].reshape(J, n, n)
    G = P @ F.T @ np.linalg.inv(F @ P @ F.T + Q)
    want = res.x[-2] + np.einsum("jik,jck->jci", G, fast[-1] - np.einsum("ik,jck->jci", F, res.x[-2]))
    np.testing.assert_allclose(fast[-2], want, rtol=0, atol=1e-9 * np.abs(want).max())


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_compiled_covariances_are_the_numpy_loop(model, monkeypatch):
    """The compiled recursion (taken from MIN_ROUNDING_WORK joint-frames) against the numpy loop frame
    after frame: the same operations but the products of the predict, which BLAS sums in its
    own order; and one frame worked by hand."""
    kernels_or_skip(core.KERNELS)
    rng = np.random.default_rng(5)
    T, J = 3000, 6
    n = core.state_dim(model)
    q = np.array([1e-6, 1e-4, 1e-2, 1.0, 10.0, 100.0]) * (100.0 if model == "ca" else 1.0)
    mod = core._Model(model, 1 / 120.0, q, np.full(J, 1e-4), J)
    use = rng.random((T, J)) > 0.2
    R = np.where(rng.random((T, J)) < 0.2, 0.05 ** 2, 1e-4)
    P0 = np.broadcast_to(np.eye(n).ravel() * 100.0, (J, n * n)).copy()
    fast = core._covariance_recursion(mod, P0, use, R)
    Ps, Ks = np.empty((T, J, n * n)), np.empty((T, J, n))
    core._cov_loop(mod, P0, use.astype(np.float64), R, Ps, Ks)
    ii, jj = np.divmod(np.arange(n * n), n)
    scale = np.sqrt(np.abs(Ps[..., ii * n + ii] * Ps[..., jj * n + jj]))
    # The update subtracts nearly equal numbers where the process noise is tiny (P = Pp - K H
    # Pp), so the products' rounding grows there: 4e-14 of sqrt(P_ii P_jj) for cv, 1.1e-11 for
    # ca on its slowest joint, measured; the gated filter's test allows the same 1e-10.
    assert np.all(np.abs(fast[0] - Ps) <= 1e-10 * scale)
    assert np.all(np.abs(fast[1] - Ks) <= 1e-12 * np.abs(Ks).max(axis=(0, 1)))
    # Frame 1 by hand: Pp = F P F' + Q, K = Pp H' / (H Pp H' + R), P = Pp - K H Pp.
    F = core.transition(model, 1 / 120.0)
    for j in range(J):
        Pp = F @ fast[0][0, j].reshape(n, n) @ F.T + mod.Q[j].reshape(n, n)
        K = Pp[:, 0] * use[1, j] / (Pp[0, 0] + R[1, j])
        np.testing.assert_allclose(fast[1][1, j], K, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(fast[0][1, j].reshape(n, n), Pp - np.outer(K, Pp[0]), rtol=1e-11,
                                   atol=1e-12 * np.abs(Pp).max())


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_the_compiled_smoother_pass_gives_the_same_bits_on_any_number_of_threads(model, monkeypatch):
    """Joints are independent: the backward pass split over 1, 2 or 3 threads (parts of one
    joint and more) is the same bits, every joint's last frame the filter's own."""
    from mocapbench import compiled

    kernels_or_skip(core.KERNELS)
    rng = np.random.default_rng(5)
    T, J, fps = 400, 5, 60.0
    z = np.cumsum(rng.normal(0, 0.01, (T, J, 3)), axis=0)
    mask = rng.random((T, J)) > 0.1
    res = core.kalman_forward(z, mask, model, 1 / fps, 5.0, 0.003)
    monkeypatch.setattr(compiled, "joint_part", lambda n_frames: 1)
    monkeypatch.setattr("mocapbench.methods._kalman_kernels.joint_part", lambda n_frames: 1)
    out = []
    for threads in ("1", "2", "3"):
        monkeypatch.setenv("MOCAPBENCH_THREADS", threads)
        out.append(core.rts_smooth(res, model, 1 / fps, 5.0))
    assert np.array_equal(out[0], out[1]) and np.array_equal(out[0], out[2])
    np.testing.assert_array_equal(out[2][-1], res.x[-1])
