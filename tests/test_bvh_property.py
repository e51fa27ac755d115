"""Property tests of the BVH reader and writer (Hypothesis): random valid files round-trip
exactly through ``dumps``/``loads``; random mutations of valid files either parse to what
their text says or raise a :class:`BVHError` naming a line, never another exception or a hang."""

import re
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mocapbench.datasets import bvh
from mocapbench.datasets.bvh import BVH, BVHError, BVHSkeleton, BVHWarning

POSITIONS = ["Xposition", "Yposition", "Zposition"]
AXES = "XYZ"
ASCII_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z")
PROPERTY = settings(max_examples=60, deadline=3000, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def channel_lists(draw):
    pos = draw(st.permutations(POSITIONS))[: draw(st.integers(0, 3))]
    rot = []
    for _ in range(draw(st.integers(0, 3))):
        rot.append(draw(st.sampled_from([a for a in AXES if not rot or a != rot[-1]])))
    rot = [f"{a}rotation" for a in rot]
    return tuple(rot + pos if draw(st.booleans()) else pos + rot)


values = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)


@st.composite
def bvh_files(draw, max_joints=6, max_frames=5):
    n = draw(st.integers(1, max_joints))
    parents = [-1]
    for j in range(1, n):  # file order is depth first: a parent is j - 1 or one of its ancestors
        path = [j - 1]
        while parents[path[-1]] >= 0:
            path.append(parents[path[-1]])
        parents.append(draw(st.sampled_from(path)))
    suffix = st.text("abcXYZ019_:", min_size=0, max_size=6)
    names = [f"J{j}{draw(suffix)}" for j in range(n)]
    channels = [draw(channel_lists()) for _ in range(n)]
    offsets = draw(st.lists(st.tuples(values, values, values), min_size=n, max_size=n))
    leaves = [j for j in range(n) if j not in parents]
    sites = [(j, np.array(draw(st.tuples(values, values, values)))) for j in leaves if draw(st.booleans())]
    sk = BVHSkeleton(names, np.array(parents), np.array(offsets), channels, sites)
    t = draw(st.integers(0, max_frames))
    motion = np.array(draw(st.lists(values, min_size=t * sk.n_channels, max_size=t * sk.n_channels)))
    frame_time = draw(st.floats(1e-4, 1.0))
    return BVH(sk, motion.reshape(t, sk.n_channels), frame_time)


@given(bvh_files())
@PROPERTY
def test_random_valid_files_round_trip_exactly(b):
    back = bvh.loads(bvh.dumps(b, digits=17), path="r.bvh")
    sk, sk2 = b.skeleton, back.skeleton
    assert sk2.names == sk.names and sk2.channels == sk.channels
    np.testing.assert_array_equal(sk2.parents, sk.parents)
    np.testing.assert_array_equal(sk2.offsets, sk.offsets)
    assert [p for p, _ in sk2.end_sites] == [p for p, _ in sk.end_sites]
    for (_, a), (_, c) in zip(sk.end_sites, sk2.end_sites):
        np.testing.assert_array_equal(a, c)
    np.testing.assert_array_equal(back.motion, b.motion)
    assert back.frame_time == b.frame_time
    np.testing.assert_array_equal(back.positions(end_sites=True), b.positions(end_sites=True))


SNIPPETS = ["{", "}", "\n", " ", "\t", "1", "-", ".", "e", "+", "0.5", "nan", "inf", "1e400", "1e200", "5e7",
            "\u0661", "\uff11", "\u00e9", "\x00", "\r\n", "JOINT X", "End Site", "OFFSET 1 2 3", "CHANNELS 3",
            "Xrotation", "ROOT", "MOTION", "HIERARCHY", "Frames: 2", "Frame Time: 0", "1_0", "0x10"]


@st.composite
def mutated_files(draw):
    text = bvh.dumps(draw(bvh_files(max_joints=4, max_frames=3)), digits=6)
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["insert", "delete", "line"]))
        motion = text.find("MOTION")
        lo = motion if motion >= 0 and draw(st.booleans()) else 0  # half the edits in the MOTION block
        at = draw(st.randoms(use_true_random=False)).randint(lo, len(text))  # uniform, not edge-biased
        if kind == "insert":
            text = text[:at] + draw(st.sampled_from(SNIPPETS)) + text[at:]
        elif kind == "delete":
            text = text[:at] + text[at + draw(st.integers(1, 12)):]
        else:
            lines = text.split("\n")
            k = draw(st.integers(0, len(lines) - 1))
            lines[k:k + 1] = [] if draw(st.booleans()) else [lines[k], lines[k]]
            text = "\n".join(lines)
    return text


def _motion_as_written(text):
    """The MOTION values the text holds, read token by token (the reference for the bulk path)."""
    lines = text.split("\n")
    k = next(i for i, line in enumerate(lines) if line.strip() == "MOTION")
    data = [line for line in lines[k + 1:] if line.strip()][2:]  # after Frames: and Frame Time:
    for line in data:
        assert all(ASCII_NUMBER.match(tok) for tok in line.split()), line
    return np.array([[float(tok) for tok in line.split()] for line in data]).reshape(len(data), -1)


@given(mutated_files())
@PROPERTY
def test_mutated_files_parse_to_their_text_or_raise_a_bvh_error_with_a_line(text):
    n_lines = text.count("\n") + 1
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BVHWarning)
            b = bvh.loads(text, path="m.bvh")
    except BVHError as exc:
        assert exc.path == "m.bvh"
        assert isinstance(exc.line, int) and 1 <= exc.line <= n_lines, (exc.line, n_lines, str(exc))
        assert str(exc).startswith(f"m.bvh:{exc.line}: ") and "\n" not in str(exc)
        return
    assert b.motion.shape == (b.n_frames, b.skeleton.n_channels)
    assert np.all(np.abs(b.motion) <= bvh.MAX_VALUE) and np.all(np.abs(b.skeleton.offsets) <= bvh.MAX_VALUE)
    if b.motion.size:
        np.testing.assert_array_equal(b.motion, _motion_as_written(text))
    again = bvh.loads(bvh.dumps(b, digits=17))
    np.testing.assert_array_equal(again.motion, b.motion)


@pytest.mark.parametrize("digit", ["\u0661", "\u0967", "\uff11", "\u00b2"])
def test_a_non_ascii_digit_in_motion_is_reported_at_its_own_line(digit):
    """``\\d`` matches other scripts' digits and float() reads them; the reader does not."""
    b = BVH(BVHSkeleton(["Hips"], [-1], [[0, 0, 0]], [("Xrotation", "Yrotation")]), np.zeros((4, 2)), 0.1)
    lines = bvh.dumps(b).split("\n")
    first = lines.index("MOTION") + 4  # 1-based line of frame 1
    lines[first + 1] = f"0 1{digit}"  # frame 3
    with pytest.raises(BVHError, match=r"value 2 of frame 3: .* is not a number") as info:
        bvh.loads("\n".join(lines), path="d.bvh")
    assert info.value.line == first + 2
