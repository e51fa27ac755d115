"""The ``mocapbench view`` page, without a browser: what it embeds, and its errors."""

import json
import re

import numpy as np
import pytest

from mocapbench.cli import build_parser, main
from mocapbench.datasets import bvh
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.errors import InputError, MocapbenchError
from mocapbench.viewer import (
    build_html, decode_missing, decode_positions, extract_data, load_clip, sidecar_path, write_viewer,
)

CM = 0.01
N_CMU_BODY, N_CMU_SITES = 31, 7


@pytest.fixture
def two_files(tmp_path):
    a, b = tmp_path / "walk_a.bvh", tmp_path / "walk_b.bvh"
    a.write_text(cmu_style_bvh(n_frames=240, fps=120, seed=0))
    b.write_text(cmu_style_bvh(n_frames=90, fps=60, seed=1))
    return a, b


def _page(out):
    return out.read_text(encoding="utf-8")


def test_view_is_a_registered_subcommand():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert "view" in sub.choices


def test_page_is_self_contained(two_files, tmp_path):
    out = tmp_path / "view.html"
    assert main(["view", *map(str, two_files), "-o", str(out), "-q"]) == 0
    page = _page(out)
    assert page.startswith("<!DOCTYPE html>") and "<canvas" in page
    assert not re.search(r"<script[^>]*\ssrc\s*=", page, re.I)
    assert not re.search(r"(src|href)\s*=\s*[\"']?\s*(https?:)?//", page, re.I)
    assert "http://" not in page and "https://" not in page and "://" not in page
    assert "<link" not in page.lower() and "@import" not in page and "url(" not in page
    assert "<iframe" not in page.lower() and "fetch(" not in page and "XMLHttpRequest" not in page
    # the player's API and controls are there
    for needle in ("window.viewer", 'id="slider"', 'id="play"', 'id="speed"', 'id="orbit"',
                   'value="0.25"', 'value="4"', "projected:", "setFrame:"):
        assert needle in page


def test_every_clip_is_embedded_with_its_counts_and_positions(two_files, tmp_path):
    out, clips = write_viewer(two_files, tmp_path / "view.html")
    data = extract_data(_page(out))
    assert data["version"] == 1 and data["overlay"] is False and len(data["clips"]) == 2
    for path, entry, n_frames, fps in zip(two_files, data["clips"], (240, 90), (120, 60)):
        b = bvh.load(path)
        assert entry["label"] == path.stem and entry["source"] == path.name
        assert entry["nFrames"] == n_frames == b.n_frames and entry["fps"] == fps
        assert entry["nJoints"] == N_CMU_BODY + N_CMU_SITES == len(entry["names"]) == len(entry["parents"])
        assert entry["names"] == b.position_names(end_sites=True)
        # bones: the BVH's own parents, and every End Site hangs off its joint
        assert entry["parents"][:N_CMU_BODY] == b.skeleton.parents.tolist()
        assert entry["parents"][N_CMU_BODY:] == [p for p, _ in b.skeleton.end_sites]
        assert entry["units"] == "cm (guessed)"
        got = decode_positions(entry)
        want = b.positions(end_sites=True) * CM
        assert got.shape == want.shape
        assert np.abs(got - want).max() <= 0.0005 + 1e-9  # rounded to the millimetre
        assert entry["dtype"] == "i2" and decode_missing(entry) is None
    # the floor: the lowest point of a typical frame (the sample's toes are near y = 0)
    lowest = min(np.median(decode_positions(e)[:, :, 1].min(axis=1)) for e in data["clips"])
    assert data["floorY"] == pytest.approx(lowest, abs=1e-3)


def test_overlay_flag_and_labels(two_files, tmp_path):
    out = tmp_path / "o.html"
    assert main(["view", *map(str, two_files), "-o", str(out), "--overlay", "--labels", "clean", "denoised",
                 "-q"]) == 0
    data = extract_data(_page(out))
    assert data["overlay"] is True and [c["label"] for c in data["clips"]] == ["clean", "denoised"]
    assert "<title>mocapbench view: clean, denoised</title>" in _page(out)
    with pytest.raises(MocapbenchError, match="--labels gives 1 names for 2 clips"):
        write_viewer(two_files, tmp_path / "x.html", labels=["one"])


