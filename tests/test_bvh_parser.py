"""The BVH parser: structure, positions worked by hand, layout variants, every error case
with its line, the CMU-style sample, the shared data, and bvhio as an outside reference."""

import numpy as np
import pytest

from mocapbench.datasets import bvh
from mocapbench.datasets.bvh import BVHError
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.datasets.kinematics import axis_rotation
from mocapbench.errors import InputError

# Line numbers matter: the error tests below name them.
MINI = """\
HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Chest
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Xrotation Zrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
\tJOINT Leg
\t{
\t\tOFFSET 2 -1 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -4 0
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.04
0 0 0 0 0 0 0 0 0 0 0 0
10 0 0 90 0 0 0 0 0 0 0 0
0 0 0 0 0 0 90 0 0 0 0 0
"""


def lines_of(text):
    return text.split("\n")


def replace_line(text, n, new):
    lines = lines_of(text)
    lines[n - 1] = new
    return "\n".join(lines)


# -- structure and known answers ----------------------------------------------------
def test_mini_structure():
    b = bvh.loads(MINI, path="mini.bvh")
    sk = b.skeleton
    assert sk.names == ["Hips", "Chest", "Leg"]
    assert sk.parents.tolist() == [-1, 0, 0]
    np.testing.assert_array_equal(sk.offsets, [[0, 0, 0], [0, 10, 0], [2, -1, 0]])
    assert sk.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
    assert sk.rotation_orders == ["ZXY", "XZY", "ZXY"]
    assert [p for p, _ in sk.end_sites] == [1, 2]
    np.testing.assert_array_equal(sk.end_sites[1][1], [0, -4, 0])
    assert sk.end_site_names == ["Chest_End", "Leg_End"]
    assert b.motion.shape == (3, 12) and b.motion.dtype == np.float64
    assert b.n_frames == 3 and b.frame_time == 0.04 and b.fps == 25.0 and b.path == "mini.bvh"


def test_mini_positions_by_hand():
    b = bvh.loads(MINI)
    pos = b.positions(end_sites=True)
    assert b.position_names(end_sites=True) == ["Hips", "Chest", "Leg", "Chest_End", "Leg_End"]
    # frame 1: the rest pose
    np.testing.assert_allclose(pos[0], [[0, 0, 0], [0, 10, 0], [2, -1, 0], [0, 15, 0], [2, -5, 0]], atol=1e-12)
    # frame 2: root at (10,0,0) turned 90 deg about Z (x -> y, y -> -x)
    np.testing.assert_allclose(pos[1], [[10, 0, 0], [0, 0, 0], [11, 2, 0], [-5, 0, 0], [15, 2, 0]], atol=1e-12)
    # frame 3: the chest turned 90 deg about X (y -> z) moves its End Site only
    np.testing.assert_allclose(pos[2], [[0, 0, 0], [0, 10, 0], [2, -1, 0], [0, 10, 5], [2, -5, 0]], atol=1e-12)
    np.testing.assert_allclose(b.positions(), pos[:, :3], atol=0)


def test_rotation_channel_order_per_joint():
    # Chest's channels are X Z Y: its rotation is Rx @ Rz @ Ry, not the root's Rz @ Rx @ Ry.
    text = replace_line(MINI, 30, "0 0 0 0 0 0 30 40 50 0 0 0")
    b = bvh.loads(text)
    R = b.local_rotations()[2, 1]
    np.testing.assert_allclose(R, axis_rotation("X", 30) @ axis_rotation("Z", 40) @ axis_rotation("Y", 50), atol=1e-15)


def test_non_root_position_channels_replace_the_offset():
    text = MINI.replace("CHANNELS 3 Xrotation Zrotation Yrotation",
                        "CHANNELS 6 Xrotation Zrotation Yrotation Xposition Yposition Zposition")
    lines = lines_of(text)
    lines[27] = "0 0 0 0 0 0 0 0 0 1 20 3 0 0 0"
    lines[28] = "0 0 0 0 0 0 0 0 0 0 10 0 0 0 0"
    lines[29] = "0 0 0 0 0 0 0 0 0 0 10 0 0 0 0"
    b = bvh.loads("\n".join(lines))
    np.testing.assert_array_equal(b.local_translations()[0, 1], [1, 20, 3])  # not OFFSET (0, 10, 0)
    np.testing.assert_allclose(b.positions(end_sites=True)[0, 3], [1, 25, 3], atol=1e-12)


