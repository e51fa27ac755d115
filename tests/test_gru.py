"""The GRU denoisers: registry, conformance, training pipeline, checkpoints, streaming, CLI.

Networks here are a few units trained a few iterations on toy clips: they test the
pipeline, not the thesis's results.
"""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the learned methods need the 'learned' extra")

from mocapbench.datasets.registry import DATASETS, Dataset
from mocapbench.datasets.skeleton import Skeleton
from mocapbench.errors import InputError, MocapbenchError
from mocapbench.methods import create_method, is_causal, list_methods
from mocapbench.methods import _gru_train as tr
from mocapbench.methods.conformance import FPS, check_method, toy_clip, toy_sample, toy_skeleton
from mocapbench.methods.gru import GRUMethod, from_checkpoint
from mocapbench.noise import NOISE, NoiseModel, NoisySample

SWEEP = [f"gru-{l}x{h}" for l in (1, 2, 3) for h in (512, 1024, 2048)]
TINY = GRUMethod.conformance_params()
TRAIN = [toy_clip(s, name=f"train{s}") for s in range(3)]
VAL = [toy_clip(10, name="val0")]


def tiny(name="gru-1x512", **params):
    return create_method(name, **{**TINY, **params})


def weights(method):
    return {k: v.clone() for k, v in method.net_.state_dict().items()}


