"""`score` against damaged, hostile or odd files: one clear error naming the file, never a
traceback, never an allocation the file cannot back, never non-JSON output."""

import io
import json
import math
import tracemalloc
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mocapbench.cli import main
from mocapbench.cli import benchmark_io as bio
from mocapbench.cli._common import print_json
from mocapbench.errors import InputError, MocapbenchError

T, J = 12, 4


def _bench(folder, name="clip", **override):
    rng = np.random.default_rng(0)
    arrays = dict(clean=rng.normal(size=(T, J, 3)), noisy=rng.normal(size=(T, J, 3)), mask=np.ones((T, J), bool),
                  parents=np.array([-1, 0, 1, 2]), root=np.int64(0), fps=np.float64(30.0),
                  joint_names=np.array(["Hips", "Spine", "Neck", "Head"]), offsets=np.ones((J, 3)) * 0.1,
                  origin=np.zeros(3))
    arrays.update(override)
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / f"{name}.npz", **{k: v for k, v in arrays.items() if v is not None})
    return arrays


def _score(tmp_path, capsys):
    rc = main(["score", str(tmp_path / "bench"), "--pred", str(tmp_path / "pred")])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err.strip()


def _pred_path(tmp_path):
    (tmp_path / "pred").mkdir(exist_ok=True)
    return tmp_path / "pred" / "clip.npy"


def _npy_with_header(shape, descr="<f8", data=b""):
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue() + data


def test_a_good_prediction_scores_in_strict_json(tmp_path, capsys):
    arrays = _bench(tmp_path / "bench")
    np.save(_pred_path(tmp_path), arrays["clean"].astype(np.float32))  # float32 is fine
    rc, out, err = _score(tmp_path, capsys)
    assert rc == 0, err
    doc = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    from mocapbench.evaluation import score_arrays

    skeleton = bio.load_npz(tmp_path / "bench" / "clip.npz")[1]
    expect = score_arrays(arrays["clean"], arrays["clean"].astype(np.float32), skeleton)
    assert doc["clips"]["clip"] == pytest.approx(expect) and 0 < doc["clips"]["clip"]["mpjpe"] < 1e-3


@pytest.mark.parametrize("content, words", [
    (b"", "the file is empty (0 bytes)"),
    (b"\x93NUMPY", "not a readable .npy array"),
    (b"garbage that is not numpy", "not a readable .npy array"),
    (_npy_with_header((5_000_000, 1_000_000, 1_000)), "above the"),  # 45 TiB claimed by 128 bytes
    (_npy_with_header((T, J, 3), data=b"\0" * 17), "truncated or damaged"),
    (_npy_with_header((T, J, 3), data=b"\0" * (T * J * 3 * 8 + 5)), f"{T * J * 3 * 8 + 5:,} follow"),
    (_npy_with_header((-1, J, 3)), "negative shape"),
    (_npy_with_header((T, J, 3), descr=[("x", "<f8"), ("y", "<f8")]), "structured dtype"),
    (_npy_with_header((T, J, 3), descr="|b1", data=b"\0" * (T * J * 3)), "dtype bool"),
    (_npy_with_header((T, J, 3), descr="<c16", data=b"\0" * (T * J * 3 * 16)), "real floating"),
    (_npy_with_header((T, J, 3), descr="<i8", data=b"\0" * (T * J * 3 * 8)), "real floating"),
    (_npy_with_header((T, J, 3), descr="|O"), "structured dtype"),
])
def test_bad_prediction_files_are_one_line_errors(tmp_path, capsys, content, words):
    _bench(tmp_path / "bench")
    _pred_path(tmp_path).write_bytes(content)
    tracemalloc.start()
    try:
        rc, out, err = _score(tmp_path, capsys)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert rc == 2 and out == "" and len(err.splitlines()) == 1 and "clip.npy" in err and words in err, err
    assert peak < 50e6  # nothing near the claimed size was allocated


def test_an_npz_renamed_npy_is_named_as_such(tmp_path, capsys):
    _bench(tmp_path / "bench")
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    _pred_path(tmp_path).write_bytes((tmp_path / "x.npz").read_bytes())
    rc, _, err = _score(tmp_path, capsys)
    assert rc == 2 and "is a zip archive (an .npz?)" in err and "clip.npy" in err


def test_non_finite_predictions_are_refused(tmp_path, capsys):
    arrays = _bench(tmp_path / "bench")
    pred = arrays["clean"].copy()
    pred[3, 1, 2] = np.inf
    np.save(_pred_path(tmp_path), pred)
    rc, out, err = _score(tmp_path, capsys)
    assert rc == 2 and out == "" and "NaN or inf" in err and "clip.npy" in err


