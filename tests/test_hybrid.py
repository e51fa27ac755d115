"""The hybrid denoisers: registry, conformance, the exact pass-through of trusted joints, the
fill against hand-worked answers, causality, the stepper against whole-clip denoise,
checkpoints, and (with the real data) the committed checkpoint.

Networks here are a few units trained a few iterations on toy clips: they test the
pipeline, not how well the hybrid denoises (bench/checkpoints/hybrid.md says that).
"""

import os
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the learned methods need the 'learned' extra")

from mocapbench.errors import InputError, MocapbenchError, ParameterError
from mocapbench.methods import create_method, is_causal, list_methods
from mocapbench.methods._checkpoint import resolve_checkpoint
from mocapbench.methods._gru_train import eq4_loss
from mocapbench.methods._hybrid_model import AGE_CAP, HybridNet
from mocapbench.methods.conformance import FPS, check_method, toy_clip, toy_sample, toy_skeleton
from mocapbench.methods.gru import from_checkpoint
from mocapbench.methods.hybrid import HybridMethod
from mocapbench.noise import create_noise

TINY = HybridMethod.conformance_params()
TRAIN = [toy_clip(s, name=f"train{s}") for s in range(3)]
VAL = [toy_clip(10, name="val0")]
ROOT = Path(__file__).resolve().parent.parent


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny(name="hybrid-causal", **params):
    return create_method(name, **{**TINY, **params})


@pytest.fixture(scope="module")
def trained():
    """A tiny causal and a tiny offline hybrid, trained on paper noise."""
    return {name: tiny(name, iterations=24).fit(TRAIN, VAL, noise="paper", seed=1)
            for name in ("hybrid-causal", "hybrid")}


def test_variants_registered():
    assert {"hybrid-causal", "hybrid-causal-log", "hybrid"} <= set(list_methods())
    assert is_causal("hybrid-causal") and is_causal("hybrid-causal-log") and not is_causal("hybrid")
    m = create_method("hybrid-causal")
    assert m.trainable and m.needs_fit and m.training_noise() == "train-mix" and m.loss == "eq4"
    log = create_method("hybrid-causal-log")
    assert log.loss == "log" and {k: v for k, v in log.get_params().items() if k != "loss"} == {
        k: v for k, v in m.get_params().items() if k != "loss"}


@pytest.mark.parametrize("name", ["hybrid-causal", "hybrid"])
def test_conformance(name):
    skipped = check_method(name)  # with conformance_params; raises on the first failing check
    assert skipped == ([] if name == "hybrid-causal" else ["check_causal"])


def test_bad_parameters_are_input_errors():
    for bad in ({"hidden": 0}, {"window": 2}, {"lr": 0.0}, {"threads": 0}, {"vel_weight": -1.0}):
        with pytest.raises(InputError, match="bad value"):
            tiny(**bad).fit(TRAIN, VAL, noise="paper")
    with pytest.raises(ParameterError, match="stateful"):
        create_method("hybrid-causal", stateful=True)


# -- the network: fill, pass-through, what the loss teaches -----------------------------------
def _net(causal):
    net = HybridNet(2, 4, 1, bidirectional=not causal).eval()
    net.set_normalisation(np.array([1.0, 2.0, 3.0, -1.0, -2.0, -3.0]), np.ones(6))
    return net


def _clip():
    t = np.arange(6, dtype=np.float32)
    x = np.stack([np.stack([t, 2 * t, -t], -1), np.stack([10 + t, t, t], -1)], 1)  # (6, 2, 3)
    mask = np.ones((6, 2), bool)
    mask[[0, 2, 3], 0] = False  # joint 0 unobserved at 0, 2, 3
    flags = np.zeros((6, 2), bool)
    flags[4, 0] = True  # ... and flagged at 4: trusted at 1 and 5 only
    return torch.as_tensor(x)[None], torch.as_tensor(mask)[None], torch.as_tensor(flags)[None]


def test_untrained_causal_net_holds_the_last_trusted_value():
    x, mask, flags = _clip()
    with torch.no_grad():
        est = _net(True)(x, mask, flags=flags)[0][0].numpy()
    np.testing.assert_array_equal(est[:, 1], x[0, :, 1].numpy())  # joint 1: all trusted, passed through
    np.testing.assert_array_equal(est[0, 0], [1.0, 2.0, 3.0])  # nothing trusted yet: the training mean
    for t in (2, 3, 4):
        np.testing.assert_array_equal(est[t, 0], [1.0, 2.0, -1.0])  # held from frame 1
    np.testing.assert_array_equal(est[[1, 5], 0], x[0, [1, 5], 0].numpy())


