"""Counts on the command line, `view` on absurd coordinates, checkpoints that hold code:
each a clear error (exit 2) naming the option or the file."""

import argparse
import pickle

import numpy as np
import pytest

from mocapbench.cli import build_parser, main
from mocapbench.cli._common import MAX_SEEDS, count, seed_type
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.errors import MocapbenchError


# -- counts --------------------------------------------------------------------------
def test_count_type_bounds_and_reasons():
    seeds = count(1, MAX_SEEDS, "each seed is one more pass")
    assert seeds("1") == 1 and seeds(" 1000 ") == 1000
    for text, words in (("0", "at least 1"), ("-3", "at least 1"), ("1001", "at most 1,000 (each seed is one more pass)"),
                        ("100000000000", "too large"), ("2.5", "not a whole number"), ("1e3", "not a whole number"),
                        ("٣", "not a whole number"), ("", "not a whole number")):
        with pytest.raises(argparse.ArgumentTypeError, match=words.replace("(", r"\(").replace(")", r"\)")):
            seeds(text)
    assert seed_type()("0") == 0 and seed_type()(str(2**63 - 1)) == 2**63 - 1
    with pytest.raises(argparse.ArgumentTypeError, match="at most"):
        seed_type()(str(2**63))


COUNT_CASES = [
    (["evaluate", "--method", "identity", "--dataset", "synthetic"], "--seeds", ["0", "-1", "100000000000"]),
    (["evaluate", "--method", "identity", "--dataset", "synthetic"], "--limit", ["0", "-1"]),
    (["leaderboard", "--quick"], "--seeds", ["0", "100000000000"]),
    (["leaderboard", "--quick"], "--limit", ["0", "-1"]),
    (["leaderboard", "--quick"], "--workers", ["0", "100000"]),
    (["corrupt", "--dataset", "synthetic", "--out", "unused"], "--limit", ["0", "-1"]),
    (["corrupt", "--dataset", "synthetic", "--out", "unused"], "--seed", ["-1", "x"]),
    (["train", "gru-1x512", "--dataset", "synthetic", "--out", "unused.pt"], "--iterations", ["0", "-5"]),
    (["sweep", "gru-*", "--dataset", "synthetic", "--out-dir", "unused"], "--seed", ["-2"]),
    (["denoise", "in.bvh", "-m", "identity", "-o", "out.bvh"], "--seed", ["-1"]),
]


