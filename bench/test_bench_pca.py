"""Frames per second of the PCA denoisers on a 20,000-frame, 21-joint clip.

Run: ``python -m pytest bench/test_bench_pca.py --benchmark-only -q``. Each benchmark
stores ``frames_per_s`` (from the mean round time, after one warm-up round that also pays
numba's import and the compiled solve's load) in its ``extra_info``. The methods are
fitted with fixed settings (no validation search) on synthetic motion of the same skeleton;
the noise is the ``paper`` model when registered, else a stand-in of the same density.
"""

import numpy as np
import pytest

from mocapbench.datasets.representation import to_representation
from mocapbench.datasets.skeleton import Clip, Skeleton
from mocapbench.methods import create_method
from mocapbench.methods.pca import clean_root_displacement

N_FRAMES = 20_000
N_JOINTS = 21
FPS = 30.0


def skeleton21() -> Skeleton:
    # A humanoid-shaped tree: a spine of 5 (root first), two arms of 4, two legs of 4.
    parents = [-1, 0, 1, 2, 3, 2, 5, 6, 7, 2, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19]
    rng = np.random.default_rng(0)
    offsets = rng.uniform(-0.1, 0.1, (N_JOINTS, 3)) + np.array([0.0, 0.15, 0.0])
    offsets[0] = 0.0
    return Skeleton(tuple(f"J{j}" for j in range(N_JOINTS)), np.array(parents), offsets, root=0)


def synthetic_clip(seed: int, n_frames: int) -> Clip:
    """Every bone swings about Z and X with its own slow sinusoids; the root walks."""
    skel = skeleton21()
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / FPS
    freq = rng.uniform(0.3, 1.5, (N_JOINTS, 2))
    phase = rng.uniform(0, 2 * np.pi, (N_JOINTS, 2))
    amp = rng.uniform(0.1, 0.6, (N_JOINTS, 2))
    az = amp[:, 0] * np.sin(2 * np.pi * freq[:, 0] * t[:, None] + phase[:, 0])
    ax = amp[:, 1] * np.sin(2 * np.pi * freq[:, 1] * t[:, None] + phase[:, 1])
    cz, sz, cx, sx = np.cos(az), np.sin(az), np.cos(ax), np.sin(ax)
    zero, one = np.zeros_like(az), np.ones_like(az)
    rz = np.stack([np.stack([cz, -sz, zero], -1), np.stack([sz, cz, zero], -1), np.stack([zero, zero, one], -1)], -2)
    rx = np.stack([np.stack([one, zero, zero], -1), np.stack([zero, cx, -sx], -1), np.stack([zero, sx, cx], -1)], -2)
    local = rz @ rx
    glob = np.empty_like(local)
    world = np.zeros((n_frames, N_JOINTS, 3))
    for j, p in enumerate(skel.parents):
        if p < 0:
            glob[:, j] = local[:, j]
            world[:, j] = np.stack([1.2 * t, 0.9 + 0.03 * np.sin(8 * t), 0.2 * np.sin(t)], -1)
        else:
            glob[:, j] = glob[:, p] @ local[:, j]
            world[:, j] = world[:, p] + np.einsum("tij,j->ti", glob[:, p], skel.offsets[j])
    return Clip(f"synthetic{seed}", to_representation(world, 0), skel, FPS)


def corrupted(clip: Clip):
    from mocapbench.noise import NOISE, corrupt

    if "paper" in NOISE:
        s = corrupt(clip, "paper", seed=0)
        return s.noisy, s.mask
    # Stand-in: about 30% of entries in bursts of 0.1 m, 10% zeroed.
    rng = np.random.default_rng(0)
    noisy = clip.positions.copy()
    n_bursts = int(0.3 * clip.n_frames * N_JOINTS / 12.5)
    for start, j, length in zip(rng.integers(0, clip.n_frames - 20, n_bursts), rng.integers(0, N_JOINTS, n_bursts),
                                rng.integers(5, 21, n_bursts)):
        noisy[start : start + length, j] += rng.normal(0, 0.1, (length, 3))
    mask = rng.random(noisy.shape[:2]) >= 0.1
    noisy[~mask] = 0.0
    return noisy, mask


@pytest.fixture(scope="module")
def clip_and_noise():
    clip = synthetic_clip(100, N_FRAMES)
    noisy, mask = corrupted(clip)
    return clip, noisy, mask


@pytest.fixture(scope="module")
def train():
    return [synthetic_clip(s, 600) for s in range(4)]


# Settings near what validation chose on real data (see methods/pca.py).
SETTINGS = {
    "pca": dict(n_components=32, scale=0.08, ridge=1e-3, keep_threshold=0.03, root_threshold=0.03),
    "pca-window": dict(n_components=96, scale=0.02, ridge=3e-4, keep_threshold=0.05, root_threshold=0.03),
}


@pytest.mark.parametrize("name", sorted(SETTINGS))
def test_denoise_frames_per_second(benchmark, name, clip_and_noise, train):
    clip, noisy, mask = clip_and_noise
    method = create_method(name, **SETTINGS[name]).fit(train)
    out = benchmark.pedantic(method.denoise, args=(noisy, mask, clip.skeleton, FPS), rounds=3, iterations=1,
                             warmup_rounds=1)
    assert out.shape == noisy.shape and np.all(np.isfinite(out))
    benchmark.extra_info["frames"] = N_FRAMES
    benchmark.extra_info["frames_per_s"] = N_FRAMES / benchmark.stats.stats.mean


def test_root_filter_frames_per_second(benchmark, clip_and_noise):
    clip, noisy, mask = clip_and_noise
    out = benchmark.pedantic(clean_root_displacement, args=(noisy[:, 0], mask[:, 0]), rounds=5, iterations=1)
    assert out.shape == (N_FRAMES, 3)
    benchmark.extra_info["frames_per_s"] = N_FRAMES / benchmark.stats.stats.mean
