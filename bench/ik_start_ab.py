"""The ik method with its compiled start against the numpy start, in one process, taking turns.

The start of the IK fit (``methods/_ik_solver.py::analytic_init``: each joint swung onto its
bones' targets, a Kabsch fit where it has several) runs as a compiled loop over frames where
numba loads; this script times the whole ``ik`` method on a synthetic 21-joint 120 fps clip
under the paper noise (the clip of ``bench/test_bench_profile.py``) with that start and with
the numpy one, the two alternating round by round so that a machine whose speed drifts moves
both alike. Everything else (the compiled fit, the temporal tracks) is the same in both.
Run on one core with nothing else running::

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 taskset -c 1 python bench/ik_start_ab.py
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mocapbench.datasets.registry import load_dataset
from mocapbench.methods import _ik_solver as solver
from mocapbench.methods import create_method
from mocapbench.noise import corrupt

FPS = 120.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=72_000)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    train = load_dataset("synthetic", n_clips=6, seconds=20.0, fps=FPS, seed=1).clips("train")
    clip = load_dataset("synthetic", n_clips=3, seconds=args.frames / FPS, fps=FPS, seed=3).clips("test")[0]
    sample = corrupt(clip, "paper", seed=0)
    model = create_method("ik").fit(train, noise="paper", seed=0)
    compiled_start = solver.analytic_init

    def numpy_start(*a):
        load = solver.load
        solver.load = lambda name: None  # this call only: the fit that follows stays compiled
        try:
            return compiled_start(*a)
        finally:
            solver.load = load

    def run():
        return model.denoise(sample.noisy, sample.mask, clip.skeleton, clip.fps)

    run()  # warm-up: kernels loaded, caches filled
    seconds = {"compiled start": [], "numpy start": []}
    try:
        for _ in range(args.rounds):
            for label, start in (("compiled start", compiled_start), ("numpy start", numpy_start)):
                solver.analytic_init = start
                t0 = time.perf_counter()
                run()
                seconds[label].append(time.perf_counter() - t0)
    finally:
        solver.analytic_init = compiled_start
    for label, values in seconds.items():
        median = float(np.median(values))
        print(f"ik, {args.frames} frames, {label}: {args.frames / median:,.0f} frames/s "
              f"(median of {len(values)} rounds, {median:.2f} s; rounds {', '.join(f'{v:.2f}' for v in values)} s)")


if __name__ == "__main__":
    main()