def test_units_option_and_a_journey_beyond_int16(tmp_path):
    f = tmp_path / "a.bvh"
    f.write_text(cmu_style_bvh(n_frames=30))
    want = bvh.load(f).positions(end_sites=True)
    clip = load_clip(f, units="mm")
    assert clip.scale == 0.001 and clip.unit == "mm"
    # taken as metres the body is ~170 m tall: millimetres no longer fit 16 bits
    entry = extract_data(build_html([load_clip(f, units="m")]))["clips"][0]
    assert entry["dtype"] == "i4"
    assert np.abs(decode_positions(entry) - want).max() <= 0.0005 + 1e-9
    with pytest.raises(MocapbenchError, match="unknown units"):
        load_clip(f, units="furlongs")


def test_refuses_to_overwrite_without_force(two_files, tmp_path, capsys):
    out = tmp_path / "view.html"
    out.write_text("keep me")
    assert main(["view", *map(str, two_files), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"mocapbench view: error: {out} already exists; pass --force to replace it"
    assert out.read_text() == "keep me"
    assert main(["view", *map(str, two_files), "-o", str(out), "--force", "-q"]) == 0
    assert len(extract_data(_page(out))["clips"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["view.html", "walk_a.bvh", "walk_b.bvh"]  # no temp files


def test_bad_bvh_is_the_parsers_one_line_error(two_files, tmp_path, capsys):
    bad = tmp_path / "bad.bvh"
    text = cmu_style_bvh(n_frames=5).splitlines()
    text[3] = "\tOFFSET 0 zero 0"
    bad.write_text("\n".join(text) + "\n")
    out = tmp_path / "view.html"
    assert main(["view", str(two_files[0]), str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"mocapbench view: error: {bad}:4: ") and "'zero'" in err
    assert not out.exists()


def test_missing_masks_from_npy(two_files, tmp_path):
    rng = np.random.default_rng(3)
    mask = rng.random((90, N_CMU_BODY)) < 0.2
    npy = tmp_path / "b_missing.npy"
    np.save(npy, mask)
    out = tmp_path / "view.html"
    assert main(["view", *map(str, two_files), "-o", str(out), "--missing", "-", str(npy), "-q"]) == 0
    a, b = extract_data(_page(out))["clips"]
    assert decode_missing(a) is None and a["nMissing"] == 0
    got = decode_missing(b)
    assert got.shape == (90, N_CMU_BODY + N_CMU_SITES)
    np.testing.assert_array_equal(got[:, :N_CMU_BODY], mask)
    assert not got[:, N_CMU_BODY:].any() and b["nMissing"] == mask.sum()
    # 0/1 integers are accepted as well
    np.save(npy, mask.astype(np.uint8))
    np.testing.assert_array_equal(load_clip(two_files[1], missing=npy).missing[:, :N_CMU_BODY], mask)


@pytest.mark.parametrize("shape, needle", [
    ((89, N_CMU_BODY), r"shape \(89, 31\), but .* needs \(90, 31\)"),
    ((90, N_CMU_BODY + N_CMU_SITES), r"shape \(90, 38\), but .* needs \(90, 31\)"),
    ((90,), r"shape \(90,\), but .* needs \(90, 31\)"),
])
def test_mismatched_missing_shape_is_a_clear_error(two_files, tmp_path, capsys, shape, needle):
    npy = tmp_path / "m.npy"
    np.save(npy, np.zeros(shape, dtype=bool))
    with pytest.raises(InputError, match=needle):
        write_viewer(two_files, tmp_path / "v.html", missing=[None, npy])
    assert main(["view", *map(str, two_files), "-o", str(tmp_path / "v.html"), "--missing", "-", str(npy)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"mocapbench view: error: {npy}: missing-joint mask has shape") and err.count("\n") == 1
    assert "one column per body joint (31: Hips, LHipJoint, LeftUpLeg, ...)" in err
    assert not (tmp_path / "v.html").exists()


def test_missing_mask_count_and_content_errors(two_files, tmp_path):
    npy = tmp_path / "m.npy"
    np.save(npy, np.zeros((90, N_CMU_BODY), dtype=bool))
    with pytest.raises(MocapbenchError, match="--missing gives 1 masks for 2 clips"):
        write_viewer(two_files, tmp_path / "v.html", missing=[npy])
    np.save(npy, np.full((90, N_CMU_BODY), 0.5))
    with pytest.raises(InputError, match="must be boolean"):
        load_clip(two_files[1], missing=npy)
    (tmp_path / "junk.npy").write_text("not an array")
    with pytest.raises(InputError, match="cannot read the missing-joint mask"):
        load_clip(two_files[1], missing=tmp_path / "junk.npy")


def test_missing_sidecar_next_to_the_bvh(two_files, tmp_path):
    b = two_files[1]
    side = sidecar_path(b)
    assert side.name == "walk_b.bvh.missing.json"
    names = ["LeftFoot", "Head", "RThumb_End"]
    side.write_text(json.dumps({"joint_names": names, "missing": [[0, 0], [5, 1], [89, 2], [5, 0]],
                                "method": "ignored"}))
    clip = load_clip(b)
    assert clip.missing_from == str(side)
    idx = {n: i for i, n in enumerate(clip.names)}
    want = np.zeros((90, N_CMU_BODY + N_CMU_SITES), dtype=bool)
    for f, j in [(0, 0), (5, 1), (89, 2), (5, 0)]:
        want[f, idx[names[j]]] = True
    np.testing.assert_array_equal(clip.missing, want)
    entry = extract_data(build_html([clip]))["clips"][1 - 1]
    np.testing.assert_array_equal(decode_missing(entry), want)
    # an .npy on the command line wins over the sidecar
    npy = tmp_path / "m.npy"
    np.save(npy, np.zeros((90, N_CMU_BODY), dtype=bool))
    assert not load_clip(b, missing=npy).missing.any()


@pytest.mark.parametrize("doc, needle", [
    ({"joint_names": ["Nose"], "missing": []}, "joint 'Nose' of joint_names is not in the BVH file"),
    ({"joint_names": ["Head"], "missing": [[90, 0]]}, "frame 90 is outside the clip's 90 frames"),
    ({"joint_names": ["Head"], "missing": [[1, 1]]}, "joint_index 1 is outside joint_names"),
    ({"joint_names": ["Head"], "missing": [[1, 0, 2]]}, r"list of \[frame, joint_index\] pairs"),
    ({"missing": []}, "expected {\"joint_names\""),
])
def test_bad_sidecar_is_a_clear_error(two_files, doc, needle):
    side = sidecar_path(two_files[1])
    side.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=needle) as info:
        load_clip(two_files[1])
    assert str(side) in str(info.value)


def test_sidecar_that_is_not_json_names_the_line(two_files):
    side = sidecar_path(two_files[1])
    side.write_text('{"joint_names": ["Head"],\n "missing": [[1, 0],]}')
    with pytest.raises(InputError, match=rf"{re.escape(str(side))}:2: not valid JSON"):
        load_clip(two_files[1])


def test_a_label_cannot_break_out_of_the_page(two_files):
    evil = "</script><script>alert(1)</script><!--"
    page = build_html([load_clip(two_files[0], label=evil)], title=evil)
    assert page.count("</script>") == 2  # the data block and the player, nothing else
    assert "<script>alert" not in page
    assert extract_data(page)["clips"][0]["label"] == evil


def test_a_long_clip_stays_small(tmp_path):
    f = tmp_path / "long.bvh"
    f.write_text(cmu_style_bvh(n_frames=5000, fps=120))
    out, _ = write_viewer([f], tmp_path / "long.html")
    size = out.stat().st_size
    # 5000 frames x 38 points x 3 int16 = 1.14 MB, 1.52 MB in base64
    assert size < 2.0e6
    entry = extract_data(_page(out))["clips"][0]
    assert entry["nFrames"] == 5000
    assert np.abs(decode_positions(entry) - bvh.load(f).positions(end_sites=True) * CM).max() <= 0.0005 + 1e-9


def test_a_shared_clip(bandai_files, tmp_path):
    # A clip whose static-looking carrier joint_Root travels, when the data has it.
    f = next((p for p in bandai_files if p.stem.endswith("walk_normal_002")), bandai_files[0])
    out, (clip,) = write_viewer([f], tmp_path / "shared.html")
    entry = extract_data(_page(out))["clips"][0]
    b = bvh.load(f)
    all_names = b.position_names(end_sites=True)
    assert entry["fps"] == 30 and entry["nFrames"] == b.n_frames and entry["units"] == "cm (guessed)"
    # the carrier above Hips is not drawn: 21 body joints and 5 End Sites
    assert entry["names"][0] == "Hips" and "joint_Root" not in entry["names"]
    assert entry["nJoints"] == 26 and entry["nBody"] == 21
    rows = [all_names.index(n) for n in entry["names"]]
    want = b.positions(end_sites=True)[:, rows] * CM  # world positions, through joint_Root
    assert np.abs(decode_positions(entry) - want).max() <= 0.0005 + 1e-9
    assert entry["parents"][0] == -1 and all(0 <= p < j for j, p in enumerate(entry["parents"]) if j)
