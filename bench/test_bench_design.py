"""The figures behind design choices that docstrings describe (the docstrings say what is
done; the numbers live here, measured afresh on every run).

Each case prints its figures and records them as test properties (``--junitxml`` keeps
them), and asserts the direction of the choice it backs. They need the Bandai-Namco data
(``MOCAPBENCH_DATA``) except the CMU-style writer case, and take a few minutes in all:

    MOCAPBENCH_DATA=... python -m pytest bench/test_bench_design.py -q -s

* ``test_outliers_down_weighted``: the filters' outlier handling
  (:mod:`mocapbench.methods.filters`): Butterworth, cutoff tuned on the validation clips,
  mean mse over 20 training clips, rejecting and filling by PCHIP / not rejecting /
  down-weighting (the default); it asserts only that both ways of distrusting the
  detector's entries beat trusting them.
* ``test_ik_defaults``: the IK method's defaults against ``linear-fill``
  (:class:`mocapbench.methods.ik.IK`), 25 training clips.
* ``test_ik_root_track``: the root row's robust track against a linear fill
  (:mod:`mocapbench.methods.ik`), the validation clips.
* ``test_kalman_gate_off``: the Kalman defaults' gate (:data:`mocapbench.methods.kalman.DEFAULTS`),
  off against 0.9999, the validation clips.
* ``test_writer_reconstruction``: how closely ``mocapbench denoise`` writes a method's
  positions onto the file's skeleton (:mod:`mocapbench.retarget`), on a shared clip with
  the paper noise written in (:mod:`mocapbench.testing.noisy_bvh`) and on the CMU-style sample.
"""

from __future__ import annotations

import numpy as np
import pytest

from mocapbench.config import data_dir
from mocapbench.datasets import bvh as bvhfile
from mocapbench.datasets.capture import load_capture
from mocapbench.denoise import denoise_capture
from mocapbench.evaluation import get_dataset, prepare_method
from mocapbench.methods import create_method
from mocapbench.metrics import mse
from mocapbench.noise import corrupt
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.testing.noisy_bvh import write_noisy
from mocapbench.tuning import tune

DATASET = "bandai-namco-1"
SHARED_CLIP = "dataset-1_walk_normal_001"

needs_data = pytest.mark.skipif(data_dir() is None, reason="needs the Bandai-Namco data (set MOCAPBENCH_DATA)")


@pytest.fixture(scope="module")
def splits():
    ds = get_dataset(DATASET)
    return ds.clips("train"), ds.clips("validation")


def _mean_mse(method, clips, noise="paper", seed=0) -> float:
    out = []
    for clip in clips:
        s = corrupt(clip, noise, seed)
        out.append(mse(s.clean, method.denoise(s.noisy, s.mask, clip.skeleton, clip.fps)))
    return float(np.mean(out))


def _report(record_property, figures):
    for key, value in figures.items():
        record_property(key, value)
        print(f"  {key}: {value:.4g}")


@needs_data
def test_outliers_down_weighted(splits, record_property):
    train, validation = splits
    variants = {"reject_pchip": dict(reject_outliers=True, fill="pchip"),
                "no_rejection": dict(reject_outliers=False),
                "down_weighted": {}}
    figures = {}
    for key, params in variants.items():
        method = tune(create_method("butterworth", **params), train, validation, noise="paper", seed=0)
        figures[f"butterworth_{key}_mse"] = _mean_mse(method, train[:20])
    _report(record_property, figures)
    # Either way of distrusting the detector's entries beats trusting them.
    assert figures["butterworth_down_weighted_mse"] < figures["butterworth_no_rejection_mse"]
    assert figures["butterworth_reject_pchip_mse"] < figures["butterworth_no_rejection_mse"]


@needs_data
def test_ik_defaults(splits, record_property):
    train, _ = splits
    figures = {"ik_defaults_mse": _mean_mse(create_method("ik"), train[:25]),
               "linear_fill_mse": _mean_mse(create_method("linear-fill"), train[:25])}
    _report(record_property, figures)
    assert figures["ik_defaults_mse"] < figures["linear_fill_mse"]


@needs_data
def test_ik_root_track(splits, record_property):
    _, validation = splits
    figures = {"ik_root_track_mse": _mean_mse(create_method("ik", root="track"), validation),
               "ik_root_fill_mse": _mean_mse(create_method("ik", root="fill"), validation)}
    _report(record_property, figures)
    assert figures["ik_root_track_mse"] < figures["ik_root_fill_mse"]


@needs_data
def test_kalman_gate_off(splits, record_property):
    train, validation = splits
    fixed = dict(robust=True, outlier_noise=0.05, measurement_noise=0.01)  # the defaults but the gate
    figures = {}
    for key, gate in (("off", "off"), ("0.9999", 0.9999)):
        method = tune(create_method("kalman", gate=gate, **fixed), train, validation, noise="paper", seed=0)
        figures[f"kalman_gate_{key}_mse"] = _mean_mse(method, validation)
    figures["kalman_gate_0.9999_vs_off"] = figures["kalman_gate_0.9999_mse"] / figures["kalman_gate_off_mse"]
    _report(record_property, figures)
    assert figures["kalman_gate_off_mse"] <= figures["kalman_gate_0.9999_mse"]


def _written(path, method_name, record_property, key):
    capture = load_capture(path)
    method, _ = prepare_method(method_name)
    result = denoise_capture(capture, method, missing_zero=True)
    figures = {f"{key}_{method_name}_max_mm": result.error["max"], f"{key}_{method_name}_mean_mm": result.error["mean"]}
    _report(record_property, figures)
    return result.error


@needs_data
@pytest.mark.parametrize("method_name", ["linear-fill+ik", "kalman", "butterworth"])
def test_writer_reconstruction(tmp_path, record_property, method_name):
    clean = data_dir() / DATASET / "data" / f"{SHARED_CLIP}.bvh"
    noisy = tmp_path / "noisy.bvh"
    bvhfile.save(write_noisy(clean, "paper", seed=0), noisy)
    error = _written(noisy, method_name, record_property, "shared_clip")
    if method_name.endswith("ik"):  # the file's bone lengths: written to the text's precision
        assert error["max"] < 1e-3


def test_writer_reconstruction_cmu_style(tmp_path, record_property):
    path = tmp_path / "cmu.bvh"
    path.write_text(cmu_style_bvh())
    noisy = tmp_path / "noisy.bvh"
    bvhfile.save(write_noisy(path, "paper", seed=0), noisy)
    error = _written(noisy, "linear-fill+ik", record_property, "cmu_style")
    assert error["max"] < 1e-3
