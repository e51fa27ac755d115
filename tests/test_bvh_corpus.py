"""The BVH regression corpus (tests/corpus/bvh): one small file per class of bad input found
in the hardening reports, each with its expected error or warning and line in expected.json."""

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from mocapbench.cli import main
from mocapbench.datasets import bvh
from mocapbench.datasets.bvh import BVHError, BVHWarning

CORPUS = Path(__file__).parent / "corpus" / "bvh"
EXPECTED = json.loads((CORPUS / "expected.json").read_text())


def test_every_corpus_file_has_an_expectation_and_back():
    assert sorted(EXPECTED) == sorted(p.name for p in CORPUS.glob("*.bvh"))


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_corpus_file_gives_its_error_or_warning_at_its_line(name):
    exp, path = EXPECTED[name], CORPUS / name
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if "error" in exp:
            with pytest.raises(BVHError) as info:
                bvh.load(path)
            assert info.value.line == exp["line"] and info.value.path == str(path)
            assert re.search(exp["error"], str(info.value)), str(info.value)
            return
        b = bvh.load(path)
    ours = [w for w in caught if issubclass(w.category, BVHWarning)]
    if "warning" in exp:
        assert len(ours) == 1, [str(w.message) for w in ours]
        message = str(ours[0].message)
        assert message.startswith(f"{path}:{exp['line']}: ") and re.search(exp["warning"], message), message
    else:
        assert not ours
        assert (b.skeleton.n_joints, b.n_frames) == (exp["joints"], exp["frames"])
        # Deep nesting round-trips through the writer (which must not recurse per joint).
        again = bvh.loads(bvh.dumps(b))
        np.testing.assert_array_equal(again.skeleton.parents, b.skeleton.parents)
        np.testing.assert_array_equal(again.positions(), b.positions())


@pytest.mark.parametrize("name", sorted(n for n, e in EXPECTED.items() if "error" in e))
def test_the_cli_reports_each_corpus_error_on_one_line_with_exit_code_2(name, tmp_path, capsys):
    path = CORPUS / name
    code = main(["convert", str(path), str(tmp_path / "out.npy")])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and f"{path}:{EXPECTED[name]['line']}: " in err, err
    assert not (tmp_path / "out.npy").exists()


def test_a_non_depth_first_skeleton_is_refused_by_the_writer():
    """Its motion columns would no longer match the joints as written."""
    sk = bvh.BVHSkeleton(["A", "B", "C", "D"], [-1, 0, 0, 1], np.zeros((4, 3)), [("Xrotation",)] * 4)
    with pytest.raises(ValueError, match="'D' is not in depth-first file order"):
        bvh.dumps(bvh.BVH(sk, np.zeros((1, 4)), 0.1))