def test_untrained_offline_net_draws_the_line_between_trusted_neighbours():
    x, mask, flags = _clip()
    with torch.no_grad():
        est = _net(False)(x, mask, flags=flags)[0][0].numpy()
    np.testing.assert_array_equal(est[0, 0], [1.0, 2.0, -1.0])  # before the first: its value
    for t in (2, 3, 4):  # frames 1 and 5 are (1, 2, -1) and (5, 10, -5): the line is x itself here
        np.testing.assert_allclose(est[t, 0], [t, 2 * t, -t], rtol=0, atol=1e-6)


def test_age_counts_frames_since_the_last_trusted_observation():
    x, mask, flags = _clip()
    trusted = mask & ~flags
    _, age = _net(True).fill(x, trusted)
    assert age[0, :, 0].tolist() == pytest.approx([1.0, 0.0, 1 / AGE_CAP, 2 / AGE_CAP, 3 / AGE_CAP, 0.0])
    _, age = _net(False).fill(x, trusted)
    assert age[0, :, 0].tolist() == pytest.approx([1 / AGE_CAP, 0.0, 1 / AGE_CAP, 2 / AGE_CAP, 1 / AGE_CAP, 0.0])


def test_the_loss_teaches_rebuilt_entries_only():
    """With every entry trusted the loss has no gradient at all; with joint 0 rebuilt, the
    output layer's bias learns for joint 0's coordinates and not joint 1's."""
    x, mask, flags = _clip()
    for m, f, zero_everywhere in ((torch.ones_like(mask), torch.zeros_like(flags), True), (mask, flags, False)):
        net = _net(True).train()
        loss = eq4_loss(net(x, m, flags=f)[0], x + 0.5)
        loss.backward()
        grads = {k: p.grad for k, p in net.named_parameters()}
        if zero_everywhere:
            assert all(g is None or not bool(g.any()) for g in grads.values())
        else:
            bias = grads["head.bias"].reshape(2, 3)
            assert bool(bias[0].abs().min() > 0) and not bool(bias[1].any())


def test_forward_without_flags_needs_the_detector():
    x, mask, _ = _clip()
    with pytest.raises(MocapbenchError, match="attach"):
        _net(True)(x, mask)


# -- the method ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["hybrid-causal", "hybrid"])
def test_clean_input_passes_through_bit_for_bit(trained, name):
    m = trained[name]
    clip = toy_clip(20, name="clean")
    s = create_noise("clean")(clip.positions, clip.skeleton, clip.fps, np.random.default_rng(0))
    out = m.denoise(s.noisy, s.mask, clip.skeleton, clip.fps)
    trusted = m.trusted(s.noisy, s.mask, clip.skeleton, clip.fps)
    assert trusted.mean() > 0.9
    assert np.array_equal(out[trusted], s.noisy[trusted])


@pytest.mark.parametrize("name", ["hybrid-causal", "hybrid"])
def test_noisy_input_keeps_trusted_entries_and_rebuilds_the_rest(trained, name):
    m = trained[name]
    clean, noisy, mask = toy_sample(5)
    out = m.denoise(noisy, mask, toy_skeleton(), FPS)
    trusted = m.trusted(noisy, mask, toy_skeleton(), FPS)
    assert (~trusted & mask).any() and (~mask).any()  # the detector flagged some, some are missing
    assert np.array_equal(out[trusted], noisy[trusted])
    assert np.all(np.isfinite(out)) and not np.array_equal(out[~trusted], noisy[~trusted])


def test_causal_output_ignores_later_frames_exactly(trained):
    m = trained["hybrid-causal"]
    _, noisy, mask = toy_sample(6)
    a = m.denoise(noisy, mask, toy_skeleton(), FPS)
    for cut in (1, 37, 90):
        later, lmask = noisy.copy(), mask.copy()
        later[cut:] += np.random.default_rng(cut).normal(0, 0.2, later[cut:].shape)
        lmask[cut:] = np.random.default_rng(cut + 1).random(lmask[cut:].shape) < 0.5
        b = m.denoise(later, lmask, toy_skeleton(), FPS)
        np.testing.assert_array_equal(b[:cut], a[:cut])


def test_offline_output_reads_later_frames(trained):
    m = trained["hybrid"]
    _, noisy, mask = toy_sample(6)
    a = m.denoise(noisy, mask, toy_skeleton(), FPS)
    later = noisy.copy()
    later[60:] += 0.2
    assert not np.allclose(m.denoise(later, mask, toy_skeleton(), FPS)[:60], a[:60])


