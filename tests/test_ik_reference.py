"""The IK solver and the ik method give the results they gave before their speed work.

``tests/data/ik_reference.npz`` holds the outputs of commit 975a674 (the solver before it
was made faster) on fixed cases built below: the ``ik`` method on a synthetic 21-joint clip
with the paper noise (temporal track, robust reweighting, polish), the same per frame
(``cutoff_hz=0``), the writer's solve (least squares with a prior towards given rotations,
as :data:`mocapbench.retarget.WRITER_IK`), and a plain solve on a random, fully observed
80-joint tree whose scatters take the large-skeleton route (its positions only: the twists
about its bones are set by the damping alone, and a change in the last bit of the input
moves them by 1e-6, with either solver). The positions of the numpy path must agree to 1e-9
(metres), its other outputs (rotation entries, of every 4th frame; weights) to their measured
change (:data:`NUMPY_TOL`); the compiled path, whose start is computed differently in the
last bits, to its measured change (:data:`COMPILED_TOL`). Regenerate only on purpose, with
the code whose results are to be the reference::

    python tests/test_ik_reference.py --write
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from mocapbench.datasets.registry import load_dataset
from mocapbench.datasets.skeleton import Skeleton
from mocapbench.methods import _ik_solver as solver
from mocapbench.methods.ik import IK, solve_ik
from mocapbench.methods._rotations import exp_so3
from mocapbench.noise import corrupt
from mocapbench.testing.kernels import kernels_or_skip

REFERENCE = Path(__file__).parent / "data" / "ik_reference.npz"
TOL = 1e-9
#: The compiled path's largest change on these cases was 1.3e-7 (per-frame rotation
#: entries), 4.7e-8 m (per-frame positions), 1.6e-8 in the rest (the comparison below).
COMPILED_TOL = 5e-7
#: The step's subtree matrices are symmetric and have their lower triangle mirrored from the
#: upper one (both paths alike, for speed); that rounding, carried by the fit's stopping rule
#: into weakly determined directions, moved the numpy path's rotations by up to 3.4e-8 (per
#: frame) and 1.8e-8 (ik, writer), its weights by 1.3e-8 and its per-frame positions by
#: 4.2e-8 m, measured; the ik, writer and tree positions stay within TOL (2.6e-11 m at most).
NUMPY_TOL = 1e-7
LOOSE = {"ik_rotations", "ik_weights", "frame_positions", "frame_rotations", "writer_rotations"}
THIN = 4  # rotations are kept for every 4th frame


def inputs() -> dict:
    """The cases' inputs: a synthetic 21-joint clip under the paper noise (stored in the
    reference file, so that changes to the generators do not move them) and a random tree."""
    clip = load_dataset("synthetic", n_clips=3, seconds=560 / 120.0, fps=120.0, seed=3).clips("test")[0]
    sample = corrupt(clip, "paper", seed=0)
    rng = np.random.default_rng(5)
    n_tree = 80
    tree_parents = np.r_[-1, [rng.integers(max(0, j - 6), j) for j in range(1, n_tree)]]
    direction = rng.normal(0.0, 1.0, (n_tree, 3))
    tree_offsets = direction / np.linalg.norm(direction, axis=1, keepdims=True) * rng.uniform(0.05, 0.15, (n_tree, 1))
    tree_offsets[0] = 0.0  # bones of 5 to 15 cm: every rotation but the twists is well determined
    tree = _skeleton(tree_parents, tree_offsets)
    truth = solver.forward_kinematics(exp_so3(rng.normal(0.0, 0.1, (60, n_tree, 3))), solver.Topology.of(tree))[1]
    return {"noisy": sample.noisy, "mask": sample.mask, "parents": clip.skeleton.parents,
            "offsets": clip.skeleton.offsets, "root": clip.skeleton.root, "fps": clip.fps,
            "tree_parents": tree_parents, "tree_offsets": tree_offsets,
            "tree_noisy": truth + rng.normal(0.0, 0.002, truth.shape), "tree_mask": np.ones((60, n_tree), bool)}


def _skeleton(parents, offsets, root=0) -> Skeleton:
    return Skeleton(tuple(f"j{j}" for j in range(len(parents))), np.asarray(parents), np.asarray(offsets),
                    root=int(root))


def compute(inp) -> dict:
    """Every output the reference holds, computed by the code as it is now."""
    skel, fps = _skeleton(inp["parents"], inp["offsets"], inp["root"]), float(inp["fps"])
    noisy, mask = inp["noisy"], np.asarray(inp["mask"], bool)
    out = {}
    full = IK().denoise_full(noisy, mask, skel, fps)
    for key in ("positions", "rotations", "weights"):
        out[f"ik_{key}"] = full[key]
    per_frame = IK(cutoff_hz=0.0).denoise_full(noisy, mask, skel, fps)
    out["frame_positions"], out["frame_rotations"] = per_frame["positions"], per_frame["rotations"]
    rel = full["positions"].copy()
    rel[:, skel.root] = 0.0
    jitter = np.random.default_rng(1).normal(0.0, 0.002, rel.shape)
    rot, pos = solve_ik(rel + jitter, np.ones(rel.shape[:2], bool), skel, init_rotations=full["rotations"],
                        loss="l2", cutoff_hz=None, iterations=0, polish=10, twist_weight=1e-6, fps=fps)
    out["writer_rotations"], out["writer_positions"] = rot, pos
    tree = _skeleton(inp["tree_parents"], inp["tree_offsets"])
    # Every joint observed, 2 mm of noise: a random tree with unobserved joints or more noise
    # is so weakly determined that a change in the last bit of its input moves the fit by
    # 1e-7 to 1e-5 m, with either solver.
    rot, pos = solve_ik(inp["tree_noisy"], np.asarray(inp["tree_mask"], bool), tree, cutoff_hz=None,
                        iterations=0, polish=3)
    out["tree_positions"] = pos
    for key in [k for k in out if k.endswith("rotations")]:
        out[key] = out[key][::THIN]  # every THIN-th frame: the file stays small
    return out


@pytest.fixture(scope="module")
def ref():
    return dict(np.load(REFERENCE))


@pytest.fixture(scope="module")
def now(ref):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MOCAPBENCH_NUMBA", "0")
        return compute(ref)


@pytest.fixture(scope="module")
def now_compiled(ref):
    kernels_or_skip(solver.KERNELS)
    return compute(ref)


KEYS = ["ik_positions", "ik_rotations", "ik_weights", "frame_positions", "frame_rotations", "writer_rotations",
        "writer_positions", "tree_positions"]


@pytest.mark.parametrize("key", KEYS)
def test_same_as_before(ref, now, key):
    """The numpy path: the reference's positions to 1e-9, the rest to its measured change."""
    assert ref[key].shape == now[key].shape
    np.testing.assert_allclose(now[key], ref[key], rtol=0, atol=NUMPY_TOL if key in LOOSE else TOL)


