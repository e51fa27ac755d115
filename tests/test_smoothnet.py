"""SmoothNet: registry, the network's windows against a reference, the training pipeline it
shares with the GRUs, checkpoints that name their method, the CLI.

Networks here are a few units trained a few iterations on toy clips: they test the
pipeline, not how well SmoothNet denoises (bench/ and the committed checkpoints say that).
"""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the learned methods need the 'learned' extra")

from mocapbench.datasets.registry import DATASETS, Dataset
from mocapbench.datasets.skeleton import Clip
from mocapbench.errors import InputError, MocapbenchError, ParameterError
from mocapbench.methods import create_method, is_causal, list_methods
from mocapbench.methods._checkpoint import resolve_checkpoint
from mocapbench.methods._smoothnet_model import SmoothNet
from mocapbench.methods.conformance import FPS, check_method, toy_clip, toy_sample, toy_skeleton
from mocapbench.methods.gru import from_checkpoint
from mocapbench.methods.smoothnet import WINDOWS, SmoothNetMethod, window_scale
from mocapbench.noise import NOISE

TINY = SmoothNetMethod.conformance_params()
TRAIN = [toy_clip(s, name=f"train{s}") for s in range(3)]
VAL = [toy_clip(10, name="val0")]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny(name="smoothnet-causal-8", **params):
    return create_method(name, **{**TINY, **params})


def weights(method):
    return {k: v.clone() for k, v in method.net_.state_dict().items()}


