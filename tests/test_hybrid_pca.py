"""``hybrid-pca``: the offline hybrid whose fill is pca-window's estimate. Its untrained
network returns exactly that fill, trusted joints pass through bit for bit, the subspace
travels in the checkpoint, and a causal variant is refused.

Networks here are a few units trained a few iterations on toy clips: they test the
pipeline, not how well it denoises (bench/checkpoints/hybrid.md says that).
"""

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the learned methods need the 'learned' extra")

from mocapbench.errors import MocapbenchError, ParameterError
from mocapbench.methods import create_method, is_causal
from mocapbench.methods._checkpoint import resolve_checkpoint
from mocapbench.methods.conformance import FPS, check_method, toy_clip, toy_sample, toy_skeleton
from mocapbench.methods.gru import from_checkpoint
from mocapbench.methods.hybrid import HybridPCAMethod
from mocapbench.methods.pca import PCAWindowDenoiser
from mocapbench.noise import create_noise

TINY = HybridPCAMethod.conformance_params()
TRAIN = [toy_clip(s, name=f"train{s}") for s in range(3)]
VAL = [toy_clip(10, name="val0")]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny(**params):
    return create_method("hybrid-pca", **{**TINY, **params})


def subspace(method):
    """The pca-window the method's settings describe, fitted on the training clips."""
    return PCAWindowDenoiser(window=method.pca_window, hop=method.pca_hop, n_components=method.pca_components,
                             scale=method.pca_scale, ridge=method.pca_ridge, keep_threshold=method.pca_keep,
                             root_threshold=method.pca_root).fit(TRAIN)


@pytest.fixture(scope="module")
def trained():
    return tiny(iterations=24).fit(TRAIN, VAL, noise="paper", seed=1)


def test_registered_offline_with_the_tuned_subspace_settings():
    m = create_method("hybrid-pca")
    assert not is_causal("hybrid-pca") and m.bidirectional and m.training_noise() == "train-mix"
    # the values the blind protocol's tuner chose for pca-window on bandai-namco-1
    assert (m.pca_components, m.pca_scale, m.pca_ridge, m.pca_keep, m.pca_root) == (96, 0.03, 0.001, 0.02, 0.02)


def test_conformance():
    assert check_method("hybrid-pca") == ["check_causal"]


def test_a_causal_variant_is_refused():
    with pytest.raises(MocapbenchError, match="must be bidirectional"):
        tiny(bidirectional=False).fit(TRAIN, VAL)


def test_untrained_network_returns_the_pass_through_and_pca_windows_estimate():
    m = tiny(iterations=0).fit(TRAIN, VAL, noise="paper", seed=0)
    _, noisy, mask = toy_sample(3)
    trusted = m.trusted(noisy, mask, toy_skeleton(), FPS)
    assert (~trusted).any()
    x = np.where(mask[..., None], noisy, 0.0)
    want = np.where(trusted[..., None], noisy, subspace(m).denoise(x, mask, toy_skeleton(), FPS))
    out = m.denoise(noisy, mask, toy_skeleton(), FPS)
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-6)  # the estimate passes float32
    assert np.array_equal(out[trusted], noisy[trusted])


def test_training_moves_the_rebuilt_entries_only(trained):
    _, noisy, mask = toy_sample(5)
    out = trained.denoise(noisy, mask, toy_skeleton(), FPS)
    trusted = trained.trusted(noisy, mask, toy_skeleton(), FPS)
    fill = tiny(iterations=0).fit(TRAIN, VAL, noise="paper", seed=1).denoise(noisy, mask, toy_skeleton(), FPS)
    assert np.array_equal(out[trusted], noisy[trusted])
    assert not np.allclose(out[~trusted], fill[~trusted], atol=1e-6)


def test_clean_input_passes_through_bit_for_bit(trained):
    clip = toy_clip(20, name="clean")
    s = create_noise("clean")(clip.positions, clip.skeleton, clip.fps, np.random.default_rng(0))
    out = trained.denoise(s.noisy, s.mask, clip.skeleton, clip.fps)
    trusted = trained.trusted(s.noisy, s.mask, clip.skeleton, clip.fps)
    assert trusted.mean() > 0.9 and np.array_equal(out[trusted], s.noisy[trusted])


def test_the_checkpoint_carries_the_subspace(tmp_path, trained):
    path = trained.save(tmp_path / "hp.pt")
    assert resolve_checkpoint(path) == ("hybrid-pca", {"checkpoint": str(path)})
    payload = torch.load(path, weights_only=True)
    fitted = subspace(trained).fitted_state()
    for key in ("basis", "variance", "ratio", "mean"):
        np.testing.assert_array_equal(payload["model"][f"fill_{key}"].numpy(), fitted[key])
    back = from_checkpoint(path, device="cpu")
    assert type(back) is HybridPCAMethod and back.pca_components == TINY["pca_components"]
    _, noisy, mask = toy_sample(9)
    np.testing.assert_array_equal(back.denoise(noisy, mask, toy_skeleton(), FPS),
                                  trained.denoise(noisy, mask, toy_skeleton(), FPS))
    with pytest.raises(ParameterError, match="pca_components=32 \\(the checkpoint has 8\\)"):
        resolve_checkpoint(path, "hybrid-pca", {"pca_components": 32})


def test_the_log_variant_trains_on_the_log_loss_and_its_checkpoint_names_it(tmp_path, trained):
    log = create_method("hybrid-pca-log", **{**TINY, "iterations": 24}).fit(TRAIN, VAL, noise="paper", seed=1)
    assert log.loss == "log" and log.training_info()["loss"] == "log" and trained.training_info()["loss"] == "eq4"
    same_start = {k: v for k, v in trained.net_.state_dict().items() if k.startswith("fill_")}
    assert all(torch.equal(v, log.net_.state_dict()[k]) for k, v in same_start.items())  # the same subspace
    assert not torch.equal(log.net_.gru.weight_ih_l0, trained.net_.gru.weight_ih_l0)  # another loss, other steps
    assert log.meta_["config_hash"] != trained.meta_["config_hash"]
    path = log.save(tmp_path / "log.pt")
    # the architecture is hybrid-pca's; the recorded loss decides between the two names
    assert resolve_checkpoint(path) == ("hybrid-pca-log", {"checkpoint": str(path)})
    assert resolve_checkpoint(trained.save(tmp_path / "eq4.pt"))[0] == "hybrid-pca"
    assert from_checkpoint(path).loss == "log"