def test_stepper_equals_whole_clip_denoise(trained):
    m = trained["hybrid-causal"]
    for seed in (7, 8):
        _, noisy, mask = toy_sample(seed)
        whole = m.denoise(noisy, mask, toy_skeleton(), FPS)
        stream = m.stream(toy_skeleton(), FPS)
        for _ in range(2):  # reset() starts the clip again
            stepped = np.stack([stream.step(f, k) for f, k in zip(noisy, mask)])
            np.testing.assert_allclose(stepped, whole, rtol=0, atol=1e-5)
            trusted = m.trusted(noisy, mask, toy_skeleton(), FPS)
            assert np.array_equal(stepped[trusted], noisy[trusted])
            stream.reset()


def test_stream_refusals(trained):
    with pytest.raises(MocapbenchError, match="skeleton and the frame rate"):
        trained["hybrid-causal"].stream()
    with pytest.raises(MocapbenchError, match="cannot stream"):
        trained["hybrid"].stream(toy_skeleton(), FPS)
    stream = trained["hybrid-causal"].stream(toy_skeleton(), FPS)
    with pytest.raises(InputError, match="a frame must be"):
        stream.step(np.zeros((2, 3)), np.ones(2, bool))


def test_checkpoint_round_trip_names_its_method_and_keeps_its_architecture(tmp_path, trained):
    for name, m in trained.items():
        path = m.save(tmp_path / f"{name}.pt")
        assert resolve_checkpoint(path) == (name, {"checkpoint": str(path)})
        back = from_checkpoint(path, device="cpu")
        assert type(back) is HybridMethod and back.hidden == TINY["hidden"] and back.bidirectional == (name == "hybrid")
        _, noisy, mask = toy_sample(9)
        np.testing.assert_array_equal(back.denoise(noisy, mask, toy_skeleton(), FPS),
                                      m.denoise(noisy, mask, toy_skeleton(), FPS))
        # the checkpoint's architecture wins over the registered defaults
        served = create_method(name, checkpoint=str(path), device="cpu")
        np.testing.assert_array_equal(served.denoise(noisy, mask, toy_skeleton(), FPS),
                                      m.denoise(noisy, mask, toy_skeleton(), FPS))
        with pytest.raises(ParameterError, match="hidden=64 \\(the checkpoint has 8\\)"):
            resolve_checkpoint(path, name, {"hidden": 64})
    info = from_checkpoint(tmp_path / "hybrid-causal.pt").training_info()
    assert info["iterations_done"] == 24 and info["noise"] == "paper" and info["window"] == TINY["window"]


def test_resume_after_interruption_matches_uninterrupted_run(tmp_path):
    straight = tiny(iterations=12).fit(TRAIN, VAL, noise="paper", seed=2)

    def interrupt(iteration):
        if iteration == 5:
            raise KeyboardInterrupt

    out = tmp_path / "run.pt"
    with pytest.raises(KeyboardInterrupt):
        tiny(iterations=12).train_model(TRAIN, VAL, noise="paper", seed=2, out=out, on_step=interrupt)
    resumed = tiny(iterations=12).train_model(TRAIN, VAL, noise="paper", seed=2, out=out, resume=True)
    a, b = straight.net_.state_dict(), resumed.net_.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


# -- the committed checkpoint, on the real data ----------------------------------------------------
COMMITTED = sorted((ROOT / "bench" / "checkpoints").glob("hybrid-causal-*.pt"))


@pytest.mark.skipif(not COMMITTED, reason="no committed hybrid-causal checkpoint")
def test_committed_checkpoint_keeps_clean_data_and_beats_the_noisy_input(data_root):
    from mocapbench.datasets.registry import load_dataset

    m = from_checkpoint(COMMITTED[-1], device="cpu")
    assert m.training_info()["noise"] == "train-mix"
    clips = load_dataset("bandai-namco-1", data_dir=str(data_root)).clips("test", limit=2)
    for i, clip in enumerate(clips):
        x, ones = clip.positions, np.ones(clip.positions.shape[:2], bool)
        out = m.denoise(x, ones, clip.skeleton, clip.fps)
        trusted = m.trusted(x, ones, clip.skeleton, clip.fps)
        assert trusted.mean() > 0.95 and np.array_equal(out[trusted], x[trusted])
        s = create_noise("paper")(x, clip.skeleton, clip.fps, np.random.default_rng(i))
        est = m.denoise(s.noisy, s.mask, clip.skeleton, clip.fps)
        assert np.mean((est - s.clean) ** 2) < 0.5 * np.mean((np.where(s.mask[..., None], s.noisy, 0) - s.clean) ** 2)
