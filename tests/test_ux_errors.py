"""Errors that teach: the message names the likely fix (a close name, the valid parameters,
the option to pass, the joint that differs, the format that is read)."""

import json

import numpy as np
import pytest

from mocapbench.cli import main
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.errors import MocapbenchError, ParameterError
from mocapbench.hints import joint_difference
from mocapbench.methods import create_method
from mocapbench.registry import Registry, RegistryError, did_you_mean


def _err(capsys) -> str:
    return capsys.readouterr().err.strip()


def test_describe_unknown_name_suggests(capsys):
    assert main(["describe", "kalmn"]) == 2
    err = _err(capsys)
    assert "did you mean kalman" in err and err.count("\n") == 0


def test_registry_did_you_mean_spelling_first_then_wildcard():
    reg = Registry("thing")
    for name in ("butterworth", "butterworth-causal", "savgol", "kalman"):
        reg.register(name, object())
    assert reg.suggestions("butterwort") == ["butterworth", "butterworth-causal"]
    assert reg.suggestions("causal") == ["butterworth-causal"]  # no close spelling, a wildcard hit
    assert reg.suggestions("zzz") == []
    with pytest.raises(RegistryError, match=r"unknown thing 'svgol'; did you mean savgol\? \(known: "):
        reg.get("svgol")
    with pytest.raises(RegistryError) as info:
        reg.get("zzz")
    assert "did you mean" not in str(info.value)


@pytest.mark.parametrize("kind, module, typo, right", [
    ("method", "mocapbench.methods", "kalmann", "kalman"),
    ("metric", "mocapbench.metrics", "mpjp", "mpjpe"),
    ("noise model", "mocapbench.noise", "papr", "paper"),
    ("data set", "mocapbench.datasets.registry", "synthtic", "synthetic"),
])
def test_every_registry_suggests(kind, module, typo, right):
    import importlib

    reg = {"method": "METHODS", "metric": "METRICS", "noise model": "NOISE", "data set": "DATASETS"}[kind]
    registry = getattr(importlib.import_module(module), reg)
    with pytest.raises(RegistryError, match=f"unknown {kind} '{typo}'; did you mean {right}"):
        registry.get(typo)


def test_did_you_mean_helper():
    assert did_you_mean("smoth", ["smooth", "cutoff_hz"]) == "; did you mean smooth?"
    assert did_you_mean("xyz", ["smooth"]) == ""


def test_bad_parameter_lists_the_valid_ones():
    with pytest.raises(ParameterError) as info:
        create_method("butterworth", ordr=3)
    text = str(info.value)
    assert "no parameter 'ordr'; did you mean order?" in text
    assert text.split("valid: ")[1].startswith("cutoff, order, ")
    assert "TypeError" not in text and "__init__" not in text


def test_a_plain_function_method_checks_its_keywords():
    with pytest.raises(ParameterError, match=r"no parameter 'foo' \(valid: none; see 'mocapbench describe identity'\)"):
        create_method("identity", foo=1)
    from mocapbench.methods.base import FunctionMethod

    assert isinstance(create_method("linear-fill"), FunctionMethod)


def test_bad_chain_parameter_suggests_across_stages():
    with pytest.raises(ParameterError, match="no stage of 'kalman\\+ik' has a parameter 'cutof_hz'; "
                                             "did you mean cutoff_hz\\?"):
        create_method("kalman+ik", cutof_hz=3.0)


def test_bad_parameter_in_the_cli_is_one_line(tmp_path, capsys):
    src = tmp_path / "a.bvh"
    src.write_text(cmu_style_bvh(n_frames=20, fps=120))
    assert main(["denoise", str(src), "-m", "ik", "-p", "smoth=0.1", "--units", "cm",
                 "-o", str(tmp_path / "o.bvh")]) == 2
    err = _err(capsys)
    assert err.count("\n") == 0 and "no parameter 'smoth'" in err and "valid: " in err
    assert "mocapbench describe ik" in err


def test_check_without_baseline_hints_update(tmp_path, capsys):
    results = tmp_path / "results.json"
    results.write_text(json.dumps({"schema": 1, "records": []}))
    base = tmp_path / "baseline.json"
    assert main(["check", str(results), "--baseline", str(base)]) == 2
    err = _err(capsys)
    assert f"no baseline {base}" in err and "--update" in err
    assert not base.exists()


def test_joint_difference_names_the_first_joint():
    names, parents = ["Hips", "Spine", "Head", "LeftArm"], [-1, 0, 1, 1]
    assert joint_difference(names, parents, names, parents) is None
    other = ["Hips", "Spine", "Neck", "LeftArm"]
    assert joint_difference(names, parents, other, parents, "train", "test") == \
        "joint 2 is 'Neck' in test but 'Head' in train"
    assert joint_difference(names, parents, names, [-1, 0, 1, 2], "a", "b") == \
        "joint 'LeftArm' has parent 'Head' in b but 'Spine' in a"
    assert joint_difference(names, parents, names + ["RightArm"], parents + [1], "a", "b") == \
        "b has 5 joints, a 4; the first extra one is 'RightArm'"
    assert joint_difference(names, parents, names[:3], parents[:3], "a", "b") == \
        "b has 3 joints, a 4; the first missing one is 'LeftArm'"


def test_evaluate_skeleton_mismatch_names_the_joint(capsys):
    from mocapbench.datasets.registry import DATASETS, Dataset
    from mocapbench.datasets.registry import load_dataset
    from mocapbench.datasets.synthetic import synthetic_skeleton

    class Renamed(Dataset):
        name = "renamed"

        def clip_names(self):
            return [f"c{i}" for i in range(4)]

        def load_clip(self, name):
            synthetic = load_dataset("synthetic")
            clip = synthetic.clip(synthetic.clip_names()[int(name[1:])])
            sk = clip.skeleton
            names = list(sk.names)
            names[3] = "Throat"
            clip.skeleton = type(sk)(tuple(names), sk.parents, sk.offsets, root=sk.root)
            return clip

    assert synthetic_skeleton().names[3] == "Neck"
    DATASETS.register("test-renamed", Renamed)
    try:
        assert main(["evaluate", "--method", "identity", "--dataset", "synthetic",
                     "--train-dataset", "test-renamed"]) == 2
        err = _err(capsys)
        assert "joint 3 is 'Neck' in test data 'synthetic' but 'Throat' in training data 'renamed'" in err
    finally:
        DATASETS._items.pop("test-renamed")


@pytest.mark.parametrize("suffix", [".c3d", ".fbx", ".txt"])
def test_other_formats_say_only_bvh_is_read(tmp_path, suffix, capsys):
    src = tmp_path / f"take{suffix}"
    src.write_bytes(b"\x02\x50" + bytes(100))
    assert main(["denoise", str(src), "-m", "identity", "-o", str(tmp_path / "o.bvh")]) == 2
    err = _err(capsys)
    assert f"only BVH is read, not {suffix}" in err and str(src) in err


def test_load_bvh_refuses_c3d_before_reading(tmp_path):
    from mocapbench.datasets import bvh

    with pytest.raises(MocapbenchError, match="only BVH is read"):
        bvh.load(tmp_path / "missing.c3d")  # the suffix is judged before the file is opened
    ok = tmp_path / "a.bvh"
    ok.write_text(cmu_style_bvh(n_frames=5, fps=120))
    assert bvh.load(ok).n_frames == 5 and np.isfinite(bvh.load(ok).motion).all()
