"""Writing BVH (dumps / save) and the ``mocapbench convert`` command."""

import os

import numpy as np
import pytest

from mocapbench.cli import main
from mocapbench.datasets import bvh
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.errors import MocapbenchError


def _size(positions):
    return float(np.ptp(positions.reshape(-1, 3), axis=0).max())


def _round_trip(b):
    again = bvh.loads(bvh.dumps(b), path="again.bvh")
    assert again.skeleton.names == b.skeleton.names
    np.testing.assert_array_equal(again.skeleton.parents, b.skeleton.parents)
    assert again.skeleton.channels == b.skeleton.channels
    assert again.frame_time == b.frame_time and again.n_frames == b.n_frames
    p, q = b.positions(end_sites=True), again.positions(end_sites=True)
    np.testing.assert_allclose(q, p, atol=1e-6 * _size(p), rtol=0)
    return again


def test_round_trip_cmu_style():
    b = bvh.loads(cmu_style_bvh(n_frames=120))
    again = _round_trip(b)
    # 10 significant digits keep the sample's 6-decimal values exactly
    np.testing.assert_array_equal(again.motion, b.motion)
    assert bvh.dumps(again) == bvh.dumps(b)  # writing is a fixed point


def test_round_trip_of_arbitrary_values_to_the_requested_precision():
    b = bvh.loads(cmu_style_bvh(n_frames=10))
    b.motion = b.motion + np.random.default_rng(0).normal(0, 1e-3, b.motion.shape) * np.pi
    again = bvh.loads(bvh.dumps(b, digits=17))
    np.testing.assert_array_equal(again.motion, b.motion)  # 17 digits: bit-exact
    coarse = bvh.loads(bvh.dumps(b, digits=6))
    np.testing.assert_allclose(coarse.motion, b.motion, rtol=1e-5, atol=1e-6)


def test_dumps_layout():
    b = bvh.loads(cmu_style_bvh(n_frames=2))
    text = bvh.dumps(b)
    lines = text.split("\n")
    assert lines[:4] == ["HIERARCHY", "ROOT Hips", "{", "\tOFFSET 0 0 0"]
    assert "\tJOINT LHipJoint" in lines and "MOTION" in lines
    i = lines.index("MOTION")
    assert lines[i + 1] == "Frames: 2" and lines[i + 2] == "Frame Time: 0.008333"
    assert len(lines[i + 3].split()) == 96 and text.endswith("\n")
    assert text.count("End Site") == 7


def test_zero_frame_file_round_trips():
    b = bvh.loads(cmu_style_bvh(n_frames=0))
    assert bvh.loads(bvh.dumps(b)).n_frames == 0


@pytest.mark.data
def test_round_trip_shared_clip(bandai_files):
    f = next(p for p in bandai_files if "walk_normal_002" in p.name)
    b = bvh.load(f)
    again = _round_trip(b)
    np.testing.assert_array_equal(again.motion, b.motion)
    np.testing.assert_array_equal(again.skeleton.offsets, b.skeleton.offsets)


# -- save: atomic, never clobbers ------------------------------------------------------
def test_save_writes_and_refuses_to_overwrite(tmp_path):
    b = bvh.loads(cmu_style_bvh(n_frames=5))
    out = tmp_path / "a.bvh"
    bvh.save(b, out)
    assert bvh.load(out).n_frames == 5
    before = out.read_bytes()
    b5 = bvh.loads(cmu_style_bvh(n_frames=7))
    with pytest.raises(MocapbenchError, match="already exists"):
        bvh.save(b5, out)
    assert out.read_bytes() == before
    bvh.save(b5, out, overwrite=True)
    assert bvh.load(out).n_frames == 7
    assert sorted(os.listdir(tmp_path)) == ["a.bvh"]  # no temporary file left behind
    plain = tmp_path / "plain"
    plain.write_text("x")
    assert out.stat().st_mode == plain.stat().st_mode  # the permissions open() would give


def test_save_failure_leaves_nothing(tmp_path, monkeypatch):
    b = bvh.loads(cmu_style_bvh(n_frames=5))
    out = tmp_path / "b.bvh"

    def broken_fsync(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(MocapbenchError, match="No space left"):
        bvh.save(b, out)
    assert os.listdir(tmp_path) == []


def test_save_into_missing_folder(tmp_path):
    with pytest.raises(MocapbenchError, match="does not exist"):
        bvh.save(bvh.loads(cmu_style_bvh(n_frames=1)), tmp_path / "no" / "x.bvh")


# -- mocapbench convert -----------------------------------------------------------------
@pytest.fixture
def cmu_file(tmp_path):
    f = tmp_path / "cmu.bvh"
    f.write_text(cmu_style_bvh(n_frames=30))
    return f


def test_convert_npy(cmu_file, tmp_path):
    out = tmp_path / "pos.npy"
    assert main(["convert", str(cmu_file), str(out), "-q"]) == 0
    arr = np.load(out)
    b = bvh.load(cmu_file)
    assert arr.shape == (30, 31, 3) and arr.dtype == np.float64
    np.testing.assert_array_equal(arr, b.positions())


def test_convert_csv_with_end_sites(cmu_file, tmp_path):
    out = tmp_path / "pos.csv"
    assert main(["convert", str(cmu_file), str(out), "--end-sites", "-q"]) == 0
    header, *rows = out.read_text().strip("\n").split("\n")
    cols = header.split(",")
    assert cols[:4] == ["Hips_x", "Hips_y", "Hips_z", "LHipJoint_x"]
    assert cols[-3:] == ["RThumb_End_x", "RThumb_End_y", "RThumb_End_z"]
    assert len(cols) == 3 * (31 + 7) and len(rows) == 30
    values = np.array([[float(v) for v in r.split(",")] for r in rows]).reshape(30, 38, 3)
    expect = bvh.load(cmu_file).positions(end_sites=True)
    np.testing.assert_allclose(values, expect, rtol=1e-9, atol=1e-9)


def test_convert_refuses_to_overwrite_without_force(cmu_file, tmp_path, capsys):
    out = tmp_path / "pos.npy"
    out.write_bytes(b"keep me")
    assert main(["convert", str(cmu_file), str(out)]) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "--force" in err and "Traceback" not in err
    assert out.read_bytes() == b"keep me"
    assert main(["convert", str(cmu_file), str(out), "--force", "-q"]) == 0
    assert np.load(out).shape == (30, 31, 3)


def test_convert_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.bvh"
    bad.write_text(cmu_style_bvh(n_frames=3).rstrip("\n")[:-20])
    assert main(["convert", str(bad), str(tmp_path / "o.npy")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"{bad}:" in err and "truncated" in err
    assert not (tmp_path / "o.npy").exists()
    assert main(["convert", str(bad), str(tmp_path / "o.txt")]) == 2
    assert ".npy or .csv" in capsys.readouterr().err
    assert main(["convert", str(tmp_path / "none.bvh"), str(tmp_path / "o.npy")]) == 2
    assert "cannot read" in capsys.readouterr().err
