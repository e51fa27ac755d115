"""The one atomic writer: complete or absent, never clobbers, all-or-nothing groups, clear errors."""

import os
import stat

import numpy as np
import pytest

from mocapbench import io as outio
from mocapbench.cli import main
from mocapbench.datasets import bvh
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.errors import MocapbenchError

needs_posix_perms = pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0,
                                       reason="folder permissions are not enforced here (not POSIX, or root)")


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


def test_text_bytes_and_callback_land_whole_with_umask_permissions(tmp_path):
    old = os.umask(0o027)
    try:
        outio.write_atomic(tmp_path / "a.txt", "héllo\n")
        outio.write_atomic(tmp_path / "sub" / "deeper" / "b.bin", b"\x00\x01")
        outio.write_atomic(tmp_path / "c.npz", lambda p: np.savez(p, x=np.arange(3)))
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").read_bytes() == "héllo\n".encode()
    assert (tmp_path / "sub" / "deeper" / "b.bin").read_bytes() == b"\x00\x01"
    with np.load(tmp_path / "c.npz") as z:
        assert z["x"].tolist() == [0, 1, 2]
    for name in ("a.txt", "c.npz"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o640
    assert _listing(tmp_path) == ["a.txt", "c.npz", "sub"]  # no temporary file left


def test_refuses_an_existing_file_without_overwrite(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("keep")
    with pytest.raises(outio.OutputExistsError, match=r"a\.txt already exists; pass --force"):
        outio.write_atomic(target, "new")
    assert target.read_text() == "keep"
    outio.write_atomic(target, "new", overwrite=True)
    assert target.read_text() == "new" and _listing(tmp_path) == ["a.txt"]


def test_a_file_appearing_meanwhile_is_not_clobbered(tmp_path, monkeypatch):
    target = tmp_path / "a.txt"
    real = outio._stage

    def racing(path, data, *rest):
        tmp = real(path, data, *rest)
        path.write_text("theirs")  # another process wins the race after our check
        return tmp

    monkeypatch.setattr(outio, "_stage", racing)
    with pytest.raises(outio.OutputExistsError):
        outio.write_atomic(target, "ours")
    assert target.read_text() == "theirs" and _listing(tmp_path) == ["a.txt"]


def test_disk_full_and_mkstemp_failure_are_output_errors_naming_the_path(tmp_path, monkeypatch):
    def full(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(outio.OutputError, match=r"cannot write .*a\.txt: No space left on device"):
        outio.write_atomic(tmp_path / "a.txt", "x")
    monkeypatch.undo()
    assert _listing(tmp_path) == []

    def no_temp(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(outio.tempfile, "mkstemp", no_temp)
    with pytest.raises(outio.OutputError, match=r"cannot write .*b\.txt: Permission denied") as info:
        outio.write_atomic(tmp_path / "b.txt", "x")
    assert info.value.path == tmp_path / "b.txt" and isinstance(info.value, MocapbenchError)


def test_a_file_where_a_folder_should_be_is_clear(tmp_path):
    (tmp_path / "blocker").write_text("")
    with pytest.raises(outio.OutputError, match=r"cannot create folder .*blocker"):
        outio.write_atomic(tmp_path / "blocker" / "a.txt", "x")


@needs_posix_perms
def test_unwritable_folder_is_one_line_exit_2_in_the_cli(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    src = tmp_path / "in.bvh"
    src.write_text(cmu_style_bvh(n_frames=5))
    ro.chmod(0o500)
    try:
        with pytest.raises(outio.OutputError, match="Permission denied"):
            outio.write_atomic(ro / "a.txt", "x")
        for argv in (["convert", str(src), str(ro / "p.npy")],
                     ["convert", str(src), str(ro / "new" / "p.csv")],
                     ["view", str(src), "-o", str(ro / "v.html"), "-q"],
                     ["denoise", str(src), "-m", "identity", "-o", str(ro / "d.bvh"), "-q"]):
            assert main(argv) == 2, argv
            err = capsys.readouterr().err.strip()
            assert len(err.splitlines()) == 1 and str(ro) in err and "Traceback" not in err, err
        assert _listing(ro) == []
    finally:
        ro.chmod(0o700)


def test_every_writer_turns_a_refused_temp_file_into_one_line(tmp_path, capsys, monkeypatch):
    """What an unwritable folder does (simulated, so it also holds when run as root)."""
    src = tmp_path / "in.bvh"
    src.write_text(cmu_style_bvh(n_frames=5))
    out = tmp_path / "out"

    def refused(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(outio.tempfile, "mkstemp", refused)
    for argv in (["convert", str(src), str(out / "p.npy")],
                 ["view", str(src), "-o", str(out / "v.html"), "-q"],
                 ["denoise", str(src), "-m", "identity", "-o", str(out / "d.bvh"), "-q"]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "Permission denied" in err and str(out) in err, err
    assert _listing(out) == []


def test_a_folder_that_cannot_be_created_is_one_line_in_every_writer(tmp_path, capsys, monkeypatch):
    src = tmp_path / "in.bvh"
    src.write_text(cmu_style_bvh(n_frames=5))
    out = tmp_path / "new"

    def refused(self, *a, **k):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(type(out), "mkdir", refused)
    for argv in (["convert", str(src), str(out / "p.npy")],
                 ["view", str(src), "-o", str(out / "v.html"), "-q"],
                 ["denoise", str(src), "-m", "identity", "-o", str(out / "d.bvh"), "-q"],
                 ["denoise", str(src), str(src.with_name("in2.bvh")), "-m", "identity", "-o", str(out), "-q"],
                 ["corrupt", "--dataset", "synthetic", "--limit", "1", "--out", str(out)]):
        src.with_name("in2.bvh").write_text(src.read_text())
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and f"cannot create folder {out}: Permission denied" in err, err
    assert not out.exists()


def _two(tmp_path):
    a, b = tmp_path / "out.bvh.missing.json", tmp_path / "out.bvh"
    a.write_text("old sidecar")
    b.write_text("old bvh")
    return a, b


def test_write_all_restores_every_old_file_when_the_second_replace_fails(tmp_path, monkeypatch):
    a, b = _two(tmp_path)
    real = os.replace

    def failing(src, dst, *args, **kw):
        if os.fspath(dst) == os.fspath(b):
            raise OSError(5, "Input/output error")
        return real(src, dst, *args, **kw)

    monkeypatch.setattr(os, "replace", failing)
    with pytest.raises(outio.OutputError, match=r"cannot write .*out\.bvh: Input/output error"):
        outio.write_all({a: "new sidecar", b: "new bvh"}, overwrite=True)
    assert a.read_text() == "old sidecar" and b.read_text() == "old bvh"
    assert _listing(tmp_path) == ["out.bvh", "out.bvh.missing.json"]


@pytest.mark.parametrize("exc", [KeyboardInterrupt, MemoryError])
def test_write_all_rolls_back_on_interruption_after_the_first_file_landed(tmp_path, monkeypatch, exc):
    a, b = _two(tmp_path)
    new = tmp_path / "out.npy"
    real = os.replace
    seen = []

    def interrupted(src, dst, *args, **kw):
        seen.append(os.fspath(dst))
        if os.fspath(dst) == os.fspath(b):
            raise exc
        return real(src, dst, *args, **kw)

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(exc):
        outio.write_all({a: "new sidecar", new: b"positions", b: "new bvh"}, overwrite=True)
    assert os.fspath(a) in seen  # the sidecar had been replaced before the failure
    assert a.read_text() == "old sidecar" and b.read_text() == "old bvh" and not new.exists()
    assert _listing(tmp_path) == ["out.bvh", "out.bvh.missing.json"]


def test_write_all_refuses_before_writing_and_succeeds_whole(tmp_path):
    a, b = _two(tmp_path)
    c = tmp_path / "c.txt"
    with pytest.raises(outio.OutputExistsError):
        outio.write_all({c: "c", a: "x"})
    assert not c.exists()
    with pytest.raises(outio.OutputError, match="named twice"):
        outio.write_all({c: "1", tmp_path / "sub" / ".." / "c.txt": "2"}, overwrite=True)
    assert outio.write_all({a: "A", b: "B", c: "C"}, overwrite=True) == [a, b, c]
    assert (a.read_text(), b.read_text(), c.read_text()) == ("A", "B", "C")
    assert _listing(tmp_path) == ["c.txt", "out.bvh", "out.bvh.missing.json"]  # no backups left


def test_denoise_force_failure_keeps_the_old_outputs(tmp_path, monkeypatch):
    """--force over an earlier run, the BVH's rename failing: the old sidecar survives."""
    src = tmp_path / "in.bvh"
    src.write_text(cmu_style_bvh(n_frames=20))
    out = tmp_path / "out" / "d.bvh"
    args = ["denoise", str(src), "-m", "identity", "-o", str(out), "-q"]
    assert main(args) == 0
    sidecar = out.with_name(out.name + ".missing.json")
    before = {p: p.read_bytes() for p in (out, sidecar)}
    real = os.replace

    def failing(src_, dst, *a, **k):
        if os.fspath(dst) == os.fspath(out):
            raise OSError(28, "No space left on device")
        return real(src_, dst, *a, **k)

    monkeypatch.setattr(os, "replace", failing)
    assert main(args + ["--force", "--missing-zero"]) == 2
    assert {p: p.read_bytes() for p in (out, sidecar)} == before
    assert _listing(out.parent) == ["d.bvh", "d.bvh.missing.json"]


def test_bvh_write_atomic_delegates(tmp_path):
    out = tmp_path / "a.bvh"
    bvh.write_atomic(out, "x")
    with pytest.raises(outio.OutputExistsError):
        bvh.write_atomic(out, "y")
    assert out.read_text() == "x"