def test_partial_position_channels_replace_their_axis_only():
    text = MINI.replace("CHANNELS 3 Xrotation Zrotation Yrotation", "CHANNELS 4 Yposition Xrotation Zrotation Yrotation")
    lines = lines_of(text)
    for n, row in ((28, "0 0 0 0 0 0 7 0 0 0 0 0 0"), (29, "0 0 0 0 0 0 7 0 0 0 0 0 0"), (30, "0 0 0 0 0 0 7 0 0 0 0 0 0")):
        lines[n - 1] = row
    b = bvh.loads("\n".join(lines))
    np.testing.assert_array_equal(b.local_translations()[:, 1], [[0, 7, 0]] * 3)


def test_root_offset_is_used_without_position_channels():
    text = MINI.replace("OFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
                        "OFFSET 1 2 3\n\tCHANNELS 3 Zrotation Xrotation Yrotation")
    lines = lines_of(text)
    lines[27:30] = ["0 0 0 0 0 0 0 0 0"] * 3
    b = bvh.loads("\n".join(lines))
    np.testing.assert_array_equal(b.positions()[:, 0], [[1, 2, 3]] * 3)


# -- layout variants parse to the same thing ------------------------------------------
def _same(a, b):
    assert a.skeleton.names == b.skeleton.names
    assert a.skeleton.channels == b.skeleton.channels
    np.testing.assert_array_equal(a.skeleton.offsets, b.skeleton.offsets)
    np.testing.assert_array_equal(a.motion, b.motion)
    assert a.frame_time == b.frame_time


@pytest.mark.parametrize("variant", ["crlf", "crlf-blank-lines", "spaces", "braces-inline", "scientific", "blank-lines", "no-final-newline",
                                     "lowercase-channels", "signs", "frames-spacing"])
def test_layout_variants(variant):
    ref = bvh.loads(MINI)
    text = MINI
    if variant == "crlf":
        text = MINI.replace("\n", "\r\n")
    elif variant == "crlf-blank-lines":
        text = MINI.replace("Frames: 3\n", "Frames: 3\n\n").replace("0 0 0\n10", "0 0 0\n \t\n10")
        text = text.replace("\n", "\r\n") + " \r\n\r\n"
    elif variant == "spaces":
        text = MINI.replace("\t", "   ").replace(" 0 0 0 0", "  0\t0  0 0")
    elif variant == "braces-inline":
        text = MINI.replace("ROOT Hips\n{", "ROOT Hips {").replace("JOINT Chest\n\t{", "JOINT Chest {") \
                   .replace("\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 5 0\n\t\t}", "\t\tEnd Site { OFFSET 0 5 0 }")
    elif variant == "scientific":
        text = replace_line(MINI, 29, "1.0e1 0e0 0 9E+01 0 0 0 0 0 0 0 0")
        text = text.replace("OFFSET 0 10 0", "OFFSET 0 1.0E1 0").replace("Frame Time: 0.04", "Frame Time: 4e-2")
    elif variant == "blank-lines":
        text = "\n" + MINI.replace("Frames: 3\n", "Frames: 3\n\n") + "\n\n"
    elif variant == "no-final-newline":
        text = MINI.rstrip("\n")
    elif variant == "lowercase-channels":
        text = MINI.replace("Xrotation Zrotation", "xrotation ZROTATION")
    elif variant == "signs":
        text = replace_line(MINI, 29, "+10 -0 0 +90.0 0 0 0 0 0 0 0 0")
    elif variant == "frames-spacing":
        text = MINI.replace("Frames: 3", "Frames:\t3").replace("Frame Time: 0.04", "Frame Time:\t0.04  ")
    _same(bvh.loads(text), ref)


def test_names_with_spaces_and_zero_frames():
    text = MINI.replace("JOINT Leg", "JOINT Left Leg").replace("Frames: 3", "Frames: 0")
    text = text[: text.index("Frame Time: 0.04") + len("Frame Time: 0.04\n")]
    b = bvh.loads(text)
    assert b.skeleton.names[2] == "Left Leg"
    assert b.motion.shape == (0, 12) and b.positions().shape == (0, 3, 3)


def test_any_frame_time():
    b = bvh.loads(MINI.replace("Frame Time: 0.04", "Frame Time: 0.008333"))
    assert b.fps == 120.0  # 1/0.008333 = 120.005, rounded as documented
    b = bvh.loads(MINI.replace("Frame Time: 0.04", "Frame Time: 0.07"))
    assert b.fps == pytest.approx(1 / 0.07, rel=1e-12)


# -- errors: each names the file and the line --------------------------------------------
def _error(text, line, match):
    with pytest.raises(BVHError, match=match) as info:
        bvh.loads(text, path="bad.bvh")
    err = info.value
    assert isinstance(err, InputError)
    assert err.path == "bad.bvh" and err.line == line, (err.line, str(err))
    assert str(err).startswith(f"bad.bvh:{line}: ")
    return err


def test_error_truncated_mid_line():
    text = MINI.rstrip("\n")
    _error(text[: text.rindex(" 0 0 0")], 30, "truncated MOTION block")


