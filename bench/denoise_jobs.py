"""``mocapbench denoise`` of a folder of captures, one file at a time against ``--jobs N``.

Writes ``--files`` synthetic captures of ``--minutes`` each (120 fps, the CMU-style skeleton of
the tests, under the paper noise with joints zeroed at the origin: the capture of
``bench/test_bench_profile.py::test_denoise_capture``, shorter) into a temporary folder, then
runs the whole command on the folder as a user would, in a fresh process, with ``--jobs 1``
and ``--jobs N`` in turn (``--rounds`` pairs), and prints each wall time and the median
speed-up. Run with nothing else on the machine::

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 python bench/denoise_jobs.py --jobs 2
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mocapbench.datasets import bvh as bvhfile
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.testing.noisy_bvh import make_noisy

FPS = 120.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--files", type=int, default=6)
    parser.add_argument("--minutes", type=float, default=2.0)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--method", default="kalman+ik")
    opts = parser.parse_args()
    frames = int(round(opts.minutes * 60 * FPS))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "captures"
        folder.mkdir()
        for i in range(opts.files):
            clean = Path(tmp) / f"clean{i}.bvh"
            clean.write_text(cmu_style_bvh(n_frames=frames, fps=FPS, seed=i))
            bvhfile.save(make_noisy(clean, "paper", seed=i).bvh, folder / f"take{i}.bvh")
        walls = {1: [], opts.jobs: []}
        for _ in range(opts.rounds):
            for jobs in walls:
                cmd = [sys.executable, "-m", "mocapbench.cli", "denoise", str(folder), "-m", opts.method,
                       "--missing-zero", "-o", str(Path(tmp) / f"out{jobs}"), "--force", "-q", "--jobs", str(jobs)]
                start = time.perf_counter()
                subprocess.run(cmd, check=True, capture_output=True)
                walls[jobs].append(time.perf_counter() - start)
    print(f"mocapbench denoise -m {opts.method} of {opts.files} captures x {frames} frames ({opts.minutes:g} min "
          f"at {FPS:g} fps):")
    for jobs, times in walls.items():
        print(f"  --jobs {jobs}: " + ", ".join(f"{t:.1f} s" for t in times))
    ratio = np.median(walls[1]) / np.median(walls[opts.jobs])
    print(f"  speed-up of --jobs {opts.jobs} (medians): {ratio:.2f}x")


if __name__ == "__main__":
    main()