@pytest.mark.parametrize("argv, option, values", COUNT_CASES)
def test_bad_counts_exit_2_naming_the_option(argv, option, values, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for value in values:
        with pytest.raises(SystemExit) as exc:
            main(argv + [f"{option}={value}"])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith(f"mocapbench {argv[0]}: error: argument {option}:"), err
        assert "Traceback" not in "\n".join(err)
    assert list(tmp_path.iterdir()) == []  # refused before any work


def test_every_count_option_of_the_cli_is_bounded():
    """No option that takes a count is a bare int (a count of 0, -1 or 1e11 must be refused)."""
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    counted = {"seeds", "limit", "iterations", "workers", "seed"}
    for name, p in sub.choices.items():
        actions = list(p._actions)
        for a in p._actions:
            if a.dest == "data_command":
                actions += [x for q in a.choices.values() for x in q._actions]
        for a in actions:
            if a.dest in counted and name != "plot":  # plot's figure seed belongs to the plots
                assert a.type is not int and getattr(a.type, "__name__", "") == "count", (name, a.dest)


# -- view ------------------------------------------------------------------------------
# The parser may warn about such values itself; the viewer's own answer is what is tested here.
pytestmark = pytest.mark.filterwarnings("ignore:.*in magnitude")


def _bvh_with(tmp_path, value, frame=1, col=1):
    text = cmu_style_bvh(n_frames=4).splitlines()
    i = text.index("MOTION")
    row = text[i + 3 + frame].split()
    row[col] = value
    text[i + 3 + frame] = " ".join(row)
    path = tmp_path / f"clip_{value.replace('.', '_')}.bvh"
    path.write_text("\n".join(text) + "\n")
    return path


@pytest.mark.parametrize("value, words", [("1e308", None),  # the parser may refuse it first: either way one line
                                         ("-1e308", None),
                                         ("1e12", "m from the origin, beyond the 1,000 km"),
                                         ("-3e140", "m from the origin")])
def test_view_refuses_absurd_coordinates_in_one_line(tmp_path, capsys, value, words):
    src = _bvh_with(tmp_path, value)
    out = tmp_path / "v.html"
    assert main(["view", str(src), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(src) in err and "Traceback" not in err, err
    assert words is None or ("frame 1, Hips" in err and words in err), err
    assert not out.exists()


def test_non_finite_positions_are_named():
    from mocapbench.errors import InputError
    from mocapbench.viewer import _check_drawable

    pos = np.zeros((3, 2, 3))
    _check_drawable(pos, ["a", "b"], "x.bvh")
    pos[2, 1, 0] = np.nan
    pos[2, 0, 2] = 2e6
    with pytest.raises(InputError, match=r"x\.bvh: frame 2, a z: the position is 2e\+06 m from the origin.*1 frame"):
        _check_drawable(pos, ["a", "b"], "x.bvh")
    pos[2, 0, 2] = 0
    with pytest.raises(InputError, match=r"frame 2, b x: the position is not finite"):
        _check_drawable(pos, ["a", "b"], "x.bvh")


def test_view_draws_a_long_journey_exactly(tmp_path):
    from mocapbench.viewer import decode_positions, extract_data, load_clip, write_viewer

    src = _bvh_with(tmp_path, "5e7")  # 500 km in centimetres: far, but drawable
    out, clips = write_viewer([src], tmp_path / "v.html", units="cm")
    entry = extract_data(out.read_text())["clips"][0]
    assert entry["dtype"] == "i4"
    np.testing.assert_allclose(decode_positions(entry), load_clip(src, units="cm").positions, atol=5e-4)


# -- checkpoints ----------------------------------------------------------------------
torch = pytest.importorskip("torch")
from mocapbench.methods import _checkpoint as ck  # noqa: E402  (needs torch)


class _Planted:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import pathlib

        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


def _good(path):
    return ck.save_checkpoint(path, {"a": 1}, {"w": torch.arange(3.0)})


def test_a_checkpoint_holding_code_is_refused_without_torch_advice(tmp_path):
    path = _good(tmp_path / "m.pt")
    payload = torch.load(path, weights_only=True)
    marker = tmp_path / "ran"
    payload["extra"] = _Planted(marker)
    torch.save(payload, path)
    with pytest.raises(MocapbenchError) as info:
        ck.load_checkpoint(path)
    text = str(info.value)
    assert "refused to load" in text and "pathlib" in text and "\n" not in text
    assert "weights_only" not in text and "will likely succeed" not in text
    assert not marker.exists()


def test_refusal_does_not_depend_on_torch_wording(tmp_path, monkeypatch):
    """Whatever torch's message says (it changed in 2.13), the type decides."""
    path = _good(tmp_path / "m.pt")

    def refuse(*a, **k):
        raise pickle.UnpicklingError("Weights only load failed. Re-running `torch.load` with `weights_only` set to "
                                     "`False` will likely succeed. New wording without any known marker.")

    monkeypatch.setattr(ck.torch, "load", refuse)
    with pytest.raises(MocapbenchError, match="refused to load") as info:
        ck.load_checkpoint(path)
    assert "weights_only" not in str(info.value) and "likely succeed" not in str(info.value)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(MocapbenchError, match="not a readable checkpoint") as info:
        ck.load_checkpoint(junk)
    assert "weights_only" not in str(info.value)


def test_truncated_checkpoint_and_failed_save_keep_the_old_file(tmp_path, monkeypatch):
    path = _good(tmp_path / "m.pt")
    before = path.read_bytes()
    (tmp_path / "t.pt").write_bytes(before[: len(before) // 2])
    with pytest.raises(MocapbenchError, match="not a readable checkpoint"):
        ck.load_checkpoint(tmp_path / "t.pt")

    def full(obj, f, *a, **k):
        raise RuntimeError("[enforce fail at inline_container.cc:595] . unexpected pos 64 vs 0")

    monkeypatch.setattr(ck.torch, "save", full)
    with pytest.raises(MocapbenchError, match=r"cannot write .*m\.pt: \[enforce fail"):
        ck.save_checkpoint(path, {"a": 2}, {"w": torch.zeros(3)})
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.pt", "t.pt"]


@pytest.mark.parametrize("content, words", [(b"", "is empty (0 bytes)"), (b"PK\x03\x04rest", "zip archive"),
                                            (None, "above the")])
def test_view_missing_masks_are_read_safely(tmp_path, capsys, content, words):
    src = tmp_path / "a.bvh"
    src.write_text(cmu_style_bvh(n_frames=4))
    mask = tmp_path / "m.npy"
    if content is None:  # a header claiming 45 TiB
        buf = __import__("io").BytesIO()
        np.lib.format.write_array_header_1_0(buf, {"descr": "|b1", "fortran_order": False,
                                                   "shape": (5_000_000, 9_000_000_000)})
        content = buf.getvalue()
    mask.write_bytes(content)
    assert main(["view", str(src), "-o", str(tmp_path / "v.html"), "--missing", str(mask)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot read the missing-joint mask" in err and words in err, err
    assert str(mask) in err
