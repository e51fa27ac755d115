"""Speed of the Kalman filter and RTS smoother, ours next to filterpy and pykalman on the
same data: 20,000 frames x 21 joints x 3 coordinates (63 tracks, 11 minutes at 30 fps).

* ``full``: fully observed smooth motion with 5 mm Gaussian noise, no gating: the case where
  the covariance recursion does not depend on the data, so ours runs the steady-state filter
  as fixed IIR filters (``mocapbench.methods._kalman_core._steady_fixed_filter``).
* ``missing-gated``: the same with 10% of the entries unobserved and the NIS gate on
  (0.999): the exact recursion, sequential in time, in parallel chunks (the smoother's
  backward pass as an exact linear scan).
* ``method``: the registered methods as fitted for the thesis's noise (the shared outlier
  detector, outliers down-weighted) on that noise, detector included.
* filterpy (``KalmanFilter.batch_filter`` + ``rts_smoother``) and pykalman
  (``KalmanFilter.smooth``) run one track at a time, on the first ``PEER_FRAMES`` frames
  only (they are slow); frames per second are converted to the full 63 tracks.

Every case stores ``frames_per_s`` (median round) in ``extra_info``; a peer's case also
stores ``ours_speedup`` (ours / peer, same model and settings) and prints both. Those
ratios compare cases timed minutes apart; ``test_speedup_missing_gated_interleaved`` times
ours and filterpy alternately, the ratio to quote when other work shares the machine. Run with
``-s`` to see the lines, or ``--benchmark-json=FILE`` to keep them:

    python -m pytest bench/test_bench_kalman.py --benchmark-only -q -s
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from mocapbench.datasets.representation import to_representation
from mocapbench.methods import _kalman_core as core
from mocapbench.methods import create_method
from mocapbench.methods.conformance import toy_skeleton
from mocapbench.noise import create_noise

T, J, FPS = 20_000, 21, 30.0
PEER_FRAMES = {"filterpy": 400, "pykalman": 150}
Q = {"cv": 1.0, "ca": 150.0}
R = 0.005
RESULTS: dict = {}


@pytest.fixture(scope="module")
def tracks():
    """(T, J, 3) smooth motion (sums of slow sinusoids, metres) plus 5 mm noise."""
    rng = np.random.default_rng(0)
    t = np.arange(T)[:, None, None] / FPS
    freq = rng.uniform(0.2, 1.5, (4, J, 3))
    amp = rng.uniform(0.02, 0.15, (4, J, 3))
    phase = rng.uniform(0, 2 * np.pi, (4, J, 3))
    clean = sum(amp[k] * np.sin(2 * np.pi * freq[k] * t + phase[k]) for k in range(4))
    return clean + rng.normal(0, R, clean.shape)


def _report(benchmark, key, frames=T):
    fps = frames / benchmark.stats.stats.median
    benchmark.extra_info["frames_per_s"] = round(fps)
    RESULTS[key] = fps
    print(f"\n{key}: {fps:,.0f} frames/s")
    return fps


@pytest.mark.parametrize("model, smoother", [("cv", True), ("ca", True), ("cv", False)],
                         ids=["cv-smoother", "ca-smoother", "cv-filter"])
def test_ours_full(benchmark, tracks, model, smoother):
    mask = np.ones(tracks.shape[:2], bool)
    out = benchmark.pedantic(core.kalman, (tracks, mask, FPS, Q[model], R, model),
                             kwargs=dict(smoother=smoother), rounds=5, iterations=1, warmup_rounds=1)
    assert out.shape == tracks.shape
    _report(benchmark, f"ours {model} {'smoother' if smoother else 'filter'} full")


@pytest.mark.parametrize("model, smoother", [("cv", True), ("cv", False), ("ca", True)],
                         ids=["cv-smoother", "cv-filter", "ca-smoother"])
def test_ours_missing_gated(benchmark, tracks, model, smoother):
    mask = np.random.default_rng(1).random(tracks.shape[:2]) > 0.1
    out = benchmark.pedantic(core.kalman, (tracks, mask, FPS, Q[model], R, model),
                             kwargs=dict(smoother=smoother, gate=0.999), rounds=3, iterations=1)
    assert out.shape == tracks.shape
    _report(benchmark, f"ours {model} {'smoother' if smoother else 'filter'} missing-gated")


@pytest.mark.parametrize("name", ["kalman", "kalman-causal"])
def test_method_on_paper_noise(benchmark, name):
    """The method with its defaults (as fitted on the thesis's noise), detector included, on
    a 20,000-frame clip of the toy skeleton (9 joints) corrupted with that noise."""
    skel = toy_skeleton()
    rng = np.random.default_rng(2)
    t = np.arange(T)[:, None, None] / FPS
    world = 0.3 * np.sin(2 * np.pi * rng.uniform(0.2, 1.0, (1, 9, 3)) * t + rng.uniform(0, 6, (1, 9, 3)))
    world += skel.offsets.cumsum(0)[None] + np.array([0, 1.0, 0])
    sample = create_noise("paper")(to_representation(world, skel.root), skel, FPS, np.random.default_rng(3))
    m = create_method(name)
    out = benchmark.pedantic(m.denoise, (sample.noisy, sample.mask, skel, FPS), rounds=2, iterations=1)
    assert out.shape == sample.noisy.shape
    _report(benchmark, f"method {name} paper (9 joints)")


# -- peers ----------------------------------------------------------------------------------
def _filterpy_smooth(z, model):
    from filterpy.kalman import KalmanFilter

    n = core.state_dim(model)
    x0, P0 = core.prior(model)
    out = np.empty_like(z)
    for c in range(z.shape[1]):  # one track at a time: filterpy's interface
        kf = KalmanFilter(dim_x=n, dim_z=1)
        kf.F, kf.Q, kf.H = core.transition(model, 1 / FPS), core.process_cov(model, 1 / FPS, Q[model]), np.eye(1, n)
        kf.R = np.array([[R * R]])
        kf.x, kf.P = x0.reshape(n, 1).copy(), P0.copy()
        mu, cov, _, _ = kf.batch_filter(z[:, c])
        xs, _, _, _ = kf.rts_smoother(mu, cov)
        out[:, c] = xs[:, 0, 0]
    return out


def _pykalman_smooth(z, model):
    from pykalman import KalmanFilter

    n = core.state_dim(model)
    x0, P0 = core.prior(model)
    F, Qm = core.transition(model, 1 / FPS), core.process_cov(model, 1 / FPS, Q[model])
    out = np.empty_like(z)
    for c in range(z.shape[1]):
        kf = KalmanFilter(transition_matrices=F, observation_matrices=np.eye(1, n), transition_covariance=Qm,
                          observation_covariance=np.array([[R * R]]), initial_state_mean=F @ x0,
                          initial_state_covariance=F @ P0 @ F.T + Qm)
        out[:, c] = kf.smooth(z[:, c])[0][:, 0]
    return out


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_filterpy(benchmark, tracks, model):
    pytest.importorskip("filterpy")
    n = PEER_FRAMES["filterpy"]
    z = tracks[:n].reshape(n, -1)
    out = benchmark.pedantic(_filterpy_smooth, (z, model), rounds=1, iterations=1)
    ours = core.kalman(tracks[:n], np.ones((n, J), bool), FPS, Q[model], R, model).reshape(n, -1)
    np.testing.assert_allclose(ours, out, atol=1e-8)  # the same smoother
    fps = _report(benchmark, f"filterpy {model} smoother", frames=n)
    _speedup(benchmark, f"ours {model} smoother full", fps)
    _speedup(benchmark, f"ours {model} smoother missing-gated", fps)


def test_pykalman(benchmark, tracks):
    pytest.importorskip("pykalman")
    n = PEER_FRAMES["pykalman"]
    z = tracks[:n].reshape(n, -1)
    out = benchmark.pedantic(_pykalman_smooth, (z, "cv"), rounds=1, iterations=1)
    # pykalman's prior is on the first state, filterpy's (and ours) one step before it: the
    # prior above is that one predicted a step; the result is the same smoother
    ours = core.kalman(tracks[:n], np.ones((n, J), bool), FPS, Q["cv"], R, "cv").reshape(n, -1)
    np.testing.assert_allclose(ours, out, atol=1e-7)
    fps = _report(benchmark, "pykalman cv smoother", frames=n)
    _speedup(benchmark, "ours cv smoother full", fps)


def _speedup(benchmark, ours_key, peer_fps):
    if ours_key in RESULTS:
        ratio = RESULTS[ours_key] / peer_fps
        benchmark.extra_info[f"speedup of {ours_key}"] = round(ratio, 1)
        print(f"{ours_key}: {ratio:,.0f}x")


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_speedup_missing_gated_interleaved(benchmark, tracks, model):
    """ours / filterpy on the missing-gated case, the two timed alternately (three pairs,
    median ratio), so that load from other work on the machine hits both alike."""
    pytest.importorskip("filterpy")
    n = PEER_FRAMES["filterpy"]
    mask = np.random.default_rng(1).random(tracks.shape[:2]) > 0.1
    z = tracks[:n].reshape(n, -1)
    ratios = []

    def pair():
        t0 = time.perf_counter()
        core.kalman(tracks, mask, FPS, Q[model], R, model, smoother=True, gate=0.999)
        t1 = time.perf_counter()
        _filterpy_smooth(z, model)
        t2 = time.perf_counter()
        ratios.append((T / (t1 - t0)) / (n / (t2 - t1)))

    benchmark.pedantic(pair, rounds=3, iterations=1, warmup_rounds=1)
    ratio = float(np.median(ratios[-3:]))
    benchmark.extra_info["speedup"] = round(ratio, 1)
    print(f"\nours {model} smoother missing-gated / filterpy, interleaved: {ratio:,.0f}x")
