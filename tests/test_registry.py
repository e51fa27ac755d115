import numpy as np
import pytest

from mocapbench.methods import (METHODS, Chain, Method, RegistryError, create_method, is_causal,
                                list_methods, register_method)
from mocapbench.methods.conformance import check_method, parametrize_with_checks, toy_sample, toy_skeleton
from mocapbench.registry import Registry


def test_registry_wildcards_and_errors():
    reg = Registry("thing")
    for name in ("gru-1x512", "gru-2x512", "kalman", "kalman-causal"):
        reg.register(name, object())
    assert reg.list("gru-*") == ["gru-1x512", "gru-2x512"]
    assert reg.list(["kalman*", "gru-2*"]) == ["kalman", "kalman-causal", "gru-2x512"]
    assert reg.list() == sorted(["gru-1x512", "gru-2x512", "kalman", "kalman-causal"])
    with pytest.raises(RegistryError, match="already registered"):
        reg.register("kalman", object())
    with pytest.raises(RegistryError, match="did you mean kalman, kalman-causal"):
        reg.get("alma")


def test_entry_point_plugins_are_loaded(monkeypatch):
    """A package that is not this repo registers through the entry-point group."""
    import mocapbench.registry as regmod

    loaded = []

    class FakeEP:
        name, value = "mine", "my_pkg.methods"

        def load(self):
            loaded.append(True)
            reg.register("outside-method", object())

    monkeypatch.setattr(regmod, "_entry_points", lambda group: [FakeEP()] if group == "test.plugins" else [])
    reg = Registry("thing", entry_point_group="test.plugins")
    assert reg.list() == ["outside-method"] and loaded == [True]


def test_broken_plugin_warns_not_breaks(monkeypatch):
    import mocapbench.registry as regmod

    class BadEP:
        name, value = "bad", "nope:x"

        def load(self):
            raise ImportError("no module")

    monkeypatch.setattr(regmod, "_entry_points", lambda group: [BadEP()])
    reg = Registry("thing", entry_point_group="g")
    with pytest.warns(UserWarning, match="could not load thing plugin 'bad'"):
        assert reg.list() == []


class _Scale(Method):
    """A user's method: multiplies observed values (mask-aware, causal)."""

    causal = True

    def __init__(self, factor=0.5):
        self.factor = factor

    def denoise(self, noisy, mask, skeleton, fps):
        return np.where(mask[..., None], noisy * self.factor, 0.0)


def test_register_class_and_create_with_params():
    register_method("test-scale")(_Scale)
    try:
        m = create_method("test-scale", factor=2.0)
        assert m.get_params() == {"factor": 2.0} and is_causal("test-scale")
        assert "test-scale" in list_methods("test-*")
        with pytest.raises(ValueError, match="bad parameters"):
            create_method("test-scale", nope=1)
        check_method("test-scale")
    finally:
        METHODS._items.pop("test-scale")


def test_bound_defaults_make_variants():
    register_method("test-scale-3", factor=3.0)(_Scale)
    try:
        assert create_method("test-scale-3").factor == 3.0
        assert create_method("test-scale-3", factor=4.0).factor == 4.0
    finally:
        METHODS._items.pop("test-scale-3")


def test_chain_composes_and_routes_params():
    register_method("test-scale")(_Scale)
    try:
        chain = create_method("test-scale+identity", **{"test-scale.factor": 3.0})
        assert isinstance(chain, Chain) and chain.stages[0].factor == 3.0
        _, noisy, mask = toy_sample(0)
        out = chain.denoise(noisy, mask, toy_skeleton(), 30.0)
        np.testing.assert_allclose(out, np.where(mask[..., None], noisy * 3.0, 0.0))
        assert chain.causal and is_causal("test-scale+identity")
        assert not is_causal("test-scale+linear-fill")
        with pytest.raises(ValueError, match="no stage"):
            create_method("test-scale+identity", **{"other.factor": 1})
    finally:
        METHODS._items.pop("test-scale")


class _Peeking(Method):
    """Claims to be causal but looks one frame ahead: the check must catch it."""

    causal = True

    def __init__(self):
        pass

    def denoise(self, noisy, mask, skeleton, fps):
        x = np.where(mask[..., None], noisy, 0.0)
        return 0.5 * (x + np.roll(x, -1, axis=0))


