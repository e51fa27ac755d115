"""Speed of the IK denoiser on one 5,000-frame clip (2.8 minutes at 30 fps) of the 21-joint
synthetic body with the thesis's noise.

Every case reports ``frames_per_s`` (from the median round) in ``extra_info``. The solve is
vectorized over frames (tree-structured Gauss-Newton, all frames in one batch per chunk);
the temporal track loops over joints (one banded solve each), never over frames.

    python -m pytest bench/test_bench_ik.py --benchmark-only -q
"""

from __future__ import annotations

import numpy as np
import pytest

from mocapbench.datasets.synthetic import SyntheticDataset
from mocapbench.methods import _ik_solver as solver
from mocapbench.methods.ik import IK, solve_ik
from mocapbench.noise import corrupt
from mocapbench.retarget import WRITER_IK

T, FPS = 5_000, 30.0


@pytest.fixture(scope="module")
def sample():
    clip = SyntheticDataset(n_clips=1, seconds=T / FPS, fps=FPS).clips()[0]
    s = corrupt(clip, "paper", seed=0)
    assert s.noisy.shape == (T, 21, 3)
    return s, clip.skeleton


def _report(benchmark):
    benchmark.extra_info["frames"] = T
    benchmark.extra_info["frames_per_s"] = round(T / benchmark.stats.stats.median)


@pytest.mark.parametrize("cutoff", [5.0, 0.0], ids=["ik", "ik-per-frame"])  # 0: no temporal track
def test_ik_denoise(benchmark, sample, cutoff):
    s, skeleton = sample
    method = IK(cutoff_hz=cutoff)
    out = benchmark.pedantic(method.denoise, args=(s.noisy, s.mask, skeleton, FPS), rounds=3, iterations=1)
    assert out.shape == s.noisy.shape and np.all(np.isfinite(out))
    _report(benchmark)


def test_one_gauss_newton_step(benchmark, sample):
    """The core: one damped Gauss-Newton step for every frame (normal equations, tree solve,
    rotation update, forward kinematics)."""
    s, skeleton = sample
    topo = solver.Topology.of(skeleton)
    y = s.clean.copy()
    y[:, topo.root] = 0.0
    start = solver.analytic_init(y + np.random.default_rng(0).normal(0, 0.01, y.shape), np.ones(y.shape[:2]), topo)
    w = np.ones(y.shape[:2])
    benchmark.pedantic(solver.fit_frames, args=(start, y, w, topo), kwargs={"iterations": 1}, rounds=3, iterations=1)
    _report(benchmark)


def test_writer_solve(benchmark, sample):
    """The solve that writes a denoised file's rotations (``mocapbench denoise``): least
    squares on every joint with a weak prior towards given rotations (here the ik method's
    own), :data:`mocapbench.retarget.WRITER_IK`, from positions 1 mm off its result."""
    s, skeleton = sample
    fit = IK().denoise_full(s.noisy, s.mask, skeleton, FPS)
    rel = fit["positions"].copy()
    rel[:, skeleton.root] = 0.0
    rel += np.random.default_rng(0).normal(0.0, 0.001, rel.shape)
    seen = np.ones(rel.shape[:2], dtype=bool)
    options = dict(init_rotations=fit["rotations"], fps=FPS, **WRITER_IK)
    rot, pos = benchmark.pedantic(solve_ik, args=(rel, seen, skeleton), kwargs=options, rounds=3, iterations=1)
    assert rot.shape == fit["rotations"].shape and np.all(np.isfinite(pos))
    _report(benchmark)
