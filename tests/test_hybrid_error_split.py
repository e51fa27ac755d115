"""bench/hybrid_error_split.py: its split of the squared error adds up to the mse metric."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from mocapbench.datasets.skeleton import Skeleton
from mocapbench.metrics import score

SCRIPT = Path(__file__).resolve().parents[1] / "bench" / "hybrid_error_split.py"
spec = importlib.util.spec_from_file_location("hybrid_error_split", SCRIPT)
hes = importlib.util.module_from_spec(spec)
spec.loader.exec_module(hes)


def test_split_by_hand():
    clean = np.zeros((2, 3, 3))
    pred = np.zeros((2, 3, 3))
    pred[0, 0] = [1.0, 0, 0]  # root row: 1
    pred[0, 1] = [0, 2.0, 0]  # passed through: 4
    pred[1, 2] = [0, 0, 3.0]  # rebuilt: 9
    trusted = np.array([[True, True, False], [True, True, False]])
    np.testing.assert_allclose(hes.split(pred, clean, trusted, root=0), [4 / 2, 9 / 2, 1 / 2, 14 / 2])


def test_parts_add_up_to_the_mse_metric():
    rng = np.random.default_rng(0)
    clean, pred = rng.normal(size=(2, 50, 4, 3))
    trusted = rng.random((50, 4)) < 0.6
    parts = hes.split(pred, clean, trusted, root=0)
    assert np.isclose(parts[:3].sum(), parts[3])
    sk = Skeleton(("a", "b", "c", "d"), np.array([-1, 0, 1, 1]), np.ones((4, 3)), root=0)
    assert np.isclose(parts[3], score(clean, pred, sk, ["mse"])["mse"])


def test_fill_only_is_the_untrained_network():
    """The hybrid with its output layer zeroed returns what its untrained network does."""
    pytest.importorskip("torch", reason="the learned methods need the 'learned' extra")
    from mocapbench.methods import create_method
    from mocapbench.methods.conformance import FPS, toy_clip, toy_sample, toy_skeleton
    from mocapbench.methods.hybrid import HybridPCAMethod

    params = {**HybridPCAMethod.conformance_params(), "threads": 1}
    train = [toy_clip(s, name=f"train{s}") for s in range(3)]
    trained = create_method("hybrid-pca", **params).fit(train, noise="paper", seed=0)
    untrained = create_method("hybrid-pca", **{**params, "iterations": 0}).fit(train, noise="paper", seed=0)
    _, noisy, mask = toy_sample(4)
    zeroed = hes.fill_only(trained)
    np.testing.assert_allclose(zeroed.denoise(noisy, mask, toy_skeleton(), FPS),
                               untrained.denoise(noisy, mask, toy_skeleton(), FPS), rtol=0, atol=1e-6)
    assert not np.allclose(trained.denoise(noisy, mask, toy_skeleton(), FPS),
                           untrained.denoise(noisy, mask, toy_skeleton(), FPS), atol=1e-6)