@pytest.mark.parametrize("override, words", [
    (dict(parents=np.array([-1, 0, 1])), "parents has shape (3,); (4,) is needed"),
    (dict(parents=np.array([-1, 0, 5, 2])), "inconsistent skeleton arrays"),
    (dict(parents=np.array([-1, -1, 1, 2])), "inconsistent skeleton arrays"),
    (dict(root=np.int64(3)), "inconsistent skeleton arrays"),
    (dict(root=np.array([0, 1])), "root must be one integer"),
    (dict(joint_names=np.array(["a", "b", "c"])), "clean has shape (12, 4, 3); (T, 3, 3) is needed"),
    (dict(offsets=np.zeros((3, 3))), "offsets has shape (3, 3)"),
    (dict(noisy=np.zeros((T, J, 2))), "noisy has shape"),
    (dict(mask=np.ones((T, 2), bool)), "mask has shape"),
    (dict(clean=np.zeros((T, J))), "clean has shape"),
    (dict(parents=np.array([-1.0, 0, 1, 2])), "array 'parents' has dtype float64"),
    (dict(joint_names=np.arange(J)), "array 'joint_names' has dtype int64"),
    (dict(clean=np.zeros((T, J, 3), complex)), "array 'clean' has dtype complex128"),
    (dict(mask=np.ones((T, J))), "array 'mask' has dtype float64"),
    (dict(joint_names=None), "missing arrays ['joint_names']"),
])
def test_inconsistent_benchmark_files_are_clear(tmp_path, capsys, override, words):
    _bench(tmp_path / "bench", **override)
    np.save(_pred_path(tmp_path), np.zeros((T, J, 3)))
    rc, out, err = _score(tmp_path, capsys)
    assert rc == 2 and out == "" and len(err.splitlines()) == 1 and "clip.npz" in err and words in err, err


def test_nan_in_the_reference_is_refused(tmp_path, capsys):
    clean = np.random.default_rng(1).normal(size=(T, J, 3))
    clean[5, 2, 0] = np.nan
    _bench(tmp_path / "bench", clean=clean)
    np.save(_pred_path(tmp_path), np.zeros((T, J, 3)))
    rc, _, err = _score(tmp_path, capsys)
    assert rc == 2 and "clean holds 1 NaN or infinite values (the first at frame 5, joint 2)" in err


def test_truncated_and_lying_npz_files(tmp_path, capsys):
    _bench(tmp_path / "bench")
    path = tmp_path / "bench" / "clip.npz"
    whole = path.read_bytes()
    np.save(_pred_path(tmp_path), np.zeros((T, J, 3)))
    for cut in (0, 10, len(whole) // 2, len(whole) - 30):
        path.write_bytes(whole[:cut])
        rc, _, err = _score(tmp_path, capsys)
        assert rc == 2 and len(err.splitlines()) == 1 and "clip.npz" in err and "Traceback" not in err, (cut, err)
    # a member whose header claims 45 TiB
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("clean.npy", _npy_with_header((5_000_000, 1_000_000, 1_000)))
    rc, _, err = _score(tmp_path, capsys)
    assert rc == 2 and "array 'clean' claims shape" in err and "refused before reading" in err


def test_a_metric_that_is_not_finite_is_refused_not_printed(tmp_path, capsys, monkeypatch):
    arrays = _bench(tmp_path / "bench")
    np.save(_pred_path(tmp_path), arrays["clean"])
    import mocapbench.evaluation as ev

    monkeypatch.setattr(ev, "score_arrays", lambda c, p, s: {"mse": 0.0, "grad_ratio": math.nan})
    rc, out, err = _score(tmp_path, capsys)
    assert rc == 2 and out == "" and "metric grad_ratio of clip 'clip' is nan" in err


def test_print_json_is_strict_and_prints_nothing_on_failure():
    buf = io.StringIO()
    with pytest.raises(MocapbenchError, match="NaN or infinite"):
        print_json({"a": [1.0, float("inf")]}, out=buf)
    assert buf.getvalue() == ""
    print_json({"a": 1.5}, out=buf)
    assert json.loads(buf.getvalue()) == {"a": 1.5}


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=400), keep=st.integers(0, 200))
def test_any_bytes_as_a_prediction_never_traceback(tmp_path, data, keep):
    """A valid .npy prefix followed by random bytes, or random bytes alone: a clean array or
    an InputError, nothing else."""
    good = io.BytesIO()
    np.save(good, np.zeros((T, J, 3)))
    content = good.getvalue()[:keep] + data
    path = tmp_path / "p.npy"
    path.write_bytes(content)
    try:
        arr = bio.load_npy(path)
    except InputError as exc:
        assert "p.npy" in str(exc) and "\n" not in str(exc)
    else:
        assert arr.dtype.kind == "f" and arr.nbytes <= len(content)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=st.lists(st.tuples(st.integers(0, 10**9), st.integers(0, 255)), min_size=1, max_size=8),
       cut=st.one_of(st.none(), st.integers(0, 10**9)))
def test_any_damage_to_a_benchmark_file_never_tracebacks(tmp_path, flips, cut):
    """A valid benchmark .npz with bytes changed and possibly cut short: a clean load or an
    InputError naming the file."""
    folder = tmp_path / "b"
    _bench(folder)
    path = folder / "clip.npz"
    raw = bytearray(path.read_bytes())
    for at, value in flips:
        raw[at % len(raw)] = value
    if cut is not None:
        raw = raw[: cut % len(raw)]
    path.write_bytes(bytes(raw))
    try:
        data, skeleton = bio.load_npz(path)
    except InputError as exc:
        assert "clip.npz" in str(exc) and "\n" not in str(exc)
    else:
        assert data["clean"].shape == (T, skeleton.n_joints, 3) and np.isfinite(data["clean"]).all()
