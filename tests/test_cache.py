"""The leaderboard cache: fits stored as data, every entry checked by its SHA-256 on read.

A damaged, edited or planted entry must be reported once, never used, never run, and be
computed again; every registered method must come back from the cache denoising exactly as
it did before it was stored.
"""

import hashlib
import io
import json
import pickle
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from mocapbench import fitstate, leaderboard
from mocapbench.cache import Cache, CacheError, CacheWarning, method_modules, module_closure, source_fingerprint
from mocapbench.evaluation import fit_method, get_dataset
from mocapbench.leaderboard import Config
from mocapbench.methods import METHODS, Method, create_method, list_methods, register_method
from mocapbench.noise import corrupt

SMALL = {"synthetic": {"n_clips": 6, "seconds": 2.0}}


class _Planted:
    """Unpickling this creates the file ``path``: the stand-in for planted code."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _payload(marker: Path) -> bytes:
    """A pickle that creates ``marker`` when loaded (checked to be live on another marker)."""
    probe = marker.with_name(marker.name + ".probe")
    pickle.loads(pickle.dumps(_Planted(probe))).close()
    assert probe.exists(), "the planted payload must really run when unpickled"
    return pickle.dumps(_Planted(marker))


def _config(**kw):
    base = dict(datasets=["synthetic"], noise=["paper"], methods=["butterworth"], seeds=1,
                dataset_options=SMALL, fit_limit=2, limit=2)
    base.update(kw)
    return Config(**base)


@pytest.fixture()
def run_once(tmp_path):
    """A small leaderboard run into a fresh cache: (cache root, plan, results)."""
    root = tmp_path / "cache"
    cfg = _config()
    results = leaderboard.run(cfg, str(root), executor="serial", progress=False)
    fits, cells = leaderboard.plan(cfg, str(root))
    return root, cfg, fits, cells, results


def _rerun(root, cfg):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        results = leaderboard.run(cfg, str(root), executor="serial", progress=False)
    return results, [str(w.message) for w in caught if issubclass(w.category, CacheWarning)]


def _metrics(results):
    return [(r.method, r.seed, r.metrics) for r in results.records]


def _fit_path(root, fits, method="butterworth") -> Path:
    key = next(f["key"] for f in fits if f["method"] == method)
    return root / "fits" / f"{key}.fit"


def _envelope(payload: bytes) -> bytes:
    digest = hashlib.sha256(payload).hexdigest()
    return b"mocapbench-cache 1 sha256=%s bytes=%d\n" % (digest.encode(), len(payload)) + payload


# -- planted code never runs ------------------------------------------------------------
def test_a_planted_pickle_in_place_of_a_fit_never_runs_and_is_refitted(run_once, tmp_path):
    root, cfg, fits, cells, first = run_once
    marker = tmp_path / "ran"
    path = _fit_path(root, fits)
    path.write_bytes(_payload(marker))
    again, warned = _rerun(root, cfg)
    assert not marker.exists()
    assert again.header.run["fits_run"] == 1
    assert len(warned) == 1 and str(path) in warned[0] and "header" in warned[0]
    assert Cache(root).has_object("fits", path.stem)  # refitted and stored as data


def test_an_npz_with_a_pickled_object_and_a_valid_hash_never_runs(run_once, tmp_path):
    """Whoever plants an entry can compute its hash: the payload itself must never unpickle."""
    root, cfg, fits, cells, first = run_once
    marker = tmp_path / "ran"
    buf = io.BytesIO()
    planted = np.empty(1, dtype=object)
    planted[0] = _Planted(marker)
    description = json.dumps({"format": "mocapbench-fit", "version": 1,
                              "model": {"$method": "butterworth", "params": {}, "state": {"x_": {"$array": "a0"}}}})
    np.savez(buf, a0=planted, __fit__=np.frombuffer(description.encode(), dtype=np.uint8))
    path = _fit_path(root, fits)
    path.write_bytes(_envelope(buf.getvalue()))
    # every cell is cached, so only a reader of the fit (the plots) would load it
    with pytest.warns(CacheWarning, match="holds Python objects, which are never loaded"):
        with pytest.raises(CacheError, match="damaged cached fit"):
            Cache(root).get_object("fits", path.stem)
    assert not marker.exists() and not path.exists()
    again, _ = _rerun(root, cfg)
    assert not marker.exists() and again.header.run["fits_run"] == 1
    model = Cache(root).get_object("fits", path.stem)
    assert type(model).__name__ == "Butterworth"


def test_a_legacy_pickle_beside_a_fit_is_never_read(run_once, tmp_path):
    root, cfg, fits, cells, first = run_once
    marker = tmp_path / "ran"
    path = _fit_path(root, fits)
    path.unlink()
    legacy = path.with_suffix(".pkl")
    legacy.write_bytes(_payload(marker))
    again, warned = _rerun(root, cfg)
    assert not marker.exists() and again.header.run["fits_run"] == 1 and not warned
    assert not legacy.exists()  # replaced by the fit stored as data


@pytest.mark.parametrize("record", [
    {"$object": "os.system", "attrs": {}},
    {"$module": "os:system", "args": {}, "state": {}},
    {"$module": "mocapbench.cli:main", "args": {}, "state": {}},
])
def test_the_fit_reader_turns_only_its_own_names_into_code(record):
    description = {"format": "mocapbench-fit", "version": 1,
                   "model": {"$method": "butterworth", "params": {}, "state": {"x_": record}}}
    buf = io.BytesIO()
    np.savez(buf, __fit__=np.frombuffer(json.dumps(description).encode(), dtype=np.uint8))
    with pytest.raises(fitstate.FitStateError, match="refusing|not a torch module"):
        fitstate.loads(buf.getvalue(), source="planted.fit")


def test_an_array_header_claiming_more_than_its_bytes_is_refused_before_allocating():
    import zipfile

    description = {"format": "mocapbench-fit", "version": 1,
                   "model": {"$method": "butterworth", "params": {}, "state": {"x_": {"$array": "a0"}}}}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        with zf.open("__fit__.npy", "w") as fh:
            np.lib.format.write_array(fh, np.frombuffer(json.dumps(description).encode(), dtype=np.uint8))
        with zf.open("a0.npy", "w") as fh:  # 40 TB claimed, 8 bytes held
            np.lib.format.write_array_header_2_0(fh, {"descr": "<f8", "fortran_order": False, "shape": (5 * 10**12,)})
            fh.write(np.zeros(1).tobytes())
    with pytest.raises(fitstate.FitStateError, match=r"a0\.npy claims \(5000000000000,\) float64, more than"):
        fitstate.loads(buf.getvalue(), source="planted.fit")


# -- damaged entries are reported once and computed again -------------------------------
def test_a_truncated_fit_warns_and_is_refitted(run_once):
    root, cfg, fits, cells, first = run_once
    path = _fit_path(root, fits)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    again, warned = _rerun(root, cfg)
    assert len(warned) == 1 and str(path) in warned[0] and "truncated" in warned[0]
    assert again.header.run["fits_run"] == 1 and again.header.run["cells_run"] == 0
    assert path.read_bytes() == data  # the same fit, stored again
    assert _metrics(again) == _metrics(first)


def test_an_empty_cell_is_recomputed(run_once):
    root, cfg, fits, cells, first = run_once
    path = root / "cells" / f"{cells[-1]['key']}.json"
    path.write_text("{}")
    again, warned = _rerun(root, cfg)
    assert len(warned) == 1 and str(path) in warned[0] and "no content hash" in warned[0]
    assert again.header.run["cells_run"] == 1
    assert _metrics(again) == _metrics(first)


def test_edited_metrics_in_a_cell_are_detected_and_recomputed(run_once):
    root, cfg, fits, cells, first = run_once
    path = root / "cells" / f"{cells[0]['key']}.json"
    entry = json.loads(path.read_text())
    true_mse = entry["value"]["metrics"]["mse"]
    entry["value"]["metrics"]["mse"] = true_mse / 10  # a better score, hash left as it was
    path.write_text(json.dumps(entry))
    again, warned = _rerun(root, cfg)
    assert len(warned) == 1 and str(path) in warned[0] and "SHA-256" in warned[0]
    assert again.header.run["cells_run"] == 1
    cell = cells[0]
    rec = next(r for r in again.records if (r.method, r.noise, r.seed) == (cell["method"], cell["noise"], cell["seed"]))
    assert rec.metrics["mse"] == true_mse
    assert _metrics(again) == _metrics(first)


def test_json_records_round_trip_and_damage_is_reported_once(tmp_path):
    cache = Cache(tmp_path)
    value = {"method": "m", "dataset": "d", "noise": "n", "seed": 0,
             "metrics": {"mse": 0.25, "fps": float("inf")}, "grid": (1, 2)}
    cache.put_json("cells", "k", value)
    assert cache.get_json("cells", "k") == {**value, "grid": [1, 2]}  # JSON: a tuple reads back as a list
    assert cache.get_json("cells", "absent") is None
    path = tmp_path / "cells" / "k.json"
    path.write_text(path.read_text()[:-20])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert cache.get_json("cells", "k") is None
        assert cache.get_json("cells", "k") is None  # removed: now a plain miss
    assert [str(w.message).split(":")[0] for w in caught] == [str(path)]
    assert not path.exists()


def test_a_hashed_cell_missing_its_fields_is_a_miss(tmp_path):
    cache = Cache(tmp_path)
    cache.put_json("cells", "k", {"method": "m"})
    with pytest.warns(CacheWarning, match="missing field.*dataset, noise, seed, metrics"):
        assert cache.get_json("cells", "k") is None
    cache.put_json("fits", "k", {"fit_seconds": 1.5})  # other kinds need no fields
    assert cache.get_json("fits", "k") == {"fit_seconds": 1.5}


def test_a_missing_fit_is_a_clear_error(tmp_path):
    cache = Cache(tmp_path)
    assert not cache.has_object("fits", "nothing")
    with pytest.raises(CacheError, match="no usable cached fit"):
        cache.get_object("fits", "nothing")


# -- what the serializer refuses at save time -------------------------------------------
class _Odd(Method):
    """Stores what it was told to in ``fit``: an odd object, or state without a trailing _."""

    def __init__(self, store: str = "object"):
        self.store = store

    def fit(self, train, validation=(), *, noise="paper", seed=0):
        if self.store == "object":
            self.model_ = object()
        else:
            self.model = np.zeros(3)
        return self

    def denoise(self, noisy, mask, skeleton, fps):
        return noisy


@pytest.mark.parametrize("store, message", [
    ("object", r"model \(test-odd\)\.model_: a builtins\.object is not plain data"),
    ("plain", r"attribute\(s\) model are neither parameters nor fitted state"),
])
def test_state_the_serializer_does_not_know_fails_when_stored(tmp_path, store, message):
    register_method("test-odd")(_Odd)
    try:
        model = create_method("test-odd", store=store).fit([])
        with pytest.raises(fitstate.FitStateError, match=message):
            Cache(tmp_path).put_object("fits", "k", model)
    finally:
        METHODS._items.pop("test-odd")
    assert not (tmp_path / "fits" / "k.fit").exists()


def test_an_unregistered_method_fails_when_stored(tmp_path):
    with pytest.raises(fitstate.FitStateError, match="no registered method builds it"):
        Cache(tmp_path).put_object("fits", "k", _Odd().fit([]))


def test_values_keep_their_types():
    model = create_method("identity")
    state = {"t": (1, 2.5, None), "d": {(0.5, 1): 2.0, 3: "x"}, "s": {"$odd": True},
             "f": [float("nan"), float("inf"), -0.0], "a": np.arange(6, dtype=np.int16).reshape(2, 3),
             "g": np.float32(1.5), "u": np.array(["ab", "c"])}
    model.state_ = state
    back = fitstate.loads(fitstate.dumps(model)).state_
    assert back["t"] == (1, 2.5, None) and back["d"] == {(0.5, 1): 2.0, 3: "x"} and back["s"] == {"$odd": True}
    assert np.isnan(back["f"][0]) and back["f"][1:] == [float("inf"), -0.0] and str(back["f"][2]) == "-0.0"
    assert back["a"].dtype == np.int16 and np.array_equal(back["a"], state["a"])
    assert type(back["g"]) is np.float32 and back["g"] == 1.5
    assert back["u"].tolist() == ["ab", "c"]
    with pytest.raises(fitstate.FitStateError, match=r"state_\['o'\]: arrays of dtype object"):
        model.state_ = {"o": np.array([None], dtype=object)}
        fitstate.dumps(model)


def test_torch_tensors_keep_dtype_and_bits():
    torch = pytest.importorskip("torch")
    model = create_method("identity")
    model.state_ = {"b": torch.tensor([1.5, -2.25, 3.0e-3], dtype=torch.bfloat16),
                    "w": torch.randn(3, 2, dtype=torch.float64).requires_grad_()}
    back = fitstate.loads(fitstate.dumps(model)).state_
    assert back["b"].dtype == torch.bfloat16 and torch.equal(back["b"], model.state_["b"])
    assert back["w"].requires_grad and torch.equal(back["w"], model.state_["w"])


# -- every registered method round-trips exactly ---------------------------------------
@pytest.fixture(scope="module")
def data():
    ds = get_dataset("synthetic")
    clip = ds.clips("test", limit=1)[0]
    return ds, clip, corrupt(clip, "paper", 0)


@pytest.mark.parametrize("name", list_methods() + ["butterworth+kalman"])
def test_every_method_denoises_the_same_after_the_cache(name, data, tmp_path):
    ds, clip, sample = data
    params = type(create_method(name)).conformance_params()
    model = fit_method(name, params, ds, "paper", limit=2)
    before = model.denoise(sample.noisy, sample.mask, clip.skeleton, clip.fps)
    cache = Cache(tmp_path)
    cache.put_object("fits", "k", model)
    assert cache.has_object("fits", "k")
    back = cache.get_object("fits", "k")
    assert type(back) is type(model) and back is not model
    assert repr(back.get_params()) == repr(model.get_params())
    after = back.denoise(sample.noisy, sample.mask, clip.skeleton, clip.fps)
    assert np.array_equal(before, after)
    # stored again, the archive is the same bytes: nothing is lost or added on the way
    cache.put_object("fits", "k2", back)
    assert (tmp_path / "fits" / "k2.fit").read_bytes() == (tmp_path / "fits" / "k.fit").read_bytes()


def test_a_fit_needing_torch_is_kept_where_torch_is_missing(tmp_path, monkeypatch):
    torch = pytest.importorskip("torch")
    from mocapbench._optional import MissingDependencyError

    model = create_method("identity")
    model.weights_ = torch.ones(2)
    cache = Cache(tmp_path)
    cache.put_object("fits", "k", model)

    def no_torch(module, **kw):
        raise MissingDependencyError(f"{module} is not installed")

    monkeypatch.setattr(fitstate, "require", no_torch)
    with pytest.raises(MissingDependencyError, match="torch is not installed"):
        cache.get_object("fits", "k")
    assert (tmp_path / "fits" / "k.fit").exists()  # a sound entry, not damaged: kept
    monkeypatch.undo()
    assert torch.equal(cache.get_object("fits", "k").weights_, torch.ones(2))


# -- what a key fingerprints ------------------------------------------------------------
def _package(root: Path, name: str, files: dict) -> None:
    pkg = root / name
    pkg.mkdir()
    for rel, text in files.items():
        (pkg / rel).parent.mkdir(parents=True, exist_ok=True)
        (pkg / rel).write_text(text)


@pytest.fixture
def lazy_package(tmp_path, monkeypatch):
    """A package whose modules reach each other only inside functions or by name."""
    name = f"lazypkg_{tmp_path.name.replace('-', '_')}"
    _package(tmp_path, name, {
        "__init__.py": "",
        "top.py": f"def run():\n    from {name} import inner\n    return inner.f()\n",
        "inner.py": f"KERNELS = '{name}.kernels'\n\ndef f():\n    from .sub.deep import g\n    return g\n",
        "kernels.py": "import numpy_that_is_not_installed\n",
        "sub/__init__.py": "",
        "sub/deep.py": "from .. import leaf as _leaf\nfrom .. import top\n\ndef g():\n    return _leaf\n",
        "leaf.py": "X = 1\n",
        "unused.py": "Y = 2\n",
    })
    monkeypatch.syspath_prepend(str(tmp_path))
    yield name, tmp_path / name
    for key in [k for k in sys.modules if k == name or k.startswith(name + ".")]:
        del sys.modules[key]


def test_the_closure_follows_imports_inside_functions_and_modules_named_by_string(lazy_package):
    name, _ = lazy_package
    closure = module_closure([f"{name}.top"], root=name)
    assert closure == sorted(f"{name}.{m}" for m in ("top", "inner", "kernels", "sub.deep", "leaf"))
    # found from the sources alone: nothing imported (kernels would fail to import)
    assert not [k for k in sys.modules if k.startswith(name)]


def test_an_edit_to_a_lazily_imported_module_changes_the_fingerprint(lazy_package):
    name, path = lazy_package
    before = source_fingerprint(module_closure([f"{name}.top"], root=name))
    (path / "unused.py").write_text("Y = 3\n")
    assert source_fingerprint(module_closure([f"{name}.top"], root=name)) == before
    (path / "sub" / "deep.py").write_text((path / "sub" / "deep.py").read_text() + "\n# edited\n")
    assert source_fingerprint(module_closure([f"{name}.top"], root=name)) != before


def test_a_network_method_fingerprints_its_model_and_training_modules_without_importing_torch():
    code = (
        "import sys\n"
        "from mocapbench.cache import method_modules\n"
        "from mocapbench.methods import create_method\n"
        "mods = method_modules(create_method('hybrid-pca'))\n"
        "print('torch' in sys.modules, 'numba' in sys.modules)\n"
        "print(' '.join(mods))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[0] == "False False"
    mods = set(out[1].split())
    # the same in this process, where the leaderboard, torch and much else are imported
    import mocapbench.leaderboard  # noqa: F401

    assert mods == set(method_modules(create_method("hybrid-pca")))
    for part in ("_hybrid_model", "_gru_model", "_gru_train", "_checkpoint", "pca", "hybrid"):
        assert f"mocapbench.methods.{part}" in mods
    assert "mocapbench.methods.kalman" not in mods  # not every method: only what it uses


def test_a_compiled_kernel_module_loaded_by_name_is_in_its_methods_key():
    assert "mocapbench.methods._ik_kernels" in method_modules(create_method("ik"))
    assert "mocapbench.methods._ik_kernels" in method_modules(create_method("butterworth"))  # its smooth fill
    assert "mocapbench.methods._ik_kernels" not in method_modules(create_method("kalman"))
    assert "mocapbench.methods._pca_kernels" in method_modules(create_method("pca-window"))
    assert "mocapbench.methods._kalman_kernels" in method_modules(create_method("kalman"))


def test_the_metric_and_dataset_fingerprints_cover_their_submodules():
    metrics = module_closure(leaderboard.METRIC_MODULES)
    assert {"mocapbench.metrics.core", "mocapbench.metrics.extra", "mocapbench.metrics.world"} <= set(metrics)
    data = module_closure(["mocapbench.datasets.bvh_dataset"])  # the BVH datasets' module
    assert {"mocapbench.datasets.bvh", "mocapbench.datasets.bvh_numbers", "mocapbench.datasets._kernels",
            "mocapbench.datasets.kinematics"} <= set(data)