@pytest.mark.parametrize("key", KEYS)
def test_the_compiled_path_is_within_its_measured_change(ref, now_compiled, key):
    """The compiled path: its start (``analytic_init``'s swing and Kabsch fit, by Jacobi
    rather than LAPACK) differs from numpy's in the last bits, and the fit's stopping rule
    (a relative gain below 1e-6) carries that to the weakly determined directions (the
    twists of the per-frame solve above all); :data:`COMPILED_TOL` is that change, measured on
    these cases, with a margin."""
    assert ref[key].shape == now_compiled[key].shape
    np.testing.assert_allclose(now_compiled[key], ref[key], rtol=0, atol=COMPILED_TOL)


def test_reference_is_not_trivial(ref):
    """The cases move the solution: the fit differs from its noisy input by millimetres."""
    moved = np.linalg.norm(ref["ik_positions"] - ref["noisy"], axis=-1)[ref["mask"]]
    assert np.median(moved) > 1e-4
    assert np.all(np.isfinite(ref["tree_positions"])) and ref["tree_positions"].shape == (60, 80, 3)


if __name__ == "__main__":
    if "--write" in sys.argv:
        case = inputs()
        np.savez_compressed(REFERENCE, **case, **compute(case))
        print(f"wrote {REFERENCE}")
