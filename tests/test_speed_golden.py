"""The fast paths of the shared detector, the gap fillers, the PCA projection and the Kalman
core give the results of the implementations they replaced, to 1e-9.

``tests/data/speed_golden.npz`` holds inputs (a 21-joint synthetic clip under the paper noise,
stored so that changes to the noise models do not move them) and the outputs of the code as
it was before the speed work (commit aaa7d40). Regenerate only to record a deliberate,
documented change of results: ``python tests/test_speed_golden.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocapbench.datasets.skeleton import Skeleton
from mocapbench.methods import _gapfill, _robust
from mocapbench.methods import _kalman_core as core
from mocapbench.methods.pca import clean_root_displacement, robust_project

GOLDEN = Path(__file__).parent / "data" / "speed_golden.npz"
FPS = 30.0
ATOL = 1e-9


def _skeleton(g) -> Skeleton:
    parents = g["parents"]
    return Skeleton(tuple(f"J{j}" for j in range(len(parents))), parents, g["offsets"], root=int(g["root"]))


def _basis(x, observed, k, rng):
    """A fixed affine subspace (mean (U, 3), orthonormal basis (U, 3, k), variances (k,))."""
    u = x.shape[1]
    w = observed[..., None].astype(np.float64)
    mean = (w * x).sum(axis=0) / np.maximum(w.sum(axis=0), 1.0)
    q, _ = np.linalg.qr(rng.normal(size=(3 * u, k)))
    return mean, q.reshape(u, 3, k), np.linspace(1.0, 0.01, k)


def compute(g) -> dict:
    """Every output the golden file pins, from the inputs in ``g``."""
    skel = _skeleton(g)
    x, mask = g["x"], g["mask"]
    out = {}
    for causal in (False, True):
        parts = _robust.detect_outliers(x, mask, skel, FPS, causal=causal, return_parts=True)
        for key, value in parts.items():
            out[f"detect_{int(causal)}_{key}"] = value
    out["temporal_outliers"] = _robust.temporal_outliers(x, mask, root=skel.root)
    out["bone_outliers"] = _robust.bone_outliers(x, mask, skel)
    trusted = out["detect_0_mask"]
    out["fill_smooth"] = _gapfill.fill_smooth(x, mask, trusted, FPS, 3.5, 0.03)
    out["fill_track"] = _gapfill.fill_track(x, mask, out["detect_1_mask"], FPS, 1.5, before=_gapfill.rest_pose(skel))
    out["fill_pchip"] = _gapfill.fill_gaps(x, trusted, "pchip", never=_gapfill.rest_pose(skel))
    out["fill_hold"] = _gapfill.fill_hold(x, trusted, before=_gapfill.rest_pose(skel))
    rng = np.random.default_rng(5)
    body = np.arange(x.shape[1]) != skel.root
    xb, ob = np.where(mask[:, body, None], x[:, body], 0.0), mask[:, body]
    for name, k, weight, ridge in (("pose", 24, "tukey", 1e-3), ("pose_huber", 24, "huber", 0.0)):
        mean, basis, var = _basis(xb, ob, k, rng)
        recon, w = robust_project(xb, ob, mean, basis, scale=0.03, weight=weight, n_iter=10, ridge=ridge, variance=var)
        out[f"project_{name}"], out[f"project_{name}_w"] = recon, w
    win = 4  # windows of 4 frames, hop 4: units are joints x frames
    n_win = xb.shape[0] // win
    xw = xb[: n_win * win].reshape(n_win, win * xb.shape[1], 3)
    ow = ob[: n_win * win].reshape(n_win, win * xb.shape[1])
    mean, basis, var = _basis(xw, ow, 48, rng)
    recon, w = robust_project(xw, ow, mean, basis, scale=0.02, weight="huber", n_iter=3, ridge=3e-4, variance=var)
    out["project_window"], out["project_window_w"] = recon, w
    out["root"] = clean_root_displacement(np.where(mask[:, 0, None], x[:, 0], 0.0), mask[:, 0], threshold=0.03)
    km = mask.copy()
    km[0, skel.root] = False
    flagged = mask & ~trusted
    out["kalman_cv_gate"] = core.kalman(x, km, FPS, 1.0, 0.01, "cv", gate=0.999)
    out["kalman_cv_flagged"] = core.kalman(x, km, FPS, 0.2, 0.01, "cv", flagged=flagged, outlier_noise=0.05)
    out["kalman_ca_filter"] = core.kalman(x, km, FPS, 150.0, 0.01, "ca", smoother=False, flagged=flagged,
                                          outlier_noise=0.05)
    out["kalman_cv_causal_gate"] = core.kalman(x, km, FPS, 0.2, 0.01, "cv", gate=0.999, smoother=False,
                                               flagged=out["detect_1_mask"] ^ mask, outlier_noise=0.05)
    return out


@pytest.fixture(scope="module")
def golden():
    if not GOLDEN.exists():
        pytest.skip(f"{GOLDEN} is missing")
    with np.load(GOLDEN) as g:
        return {k: g[k] for k in g.files}


@pytest.fixture(scope="module")
def current(golden):
    return compute(golden)


def test_golden_inputs_are_what_the_outputs_need(golden):
    # the file holds a real workload: 10 % missing and outliers flagged by the detector
    assert golden["x"].shape == (600, 21, 3)
    assert 0.05 < 1.0 - golden["mask"].mean() < 0.15
    assert 0.05 < (golden["mask"] & ~golden["out_detect_0_mask"]).mean() < 0.5


@pytest.mark.parametrize("key", [
    "detect_0_mask", "detect_0_bone", "detect_0_temporal", "detect_1_mask", "detect_1_bone", "detect_1_temporal",
    "temporal_outliers", "bone_outliers", "fill_smooth", "fill_track", "fill_pchip", "fill_hold",
    "project_pose", "project_pose_w", "project_pose_huber", "project_pose_huber_w", "project_window",
    "project_window_w", "root", "kalman_cv_gate", "kalman_cv_flagged", "kalman_ca_filter", "kalman_cv_causal_gate",
])
def test_equals_the_previous_implementation(golden, current, key):
    want, got = golden[f"out_{key}"], current[key]
    assert got.shape == want.shape
    if want.dtype == bool:
        np.testing.assert_array_equal(got, want)
    else:
        np.testing.assert_allclose(got, want, rtol=0, atol=ATOL)


def _write_golden() -> None:  # pragma: no cover - run by hand
    from mocapbench.datasets.registry import load_dataset
    from mocapbench.noise import corrupt

    clip = load_dataset("synthetic", n_clips=12, seconds=20.0, fps=FPS, seed=7).clips("test")[0]
    sample = corrupt(clip, "paper", seed=1)
    mask = np.asarray(sample.mask, bool)
    g = {"x": np.where(mask[..., None], sample.noisy, 0.0), "mask": mask, "parents": clip.skeleton.parents,
         "offsets": clip.skeleton.offsets, "root": np.int64(clip.skeleton.root)}
    g.update({f"out_{k}": v for k, v in compute(g).items()})
    GOLDEN.parent.mkdir(exist_ok=True)
    np.savez_compressed(GOLDEN, **g)


if __name__ == "__main__":  # pragma: no cover
    _write_golden()