def test_error_truncated_whole_lines():
    _error(MINI.replace("Frames: 3", "Frames: 5"), 31, "truncated MOTION block: Frames: 5 but only 3")


def test_error_more_lines_than_frames():
    _error(MINI.replace("Frames: 3", "Frames: 2"), 30, "more lines")


def test_error_wrong_count_on_a_line():
    _error(replace_line(MINI, 29, "10 0 0 90 0 0 0 0 0 0 0"), 29, "frame 2 has 11 values.*12 channels")
    _error(replace_line(MINI, 28, "0 0 0 0 0 0 0 0 0 0 0 0 0"), 28, "frame 1 has 13 values")


def test_error_non_number_in_motion():
    _error(replace_line(MINI, 29, "10 0 0 90 0 abc 0 0 0 0 0 0"), 29, "value 6 of frame 2: 'abc' is not a number")
    _error(replace_line(MINI, 30, "0 0 0 0 0 0 90 0 0 0 0 1,5"), 30, "'1,5' is not a number")
    _error(replace_line(MINI, 28, "0 0 0 0 0 0 0 0 0 0 0 nan"), 28, "'nan' is not a number")
    _error(replace_line(MINI, 28, "0 0 0 0 0 0 0 0 0 0 0 1e999"), 28, "'1e999' is not a finite number")


def test_error_unknown_channel():
    _error(MINI.replace("Xrotation Zrotation Yrotation", "Xrotation Wrotation Yrotation"), 9, "unknown channel 'Wrotation'")


def test_error_channel_count_larger_than_names():
    _error(MINI.replace("CHANNELS 3 Xrotation Zrotation Yrotation", "CHANNELS 4 Xrotation Zrotation Yrotation"),
           9, "CHANNELS says 4 but lists 3")


def test_error_duplicate_position_channel():
    _error(MINI.replace("CHANNELS 3 Xrotation Zrotation Yrotation", "CHANNELS 3 Xposition Xposition Yrotation"),
           9, "listed twice")


def test_error_missing_closing_brace():
    lines = lines_of(MINI)
    del lines[13]  # the '}' closing Chest
    _error("\n".join(lines), 23, "joint 'Hips' .*opened at line 2.* never closed")


def test_error_extra_closing_brace():
    _error(MINI.replace("}\nMOTION", "}\n}\nMOTION"), 25, r"unbalanced '\}'")


def test_error_bad_offset():
    _error(MINI.replace("OFFSET 2 -1 0", "OFFSET 2 -1O 0"), 17, "'-1O' is not a number")
    _error(MINI.replace("OFFSET 2 -1 0", "OFFSET 2 -1"), 17, "OFFSET needs 3 numbers")
    _error(MINI.replace("OFFSET 2 -1 0", "OFFSET 2 nan 0"), 17, "'nan' is not a number")
    _error(MINI.replace("OFFSET 2 -1 0", "OFFSET 2 1_0 0"), 17, "'1_0' is not a number")


def test_error_structure():
    _error(MINI.replace("HIERARCHY\n", ""), 1, "starts with HIERARCHY")
    _error(MINI.replace("}\nMOTION", "}\nROOT Other\n{\n}\nMOTION"), 25, "more than one ROOT")
    _error(MINI.replace("\tJOINT Leg", "\tBONE Leg"), 15, "unexpected 'BONE'")
    _error(MINI.replace("End Site\n\t\t{\n\t\t\tOFFSET 0 5 0", "End Site\n\t\t{\n\t\t\tOFFSET 0 5 0\n\t\t\tOFFSET 0 5 0"),
           13, "End Site of 'Chest': a second OFFSET")
    _error(MINI.replace("MOTION\n", "MOTIONS\n"), 30, "no MOTION section")
    _error(MINI.replace("\tJOINT Leg\n\t{", "\tJOINT Leg"), 16, "expected '\\{' after joint 'Leg', found 'OFFSET'")
    _error(MINI.replace("\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n", ""), 18, "expected OFFSET and CHANNELS")
    _error(MINI.replace("\t\t\tOFFSET 0 -4 0\n", ""), 21, "End Site of 'Leg' has no OFFSET")
    _error(MINI.replace("\t\tOFFSET 0 10 0\n", ""), 8, "unexpected CHANNELS")
    _error(MINI.replace("JOINT Chest", "JOINT"), 6, "JOINT needs a name")


def test_error_motion_header():
    _error(MINI.replace("Frames: 3", "Frames: three"), 26, "Frames: 'three' is not a whole number")
    _error(MINI.replace("Frames: 3", "Frame: 3"), 26, "expected 'Frames: ...'")
    _error(MINI.replace("Frame Time: 0.04", "Frame Time: 0"), 27, "not a positive number")
    _error(MINI.replace("Frame Time: 0.04", "Frame Time: -0.04"), 27, "not a positive number")
    _error(MINI.replace("Frame Time: 0.04\n", ""), 27, "expected 'Frame Time: ...'")


