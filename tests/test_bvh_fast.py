"""The MOTION readers (datasets.bvh_numbers: the vectorised numpy one and the compiled one of
datasets._kernels) against the exact slow path and float(), and the forward kinematics (numpy
and compiled) against the plain reference loop, bit for bit."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocapbench import compiled
from mocapbench.datasets import bvh, bvh_numbers
from mocapbench.datasets import kinematics
from mocapbench.datasets.kinematics import euler_to_matrix, fk_columns_numpy, forward_kinematics
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.testing.kinematics import forward_kinematics_reference
from mocapbench.testing.kernels import kernels_or_skip


def bits(a):
    return np.asarray(a, dtype=np.float64).view(np.uint64)


def slow_path(text: str) -> np.ndarray:
    """The exact reader as it was before the vectorised one: numpy's loadtxt on the block."""
    block = text[text.index("Frame Time"):].split("\n", 1)[1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.loadtxt(block.split("\n"), dtype=np.float64, comments=None, ndmin=2)


def block_of(tokens, per_line):
    lines = [" ".join(tokens[i:i + per_line]) for i in range(0, len(tokens), per_line)]
    return ("\n".join(lines) + "\n").encode()


def _kernels():
    return kernels_or_skip(bvh_numbers.KERNELS)


def _compiled(data, n_frames, n_channels):
    return _kernels().parse_block_compiled(data, n_frames, n_channels)


#: Both readers, whatever the size of the block (parse_block picks by size).
READERS = pytest.mark.parametrize("read", [bvh_numbers.parse_block_numpy, _compiled], ids=["numpy", "compiled"])


def parse(tokens, per_line=None, read=bvh_numbers.parse_block):
    per_line = per_line or len(tokens)
    return read(block_of(tokens, per_line), len(tokens) // per_line, per_line)


# -- the shared clips ----------------------------------------------------------------------
def test_every_shared_clip_reads_bit_for_bit_as_the_exact_path(bandai_files):
    for path in bandai_files:
        text = path.read_text()
        b = bvh.loads(text, path=str(path))
        block = text[text.index("Frame Time"):].split("\n", 1)[1].encode()
        fast = bvh_numbers.parse_block(block, b.n_frames, b.skeleton.n_channels)
        assert fast is not None, f"{path.name}: the vectorised reader did not vouch for it"
        assert np.array_equal(bits(fast), bits(slow_path(text))), path.name
        assert np.array_equal(bits(b.motion), bits(fast)), path.name
        assert np.array_equal(bits(fast), bits([float(t) for t in block.split()]).reshape(fast.shape)), path.name


# -- tokens, against float() -----------------------------------------------------------------
@READERS
def test_hand_picked_tokens(read):
    toks = ["0", "-0", "+0", "-0.0", "0.5", ".5", "-.5", "5.", "+5", "007", "-0.000001", "123456789012345",
            "1e5", "1E-5", "-3.38756e-05", "5.1072e-06", "2.5e+3", "1.e2", "-9.99999e-08", "92.1273",
            "9007199254740993", "0.1", "0.30000000000000004", "1e22", "1e-22", "4.9e-324", "1.7976931348623157e308"]
    got = parse(toks, read=read)
    assert got is not None
    assert np.array_equal(bits(got[0]), bits([float(t) for t in toks]))
    assert np.signbit(got[0, 1]) and np.signbit(got[0, 3]) and not np.signbit(got[0, 2])


@READERS
def test_tokens_beyond_the_vectorised_range_go_through_float(read):
    # 20 digits, 17 digits, exponents past 22, 4-digit exponents: read one by one, exactly.
    toks = ["12345678901234567890", "0.12345678901234567", "-1.5e-30", "3e300", "1e0100", "2.2250738585072014e-308",
            "123456789.123456789", "1" * 40]
    got = parse(toks, read=read)
    assert np.array_equal(bits(got[0]), bits([float(t) for t in toks]))


@pytest.mark.parametrize("bad", ["1.2.3", "1e", "1e+", "--1", "+-1", "1-2", "1e5.5", "1e5e5", "e5", ".", "-", "-.",
                                 "nan", "inf", "-inf", "0x10", "1_0", "1,5", "1/2", "٣", "1e5-", ".e5", "1..", "abc"])
@READERS
def test_a_token_that_is_not_a_number_is_not_vouched_for(bad, read):
    assert parse(["1.5", bad, "2"], read=read) is None


@READERS
def test_a_control_byte_is_not_a_separator(read):
    data = b"1 2\x0c3\n4 5 6\n"
    assert read(data, 2, 3) is None
    assert read(b"1 2\t3\r\n4  5 6\n\n", 2, 3).tolist() == [[1, 2, 3], [4, 5, 6]]


@READERS
def test_one_frame_per_line(read):
    assert read(b"1 2 3 4\n5 6\n", 2, 3) is None  # a frame across lines
    assert read(b"1 2 3 4 5 6\n", 2, 3) is None  # two frames on a line
    assert read(b"1 2 3\n4 5 6\n7 8 9\n", 2, 3) is None  # too many values
    assert read(b"1 2 3\n4 5 6\n", 3, 3) is None  # too few
    assert read(b"\n\n1 2 3\n\n4 5 6", 2, 3).tolist() == [[1, 2, 3], [4, 5, 6]]
    assert read(b"1 2 3\n \t\r\n4 5 6 \r\n", 2, 3).tolist() == [[1, 2, 3], [4, 5, 6]]  # a line of blanks


@READERS
def test_a_long_block_reads_across_its_slices(read):
    # About 1 MB: several slices of whole lines, lines with and without trailing spaces,
    # the last one without a line break.
    rng = np.random.default_rng(7)
    values = rng.normal(0, 50, (3000, 40)) * 10.0 ** rng.integers(-7, 3, (3000, 40))
    fmts = ["{:.6g}", "{:.4f}", "{:.0f}", "{!r}"]
    lines = [" ".join(fmts[(i + j) % 4].format(v) for j, v in enumerate(row.tolist())) + (" " if i % 3 else "")
             for i, row in enumerate(values)]
    data = "\n".join(lines).encode()
    assert len(data) > 4 * bvh_numbers._SLICE
    got = read(data, 3000, 40)
    assert np.array_equal(bits(got.ravel()), bits([float(t) for t in data.split()]))
    assert read(data, 2999, 40) is None and read(data, 3000, 41) is None


digits = st.text("0123456789", min_size=0, max_size=20)
token = st.builds(
    lambda sign, int_part, dot, frac, exp: sign + int_part + dot + frac + exp,
    st.sampled_from(["", "-", "+"]), digits, st.sampled_from(["", "."]), digits,
    st.one_of(st.just(""), st.builds(lambda e, s, d: e + s + d, st.sampled_from("eE"), st.sampled_from(["", "-", "+"]),
                                     st.text("0123456789", min_size=1, max_size=4))))


@READERS
@settings(max_examples=300, deadline=None)
@given(tokens=st.lists(token, min_size=1, max_size=40), rows=st.integers(1, 4))
def test_generated_tokens_read_as_float_reads_them(read, tokens, rows):
    tokens = tokens * rows
    got = parse(tokens, per_line=len(tokens) // rows, read=read)
    valid = all(bvh._NUMBER_RE.match(t) for t in tokens)
    if not valid:
        assert got is None
        return
    assert got is not None
    assert np.array_equal(bits(got.ravel()), bits([float(t) for t in tokens]))


@READERS
@settings(max_examples=200, deadline=None)
@given(values=st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=1, max_size=30),
       fmt=st.sampled_from(["{!r}", "{:.6g}", "{:.10g}", "{:.6f}", "{:e}"]))
def test_numbers_as_writers_print_them(read, values, fmt):
    tokens = [fmt.format(v) for v in values]
    got = parse(tokens, read=read)
    assert np.array_equal(bits(got[0]), bits([float(t) for t in tokens]))


def test_the_compiled_reader_hands_long_tokens_to_float_however_many():
    # Tokens it cannot vouch for in one IEEE operation are read by float() afterwards; more
    # than MAX_ODD of them and it parses once more with room for all.
    toks = ["1.2345678901234567890", "-7.5e-40", "3e300", "1" * 20, "0.5", "1e22", "9007199254740993", "1e-22"]
    got = _compiled(block_of(toks, 4), 2, 4)
    assert np.array_equal(bits(got.ravel()), bits([float(t) for t in toks]))
    many = ["1.2345678901234567890"] * (_kernels().MAX_ODD + 4) + ["2"] * 4
    got = _kernels().parse_block_compiled(block_of(many, 8), len(many) // 8, 8)
    assert np.array_equal(bits(got.ravel()), bits([float(t) for t in many]))


def test_parse_block_uses_numpy_where_numba_does_not_import(monkeypatch):
    rng = np.random.default_rng(1)
    data = "\n".join(" ".join(f"{v:.6g}" for v in row) for row in rng.normal(0, 30, (200, 30))).encode()
    assert 200 * 30 >= compiled.MIN_WORK
    kernels = _kernels()
    calls = []
    real = kernels.parse_block_compiled
    monkeypatch.setattr(kernels, "parse_block_compiled", lambda *a: calls.append(1) or real(*a))
    with_numba = bvh_numbers.parse_block(data, 200, 30)
    assert calls == [1]  # a block this large takes the compiled pass
    monkeypatch.setenv("MOCAPBENCH_NUMBA", "0")
    without = bvh_numbers.parse_block(data, 200, 30)
    assert calls == [1] and np.array_equal(bits(with_numba), bits(without))
    assert np.array_equal(bits(without.ravel()), bits([float(t) for t in data.split()]))


# -- through loads -----------------------------------------------------------------------------
def test_loads_reads_fallback_files_exactly():
    text = cmu_style_bvh(n_frames=5, fps=120, seed=0)
    head, block = text.split("Frame Time", 1)
    time_line, rows = block.split("\n", 1)
    rows = rows.strip().split("\n")
    odd = rows[1].split()
    odd[3], odd[4] = "1.2345678901234567890123", "-7.5e-40"  # a long mantissa, an exponent past 22
    rows[1] = "  ".join(odd)
    text2 = head + "Frame Time" + time_line + "\n" + "\n".join(rows) + "\n"
    b = bvh.loads(text2)
    assert np.array_equal(bits(b.motion), bits(slow_path(text2)))
    assert b.motion[1, 3] == float("1.2345678901234567890123") and b.motion[1, 4] == -7.5e-40


# -- forward kinematics -----------------------------------------------------------------------
def test_forward_kinematics_is_the_reference_loop_bit_for_bit():
    rng = np.random.default_rng(3)
    parents = np.array([-1, 0, 1, 2, 1, 4, 0, 6, 7, 7])
    T, J = 2500, parents.size  # more than one block of frames
    R = euler_to_matrix(rng.uniform(-180, 180, (T, J, 3)), "ZXY")
    t = rng.normal(0, 10, (T, J, 3))
    pos, glob = forward_kinematics(parents, R, t, return_rotations=True)
    ref_pos, ref_glob = forward_kinematics_reference(parents, R, t, return_rotations=True)
    assert np.array_equal(pos, ref_pos) and np.array_equal(glob, ref_glob)


def test_compiled_forward_kinematics_is_the_numpy_one_bit_for_bit():
    rng = np.random.default_rng(5)
    parents = np.array([-1, 0, 1, 1, 3, -1, 5, 6, 0, 8])  # two roots, branches, a joint after a deep one
    n = 700
    local = np.empty((3, 4, parents.size, n))
    local[:, :3] = euler_to_matrix(rng.uniform(-180, 180, (parents.size, n, 3)), "YXZ").transpose(2, 3, 0, 1)
    local[:, 3] = rng.normal(0, 10, (3, parents.size, n))
    got = _kernels().fk_columns_compiled(parents, local)
    assert np.array_equal(bits(got), bits(fk_columns_numpy(parents, local)))


@pytest.mark.parametrize("order", ["ZXY", "XYZ", "YZX", "XZY", "YXZ", "ZYX", "ZXZ", "XYX", "YZY", "X", "YX", "ZY"])
def test_compiled_euler_columns_are_the_numpy_ones_bit_for_bit(order):
    rng = np.random.default_rng(len(order))
    rad = rng.uniform(-4, 4, (len(order), 5, 300))
    rad[:, 0, :7] = [0.0, np.pi / 2, -np.pi, 1e-300, -0.0, np.pi, 2.5]  # zeros (of both signs) and quarter turns
    joints = np.array([1, 3, 4, 6, 7])  # a group of some joints of a block of 9
    want = euler_to_matrix(np.moveaxis(rad, 0, -1), order, degrees=False)  # (5, 300, 3, 3), numpy's entries
    local = np.full((3, 4, 9, 300), 7.0)
    c, s = np.cos(rad), np.sin(rad)
    _kernels().euler_columns_compiled(c, s, [kinematics._AXIS[a] for a in order], joints, local)
    assert np.array_equal(bits(local[:, :3][:, :, joints]), bits(want.transpose(2, 3, 0, 1)))
    untouched = np.setdiff1d(np.arange(9), joints)
    assert np.all(local[:, :3][:, :, untouched] == 7.0) and np.all(local[:, 3] == 7.0)


def test_euler_columns_take_loaded_kernels_for_small_blocks_and_numpy_gives_the_same(monkeypatch):
    k = _kernels()
    rad = np.random.default_rng(1).uniform(-4, 4, (3, 2, 10))  # 20 joint-frames, far below MIN_WORK
    calls = []
    real = k.euler_columns_compiled
    monkeypatch.setattr(k, "euler_columns_compiled", lambda *a: calls.append(1) or real(*a))
    fast, slow = np.zeros((3, 4, 2, 10)), np.zeros((3, 4, 2, 10))
    kinematics.euler_columns(rad, "ZXY", np.arange(2), fast)
    assert calls == [1]  # the module is loaded: the kernel runs
    monkeypatch.setenv("MOCAPBENCH_NUMBA", "0")
    kinematics.euler_columns(rad, "ZXY", np.arange(2), slow)
    assert calls == [1] and np.array_equal(bits(fast), bits(slow))


def test_bvh_positions_are_the_reference_loop_bit_for_bit():
    b = bvh.loads(cmu_style_bvh(n_frames=40, fps=120, seed=2))
    pos, rot = b.fk(end_sites=True)
    J = b.skeleton.n_joints
    ref_pos, ref_rot = forward_kinematics_reference(b.skeleton.parents, b.local_rotations(), b.local_translations(),
                                                    return_rotations=True)
    assert np.array_equal(pos[:, :J], ref_pos) and np.array_equal(rot, ref_rot)
    assert np.array_equal(b.positions(end_sites=True), pos)
    # An End Site is its parent's position plus the parent's rotation of its offset.
    for e, (parent, offset) in enumerate(b.skeleton.end_sites):
        np.testing.assert_allclose(pos[:, J + e], ref_pos[:, parent] + ref_rot[:, parent] @ offset, atol=1e-12)


def test_fk_with_local_gives_local_rotations_bit_for_bit():
    """The local rotations ``fk(with_local=True)`` takes from its own pass over the channels
    are :meth:`local_rotations`' to the bit, with two rotation orders in the file and over
    several frame blocks (600 frames, the last block partial); the other two items are
    ``fk()``'s."""
    text = cmu_style_bvh(n_frames=600, fps=120, seed=5)
    joint = "CHANNELS 3 Zrotation Yrotation Xrotation"
    head, sep, rest = text.partition(joint)
    head2, sep2, rest2 = rest.partition(joint)
    text = head + sep + head2 + "CHANNELS 3 Xrotation Yrotation Zrotation" + rest2  # the second joint's order
    b = bvh.loads(text)
    assert len(b.skeleton._rot_groups) == 2
    pos, rot, local = b.fk(with_local=True)
    assert np.array_equal(bits(local), bits(b.local_rotations()))
    pos0, rot0 = b.fk()
    assert np.array_equal(bits(pos), bits(pos0)) and np.array_equal(bits(rot), bits(rot0))


@pytest.mark.parametrize("threads", ["2", "3"])
def test_positions_and_fk_give_the_same_bits_on_threads(monkeypatch, threads):
    """Frames split into parts of 100 and more, each part in blocks of its own (600 frames:
    the parts' blocks start elsewhere than one thread's): the same positions, End Sites,
    world and local rotations, bit for bit."""
    from mocapbench import compiled

    b = bvh.loads(cmu_style_bvh(n_frames=600, fps=120, seed=6))
    monkeypatch.setenv("MOCAPBENCH_THREADS", "1")
    one = (b.positions(), b.positions(end_sites=True)) + b.fk(end_sites=True, with_local=True)
    monkeypatch.setattr(compiled, "MIN_PART", 100)
    monkeypatch.setenv("MOCAPBENCH_THREADS", threads)
    many = (b.positions(), b.positions(end_sites=True)) + b.fk(end_sites=True, with_local=True)
    for a, c in zip(one, many):
        assert np.array_equal(bits(a), bits(c))


def test_positions_skip_leaf_rotations_and_give_fk_s_positions_bit_for_bit():
    b = bvh.loads(cmu_style_bvh(n_frames=300, fps=120, seed=8))
    sk = b.skeleton
    leaves = np.setdiff1d(np.arange(sk.n_joints), sk.parents[sk.parents >= 0])
    rotated_leaves = [j for j in leaves if sk.rotation_orders[j]]
    assert rotated_leaves  # the case that matters: leaves with rotation channels
    assert not set(rotated_leaves) & {int(j) for _, js, _ in sk._inner_rot_groups for j in js}
    assert set(rotated_leaves) <= set(sk._fixed_without_leaves.tolist())
    assert np.array_equal(bits(b.positions()), bits(b.fk()[0]))
    # the End Sites still see their parents' rotations
    assert np.array_equal(bits(b.positions(end_sites=True)), bits(b.fk(end_sites=True)[0]))


# -- the HIERARCHY parsed once per text ----------------------------------------------------------
def test_a_repeated_hierarchy_gives_an_equal_independent_skeleton():
    text = cmu_style_bvh(n_frames=3, fps=120, seed=4)
    a, b = bvh.loads(text), bvh.loads(text)
    assert a.skeleton is not b.skeleton and a.skeleton.names == b.skeleton.names
    np.testing.assert_array_equal(a.skeleton.offsets, b.skeleton.offsets)
    a.skeleton.offsets[0, 0] += 1.0  # a caller's change does not reach the next load
    assert bvh.loads(text).skeleton.offsets[0, 0] == b.skeleton.offsets[0, 0]


def test_a_hierarchy_that_warns_warns_on_every_load():
    text = cmu_style_bvh(n_frames=2, fps=120, seed=4).replace("OFFSET 0.00000", "OFFSET 5000000.0", 1)
    for _ in range(2):
        with pytest.warns(bvh.BVHWarning, match="exceeds"):
            bvh.loads(text, path="huge.bvh")


# -- the writer: constant columns formatted once, the same text ---------------------------------------
def one_format_per_value(b, digits=10):
    """The MOTION text as one ``%`` per value writes it (the writer's reference)."""
    T, C = b.motion.shape
    return ((" ".join([f"%.{digits}g"] * C) + "\n") * T) % tuple(b.motion.ravel().tolist())


@pytest.mark.parametrize("digits", [3, 10, 17])
def test_the_motion_text_is_one_format_per_value(digits):
    b = bvh.loads(cmu_style_bvh(n_frames=30, fps=120, seed=5))
    m = b.motion.copy()
    m[:, 1] = 7.25  # constant columns: a number, zero and minus zero (different text), a percent-free nan
    m[:, 2] = -0.0
    m[:, 3] = 0.0
    m[:, 4] = np.nan
    m[5, 5] = -0.0  # a column constant but for the sign of one zero is not constant
    m[:, 5] = np.where(np.arange(30) == 5, -0.0, 0.0)
    b.motion = m
    text = bvh.dumps(b, digits=digits)
    assert text.split("Frame Time:", 1)[1].split("\n", 1)[1] == one_format_per_value(b, digits)
    assert " 7.25 -0 0 nan " in text


def test_shared_clips_write_as_one_format_per_value(bandai_files):
    for path in bandai_files[::10]:
        b = bvh.load(path)
        assert bvh.dumps(b).split("Frame Time:", 1)[1].split("\n", 1)[1] == one_format_per_value(b), path.name


# -- a file's MOTION block read as bytes: the same as its text --------------------------------
def _second_value_of_frame(text, frame, token):
    lines = text.split("\n")
    at = lines.index(next(line for line in lines if line.startswith("Frame Time"))) + frame
    values = lines[at].split(" ")
    values[1] = token
    lines[at] = " ".join(values)
    return "\n".join(lines)


FILE_EDITS = {
    "as written": lambda t: t.encode(),
    "CRLF": lambda t: t.replace("\n", "\r\n").encode(),
    "blank lines in the header": lambda t: t.replace("\nFrames:", "\n\n  \nFrames:").replace("\nFrame Time", "\n\nFrame Time").encode(),
    "no final newline": lambda t: t.rstrip("\n").encode(),
    "UTF-8 name": lambda t: t.replace("Hips", "Hüfte").encode("utf-8"),
    "Latin-1 name": lambda t: t.replace("Hips", "Hüfte").encode("latin-1"),
    "a bad value": lambda t: _second_value_of_frame(t, 2, "1.2.3").encode(),
    "a non-ASCII value": lambda t: _second_value_of_frame(t, 3, "1é").encode("latin-1"),
    "a huge value": lambda t: _second_value_of_frame(t, 2, "5e9").encode(),
    "a missing line": lambda t: t.rstrip("\n").rsplit("\n", 1)[0].encode(),
    "ends on Frame Time": lambda t: (t.split("Frames:")[0] + "Frames: 0\nFrame Time: 0.01").encode(),
    "Frames missing": lambda t: t.split("Frame Time")[0].rstrip("\n").encode(),
}


def _outcome(read):
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        try:
            b = read()
        except bvh.BVHError as exc:
            return ("error", str(exc)), [str(w.message) for w in seen]
    return (b.skeleton.names, b.frame_time, bits(b.motion).tolist()), [str(w.message) for w in seen]


@pytest.mark.parametrize("edit", FILE_EDITS)
def test_a_file_reads_as_its_decoded_text_does(tmp_path, edit):
    data = FILE_EDITS[edit](cmu_style_bvh(n_frames=70, fps=120, seed=6))
    path = tmp_path / "clip.bvh"
    path.write_bytes(data)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    got, want = _outcome(lambda: bvh.load(path)), _outcome(lambda: bvh.loads(text, path=str(path)))
    assert got == want
    if edit in ("a bad value", "a huge value", "a missing line"):
        assert str(path) in (got[0][1] if got[0][0] == "error" else got[1][0])


def test_a_file_s_motion_values_are_not_decoded_to_text(tmp_path, monkeypatch):
    path = tmp_path / "clip.bvh"
    path.write_bytes(FILE_EDITS["CRLF"](cmu_style_bvh(n_frames=70, fps=120, seed=6)))
    decoded = []
    real = bvh._decode
    monkeypatch.setattr(bvh, "_decode", lambda data: decoded.append(len(data)) or real(data))
    b = bvh.load(path)
    assert b.n_frames == 70 and len(decoded) == 1 and decoded[0] < path.stat().st_size / 4  # the header only


# -- the compiled writer -----------------------------------------------------------------
def _python_text(motion, digits):
    fmt = f"%.{digits}g"
    return "".join(" ".join(fmt % v for v in row) + "\n" for row in motion.tolist()).encode()


def _awkward_values():
    """Values where '%g' is easy to get wrong: halves that tie at each precision, the edges of
    the fixed form (1e-4, 10**digits) and of rounding up to the next power of ten, signed
    zeros, subnormals, the huge, the non-finite."""
    rng = np.random.default_rng(7)
    ties = ((np.arange(1, 400) + 0.5)[:, None] * 2.0 ** -np.arange(0, 6)[None, :]).ravel()
    edges = [0.0, -0.0, 1e-4, 9.99999999995e-5, 0.00009999999999, 1e-5, 9.9999999996, 9.99999999949,
             9999999999.4, 9999999999.6, 1e10, 1234567890.5, 1234567891.5, 0.1, 0.2, 0.3, 123.0, -0.5,
             5e-324, 2.2250738585072014e-308, 1e-300, 1e22, 1e300, 1.7976931348623157e308,
             np.nan, np.inf, -np.inf]
    scaled = rng.normal(size=3000) * 10.0 ** rng.integers(-12, 18, 3000)
    fixed = rng.integers(-10**7, 10**7, 3000) / 10.0 ** rng.integers(0, 9, 3000)  # a 6-digit file's kind
    values = np.concatenate([ties, -ties, edges, scaled, fixed, np.nextafter(fixed, np.inf)])
    return values[: len(values) // 9 * 9].reshape(-1, 9)


@pytest.mark.parametrize("digits", [1, 2, 3, 6, 7, 10, 12, 15])
def test_the_compiled_writer_gives_pythons_text_for_every_kind_of_value(digits):
    motion = _awkward_values()
    assert _kernels().format_block_compiled(motion, digits) == _python_text(motion, digits)


@pytest.mark.parametrize("threads", ["2", "3"])
def test_the_compiled_writer_gives_the_same_text_on_threads(monkeypatch, threads):
    """Frames split into parts of 100 and more (the values left to Python, NaN and the
    infinities, fall in several parts): Python's text, in frame order."""
    from mocapbench import compiled

    motion = _awkward_values()
    odd = motion[~np.isfinite(motion).all(axis=1)]
    motion = np.concatenate([odd, motion, odd])  # first, middle and last parts
    monkeypatch.setattr(compiled, "MIN_PART", 100)
    monkeypatch.setenv("MOCAPBENCH_THREADS", threads)
    assert _kernels().format_block_compiled(motion, 10) == _python_text(motion, 10)


def test_the_compiled_writer_leaves_precisions_it_cannot_round_exactly_to_python():
    motion = _awkward_values()[:50]
    assert _kernels().format_block_compiled(motion, 16) is None and _kernels().format_block_compiled(motion, 0) is None
    sk = bvh.loads(cmu_style_bvh(n_frames=1)).skeleton
    b = bvh.BVH(sk, np.resize(motion.ravel(), (30, sk.n_channels)), 1 / 120)
    assert bvh.dumps(b, digits=17).endswith(_python_text(b.motion, 17).decode())


def test_dumps_and_save_give_the_same_bytes_with_and_without_the_kernels(monkeypatch, tmp_path):
    _kernels()
    sk = bvh.loads(cmu_style_bvh(n_frames=1)).skeleton
    motion = np.round(np.random.default_rng(3).normal(0, 40, (600, sk.n_channels)), 6)  # > MIN_WORK values
    motion[:, 4] = -0.0
    motion[7, 2] = 1e-7  # the scientific form
    b = bvh.BVH(sk, motion, 1 / 120)
    fast, path = bvh.dumps(b), bvh.save(b, tmp_path / "fast.bvh")
    monkeypatch.setenv("MOCAPBENCH_NUMBA", "0")
    slow, again = bvh.dumps(b), bvh.save(b, tmp_path / "slow.bvh")
    assert fast == slow and path.read_bytes() == again.read_bytes() == slow.encode()


def test_bytes_in_and_out_are_the_text_s():
    """dump_bytes is dumps' text encoded; loads of those bytes is loads of the text (the same
    skeleton, motion and frame time), a non-ASCII joint name included; an error in bytes
    still names its line."""
    text = cmu_style_bvh(n_frames=30, fps=120, seed=9).replace("LeftUpLeg", "LinkesBeinß")
    b = bvh.loads(text)
    data = bvh.dump_bytes(b)
    assert data == bvh.dumps(b).encode("utf-8")
    got, want = bvh.loads(data, path="x.bvh"), bvh.loads(bvh.dumps(b))
    assert got.skeleton.names == want.skeleton.names and "LinkesBeinß" in got.skeleton.names
    assert np.array_equal(got.motion, want.motion) and got.frame_time == want.frame_time and got.path == "x.bvh"
    lines = data.split(b"\n")
    lines[-5] = lines[-5] + b" x"
    with pytest.raises(bvh.BVHError) as err:
        bvh.loads(b"\n".join(lines), path="x.bvh")
    assert err.value.line == len(lines) - 4
