"""BVH load + world positions and save, this tree against an earlier revision, in one process.

Run: ``MOCAPBENCH_DATA=... python bench/bvh_before_after.py [REVISION]`` (default ``975a674``, the
last revision before the vectorised reader). The revision's ``datasets/bvh.py`` and
``datasets/kinematics.py`` are taken from git into a temporary package; both are timed on the
same files, alternately, taking turns, best of several rounds of CPU time (``time.process_time``: other
processes on the machine disturb it far less than wall time). Prints frames/s per set of files
(the benchmark's six shared clips, all shared clips), per step (load, load + world positions,
world positions alone, save text) and the ratio now / before; checks on the way that both read
the same channels, bit for bit, and write the same text.
"""

from __future__ import annotations

import importlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mocapbench.config import data_dir
from mocapbench.datasets import bvh as now

ROOT = Path(__file__).resolve().parents[1]
SHARED = ["dataset-1_walk_normal_002", "dataset-1_bow_active_001", "dataset-1_run_normal_001",
          "dataset-1_slash_normal_002", "dataset-1_walk_not-confident_001", "dataset-1_dance-short_normal_001"]


def revision_module(rev: str, folder: Path):
    """The bvh module of ``rev``, importable on its own (package ``bvh_<rev>``)."""
    pkg = folder / f"bvh_{rev}"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for name in ("bvh.py", "kinematics.py"):
        text = subprocess.run(["git", "show", f"{rev}:datasets/{name}"], cwd=ROOT, check=True,
                              capture_output=True, text=True).stdout
        (pkg / name).write_text(text)
    sys.path.insert(0, str(folder))
    return importlib.import_module(f"bvh_{rev}.bvh")


def best_times(fns: dict, rounds: int) -> dict:
    """Best CPU time of each function, the functions taking turns round by round."""
    best = {k: float("inf") for k in fns}
    for fn in fns.values():
        fn()
    for _ in range(rounds):
        for k, fn in fns.items():
            t = time.process_time()
            fn()
            best[k] = min(best[k], time.process_time() - t)
    return best


def main(rev: str = "975a674") -> None:
    root = data_dir()
    if root is None:
        raise SystemExit("set MOCAPBENCH_DATA to the data folder")
    folder = root / "bandai-namco-1" / "data"
    sets = {"bench clips": [folder / f"{n}.bvh" for n in SHARED], "all clips": sorted(folder.glob("*.bvh"))}
    with tempfile.TemporaryDirectory() as tmp:
        before = revision_module(rev, Path(tmp))
        mods = {"before": before, "now": now}
        for name, files in sets.items():
            loaded = {k: [m.load(f) for f in files] for k, m in mods.items()}
            for a, b in zip(loaded["before"], loaded["now"]):
                assert np.array_equal(a.motion.view(np.uint64), b.motion.view(np.uint64)), a.path
            n = sum(b.n_frames for b in loaded["now"])
            rounds = 9 if len(files) < 20 else 3
            steps = {
                "load": lambda m, k: [m.load(f) for f in files],
                "load + world": lambda m, k: [m.load(f).positions() for f in files],
                "world only": lambda m, k: [b.positions() for b in loaded[k]],
                "save text": lambda m, k: [m.dumps(b) for b in loaded[k]],
            }
            for step, fn in steps.items():
                t = best_times({k: (lambda m=m, k=k: fn(m, k)) for k, m in mods.items()}, rounds)
                print(f"{name:11s} {step:13s} before {n / t['before']:8.0f}  now {n / t['now']:8.0f} frames/s"
                      f"  now/before {t['before'] / t['now']:.2f}x")
            assert all(before.dumps(b) == now.dumps(b) for b in loaded["now"][:3])


if __name__ == "__main__":
    main(*sys.argv[1:])