def test_error_empty_and_missing_file(tmp_path):
    _error("", 1, "empty file")
    with pytest.raises(BVHError, match="cannot read") as info:
        bvh.load(tmp_path / "nope.bvh")
    assert info.value.path == str(tmp_path / "nope.bvh")


def test_load_reads_files_and_keeps_the_path(tmp_path):
    f = tmp_path / "mini.bvh"
    f.write_bytes(MINI.replace("\n", "\r\n").encode())
    b = bvh.load(f)
    assert b.path == str(f)
    _same(b, bvh.loads(MINI))
    sk = bvh.load_skeleton(f)
    assert sk.names == b.skeleton.names and sk.rotation_orders == b.skeleton.rotation_orders


# -- the CMU-style sample --------------------------------------------------------------
def test_cmu_style_sample():
    text = cmu_style_bvh(n_frames=240, fps=120, seed=0)
    assert text == cmu_style_bvh(n_frames=240, fps=120, seed=0)  # deterministic
    assert text != cmu_style_bvh(n_frames=240, fps=120, seed=1)
    assert "Frame Time: 0.008333\n" in text
    b = bvh.loads(text)
    sk = b.skeleton
    assert sk.n_joints == 31 and sk.names[0] == "Hips"
    for name in ("LHipJoint", "LeftUpLeg", "RightHand", "LThumb", "Head"):
        assert name in sk.names
    assert sk.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    assert all(c == ("Zrotation", "Yrotation", "Xrotation") for c in sk.channels[1:])
    assert len(sk.children(0)) == 3 and len(sk.end_sites) == 7
    assert b.n_frames == 240 and b.fps == 120.0
    pos = b.positions()
    # smooth: no frame-to-frame jump bigger than a few cm at 120 fps
    assert np.abs(np.diff(pos, axis=0)).max() < 5.0
    assert 140 < pos[..., 1].max() < 200  # a person-sized body in cm


# -- shared data --------------------------------------------------------------------------
@pytest.mark.data
def test_shared_clips_parse(bandai_files):
    for f in bandai_files[:5]:
        b = bvh.load(f)
        sk = b.skeleton
        assert sk.n_joints == 22 and sk.names[:2] == ["joint_Root", "Hips"]
        assert all(len(c) == 6 for c in sk.channels) and set(sk.rotation_orders) == {"ZXY"}
        assert len(sk.end_sites) == 5 and sk.n_channels == 132
        assert b.fps == 30.0 and b.n_frames > 0
        assert np.isfinite(b.motion).all()


# -- an outside implementation ----------------------------------------------------------
def _bvhio_positions(path, names):
    bvhio = pytest.importorskip("bvhio")
    root = bvhio.readAsHierarchy(str(path))
    layout = [j for j, _, _ in root.layout()]
    index = {j.Name: i for i, j in enumerate(layout)}
    n = len(root.Keyframes) if root.Keyframes else 0
    out = np.empty((n, len(names), 3))
    for f in range(n):
        root.loadPose(f)
        for k, name in enumerate(names):
            p = layout[index[name]].PositionWorld
            out[f, k] = (p.x, p.y, p.z)
    return out


def test_positions_agree_with_bvhio_on_cmu_style_file(tmp_path):
    f = tmp_path / "cmu.bvh"
    f.write_text(cmu_style_bvh(n_frames=40))
    b = bvh.load(f)
    theirs = _bvhio_positions(f, b.names)
    np.testing.assert_allclose(b.positions(), theirs, atol=2e-3)  # bvhio computes in float32


@pytest.mark.data
def test_positions_agree_with_bvhio_on_a_shared_clip(bandai_files):
    f = next(p for p in bandai_files if "walk_normal_002" in p.name)
    b = bvh.load(f)
    np.testing.assert_allclose(b.positions(), _bvhio_positions(f, b.names), atol=2e-3)


@pytest.mark.parametrize("end, message", [
    ("Frames: 3", "the file ends where 'Frame Time: ...' should follow"),
    ("Frame Time: 0.0333333", "truncated MOTION block: Frames: 3 but only 0"),
    ("Frame Time: 0.0333333\n0 0 0 0 0 0 0 0 0 0 0 0", "truncated MOTION block: Frames: 3 but only 1"),
])
def test_a_file_cut_short_without_a_final_newline_names_its_last_line(end, message):
    head = MINI[: MINI.index("Frames:")]
    text = head + "Frames: 3\n" + end if not end.startswith("Frames") else head + end
    _error(text, text.count("\n") + 1, message)  # the last line, never one past the end
