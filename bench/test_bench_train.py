"""Training throughput of each learned family against a minimal PyTorch loop, in one run.

For every case below, two loops train the same network (same size, batch and window) on CPU:

- ``ours``: the real pipeline (``train_model``: window draws, on-the-fly corruption by the
  shared noise generator, labels, tensors, the loss with its extra terms, gradient clipping,
  Adam, bookkeeping), timed per iteration from a callback, without validation;
- ``plain``: a minimal loop over tensors made once up front (forward, eq. 4, backward, Adam).

Reported, in ``extra_info`` and printed: iterations/s and windows/s of each, their ratio
(``plain / ours``: 1.0 means the pipeline costs nothing beyond the model), and the share of
time one validation pass adds at the method's ``val_every``. The shared machine's load moves
both loops alike, so compare the ratio, not the absolute rates, and only within one run; the
two loops alternate in rounds for the same reason.

Run: ``python -m pytest bench/test_bench_train.py --benchmark-only -q -s``
(``-k smoothnet`` for one family).
"""

import time

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from mocapbench.datasets.skeleton import Clip, Skeleton  # noqa: E402
from mocapbench.methods import create_method  # noqa: E402
from mocapbench.methods import _gru_train as tr  # noqa: E402

J, FPS = 21, 30.0
ITERATIONS, WARMUP, ROUNDS = 8, 2, 2
THREADS = 1  # torch threads of both loops: on the shared 2-core machine 1 beats 2 (see below)
CASES = {  # case -> (registered name, parameters)
    "gru-1x512": ("gru-1x512", {}),
    "gru-gated-long-1x256": ("gru-gated-long-1x256", {}),
    "smoothnet-causal-32": ("smoothnet-causal-32", {}),
    "smoothnet-32": ("smoothnet-32", {}),
    # the size the committed checkpoints were trained at (bench/checkpoints/smoothnet.md)
    "smoothnet-causal-32-small": ("smoothnet-causal-32", {"hidden": 256, "res_hidden": 128, "batch": 32}),
}
NOISE = "train-mix"


def skeleton21() -> Skeleton:
    parents = np.arange(-1, J - 1)  # a chain: only the joint count matters for timing
    offsets = np.tile([0.0, 0.1, 0.0], (J, 1))
    offsets[0] = 0.0
    return Skeleton(tuple(f"j{i}" for i in range(J)), parents, offsets, root=0)


def clips(n=120, seed=0):
    """Smooth random walks of 60-480 frames, the lengths of bandai-namco-1's clips."""
    rng = np.random.default_rng(seed)
    skel = skeleton21()
    return [Clip(f"c{i}", np.cumsum(rng.normal(0, 0.003, (int(t), J, 3)), axis=0), skel, FPS)
            for i, t in enumerate(rng.integers(60, 480, size=n))]


def ours(name, params, train, validation):
    """Seconds per iteration of the real pipeline (median over iterations after warm-up)."""
    stamps = []
    method = create_method(name, **{**params, "iterations": ITERATIONS + WARMUP, "device": "cpu", "threads": THREADS,
                                    "progress": False, "val_every": 10**9, "checkpoint_every": 10**9})
    method.train_model(train, [], noise=NOISE, seed=0, on_step=lambda i: stamps.append(time.perf_counter()))
    return float(np.median(np.diff(stamps[WARMUP - 1:]))), method


def plain(method, n_joints):
    """Seconds per iteration of a minimal loop on the same network, batch and window."""
    net = method._build(n_joints, 0)
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(method.batch, method.window, n_joints, 3, generator=g) * 0.1
    clean = x + 0.01 * torch.randn(x.shape, generator=g)
    mask = torch.ones(x.shape[:3], dtype=torch.bool)
    stamps = []
    with tr.torch_threads(THREADS):
        for _ in range(ITERATIONS + WARMUP):
            est = net(x, mask)[0]
            loss = (est - clean[:, clean.shape[1] - est.shape[1]:]).pow(2).sum(dim=(-2, -1)).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            stamps.append(time.perf_counter())
    return float(np.median(np.diff(stamps[WARMUP - 1:])))


def validation_seconds(method, validation):
    noise = __import__("mocapbench.noise", fromlist=["create_noise"]).create_noise(NOISE)
    val_set = tr.validation_set(validation, noise, 0, torch.device("cpu"), 0.0)
    with tr.torch_threads(THREADS):
        start = time.perf_counter()
        tr.validation_loss(method.net_.train(), val_set)
        return time.perf_counter() - start


@pytest.mark.parametrize("case", list(CASES))
def test_training_throughput_against_a_plain_loop(benchmark, case):
    name, params = CASES[case]
    train = clips()
    validation = clips(n=17, seed=1)  # as many as bandai-namco-1's validation split
    timings = {"ours": [], "plain": []}

    def one_round():
        t, method = ours(name, params, train, validation)
        timings["ours"].append(t)
        timings["plain"].append(plain(method, J))
        return method

    method = benchmark.pedantic(one_round, rounds=ROUNDS, iterations=1)
    t_ours, t_plain = min(timings["ours"]), min(timings["plain"])
    t_val = validation_seconds(method, validation)
    val_every = create_method(name, **params).val_every  # the method's own, not the timing runs'
    val_share = t_val / (t_val + val_every * t_ours)
    info = {"threads": THREADS, "batch": method.batch, "window": method.window,
            "ours_it_per_s": 1 / t_ours, "plain_it_per_s": 1 / t_plain,
            "ours_windows_per_s": method.batch / t_ours, "plain_windows_per_s": method.batch / t_plain,
            "ratio": t_ours / t_plain, "validation_s": t_val, "val_every": val_every,
            "validation_share": val_share}
    benchmark.extra_info.update(info)
    print(f"\n{case}: ours {info['ours_it_per_s']:.2f} it/s ({info['ours_windows_per_s']:.0f} windows/s), "
          f"plain {info['plain_it_per_s']:.2f} it/s, ratio {info['ratio']:.2f}x; one validation "
          f"{t_val:.1f} s = {100 * val_share:.1f} % of training at val_every={val_every} "
          f"({info['threads']} torch threads, batch {method.batch}, window {method.window})")
    assert t_ours > 0 and t_plain > 0 and np.isfinite(method.meta_["training"]["running"][0])