class _ReadsMasked(Method):
    def __init__(self):
        pass

    def denoise(self, noisy, mask, skeleton, fps):
        return noisy.copy()


def test_conformance_catches_a_lying_causal_method():
    with pytest.raises(AssertionError, match="check_causal"):
        check_method(_Peeking())


def test_conformance_catches_use_of_masked_values():
    with pytest.raises(AssertionError, match="check_mask_honoured"):
        check_method(_ReadsMasked())


@parametrize_with_checks(["identity", "linear-fill"])
def test_builtin_baselines_conform(method, check):
    check(method)


def test_linear_fill_known_answer():
    x = np.zeros((5, 1, 3))
    x[:, 0, 0] = [0.0, 99.0, 99.0, 3.0, 99.0]
    mask = np.array([[True], [False], [False], [True], [False]])
    out = create_method("linear-fill").denoise(x, mask, None, 30.0)
    np.testing.assert_allclose(out[:, 0, 0], [0.0, 1.0, 2.0, 3.0, 3.0])


def test_mirror_permutation_by_names():
    from mocapbench.datasets.skeleton import Skeleton

    names = ["Hips", "LeftUpLeg", "RightUpLeg", "LHipJoint", "RHipJoint", "Arm_L", "Arm_R", "l_foot", "r_foot", "Tail_L"]
    sk = Skeleton(names, [-1] + [0] * 9, np.zeros((10, 3)))
    perm, unpaired = sk.mirror_permutation()
    assert [names[i] for i in perm] == ["Hips", "RightUpLeg", "LeftUpLeg", "RHipJoint", "LHipJoint",
                                        "Arm_R", "Arm_L", "r_foot", "l_foot", "Tail_L"]
    assert unpaired == ("Tail_L",)


def test_import_submodules_imports_public_modules_in_name_order(tmp_path, monkeypatch):
    from mocapbench.registry import import_submodules

    pkg = tmp_path / "regpkg_demo"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("LOADED = []\n")
    for name in ("b_two", "a_one", "_private", "tooling"):
        (pkg / f"{name}.py").write_text(f"from regpkg_demo import LOADED\nLOADED.append({name!r})\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert import_submodules("regpkg_demo", exclude=("tooling",)) == ["a_one", "b_two"]
    import regpkg_demo

    assert regpkg_demo.LOADED == ["a_one", "b_two"]


def test_builtins_package_is_loaded_on_first_read(tmp_path, monkeypatch):
    pkg = tmp_path / "regpkg_lazy"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from mocapbench.registry import Registry\nREG = Registry('thing', "
                                     "builtins='regpkg_lazy', exclude=('skip',))\n")
    (pkg / "one.py").write_text("from regpkg_lazy import REG\nREG.register('one', 1)\n")
    (pkg / "skip.py").write_text("raise RuntimeError('excluded modules are never imported')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import sys

    import regpkg_lazy

    assert "regpkg_lazy.one" not in sys.modules  # nothing until the registry is read
    assert regpkg_lazy.REG.list() == ["one"] and regpkg_lazy.REG.get("one") == 1


def test_every_registry_loads_its_builtins_the_same_way():
    """Methods, noise models, metrics and data sets: each registry names its package, and a
    fresh interpreter reading it finds that package's built-ins."""
    import json
    import subprocess
    import sys

    script = ("import json\n"
              "from mocapbench.methods import METHODS\n"
              "from mocapbench.noise import NOISE\n"
              "from mocapbench.metrics import METRICS\n"
              "from mocapbench.datasets.registry import DATASETS\n"
              "print(json.dumps({r.kind: r.list() for r in (METHODS, NOISE, METRICS, DATASETS)}))\n")
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    found = json.loads(r.stdout)
    assert {"butterworth", "kalman", "ik", "linear-fill"} <= set(found["method"])
    assert {"paper", "jitter", "gaps", "clean"} <= set(found["noise model"])
    assert {"mpjpe", "mse"} <= set(found["metric"])
    assert {"synthetic", "bvh-dir"} <= set(found["data set"])
