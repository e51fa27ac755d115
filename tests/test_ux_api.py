"""The Python API: ``import mocapbench as mb`` and the six verbs, lazily imported."""

import subprocess
import sys

import numpy as np
import pytest

import mocapbench as mb
from mocapbench.datasets import bvh
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.errors import MocapbenchError

VERBS = ["corrupt", "create_method", "evaluate", "load_bvh", "save_bvh", "score"]


def test_dir_lists_the_verbs_with_docstrings():
    assert set(VERBS) <= set(dir(mb)) and sorted(mb.__all__) == sorted(VERBS + ["__version__"])
    for name in VERBS:
        assert callable(getattr(mb, name)) and len(getattr(mb, name).__doc__ or "") > 40
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        mb.nope  # noqa: B018


def test_import_stays_light_and_dir_is_the_verbs():
    code = ("import sys, mocapbench; print(sorted(m for m in sys.modules "
            "if m.split('.')[0] in ('numpy', 'scipy', 'torch') or m.startswith('mocapbench.'))); "
            "print([n for n in dir(mocapbench) if not n.startswith('_')])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.splitlines() == ["[]", str(VERBS)]


@pytest.fixture()
def walk(tmp_path):
    path = tmp_path / "walk.bvh"
    path.write_text(cmu_style_bvh(n_frames=240, fps=120, seed=1))
    return path


def test_the_readme_example_runs(walk, tmp_path):
    clip = mb.load_bvh(walk, units="cm")
    sample = mb.corrupt(clip, "jitter", seed=0)
    method = mb.create_method("butterworth")
    estimate = method.denoise(sample.noisy, sample.mask, clip.skeleton, clip.fps)
    before = mb.score(sample.clean, sample.noisy, clip.skeleton, ["mpjpe"])["mpjpe"]
    after = mb.score(sample.clean, estimate, clip.skeleton, ["mpjpe"])["mpjpe"]
    assert 0 < after < before  # the filter removed part of the jitter
    out = mb.save_bvh(clip, tmp_path / "walk.clean.bvh", positions=estimate)
    again = mb.load_bvh(out, units="cm")
    assert again.n_frames == clip.n_frames and again.skeleton.names == clip.skeleton.names


def test_load_bvh_is_the_data_sets_clip(walk):
    from mocapbench.datasets.bvh_dataset import clip_from_bvh

    clip = mb.load_bvh(walk, units="cm")
    ref = clip_from_bvh(bvh.load(walk), scale=0.01)
    np.testing.assert_array_equal(clip.positions, ref.positions)
    assert clip.scale == 0.01 and clip.fps == 120


def test_save_bvh_round_trips_positions(walk, tmp_path):
    clip = mb.load_bvh(walk, units="cm")
    out = mb.save_bvh(clip, tmp_path / "same.bvh")
    again = mb.load_bvh(out, units="cm")
    err = np.linalg.norm(again.positions[1:] - clip.positions[1:], axis=-1)
    assert err.max() < 1e-3  # under a millimetre everywhere: the IK reproduces the pose
    with pytest.raises(MocapbenchError, match="exists"):
        mb.save_bvh(clip, out)  # never overwritten without asking
    mb.save_bvh(clip, out, overwrite=True)


def test_save_bvh_checks_its_input(walk, tmp_path):
    clip = mb.load_bvh(walk, units="cm")
    with pytest.raises(MocapbenchError, match="shape"):
        mb.save_bvh(clip, tmp_path / "x.bvh", positions=clip.positions[:-1])
    bad = clip.positions.copy()
    bad[3, 2, 1] = np.nan
    with pytest.raises(MocapbenchError, match="NaN"):
        mb.save_bvh(clip, tmp_path / "x.bvh", positions=bad)
    assert not (tmp_path / "x.bvh").exists()


def test_evaluate_is_the_pipeline():
    result = mb.evaluate("identity", "synthetic", noise="jitter", limit=2)
    assert set(result["clips"]) and result["mean"]["mpjpe"] > 0 and result["causal"] is True