def same_weights(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def curve(method):
    """The training history without its wall times (which no two runs share)."""
    return [{k: v for k, v in h.items() if k != "wall_time_s"} for h in method.meta_["training"]["history"]]


def identity_net(window, causal, n_joints=2):
    """A network whose learned part is zero: its estimate is the centred input put back."""
    net = SmoothNet(n_joints, window, hidden=4, res_hidden=2, blocks=1, causal=causal).eval()
    with torch.no_grad():
        net.decoder.weight.zero_()
        net.decoder.bias.zero_()
        net.mean.copy_(torch.arange(3 * n_joints, dtype=torch.float32) + 100.0)
    return net


# -- registry ------------------------------------------------------------------
def test_variants_registered():
    assert WINDOWS == (8, 16, 32, 64)
    assert list_methods("smoothnet*") == sorted([f"smoothnet-{w}" for w in WINDOWS]
                                                + [f"smoothnet-causal-{w}" for w in WINDOWS])
    for w in WINDOWS:
        causal, offline = create_method(f"smoothnet-causal-{w}"), create_method(f"smoothnet-{w}")
        assert (causal.window, causal.centred, causal.causal, is_causal(f"smoothnet-causal-{w}")) == (w, False, True, True)
        assert (offline.window, offline.centred, offline.causal, is_causal(f"smoothnet-{w}")) == (w, True, False, False)
        assert causal.trainable and causal.needs_fit and causal.extra == "learned"
    assert create_method("smoothnet-32").training_noise() == "train-mix" and "train-mix" in NOISE
    assert create_method("smoothnet-32").training_noise("paper") == "paper"


@pytest.mark.parametrize("name", ["smoothnet-causal-8", "smoothnet-16"])
def test_conformance(name):
    check_method(name)  # includes: the causal variant's output at t ignores frames after t


def test_bad_parameters_are_input_errors():
    for bad in ({"window": 0}, {"blocks": -1}, {"dropout": 1.0}, {"hidden": True}, {"lr": 0}):
        with pytest.raises(InputError, match=next(iter(bad))):
            tiny(**bad).fit(TRAIN, VAL, noise="paper")
    with pytest.raises(MocapbenchError, match="not trained"):
        tiny().denoise(*toy_sample(0)[1:], toy_skeleton(), FPS)
    with pytest.raises(MocapbenchError, match="not trained"):
        tiny().stream()


# -- the network's windows --------------------------------------------------------
def test_zero_correction_gives_the_input_back_on_observed_frames():
    x = torch.randn(2, 40, 2, 3)
    mask = torch.ones(2, 40, 2, dtype=torch.bool)
    for causal in (True, False):
        with torch.no_grad():
            out = identity_net(8, causal).whole_clip(x, mask)
        torch.testing.assert_close(out, x, rtol=0, atol=1e-5)


def test_causal_unobserved_frame_is_the_mean_of_its_observed_window():
    # channel values t (frame index); frame 5 unobserved: its window is frames 2..5, so the
    # estimate is the mean of the observed 2, 3, 4 = 3.0, for every coordinate of joint 0.
    t = torch.arange(12, dtype=torch.float32)
    x = t[None, :, None, None].expand(1, 12, 2, 3).clone()
    mask = torch.ones(1, 12, 2, dtype=torch.bool)
    mask[0, 5, 0] = False
    x[0, 5, 0] = 1e6  # what an unobserved value holds never matters
    with torch.no_grad():
        out = identity_net(4, causal=True).whole_clip(x, mask)
    assert torch.allclose(out[0, 5, 0], torch.full((3,), 3.0))
    assert torch.allclose(out[0, 5, 1], torch.full((3,), 5.0))  # joint 1 was observed
    # a gap longer than the window holds the joint's last observation (frame 3: 3.0)
    gap = mask.clone()
    gap[0, 4:11, 1] = False
    with torch.no_grad():
        held = identity_net(4, causal=True).whole_clip(x, gap)
    assert torch.allclose(held[0, 8:11, 1], torch.full((3, 3), 3.0))
    # at frame 0 the window is four copies of frame 0; unobserved there, the training mean
    mask[0, 0, 1] = False
    with torch.no_grad():
        out = identity_net(4, causal=True).whole_clip(x, mask)
    assert torch.allclose(out[0, 0, 1], torch.tensor([103.0, 104.0, 105.0]))


def test_offline_frames_average_every_window_that_covers_them():
    w, n = 5, 13
    rng = np.random.default_rng(3)
    x = rng.normal(size=(1, n, 2, 3)).astype(np.float32)
    mask = rng.random((1, n, 2)) > 0.3
    mask[0, :7, 1] = False  # joint 1 unseen for more than a window: held from its first observation
    mask[0, 7, 1] = True
    with torch.no_grad():
        out = identity_net(w, causal=False).whole_clip(torch.from_numpy(x), torch.from_numpy(mask)).numpy()
    # reference, one frame and one window at a time: the edge-padded clip, each window's
    # estimate of an unobserved value is its window's observed mean; with none observed, the
    # joint's last observation at or before the window's centre (else the first after it)
    mean = (np.arange(6) + 100.0).reshape(2, 3)

    def held(frame, j):
        before = [k for k in range(frame + 1) if mask[0, k, j]]
        after = [k for k in range(frame, n) if mask[0, k, j]]
        return x[0, before[-1], j] if before else (x[0, after[0], j] if after else mean[j])

    idx = np.clip(np.arange(-(w - 1), n + w - 1), 0, n - 1)
    xp, mp = x[0, idx], mask[0, idx]
    want = np.zeros((n, 2, 3))
    for f in range(n):
        p = f + w - 1
        for start in range(p - w + 1, p + 1):
            win, m = xp[start:start + w], mp[start:start + w]
            for j in range(2):
                if m[p - start, j]:
                    want[f, j] += xp[p, j]
                elif m[:, j].any():
                    want[f, j] += win[m[:, j], j].mean(axis=0)
                else:
                    want[f, j] += held(min(max(start + w // 2 - (w - 1), 0), n - 1), j)
        want[f] /= w
    np.testing.assert_allclose(out[0], want, rtol=1e-5, atol=1e-5)


def test_window_scale_known_answer():
    # a coordinate moving 0.1 m per frame sits (W-1)/2 * 0.1 m ahead of its trailing window mean
    clip = toy_clip(0, n_frames=30)
    p = np.zeros_like(clip.positions)
    p[:, 0, 0] = 0.1 * np.arange(30)
    clip = Clip("line", p, clip.skeleton, clip.fps)
    scale = window_scale([clip], 8, floor=0.005)
    assert scale[0] == pytest.approx(0.35) and np.all(scale[1:] == 0.005)
    with pytest.raises(MocapbenchError, match="no training clip has 64 frames"):
        window_scale([clip], 64, floor=0.005)


# -- training and checkpoints -----------------------------------------------------------
def test_validation_loss_goes_down_and_the_schedule_is_followed():
    m = tiny(iterations=60, val_every=20, lr_step=30, lr=0.003).fit(TRAIN, VAL, noise="paper", seed=0)
    hist = m.meta_["training"]["history"]
    assert [h["iteration"] for h in hist] == [0, 20, 40, 60]
    # each entry records the rate of the step that ended at it: steps 0-29 at lr, 30-59 halved
    assert [h["lr"] for h in hist[1:]] == pytest.approx([0.003, 0.0015, 0.0015])
    assert hist[-1]["val_loss"] < hist[0]["val_loss"]
    times = [h["wall_time_s"] for h in hist]  # the learning curve's x: training time so far
    assert times == sorted(times) and times[-1] <= m.meta_["training"]["wall_time_s"]


def test_checkpoint_round_trip_names_its_method_and_keeps_its_architecture(tmp_path):
    out = tmp_path / "s.pt"
    m = tiny("smoothnet-causal-16", window=8).train_model(TRAIN, VAL, noise="paper", out=out, dataset="toy")
    loaded = from_checkpoint(out)
    assert isinstance(loaded, SmoothNetMethod) and (loaded.window, loaded.hidden, loaded.causal) == (8, 16, True)
    assert same_weights(weights(loaded), weights(m))
    _, noisy, mask = toy_sample(0)
    np.testing.assert_array_equal(loaded.denoise(noisy, mask, toy_skeleton(), FPS),
                                  m.denoise(noisy, mask, toy_skeleton(), FPS))
    # a method registered with another window takes the checkpoint's
    other = create_method("smoothnet-causal-32", checkpoint=str(out)).fit([])
    assert (other.window, other.hidden) == (8, 16) and same_weights(weights(other), weights(m))
    with pytest.raises(MocapbenchError, match="holds a SmoothNetMethod model, not a GRUMethod"):
        create_method("gru-1x512", checkpoint=str(out)).fit([])
    info = loaded.training_info()
    assert info["iterations_done"] == TINY["iterations"] and info["paper_iterations"] is None
    assert info["note"].startswith("12 iterations (lr decay every 6), CPU (1 thread), ") and info["threads"] == 1
    assert info["note"].endswith("8-frame windows, trained on paper noise")


def test_resolve_checkpoint_names_the_method_and_the_parameter_that_disagrees(tmp_path):
    out = tmp_path / "s.pt"
    tiny("smoothnet-16", window=8).train_model(TRAIN, VAL, noise="paper", out=out)
    assert resolve_checkpoint(out) == ("smoothnet-8", {"checkpoint": str(out)})  # centred, window 8
    name, params = resolve_checkpoint(out, "smoothnet-32", {"device": "cpu", "hidden": 16})
    assert (name, params) == ("smoothnet-32", {"device": "cpu", "hidden": 16, "checkpoint": str(out)})
    with pytest.raises(ParameterError, match=r"hidden=32 \(the checkpoint has 16\), window=4 \(the checkpoint has 8\)"):
        resolve_checkpoint(out, "smoothnet-8", {"hidden": 32, "window": 4})
    with pytest.raises(ParameterError, match=r"smoothnet-8\.blocks=3 \(the checkpoint has 1\)"):
        resolve_checkpoint(out, "smoothnet-8+ik", {"smoothnet-8.blocks": 3})
    with pytest.raises(ParameterError, match="'kalman' has no stage that serves one"):
        resolve_checkpoint(out, "kalman")


def test_resume_after_interruption_matches_uninterrupted_run(tmp_path):
    straight = tiny(iterations=16).fit(TRAIN, VAL, noise="paper", seed=2)

    def interrupt(iteration):
        if iteration == 7:
            raise KeyboardInterrupt

    out = tmp_path / "run.pt"
    with pytest.raises(KeyboardInterrupt):
        tiny(iterations=16).train_model(TRAIN, VAL, noise="paper", seed=2, out=out, on_step=interrupt)
    assert from_checkpoint(out).meta_["training"]["iterations_done"] == 7
    resumed = tiny(iterations=16).train_model(TRAIN, VAL, noise="paper", seed=2, out=out, resume=True)
    assert same_weights(weights(resumed), weights(straight))
    assert curve(resumed) == curve(straight)


def test_default_training_noise_is_train_mix():
    m = tiny(iterations=2).fit(TRAIN, VAL, seed=0)
    assert m.meta_["noise"]["class"].endswith("TrainingMix") and m.training_info()["noise"] == "train-mix"


# -- the commands ------------------------------------------------------------------
class _ToyData(Dataset):
    name = "test-smoothnet-toy"

    def clip_names(self):
        return [f"toy{i}" for i in range(8)]

    def load_clip(self, name):
        return toy_clip(int(name[3:]), n_frames=60, name=name)


DATASETS.register("test-smoothnet-toy", _ToyData, overwrite=True)


def test_cli_trains_and_evaluates_a_checkpoint_without_naming_the_method(tmp_path, capsys):
    from mocapbench.cli import main

    out = tmp_path / "s.pt"
    argv = ["train", "smoothnet-causal-8", "-p", "hidden=16", "-p", "res_hidden=8", "-p", "blocks=1",
            "-p", "batch=4", "-p", "val_every=3", "--dataset", "test-smoothnet-toy", "--device", "cpu", "-q",
            "--iterations", "3", "--noise", "paper", "--out", str(out)]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["iterations"] == 3
    evaluate = ["evaluate", "--checkpoint", str(out), "--dataset", "test-smoothnet-toy", "--limit", "1", "--json"]
    assert main(evaluate) == 0
    bare = json.loads(capsys.readouterr().out)
    assert main(evaluate + ["--method", "smoothnet-causal-64"]) == 0  # its window is the checkpoint's
    named = json.loads(capsys.readouterr().out)
    assert bare["mean"] == named["mean"] and bare["mean"]["mse"] > 0
    assert main(evaluate + ["--method", "smoothnet-causal-8", "-p", "hidden=512"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "hidden=512 (the checkpoint has 16)" in err


def test_leaderboard_keys_a_checkpoint_by_its_content_not_its_path(tmp_path):
    import shutil

    from mocapbench.leaderboard import Config, plan

    first = tmp_path / "a.pt"
    tiny(iterations=2).train_model(TRAIN, VAL, noise="paper", out=first)
    moved = shutil.copy(first, tmp_path / "b.pt")
    retrained = tmp_path / "c.pt"
    tiny(iterations=3).train_model(TRAIN, VAL, noise="paper", out=retrained)

    def fit_keys(path):
        cfg = Config(datasets=["test-smoothnet-toy"], methods=["smoothnet-causal-8"], seeds=1,
                     params={"smoothnet-causal-8": {"checkpoint": str(path)}})
        return {f["key"] for f in plan(cfg, str(tmp_path / "cache"))[0] if f["method"] == "smoothnet-causal-8"}

    assert fit_keys(first) == fit_keys(moved) and fit_keys(first).isdisjoint(fit_keys(retrained))
