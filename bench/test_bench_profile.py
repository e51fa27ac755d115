"""Speed profile of every classical method: frames per second and where the time goes.

Two synthetic 21-joint clips at 120 fps, 5,000 frames and 72,000 frames (10 minutes), under
the ``paper`` noise (10 % of the entries missing, bursts of outliers). Every registered
method that is not trained (no ``train_model``) and the chains ``kalman+ik`` and
``butterworth+ik`` are fitted with their untuned defaults on short synthetic clips, then timed:
``frames_per_s`` is the clip's frames over the median round (after a warm-up round on the
short clip). One further, instrumented call splits the time into the shared outlier detector,
gap filling, the IK solver and the method's own numerics (``core``,
:func:`mocapbench.profiling.profile_call`); those seconds land in ``extra_info`` and in the
table printed at the end. Run on one core, with BLAS on one thread, on an otherwise idle
machine::

    OPENBLAS_NUM_THREADS=1 taskset -c 1 python -m pytest bench/test_bench_profile.py \\
        --benchmark-only -q -s --benchmark-json=profile.json

``-k 5000`` runs only the short clip; ``test_detector`` times the shared outlier detector
alone. The goal of the speed work is >= 20,000 frames/s for every method on the long clip.

``test_denoise_capture`` times the whole ``mocapbench denoise`` command (a fresh process:
imports, reading, the method, the rotations solved by IK, writing) on a 10-minute 120 fps
CMU-style capture under the paper noise, zeroed joints at the origin (``--missing-zero``);
its goal is <= 10 s wall with ``kalman+ik`` on the machine's cores (the command splits its
long compiled loops over them, :func:`mocapbench.compiled.split`), so it is run without
``taskset``::

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 python -m pytest bench/test_bench_profile.py \
        --benchmark-only -q -s -k denoise
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time

import numpy as np
import pytest

from mocapbench import compiled
from mocapbench.datasets.registry import load_dataset
from mocapbench.methods import METHODS, create_method, list_methods
from mocapbench.methods._robust import detect_outliers
from mocapbench.noise import corrupt
from mocapbench.datasets import bvh as bvhfile
from mocapbench.profiling import profile_call
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.testing.noisy_bvh import make_noisy

FPS = 120.0
LENGTHS = (5_000, 72_000)
GOAL = 20_000
CAPTURE_FRAMES, CAPTURE_GOAL_S = 72_000, 10.0
CHAINS = ("kalman+ik", "butterworth+ik")
ROWS: dict = {}


def _classical():
    names = []
    for name in list_methods():
        cls = getattr(METHODS.get(name), "func", METHODS.get(name))
        if not getattr(cls, "trainable", False) and name != "identity":
            names.append(name)
    return names + [c for c in CHAINS if all(s in list_methods() for s in c.split("+"))]


@pytest.fixture(scope="module")
def train():
    return load_dataset("synthetic", n_clips=6, seconds=20.0, fps=FPS, seed=1).clips("train")


@pytest.fixture(scope="module")
def samples():
    out = {}
    for n in LENGTHS:
        clip = load_dataset("synthetic", n_clips=3, seconds=n / FPS, fps=FPS, seed=3).clips("test")[0]
        sample = corrupt(clip, "paper", seed=0)
        assert clip.n_frames == n and abs((1.0 - np.mean(sample.mask)) - 0.10) < 0.01
        out[n] = (clip, sample)
    return out


@pytest.fixture(scope="module", autouse=True)
def table():
    yield
    if not ROWS:
        return
    print(f"\n{'method':22s} {'frames':>7s} {'frames/s':>10s}  {'detector':>8s} {'fill':>6s} {'ik':>6s} {'core':>6s}")
    for (name, n), (fps, stages, total) in sorted(ROWS.items()):
        share = "  ".join(f"{100 * stages[s] / total:5.1f}%" for s in ("detector", "fill", "ik", "core"))
        flag = "" if fps >= GOAL else "  < goal"
        print(f"{name:22s} {n:7d} {fps:10,.0f}  {share}{flag}")


@pytest.mark.parametrize("n_frames", LENGTHS)
@pytest.mark.parametrize("name", _classical())
def test_profile(benchmark, name, n_frames, train, samples):
    clip, sample = samples[n_frames]
    model = create_method(name).fit(train, noise="paper", seed=0)
    args = (sample.noisy, sample.mask, clip.skeleton, clip.fps)
    short = n_frames <= 10_000
    out = benchmark.pedantic(model.denoise, args=args, rounds=3 if short else 2, iterations=1,
                             warmup_rounds=1 if short else 0)
    assert out.shape == sample.noisy.shape and np.all(np.isfinite(out))
    prof = profile_call(model.denoise, *args)
    np.testing.assert_array_equal(prof["result"], out)  # the instrumented call computes the same
    fps = n_frames / benchmark.stats.stats.median
    benchmark.extra_info.update(frames=n_frames, frames_per_s=round(fps),
                                seconds={k: round(v, 4) for k, v in prof["stages"].items()})
    ROWS[(name, n_frames)] = (fps, prof["stages"], prof["total"])


@pytest.mark.parametrize("n_frames", LENGTHS)
@pytest.mark.parametrize("causal", [False, True], ids=["offline", "causal"])
def test_detector(benchmark, causal, n_frames, samples):
    """The shared outlier detector alone (every filter and the Kalman methods run it)."""
    clip, sample = samples[n_frames]
    mask = np.asarray(sample.mask, bool)
    x = np.where(mask[..., None], sample.noisy, 0.0)
    out = benchmark.pedantic(detect_outliers, args=(x, mask, clip.skeleton, clip.fps), kwargs=dict(causal=causal),
                             rounds=3, iterations=1, warmup_rounds=1)
    assert out.shape == mask.shape and not np.any(out & ~mask)
    fps = n_frames / benchmark.stats.stats.median
    benchmark.extra_info.update(frames=n_frames, frames_per_s=round(fps))
    label = f"detector ({'causal' if causal else 'offline'})"
    ROWS[(label, n_frames)] = (fps, {"detector": 1.0, "fill": 0.0, "ik": 0.0, "core": 0.0}, 1.0)


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """A 10-minute 120 fps capture under the paper noise, zeroed joints at the origin."""
    folder = tmp_path_factory.mktemp("capture")
    clean = folder / "clean.bvh"
    clean.write_text(cmu_style_bvh(n_frames=CAPTURE_FRAMES, fps=FPS, seed=0))
    noisy = make_noisy(clean, "paper", seed=0)
    path = bvhfile.save(noisy.bvh, folder / "noisy.bvh")
    return path, int(noisy.zeroed.sum())


@pytest.mark.parametrize("method", ["kalman+ik"])
def test_denoise_capture(benchmark, method, capture, tmp_path):
    """``mocapbench denoise`` end to end, in a fresh process: wall time, the process's CPU
    time (user + system), which a machine shared with other jobs inflates less, and its peak
    resident memory (the largest child process of this run's so far: this is the bench's only
    one); one round."""
    path, zeroed = capture
    out = tmp_path / "out.bvh"
    cmd = [sys.executable, "-m", "mocapbench.cli", "denoise", str(path), "-m", method, "--missing-zero",
           "-o", str(out), "--force", "-q", "--json"]
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}

    def cpu():
        use = resource.getrusage(resource.RUSAGE_CHILDREN)
        return use.ru_utime + use.ru_stime

    def run():
        start, start_cpu = time.perf_counter(), cpu()
        done = subprocess.run(cmd, check=True, env=env, capture_output=True, text=True)
        return time.perf_counter() - start, cpu() - start_cpu, json.loads(done.stdout)

    wall, cpu_s, summary = benchmark.pedantic(run, rounds=1, iterations=1)
    written = bvhfile.load(out)
    assert written.n_frames == CAPTURE_FRAMES and zeroed > 0
    peak_gb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20  # kB on Linux
    threads = compiled.threads()  # the command's own: it inherits this process's CPUs and environment
    benchmark.extra_info.update(frames=CAPTURE_FRAMES, wall_s=round(wall, 2), cpu_s=round(cpu_s, 2),
                                frames_per_s=round(CAPTURE_FRAMES / wall), peak_gb=round(peak_gb, 2),
                                threads=threads)
    flag = "" if wall <= CAPTURE_GOAL_S else "  > goal"
    stages = summary["seconds"]
    benchmark.extra_info.update(stages_s={k: round(v, 2) for k, v in stages.items()})
    print(f"\nmocapbench denoise -m {method}, {CAPTURE_FRAMES} frames at {FPS:g} fps: {wall:.1f} s wall, "
          f"{cpu_s:.1f} s CPU on {threads} thread(s) (goal {CAPTURE_GOAL_S:g} s wall){flag}, "
          f"peak memory {peak_gb:.1f} GiB\n  stages: "
          + ", ".join(f"{k} {v:.1f} s" for k, v in stages.items())
          + f"; the rest (start-up, imports, method setup, diagnostics) {wall - sum(stages.values()):.1f} s")
