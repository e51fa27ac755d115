"""Units: ``--units`` wherever a file or folder is read, checked against a person's size, and
warnings printed by the CLI as one line."""

import warnings

import numpy as np
import pytest

from mocapbench.cli import main
from mocapbench.datasets import bvh
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.errors import MocapbenchError
from mocapbench.units import body_size_m, check_units, parse_units

# Longest path: the head's End Site down to the foot's: 20 + 50 + 90 + 10 = 170 file units.
TINY = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 50 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 20 0
    }
  }
  JOINT Leg
  {
    OFFSET 0 -90 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -10 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 100 0 0 0 0 0 0 0 0 0 0
1 100 0 0 0 0 0 0 0 0 0 0
"""


@pytest.fixture()
def tiny():
    return bvh.loads(TINY, path="tiny.bvh").skeleton


def test_body_size_is_the_longest_path(tiny):
    assert body_size_m(tiny, tiny.offsets, 0.01) == pytest.approx(1.70)
    assert body_size_m(tiny, tiny.offsets, 1.0) == pytest.approx(170.0)


def test_check_units(tiny):
    assert check_units(tiny, tiny.offsets, None) is None  # detected: nothing to check
    assert check_units(tiny, tiny.offsets, "cm") is None
    with pytest.raises(MocapbenchError) as info:
        check_units(tiny, tiny.offsets, "mm", where="tiny.bvh")
    text = str(info.value)
    assert text.startswith("tiny.bvh: with --units mm the body is 0.17 m from end to end (170 file units)")
    assert "the file looks like cm (1.70 m): pass --units cm" in text
    with pytest.raises(MocapbenchError, match="the body is 170 m"):
        check_units(tiny, tiny.offsets, "m")
    note = check_units(tiny, tiny.offsets, 0.001)  # a number is deliberate: a warning, not a refusal
    assert note.startswith("with --units 0.001 the body is 0.17 m") and "looks like cm" in note


def test_parse_units():
    assert parse_units(None) is None and parse_units("cm") == "cm" and parse_units("0.0254") == 0.0254


def _folder(tmp_path, n=4):
    folder = tmp_path / "takes"
    folder.mkdir()
    for i in range(n):
        (folder / f"t{i}.bvh").write_text(cmu_style_bvh(n_frames=40, fps=120, seed=i))
    return folder


EVAL = ["evaluate", "--method", "identity", "--noise", "jitter", "--json"]


def test_a_guessed_unit_is_one_warning_line(tmp_path, capsys):
    folder = _folder(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        assert main(EVAL + ["--dataset", str(folder)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("mocapbench evaluate: warning: bvh-dir ") and "assuming centimetres" in err[0]
    assert "--units on the command line" in err[0] and "UserWarning" not in err[0]


def test_units_given_no_warning_and_same_numbers(tmp_path, capsys):
    import json

    folder = _folder(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        assert main(EVAL + ["--dataset", str(folder), "--units", "cm"]) == 0
        cm = capsys.readouterr()
        assert cm.err == ""
        assert main(EVAL + ["--dataset", str(folder), "--scale", "0.01"]) == 0
        scaled = capsys.readouterr()
    assert json.loads(cm.out) == json.loads(scaled.out)


def test_a_wrong_unit_is_refused(tmp_path, capsys):
    folder = _folder(tmp_path)
    assert main(EVAL + ["--dataset", str(folder), "--units", "mm"]) == 2
    err = capsys.readouterr().err
    assert "with --units mm the body is" in err and "pass --units cm" in err


def test_denoise_checks_units(tmp_path, capsys):
    src = tmp_path / "a.bvh"
    src.write_text(cmu_style_bvh(n_frames=30, fps=120))
    out = tmp_path / "o.bvh"
    assert main(["denoise", str(src), "-m", "identity", "--units", "mm", "-o", str(out)]) == 2
    assert "pass --units cm" in capsys.readouterr().err and not out.exists()
    assert main(["denoise", str(src), "-m", "identity", "--units", "0.01", "-o", str(out), "-q"]) == 0
    assert out.exists()


def test_convert_units_writes_metres(tmp_path, capsys):
    src = tmp_path / "a.bvh"
    src.write_text(cmu_style_bvh(n_frames=10, fps=120))
    assert main(["convert", str(src), str(tmp_path / "raw.npy"), "-q"]) == 0
    assert main(["convert", str(src), str(tmp_path / "m.npy"), "--units", "cm", "-q"]) == 0
    raw, metres = np.load(tmp_path / "raw.npy"), np.load(tmp_path / "m.npy")
    np.testing.assert_allclose(metres, raw * 0.01)
    assert main(["convert", str(src), str(tmp_path / "x.npy"), "--units", "m"]) == 2
    assert "pass --units cm" in capsys.readouterr().err


def test_corrupt_and_view_take_units(tmp_path, capsys):
    folder = _folder(tmp_path)
    bench = tmp_path / "bench"
    assert main(["corrupt", "--dataset", str(folder), "--units", "mm", "--noise", "jitter", "--out", str(bench)]) == 2
    assert "pass --units cm" in capsys.readouterr().err and not bench.exists()
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        assert main(["corrupt", "--dataset", str(folder), "--units", "cm", "--noise", "jitter",
                     "--out", str(bench)]) == 0
    assert capsys.readouterr().err == "" and (bench / "benchmark.json").exists()
    page = tmp_path / "v.html"
    assert main(["view", str(folder / "t0.bvh"), "--units", "0.01", "-o", str(page), "-q"]) == 0
    assert page.exists()


def test_train_refuses_a_wrong_unit_before_training(tmp_path, capsys):
    folder = _folder(tmp_path)
    assert main(["train", "gru-1x512", "--dataset", str(folder), "--units", "m", "--iterations", "1",
                 "--out", str(tmp_path / "m.pt"), "-q"]) == 2
    assert "with --units m the body is" in capsys.readouterr().err and not (tmp_path / "m.pt").exists()


def test_leaderboard_units_apply_to_folder_data_sets(tmp_path, capsys):
    from mocapbench.cli import build_parser
    from mocapbench.cli.leaderboard import _config
    from mocapbench.testing.bvh_samples import cmu_style_bvh

    folder = tmp_path / "caps"
    folder.mkdir()
    for seed in range(3):
        (folder / f"c{seed}.bvh").write_text(cmu_style_bvh(n_frames=30, fps=120, seed=seed))
    args = build_parser().parse_args(["leaderboard", "--datasets", str(folder), "--units", "cm"])
    assert _config(args).dataset_options[str(folder)]["units"] == "cm"
    bad = build_parser().parse_args(["leaderboard", "--datasets", "synthetic", "--units", "cm"])
    with pytest.raises(MocapbenchError, match="folder of BVH files"):
        _config(bad)