def same_weights(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def curve(method):
    """The training history without its wall times (which no two runs share)."""
    return [{k: v for k, v in h.items() if k != "wall_time_s"} for h in method.meta_["training"]["history"]]


class JitterNoise(NoiseModel):
    """A stand-in noise model without ``batch``: Gaussian jitter on joint 1, joint 2 unobserved
    on even frames (zeros), everything else clean."""

    def __init__(self, std=0.05):
        self.std = std

    def __call__(self, clean, skeleton, fps, rng):
        noisy = np.array(clean, dtype=float)
        noisy[:, 1] += rng.normal(0, self.std, noisy[:, 1].shape)
        mask = np.ones(noisy.shape[:2], dtype=bool)
        mask[::2, 2] = False
        noisy[~mask] = 0.0
        return NoisySample(np.array(clean, dtype=float), noisy, mask)


@pytest.fixture(autouse=True, scope="module")
def _paper_noise():
    if "paper" not in NOISE:
        pytest.skip("the shared 'paper' noise model is not registered")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


# -- registry -----------------------------------------------------------------
def test_gru_module_does_not_import_torch():
    code = ("import sys, mocapbench.methods.gru as g; "
            "print('torch' in sys.modules, len([n for n in g.__dict__ if n.startswith('GRU')]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "1"]
    code = ("import sys; from mocapbench.cli import main; main(['list', 'methods', 'gru-*']); "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[-1] == "False" and "gru-3x2048" in out


def test_sweep_variants_registered_with_paper_defaults():
    assert list_methods("gru-[123]x*") == sorted(SWEEP)
    for name in SWEEP:
        m = create_method(name)
        layers, hidden = (int(v) for v in name[4:].split("x"))
        assert (m.layers, m.hidden) == (layers, hidden) and m.causal and is_causal(name) and m.needs_fit
        assert (m.iterations, m.batch, m.lr, m.lr_decay, m.lr_step, m.window) == (60_000, 128, 0.01, 0.8, 6_000, 30)
    assert not is_causal("bigru-2x512") and not create_method("bigru-2x512").causal
    assert create_method("gru-gated-1x256").gated and create_method("gru-mask-1x512").mask_input
    assert not any(create_method(n).stateful for n in SWEEP + ["gru-gated-1x256"])
    long = create_method("gru-gated-long-1x256")
    assert long.stateful and long.gated and long.mask_input and long.causal and long.window == 30
    offline = create_method("bigru-gated-long-1x256")
    assert (offline.bidirectional, offline.gated, offline.window, offline.batch, offline.stateful) == (True, True, 120, 32, False)
    assert not is_causal("bigru-gated-long-1x256") and is_causal("gru-gated-long-1x256")
    assert create_method("gru-2x1024", lr=0.001, iterations=5).get_params()["lr"] == 0.001


@pytest.mark.parametrize("name", ["gru-1x512", "gru-mask-1x512", "bigru-2x512", "gru-gated-1x256",
                                  "gru-gated-long-1x256", "bigru-gated-long-1x256"])
def test_conformance(name):
    check_method(name)


def test_bad_parameters_are_input_errors():
    with pytest.raises(InputError, match="batch"):
        tiny(batch=0).fit(TRAIN, VAL)
    with pytest.raises(MocapbenchError, match="not trained"):
        tiny().denoise(*toy_sample(0)[1:], toy_skeleton(), FPS)


# -- pieces of the training pipeline --------------------------------------------
def test_eq4_loss_known_answer():
    clean = torch.zeros(1, 2, 2, 3)
    est = clean.clone()
    est[0, 0, 1, 2] = 1.0  # frame 0: squared error 1
    est[0, 1, 0, 0] = 2.0  # frame 1: squared error 4
    assert float(tr.eq4_loss(est, clean)) == pytest.approx((1 + 4) / 2)


def test_log_loss_known_answer_and_relative_gradient():
    clean = torch.zeros(2, 2, 1, 3)
    est = clean.clone()
    est[0, 0, 0, 0] = 1.0  # window 0: frame errors 1 and 0, eq. 4 of 0.5
    est[1, :, 0, 1] = 3.0  # window 1: frame errors 9 and 9, eq. 4 of 9
    f = tr.LOG_FLOOR
    assert float(tr.estimate_loss(est, clean, "eq4")) == float(tr.eq4_loss(est, clean))
    want = (np.log(0.5 + f) + np.log(9 + f)) / 2
    assert float(tr.estimate_loss(est, clean, "log")) == pytest.approx(want, rel=1e-6)
    # Each window's gradient is its eq. 4 gradient over its own error: scaling one window's
    # deviation by c leaves the other's gradient alone and scales its own by about 1/c.
    est.requires_grad_(True)
    tr.estimate_loss(est, clean, "log").backward()
    g = est.grad.clone()
    assert float(g[0, 0, 0, 0]) == pytest.approx(2 * 1.0 / (2 * 2 * (0.5 + f)), rel=1e-6)
    assert float(g[1, 0, 0, 1]) == pytest.approx(2 * 3.0 / (2 * 2 * (9 + f)), rel=1e-6)
    scaled = (est.detach() * torch.tensor([10.0, 1.0]).view(2, 1, 1, 1)).requires_grad_(True)
    tr.estimate_loss(scaled, clean, "log").backward()
    assert torch.allclose(scaled.grad[1], g[1])
    assert float(scaled.grad[0, 0, 0, 0]) == pytest.approx(2 * 10.0 / (2 * 2 * (50 + f)), rel=1e-6)
    with pytest.raises(MocapbenchError, match="unknown training loss"):
        tr.estimate_loss(est, clean, "l1")


def test_velocity_loss_known_answer():
    clean = torch.zeros(1, 3, 1, 3)
    est = clean.clone()
    est[0, 1, 0, 0] = 1.0  # the motion 0 -> 1 -> 0 against none: differences +1 and -1
    assert float(tr.velocity_loss(est, clean)) == pytest.approx((1 + 1) / 2)
    est[0, :, 0, 1] = 5.0  # a constant offset moves nothing
    assert float(tr.velocity_loss(est, clean)) == pytest.approx(1.0)


def test_corruption_labels():
    clean = np.zeros((2, 3, 3))
    noisy = clean.copy()
    noisy[0, 1, 2] = 0.5
    mask = np.ones((2, 3), dtype=bool)
    mask[1, 0] = False
    np.testing.assert_array_equal(tr.corruption_labels(clean, noisy, mask), [[0, 1, 0], [1, 0, 0]])
    np.testing.assert_array_equal(tr.corruption_labels(clean, noisy, mask, tol=0.6), [[0, 0, 0], [1, 0, 0]])


def test_windows_stay_inside_clips():
    a, b = toy_clip(0, n_frames=5, name="a"), toy_clip(1, n_frames=3, name="b")
    short = toy_clip(2, n_frames=2, name="short")
    sampler = tr.WindowSampler([a, short, b], window=3)
    np.testing.assert_array_equal(sampler.starts, [0, 1, 2, 5])  # 3 windows in a, 1 in b, none in short
    batch = sampler.draw(np.random.default_rng(0), 50)
    windows = [a.positions[i:i + 3] for i in range(3)] + [b.positions]
    assert batch.shape == (50, 3, 9, 3)
    assert all(any(np.array_equal(w, x) for x in windows) for w in batch)
    with pytest.raises(MocapbenchError, match="no training clip has 30 frames"):
        tr.WindowSampler([short], window=30)


def test_normalisation_from_training_frames():
    mean, std = tr.normalisation(TRAIN, std_floor=0.01)
    frames = np.concatenate([c.positions for c in TRAIN]).reshape(-1, 27)
    np.testing.assert_allclose(mean, frames.mean(0))
    np.testing.assert_allclose(std, np.maximum(frames.std(0), 0.01))
    assert std[0] == 0.01 < frames.std(0).max()  # the root's x displacement barely moves: floored


def test_noise_without_batch_is_applied_per_window():
    clean = np.stack([c.positions[:16] for c in TRAIN])
    got = tr.corrupt_batch(JitterNoise(), clean, toy_skeleton(), FPS, np.random.default_rng(3))
    rng = np.random.default_rng(3)
    want = [JitterNoise()(w, toy_skeleton(), FPS, rng) for w in clean]
    np.testing.assert_array_equal(got.noisy, np.stack([w.noisy for w in want]))
    assert got.mask.shape == (3, 16, 9)


# -- training ---------------------------------------------------------------------
def test_loss_goes_down_and_schedule_is_followed():
    m = tiny(hidden=32, iterations=60, batch=16, lr=0.02, lr_step=20, lr_decay=0.5, val_every=20)
    m.fit(TRAIN, VAL, noise="paper", seed=0)
    hist = m.meta_["training"]["history"]
    assert [h["iteration"] for h in hist] == [0, 20, 40, 60]
    assert [h["lr"] for h in hist] == [0.02, 0.02, 0.01, 0.005]
    assert hist[-1]["val_loss"] < 0.5 * hist[0]["val_loss"], hist
    assert hist[-1]["train_loss"] < hist[1]["train_loss"], hist


def test_same_seed_same_weights_on_cpu():
    a = tiny().fit(TRAIN, VAL, noise=JitterNoise(), seed=4)
    b = tiny().fit(TRAIN, VAL, noise=JitterNoise(), seed=4)
    c = tiny().fit(TRAIN, VAL, noise=JitterNoise(), seed=5)
    assert same_weights(weights(a), weights(b))
    assert not same_weights(weights(a), weights(c))
    assert same_weights(weights(tiny(seed=5).fit(TRAIN, VAL, noise=JitterNoise(), seed=4)), weights(c))


def test_checkpoint_round_trip(tmp_path):
    out = tmp_path / "m.pt"
    m = tiny("gru-gated-1x256").train_model(TRAIN, VAL, out=out, dataset="toy")
    meta = json.loads(json.dumps(m.meta_))  # plain data all the way down
    loaded = from_checkpoint(out)
    assert loaded.gated and loaded.hidden == 8 and same_weights(weights(loaded), weights(m))
    _, noisy, mask = toy_sample(0)
    np.testing.assert_array_equal(loaded.denoise(noisy, mask, toy_skeleton(), FPS),
                                  m.denoise(noisy, mask, toy_skeleton(), FPS))
    t = meta["training"]
    assert (t["iterations_done"], t["complete"], meta["device"]) == (TINY["iterations"], True, "cpu")
    assert t["wall_time_s"] > 0 and meta["skeleton"]["fingerprint"] == toy_skeleton().fingerprint()
    assert meta["data"]["dataset"] == "toy" and meta["data"]["train"] == ["train0", "train1", "train2"]
    np.testing.assert_allclose(loaded.net_.mean.numpy(), tr.normalisation(TRAIN, 0.01)[0], rtol=1e-6)
    # The checkpoint parameter loads instead of training; the checkpoint's architecture wins
    # over the method's registered one.
    same = tiny("gru-gated-1x256", checkpoint=str(out)).fit([], noise="paper")
    assert same_weights(weights(same), weights(m))
    other = create_method("gru-1x512", checkpoint=str(out)).fit(TRAIN)
    assert (other.hidden, other.gated, other.mask_input) == (8, True, True)
    assert same_weights(weights(other), weights(m))
    with pytest.raises(MocapbenchError, match="holds a GRUMethod model, not a SmoothNetMethod"):
        create_method("smoothnet-8", checkpoint=str(out)).fit(TRAIN)


def test_resume_after_interruption_matches_uninterrupted_run(tmp_path):
    straight = tiny(iterations=20).fit(TRAIN, VAL, seed=1)

    def interrupt(iteration):  # Ctrl-C as a user presses it: a SIGINT to this process
        if iteration == 11:
            os.kill(os.getpid(), signal.SIGINT)

    out = tmp_path / "run.pt"
    with pytest.raises(KeyboardInterrupt):
        tiny(iterations=20).train_model(TRAIN, VAL, seed=1, out=out, on_step=interrupt)
    stopped = from_checkpoint(out).meta_["training"]
    assert (stopped["iterations_done"], stopped["complete"]) == (11, False)
    resumed = tiny(iterations=20).train_model(TRAIN, VAL, seed=1, out=out, resume=True)
    assert resumed.meta_["training"]["iterations_done"] == 20
    assert same_weights(weights(resumed), weights(straight))
    assert curve(resumed) == curve(straight)
    with pytest.raises(MocapbenchError, match="cannot resume.*training"):
        tiny(iterations=20, lr=0.5).train_model(TRAIN, VAL, seed=1, out=out, resume=True)


@pytest.mark.parametrize("extra", [{"stateful": True}, {"h0_std": 0.3}, {"stateful": True, "h0_std": 0.3}])
def test_stateful_and_h0_noise_runs_resume_exactly(tmp_path, extra):
    """A stateful run's checkpoint carries its lanes and hidden state, so resuming is exact."""
    straight = tiny("gru-gated-1x256", iterations=20, **extra).fit(TRAIN, VAL, seed=1)

    def interrupt(iteration):
        if iteration == 11:
            os.kill(os.getpid(), signal.SIGINT)

    out = tmp_path / "run.pt"
    with pytest.raises(KeyboardInterrupt):
        tiny("gru-gated-1x256", iterations=20, **extra).train_model(TRAIN, VAL, seed=1, out=out, on_step=interrupt)
    payload = torch.load(out, weights_only=True)
    assert ("hidden" in payload.get("state", {})) == bool(extra.get("stateful"))
    resumed = tiny("gru-gated-1x256", iterations=20, **extra).train_model(TRAIN, VAL, seed=1, out=out, resume=True)
    assert same_weights(weights(resumed), weights(straight))
    assert curve(resumed) == curve(straight)
    plain = tiny("gru-gated-1x256", iterations=20).fit(TRAIN, VAL, seed=1)
    assert not same_weights(weights(plain), weights(straight))


def test_new_parameters_keep_old_hashes_at_their_defaults():
    default = tiny().identity(TRAIN, VAL)
    assert not {"stateful", "h0_std", "vel_weight", "loss"} & set(default["training"])
    for extra in ({"stateful": True}, {"h0_std": 0.1}, {"vel_weight": 0.5}, {"loss": "log"}):
        ident = tiny(**extra).identity(TRAIN, VAL)
        assert ident["resume_hash"] != default["resume_hash"] and ident["training"].items() >= extra.items()
    with pytest.raises(InputError, match="bidirectional GRU cannot be trained statefully"):
        tiny("bigru-2x512", stateful=True).fit(TRAIN, VAL)
    with pytest.raises(InputError, match="h0_std"):
        tiny(h0_std=-1.0).fit(TRAIN, VAL)


# -- stateful training ---------------------------------------------------------------
def _whole(clip, seed, noise=None):
    return (noise or JitterNoise())(clip.positions, toy_skeleton(), FPS, np.random.default_rng(seed))


def test_clip_sampler_plays_each_clip_from_its_first_frame():
    a, b = toy_clip(0, n_frames=7, name="a"), toy_clip(1, n_frames=4, name="b")
    sampler = tr.ClipSampler([a, toy_clip(2, n_frames=2, name="short"), b], window=3)
    assert [c.name for c in sampler.clips] == ["a", "b"]
    np.testing.assert_allclose(sampler.weights, [6 / 9, 3 / 9])  # usable frames: 6 of a, 3 of b
    rng = np.random.default_rng(0)
    first, fresh = sampler.batch(rng, 6, JitterNoise(), toy_skeleton(), FPS)
    assert fresh.all() and first.noisy.shape == (6, 3, 9, 3) and (sampler.pos == 3).all()
    lanes = sampler.state()
    on_a = np.array(lanes["clip"]) == 0
    assert 0 < on_a.sum() < 6  # both clips drawn (seeded: this holds for rng seed 0)
    for lane in range(6):  # each lane: the first window of its clip, corrupted whole from its seed
        whole = _whole(sampler.clips[lanes["clip"][lane]], lanes["seed"][lane])
        np.testing.assert_array_equal(first.noisy[lane], whole.noisy[:3])
        np.testing.assert_array_equal(first.clean[lane], whole.clean[:3])
    other = tr.ClipSampler([a, b], window=3)
    other.restore(json.loads(json.dumps(lanes)))  # lanes are plain data
    again = np.random.default_rng(0)
    again.bit_generator.state = rng.bit_generator.state
    second, fresh = sampler.batch(rng, 6, JitterNoise(), toy_skeleton(), FPS)
    resumed, fresh_resumed = other.batch(again, 6, JitterNoise(), toy_skeleton(), FPS)
    np.testing.assert_array_equal(resumed.noisy, second.noisy)
    np.testing.assert_array_equal(fresh_resumed, fresh)
    # Lanes on a (7 frames) go on with frames 3..5, the mask pattern of the whole clip included;
    # lanes on b (4 frames: 1 left) start a new clip.
    np.testing.assert_array_equal(fresh, ~on_a)
    for lane in np.flatnonzero(on_a):
        whole = _whole(a, lanes["seed"][lane])
        np.testing.assert_array_equal(second.noisy[lane], whole.noisy[3:6])
        np.testing.assert_array_equal(second.mask[lane], whole.mask[3:6])
    assert (sampler.pos == 6).sum() == on_a.sum() and (sampler.pos[~on_a] == 3).all()


def test_initial_state_carries_lanes_and_zeroes_fresh_ones():
    net = tiny().initialise(toy_skeleton(), FPS).net_
    carried = torch.ones(1, 3, 8)
    fresh = np.array([True, False, True])
    h = tr.initial_state(net, 3, carried, fresh, 0.0, np.random.default_rng(0), "cpu")
    np.testing.assert_array_equal(h[0, :, 0].numpy(), [0.0, 1.0, 0.0])
    assert carried.eq(1).all()  # not modified in place
    assert tr.initial_state(net, 3, None, None, 0.0, np.random.default_rng(0), "cpu") is None
    noisy = tr.initial_state(net, 3, carried, fresh, 5.0, np.random.default_rng(0), "cpu")
    assert noisy[:, 1].eq(1).all() and noisy.abs().max() == 1.0  # clipped to the GRU's range
    want = np.clip(5.0 * np.random.default_rng(0).standard_normal((1, 2, 8)), -1, 1)
    np.testing.assert_allclose(noisy[:, [0, 2]].numpy(), want, rtol=1e-6)
    assert tr.initial_state(net, 3, None, None, 5.0, np.random.default_rng(0), "cpu").shape == (1, 3, 8)


def test_stateful_training_carries_the_state_a_whole_clip_run_reaches():
    """With the weights held (lr 0), the hidden state a stateful run ends with is, lane by
    lane, the state the network reaches running its clip from frame 0 to where the lane is."""
    m = tiny(stateful=True).initialise(toy_skeleton(), FPS, seed=2)
    net = m.net_.train()
    cfg = tr.TrainConfig(iterations=9, batch=4, lr=0.0, lr_decay=1.0, lr_step=100, window=16,
                         clip_grad=None, bce_weight=0.0, corrupt_tol=0.0, val_every=100,
                         checkpoint_every=100, stateful=True)
    sampler = tr.ClipSampler(TRAIN, window=16)
    state = tr.train_loop(net, torch.optim.Adam(net.parameters(), lr=0.0), cfg, sampler, JitterNoise(),
                          toy_skeleton(), FPS, np.random.default_rng(1), tr.TrainState(), [], "cpu",
                          progress=False)
    lanes = state.lanes
    assert lanes["pos"] == [16 * 2] * 4  # 120 frames = 7 windows a clip: the 8th batch starts anew
    for lane in range(4):
        whole = _whole(sampler.clips[lanes["clip"][lane]], lanes["seed"][lane])
        pos = lanes["pos"][lane]
        x = torch.as_tensor(whole.noisy[:pos], dtype=torch.float32)[None]
        with torch.no_grad():
            _, _, h = net(x, torch.as_tensor(whole.mask[:pos])[None])
        np.testing.assert_allclose(state.hidden[:, lane].numpy(), h[:, 0].numpy(), atol=1e-5)


# -- what the leaderboard reports ---------------------------------------------------------
def test_training_info_and_its_note(tmp_path):
    out = tmp_path / "m.pt"
    m = tiny(iterations=20, lr_step=2).train_model(TRAIN, VAL, out=out, dataset="toy")
    info = m.training_info()
    assert json.loads(json.dumps(info)) == info
    assert (info["iterations_done"], info["paper_iterations"], info["batch"], info["window"]) == (20, 60_000, 8, 16)
    assert (info["device"], info["dataset"], info["split"], info["noise"]) == ("cpu", "toy", {"train": 3, "validation": 1}, "paper")
    assert info["wall_time_s"] == m.meta_["training"]["wall_time_s"] > 0
    assert info["note"] == (f"20 of the paper's 60,000 iterations (lr schedule compressed to match), CPU (1 thread), "
                            f"{info['wall_time_s']:.1f} s, 16-frame windows, trained on paper noise")
    loaded = from_checkpoint(out).training_info()
    assert loaded == {**info, "checkpoint": str(out)}
    m.meta_["training"]["iterations_done"] = 60_000  # the paper's budget: nothing to footnote
    assert m.training_info()["note"] is None
    jitter = tiny(iterations=3, lr_step=7).fit(TRAIN, VAL, noise=JitterNoise(std=0.02)).training_info()
    assert jitter["noise"] == "JitterNoise(std=0.02)" and "(lr decay every 7)" in jitter["note"]


def test_budget_note_in_words():
    from mocapbench.methods.gru import _budget_note

    info = {"iterations_done": 2_000, "lr_step": 200, "device": "cpu", "wall_time_s": 692.0,
            "window": 30, "noise": "paper"}
    assert _budget_note(info) == "2,000 of the paper's 60,000 iterations (lr schedule compressed to match), CPU, 11.5 min, trained on paper noise"
    gpu = {**info, "lr_step": 6_000, "device": "cuda:0", "device_name": "NVIDIA H100", "wall_time_s": 9_000.0,
           "window": 120, "stateful": True}
    assert _budget_note(gpu) == ("2,000 of the paper's 60,000 iterations, GPU (NVIDIA H100), 2.5 h, "
                                 "120-frame windows, state carried along clips, trained on paper noise")


def test_leaderboard_records_and_footnotes_the_training(tmp_path):
    from mocapbench import leaderboard, tables

    ckpt = tmp_path / "m.pt"
    tiny(iterations=6).train_model(_ToyData().clips("train"), _ToyData().clips("validation"), out=ckpt,
                                   dataset="test-gru-toy")
    cfg = leaderboard.Config(datasets=["test-gru-toy"], noise=["paper", "jitter"], methods=["gru-1x512"],
                             seeds=1, params={"gru-1x512": {"checkpoint": str(ckpt), "hidden": 8, "device": "cpu"}})
    results = leaderboard.run(cfg, str(tmp_path / "cache"), executor="serial", progress=False)
    gru = [r for r in results.records if r.method == "gru-1x512"]
    assert [r.noise for r in gru] == ["paper", "jitter"]
    for r in gru:  # the fit loads the checkpoint whatever the noise: its record says so
        assert r.training["noise"] == "paper" and r.training["iterations_done"] == 6
        assert r.training["note"].endswith("trained on paper noise")
    text = tables.markdown(results)
    assert "| gru-1x512 ¹ |" in text and f"- gru-1x512: {gru[0].training['note']}" in text


ROOT = Path(__file__).resolve().parents[1]
GRU_LEADERBOARD = ROOT / "bench" / "gru_leaderboard.toml"


def _committed():
    from mocapbench.leaderboard import Config

    cfg = Config.from_toml(GRU_LEADERBOARD)
    return cfg, {n: p for n, p in cfg.params.items() if "checkpoint" in p}


def test_gru_leaderboard_serves_the_committed_checkpoints():
    from mocapbench.leaderboard import Config

    cfg, learned = _committed()
    assert cfg.datasets == ["bandai-namco-1"]
    assert cfg.test_conditions() == Config.from_toml(ROOT / "bench" / "leaderboard.toml").test_conditions()
    assert {"gru-1x512", "gru-gated-long-1x256", "bigru-gated-long-1x256"} <= set(learned) <= set(cfg.method_names())
    for name, params in learned.items():
        path = ROOT / params["checkpoint"]
        assert not Path(params["checkpoint"]).is_absolute() and path.is_file()
        assert path.stat().st_size <= 4_200_000, f"{path} is {path.stat().st_size} bytes"
        create_method(name, **params)  # a chain hands the checkpoint to its GRU stage
        gru = name.split("+")[0]  # the stage that loads it
        m = create_method(gru, **{**params, "checkpoint": str(path), "device": "cpu"}).fit([])
        info = m.training_info()
        # the older offline network was trained on paper noise alone (the file says so)
        noise = "paper" if gru == "bigru-gated-long-1x256" else "train-mix"
        assert (info["dataset"], info["noise"], info["split"]) == ("bandai-namco-1", noise, {"train": 122, "validation": 17})
        assert info["note"].endswith(f"trained on {noise} noise")
        assert torch.load(path, weights_only=True)["optimizer"] == {}  # a serving copy


def test_committed_leaderboard_gives_every_learned_row_the_same_budget():
    from mocapbench.leaderboard import Config

    cfg = Config.from_toml(ROOT / "bench" / "leaderboard.toml")
    learned = {n: p["checkpoint"] for n, p in cfg.params.items() if "checkpoint" in p}
    assert {"gru-1x512", "gru-gated-long-1x256", "smoothnet-causal-32", "smoothnet-32", "hybrid-causal",
            "hybrid"} <= set(learned)
    for name, path in learned.items():
        info = from_checkpoint(ROOT / path, device="cpu").training_info()
        assert info["noise"] == cfg.training_noise == "train-mix", name
        assert (info["device"], info["threads"]) == ("cpu", 1), name
        assert 0.9 * 600 <= info["wall_time_s"] <= 600, name  # ten minutes of this CPU each


@pytest.mark.data
def test_committed_checkpoints_never_saw_a_test_clip(data_root):
    from mocapbench.datasets.registry import load_dataset

    ds = load_dataset("bandai-namco-1")
    _, learned = _committed()
    for name, params in learned.items():
        m = from_checkpoint(ROOT / params["checkpoint"], device="cpu")
        assert m.meta_["data"]["train"] == ds.split()["train"]
        assert m.meta_["data"]["validation"] == ds.split()["validation"]
        assert m.meta_["skeleton"]["fingerprint"] == ds.skeleton.fingerprint()


# -- checkpoints are data ----------------------------------------------------------
class _Payload:
    """An object that creates a file when unpickled."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def test_checkpoint_with_pickled_object_is_refused(tmp_path):
    out = tmp_path / "m.pt"
    tiny().train_model(TRAIN, VAL, out=out)
    payload = torch.load(out, weights_only=True)
    marker = tmp_path / "ran"
    payload["extra"] = _Payload(marker)
    torch.save(payload, out)
    with pytest.raises(MocapbenchError, match="refused to load"):
        from_checkpoint(out)
    assert not marker.exists()
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(MocapbenchError, match="not a readable checkpoint"):
        from_checkpoint(tmp_path / "junk.pt")


def test_other_skeleton_or_fps_is_refused(tmp_path):
    out = tmp_path / "m.pt"
    tiny().train_model(TRAIN, VAL, out=out)
    m = from_checkpoint(out)
    skel = toy_skeleton()
    renamed = Skeleton(("Pelvis",) + skel.names[1:], skel.parents, skel.offsets, root=0)
    _, noisy, mask = toy_sample(0)
    with pytest.raises(MocapbenchError, match="trained on skeleton .* asked to denoise skeleton"):
        m.denoise(noisy, mask, renamed, FPS)
    with pytest.raises(MocapbenchError, match="trained on skeleton"):
        m.stream(renamed)
    with pytest.raises(MocapbenchError, match="trained at 30 fps, asked to denoise 120 fps"):
        m.denoise(noisy, mask, skel, 120.0)


# -- inference --------------------------------------------------------------------
@pytest.mark.parametrize("name, layers", [("gru-1x512", 2), ("gru-mask-1x512", 1), ("gru-gated-1x256", 1)])
def test_streaming_matches_whole_clip(name, layers):
    m = tiny(name, layers=layers).fit(TRAIN, VAL)
    _, noisy, mask = toy_sample(5)
    whole = m.denoise(noisy, mask, toy_skeleton(), FPS)
    stream = m.stream(toy_skeleton(), FPS)
    frames = np.stack([stream.step(noisy[t], mask[t]) for t in range(len(noisy))])
    np.testing.assert_allclose(frames, whole, atol=1e-5, rtol=0)
    assert np.abs(whole - noisy).max() > 1e-3  # it does something
    stream.reset()
    np.testing.assert_allclose(stream.step(noisy[0], mask[0]), whole[0], atol=1e-5, rtol=0)


def test_bidirectional_cannot_stream():
    m = tiny("bigru-2x512").fit(TRAIN, VAL)
    with pytest.raises(MocapbenchError, match="cannot stream"):
        m.stream()


def test_gate_passes_clean_observations_through():
    m = create_method("gru-gated-1x256", hidden=8, device="cpu").initialise(toy_skeleton(), FPS)
    net = m.net_
    _, noisy, mask = toy_sample(6)
    with torch.no_grad():
        torch.nn.init.normal_(net.head.weight, std=0.5)
        net.mean.copy_(torch.arange(27.0) / 10)
        net.std.fill_(2.0)
        net.gate.weight.zero_()
        net.gate.bias.fill_(-60.0)  # every observation judged clean
        clean_judged = m.denoise(noisy, mask, toy_skeleton(), FPS)
        net.gate.bias.fill_(60.0)  # every observation judged corrupted
        corrupt_judged = m.denoise(noisy, mask, toy_skeleton(), FPS)
        x = torch.as_tensor(np.where(mask[..., None], noisy, 0.0), dtype=torch.float32)
        z = (x.reshape(1, -1, 27) - net.mean) / net.std
        z = torch.cat([z, torch.as_tensor(mask, dtype=torch.float32)[None]], -1)
        correction = (net.head(net.gru(z)[0]) * net.std)[0].reshape(-1, 9, 3).double().numpy()
    mean = np.arange(27.0).reshape(9, 3) / 10
    np.testing.assert_allclose(clean_judged[mask], noisy[mask], atol=1e-6)
    np.testing.assert_allclose(clean_judged[~mask], (mean + correction)[~mask], atol=1e-5)
    np.testing.assert_allclose(corrupt_judged, np.where(mask[..., None], noisy, mean) + correction, atol=1e-5)


def test_device_resolution():
    want = "cuda" if torch.cuda.is_available() else "cpu"
    assert tr.resolve_device("auto").type == want and tr.resolve_device("cpu").type == "cpu"
    if not torch.cuda.is_available():
        with pytest.raises(MocapbenchError, match="no CUDA"):
            tr.resolve_device("cuda")
    with pytest.raises(MocapbenchError, match="unknown device"):
        tr.resolve_device("abacus")


# -- CLI ---------------------------------------------------------------------------
class _ToyData(Dataset):
    name = "test-gru-toy"

    def clip_names(self):
        return [f"toy{i}" for i in range(8)]

    def load_clip(self, name):
        return toy_clip(int(name[3:]), n_frames=60, name=name)


DATASETS.register("test-gru-toy", _ToyData, overwrite=True)
CLI_TINY = ["-p", "hidden=8", "-p", "batch=4", "-p", "window=16", "-p", "val_every=3",
            "--dataset", "test-gru-toy", "--device", "cpu", "-q"]


def _cli(capsys, *argv):
    from mocapbench.cli import main

    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, [json.loads(line) for line in out.splitlines() if line.startswith("{")], err


def test_cli_train_and_resume(tmp_path, capsys):
    out = tmp_path / "m.pt"
    rc, lines, _ = _cli(capsys, "train", "gru-1x1024", *CLI_TINY, "--iterations", "4", "--out", str(out))
    assert rc == 0 and lines[0]["iterations"] == 4 and lines[0]["status"] == "trained"
    meta = from_checkpoint(out).meta_
    split = _ToyData().split()
    assert meta["data"] == {**meta["data"], "dataset": "test-gru-toy", "train": split["train"],
                            "validation": split["validation"]}
    assert not set(split["test"]) & set(meta["data"]["train"] + meta["data"]["validation"])
    rc, _, err = _cli(capsys, "train", "gru-1x1024", *CLI_TINY, "--iterations", "4", "--out", str(out))
    assert rc == 2 and "pass --resume" in err
    rc, lines, _ = _cli(capsys, "train", "gru-1x1024", *CLI_TINY, "--iterations", "7", "--out", str(out), "--resume")
    assert rc == 0 and lines[0]["status"] == "resumed" and lines[0]["iterations"] == 7
    assert from_checkpoint(out).meta_["training"]["history"][1]["iteration"] == 3


def test_cli_train_exports_a_serving_checkpoint(tmp_path, capsys):
    out, folder = tmp_path / "m.pt", tmp_path / "serve"
    rc, lines, _ = _cli(capsys, "train", "gru-1x1024", *CLI_TINY, "--iterations", "3", "--out", str(out),
                        "--export", f"{folder}/")
    trained = from_checkpoint(out)
    exported = Path(lines[0]["export"])
    assert rc == 0 and exported == folder / f"gru-1x1024-{trained.meta_['config_hash'][:12]}.pt"
    served = from_checkpoint(exported)
    assert same_weights(weights(served), weights(trained)) and served.meta_ == trained.meta_
    assert torch.load(exported, weights_only=True)["optimizer"] == {}
    assert exported.stat().st_size < out.stat().st_size / 2
    rc, lines, _ = _cli(capsys, "train", "gru-1x1024", *CLI_TINY, "--iterations", "3", "--out",
                        str(tmp_path / "n.pt"), "--export", str(tmp_path / "named.pt"))
    assert rc == 0 and lines[0]["export"] == str(tmp_path / "named.pt")


def test_cli_sweep_skips_what_is_trained(tmp_path, capsys):
    argv = ["sweep", "gru-1x512", "gru-2x512", *CLI_TINY, "--iterations", "3", "--out-dir", str(tmp_path)]
    rc, first, _ = _cli(capsys, *argv)
    assert rc == 0 and [r["status"] for r in first] == ["trained", "trained"]
    stamps = {p: p.stat().st_mtime_ns for p in tmp_path.glob("*.pt")}
    assert len(stamps) == 2
    rc, again, _ = _cli(capsys, *argv)
    assert rc == 0 and [r["status"] for r in again] == ["skipped (already trained)"] * 2
    assert {p: p.stat().st_mtime_ns for p in tmp_path.glob("*.pt")} == stamps
    rc, other, _ = _cli(capsys, *argv[:-4], "--iterations", "4", "--out-dir", str(tmp_path))
    assert [r["status"] for r in other] == ["trained", "trained"] and len(list(tmp_path.glob("*.pt"))) == 4
    assert json.loads((tmp_path / "sweep.json").read_text())[0]["iterations"] == 4


def test_streaming_matches_whole_clip_at_full_size():
    m = create_method("gru-1x1024", device="cpu").initialise(toy_skeleton(), FPS, seed=3)
    _, noisy, mask = toy_sample(7, n_frames=60)
    whole = m.denoise(noisy, mask, toy_skeleton(), FPS)
    stream = m.stream()
    np.testing.assert_allclose(np.stack([stream.step(f, k) for f, k in zip(noisy, mask)]), whole, atol=1e-5, rtol=0)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in SWEEP if n != "gru-1x512"])
def test_conformance_of_every_sweep_variant(name):
    check_method(name)


# -- real data ---------------------------------------------------------------------
@pytest.mark.data
def test_trains_and_serves_on_real_data(data_root, tmp_path):
    from mocapbench.datasets.registry import load_dataset

    ds = load_dataset("bandai-namco-1")
    train, val = ds.clips("train", limit=4), ds.clips("validation", limit=1)
    out = tmp_path / "real.pt"
    m = tiny("gru-gated-1x256", window=30, iterations=6).train_model(train, val, out=out, dataset="bandai-namco-1")
    clip = val[0]
    from mocapbench.noise import corrupt

    sample = corrupt(clip, "paper", seed=0)
    est = from_checkpoint(out).denoise(sample.noisy, sample.mask, clip.skeleton, clip.fps)
    assert est.shape == clip.positions.shape and np.all(np.isfinite(est))
    assert m.meta_["skeleton"]["fingerprint"] == clip.skeleton.fingerprint()
    with pytest.raises(MocapbenchError, match="trained on skeleton"):
        from_checkpoint(out).denoise(*toy_sample(0)[1:], toy_skeleton(), FPS)


@pytest.mark.parametrize("name", ["gru-1x512", "smoothnet-causal-32", "hybrid-causal"])
@pytest.mark.parametrize("param, value", [("lr", 0.0), ("threads", 0), ("iterations", -1), ("batch", True),
                                          ("vel_weight", -1.0), ("window", 0), ("clip_grad", 0.0),
                                          ("loss", "l1")])
def test_every_learned_family_refuses_the_shared_bad_training_values(name, param, value):
    with pytest.raises(InputError, match=r"bad value for [^(]*" + param.split("_")[0]):
        create_method(name, **{param: value}).fit([])
    create_method(name)  # the defaults pass
