"""Denoising speed of every registered method on one long clip (frames per second).

Each method is fitted on a few synthetic clips first (methods with a `conformance_params`
hook, such as the GRUs, in that small configuration: this measures the pipeline, not a
trained network's size; bench/test_bench_gru.py times the real sizes).

    pytest bench/test_bench_methods.py --benchmark-only
"""

import numpy as np
import pytest

from mocapbench.datasets.registry import load_dataset
from mocapbench.methods import METHODS, create_method, list_methods
from mocapbench.noise import corrupt

N_FRAMES = 5_000


@pytest.fixture(scope="module")
def data():
    ds = load_dataset("synthetic", n_clips=12, seconds=N_FRAMES / 30.0, fps=30.0, seed=3)
    clip = ds.clips("test")[0]
    sample = corrupt(clip, "paper", seed=0)
    small = load_dataset("synthetic", n_clips=12, seconds=4.0, seed=1)
    return clip, sample, small


def _method(name):
    factory = METHODS.get(name)
    cls = getattr(factory, "func", factory)
    return create_method(name, **cls.conformance_params())


CHAINS = ["kalman+ik", "butterworth+ik"]
NAMES = list_methods() + [c for c in CHAINS if all(s in list_methods() for s in c.split("+"))]


@pytest.mark.parametrize("name", NAMES)
def test_denoise_speed(benchmark, data, name):
    clip, sample, small = data
    model = _method(name).fit(small.clips("train"), small.clips("validation"), noise="paper", seed=0)
    out = benchmark.pedantic(model.denoise, args=(sample.noisy, sample.mask, clip.skeleton, clip.fps),
                             rounds=3, iterations=1)
    assert out.shape == sample.noisy.shape and np.all(np.isfinite(out))
    benchmark.extra_info["frames"] = clip.n_frames
    benchmark.extra_info["frames_per_s"] = clip.n_frames / benchmark.stats.stats.median
