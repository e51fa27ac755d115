"""Compiled kernels of the BVH reader (numba): the MOTION block's numbers in one pass over its
bytes, and forward kinematics over frames.

Parsing. The same contract as :func:`mocapbench.datasets.bvh_numbers.parse_block_numpy` (the float64
values ``float()`` gives, bit for bit, or ``None`` when the block is not one frame per line of
plain numbers), by a byte loop that numba compiles: the parse is truly sequential over the
bytes, so it is a loop, once, instead of the vectorised reader's dozens of numpy passes.

How a value is exact: a token's significant digits (at most 15, so the integer ``X`` they form
is an exact double) and its power of ten ``q`` (the digits after the dot minus the exponent)
give ``X / 10**q`` for ``0 <= q <= 22`` or ``X * 10**-q`` where that product stays below
2**53: one IEEE operation on exact operands, so the correctly rounded value that ``strtod``
(and ``float()``) returns. Other tokens (more digits, larger exponents) are read by
``float()`` afterwards, after the grammar check the slow path makes.

Forward kinematics (:func:`fk_columns_compiled`): the arithmetic of
:func:`mocapbench.datasets.kinematics.fk_columns` in the same order, without numpy's
temporaries, so the same values bit for bit (tests compare them). The Euler channels'
rotation matrices (:func:`euler_columns_compiled`) likewise: numpy's cosines and sines, then
the products of :func:`mocapbench.datasets.kinematics.euler_entries` with its zeros and ones
skipped as it skips them.

Callers load this module through :func:`mocapbench.compiled.load` (it imports numba); where
that gives nothing (numba missing, or ``MOCAPBENCH_NUMBA=0``) the numpy code serves.
"""

from __future__ import annotations

import math
from typing import Optional

import numba
import numpy as np

from mocapbench.compiled import JIT, split

#: Tokens per block that the kernel first makes room for handing to ``float()``; a block with
#: more (long mantissas everywhere) is parsed once more with room for all of them.
MAX_ODD = 4096

_POW10 = np.array([10.0 ** q for q in range(23)])


@numba.njit(**JIT)
def _parse(buf, n_frames, n_channels, out, odd, pow10):
    """Fills ``out`` (n_frames * n_channels,) from the bytes ``buf``; returns the number of
    tokens left to ``float()`` (the first ``len(odd)`` of them with their start, stop and value
    index in ``odd``), or -1 when the block is not one frame per line of ``n_channels`` plain
    numbers."""
    n = buf.size
    i = 0
    k = 0  # values written
    n_odd = 0
    total = n_frames * n_channels
    while i < n:
        # One line: its tokens, then the line break.
        on_line = 0
        while i < n:
            c = buf[i]
            if c == 32 or c == 9 or c == 13:
                i += 1
                continue
            if c == 10:
                break
            # A token: [sign] digits [. digits] [e|E [sign] digits].
            start = i
            neg = False
            if c == 45 or c == 43:
                neg = c == 45
                i += 1
            # The mantissa's digits, all of them into x: at most 15 (leading zeros counted)
            # make an exact integer; a longer token goes to float() and its x, which may
            # have wrapped around, is not used.
            x = 0
            s0 = i
            while i < n:  # the integer part
                d = np.int64(buf[i]) - 48
                if d < 0 or d > 9:
                    break
                x = x * 10 + d
                i += 1
            digits = i - s0
            frac = 0  # digits after the dot
            if i < n and buf[i] == 46:  # the dot, then the fraction: the same loop
                i += 1
                s1 = i
                while i < n:
                    d = np.int64(buf[i]) - 48
                    if d < 0 or d > 9:
                        break
                    x = x * 10 + d
                    i += 1
                frac = i - s1
                digits += frac
            if digits == 0:
                return -1
            exp = 0
            exp_digits = 0
            if i < n and (buf[i] == 101 or buf[i] == 69):
                i += 1
                exp_neg = False
                if i < n and (buf[i] == 45 or buf[i] == 43):
                    exp_neg = buf[i] == 45
                    i += 1
                while i < n and 48 <= buf[i] <= 57:
                    if exp_digits < 4:
                        exp = exp * 10 + (buf[i] - 48)
                    exp_digits += 1
                    i += 1
                if exp_digits == 0:
                    return -1
                if exp_neg:
                    exp = -exp
            if i < n:
                c = buf[i]
                if not (c == 32 or c == 9 or c == 13 or c == 10):
                    return -1
            if k >= total or on_line >= n_channels:
                return -1
            q = frac - exp
            value = np.nan
            if digits <= 15 and exp_digits <= 3:
                if x == 0:
                    value = 0.0
                elif 0 <= q <= 22:
                    value = x / pow10[q]
                elif -22 <= q < 0:
                    scaled = x * pow10[-q]
                    if scaled < 9007199254740992.0:
                        value = scaled
            if value != value:
                if n_odd < odd.shape[0]:  # beyond that only counted: the caller calls again
                    odd[n_odd, 0] = start
                    odd[n_odd, 1] = i
                    odd[n_odd, 2] = k
                n_odd += 1
            elif neg:
                value = -value
            out[k] = value
            k += 1
            on_line += 1
        if on_line != 0 and on_line != n_channels:
            return -1
        i += 1  # the line break
    if k != total:
        return -1
    return n_odd


@numba.njit(**JIT)
def _fk(parents, local, world):
    """World transforms (3, 4, J, n) from local ones, joints in file order (parents first);
    entry (a, c) is ``(p[a,0] l[0,c] + p[a,1] l[1,c]) + p[a,2] l[2,c]`` (plus the parent's
    position in column 3), as in ``fk_columns``."""
    n = local.shape[3]
    for j in range(parents.size):
        p = parents[j]
        if p < 0:
            world[:, :, j, :] = local[:, :, j, :]
            continue
        for a in range(3):  # no branch in the loops over frames: they vectorise
            for c in range(3):
                for t in range(n):
                    v = world[a, 0, p, t] * local[0, c, j, t] + world[a, 1, p, t] * local[1, c, j, t]
                    world[a, c, j, t] = v + world[a, 2, p, t] * local[2, c, j, t]
            for t in range(n):
                v = world[a, 0, p, t] * local[0, 3, j, t] + world[a, 1, p, t] * local[1, 3, j, t]
                v = v + world[a, 2, p, t] * local[2, 3, j, t]
                world[a, 3, j, t] = v + world[a, 3, p, t]


@numba.njit(**JIT)
def _axis_codes(i, kind, code):
    """Rotation about axis i as ``kinematics._sparse_axis`` builds it: per entry its kind (0:
    the constant 0, 1: the constant 1, 2: computed) and, for computed ones, its value (2: the
    cosine, 3: the sine, 4: minus the sine)."""
    j, k = (i + 1) % 3, (i + 2) % 3
    for r in range(3):
        for q in range(3):
            kind[r, q] = 0
            code[r, q] = 0
    kind[i, i] = 1
    kind[j, j], code[j, j] = 2, 2
    kind[k, k], code[k, k] = 2, 2
    kind[j, k], code[j, k] = 2, 4
    kind[k, j], code[k, j] = 2, 3


@numba.njit(**JIT)
def _euler(c, s, axes, joints, local):
    """``local[r, q, joints[g], :]``: the rotation ``R_axes[0] @ R_axes[1] @ ...`` of cosines
    ``c`` and sines ``s`` (n_axes, G, n), by ``kinematics._sparse_matmul``'s arithmetic: a
    constant 0 skips its term, a constant 1 is not multiplied, the first term of an entry is
    taken as is and the others are added in order. The kinds do not depend on the frame, so
    the decisions are made once per entry and every loop over frames is branch-free
    arithmetic (it vectorises)."""
    n_axes, groups, n = c.shape
    mv, ov, term = np.empty((3, 3, n)), np.empty((3, 3, n)), np.empty(n)
    mk, ok = np.empty((3, 3), dtype=np.int64), np.empty((3, 3), dtype=np.int64)
    bk, bc = np.empty((3, 3), dtype=np.int64), np.empty((3, 3), dtype=np.int64)
    for g in range(groups):
        _axis_codes(axes[0], mk, bc)
        for r in range(3):
            for q in range(3):
                if mk[r, q] == 2:
                    src = c[0, g] if bc[r, q] == 2 else s[0, g]
                    if bc[r, q] == 4:
                        for t in range(n):
                            mv[r, q, t] = -src[t]
                    else:
                        mv[r, q] = src
        for a in range(1, n_axes):
            _axis_codes(axes[a], bk, bc)
            for r in range(3):
                for q in range(3):
                    acc = 0
                    for p in range(3):
                        ka, kb = mk[r, p], bk[p, q]
                        if ka == 0 or kb == 0:
                            continue
                        if ka == 1 and kb == 1:  # the constant 1
                            if acc == 0:
                                acc = 1
                            elif acc == 1:
                                ov[r, q] = 2.0
                                acc = 2
                            else:
                                for t in range(n):
                                    ov[r, q, t] = ov[r, q, t] + 1.0
                            continue
                        src = c[a, g] if bc[p, q] == 2 else s[a, g]
                        neg = bc[p, q] == 4
                        if ka == 1:
                            if neg:
                                for t in range(n):
                                    term[t] = -src[t]
                            else:
                                term[:] = src
                        elif kb == 1:
                            term[:] = mv[r, p]
                        elif neg:
                            for t in range(n):
                                term[t] = mv[r, p, t] * -src[t]
                        else:
                            for t in range(n):
                                term[t] = mv[r, p, t] * src[t]
                        if acc == 0:
                            ov[r, q] = term
                        elif acc == 1:
                            for t in range(n):
                                ov[r, q, t] = 1.0 + term[t]
                        else:
                            for t in range(n):
                                ov[r, q, t] = ov[r, q, t] + term[t]
                        acc = 2
                    ok[r, q] = acc
            mv, ov = ov, mv
            mk, ok = ok, mk
        j = joints[g]
        for r in range(3):
            for q in range(3):
                if mk[r, q] == 2:
                    local[r, q, j] = mv[r, q]
                else:
                    local[r, q, j] = float(mk[r, q])


def euler_columns_compiled(c: np.ndarray, s: np.ndarray, axes, joints, local: np.ndarray) -> None:
    """``kinematics.euler_columns`` by the compiled kernel, in place on ``local``."""
    _euler(np.ascontiguousarray(c), np.ascontiguousarray(s), np.asarray(axes, dtype=np.int64),
           np.asarray(joints, dtype=np.int64), local)


def fk_columns_compiled(parents: np.ndarray, local: np.ndarray) -> np.ndarray:
    """``fk_columns(parents, local)`` by the compiled kernel."""
    world = np.empty_like(local)
    _fk(np.asarray(parents, dtype=np.int64), np.ascontiguousarray(local), world)
    return world


def parse_block_compiled(data: bytes, n_frames: int, n_channels: int) -> Optional[np.ndarray]:
    """``parse_block``'s result by the compiled pass."""
    out = np.empty(n_frames * n_channels)
    buf = np.frombuffer(data, dtype=np.uint8)
    odd = np.empty((MAX_ODD, 3), dtype=np.int64)
    got = _parse(buf, n_frames, n_channels, out, odd, _POW10)
    if got > MAX_ODD:  # many long tokens (17-digit reprs): once more, with room for them all
        odd = np.empty((got, 3), dtype=np.int64)
        got = _parse(buf, n_frames, n_channels, out, odd, _POW10)
    if got < 0:
        return None
    for start, stop, index in odd[:got]:  # the kernel checked their grammar
        out[index] = float(data[start:stop])
    return out.reshape(n_frames, n_channels)


# -- writing ---------------------------------------------------------------------------
#: The most significant digits the compiled writer formats: the scaled value stays below 2**52,
#: where the rounding below is exact.
MAX_WRITE_DIGITS = 15
_SPLIT = 134217729.0  # 2**27 + 1: Dekker's splitting constant


@numba.njit(**JIT)
def _two_product(a, b):
    """(p, e) with p = fl(a * b) and p + e = a * b exactly (Dekker; no fused multiply-add)."""
    p = a * b
    t = _SPLIT * a
    ah = t - (t - a)
    al = a - ah
    t = _SPLIT * b
    bh = t - (t - b)
    bl = b - bh
    e = ((ah * bh - p) + ah * bl + al * bh) + al * bl
    return p, e


@numba.njit(**JIT)
def _round_digits(ax, digits, pow10):
    """(n, E) with n the ``digits``-digit integer nearest ``ax / 10**(E - digits + 1)`` (ties
    to even, on the exact binary value) and E the decimal exponent after rounding, as
    ``'%.*g'`` rounds; E = 999 where the scale 10**(digits - 1 - E) is not an exact double
    (values of 10**digits and more, or below about 10**(digits - 23))."""
    # E from the binary exponent (within one of it), then corrected by the rounded n's size
    e = int(np.floor((math.frexp(ax)[1] - 1) * 0.3010299956639812))
    lo = pow10[digits - 1]
    hi = pow10[digits]
    for _ in range(3):
        m = digits - 1 - e
        if m < 0 or m > 22:
            return 0, 999
        p, err = _two_product(ax, pow10[m])
        n0 = np.floor(p)
        r = (p - n0) - 0.5  # exact: p < 2**52
        if r > -err:
            n = n0 + 1.0
        elif r < -err:
            n = n0
        else:  # a tie on the exact value: to even
            n = n0 + 1.0 if n0 % 2.0 == 1.0 else n0
        if n == hi:  # rounded up to the next power of ten: one digit fewer, same value
            return int(lo), e + 1
        if n > hi:
            e += 1
        elif n < lo:
            e -= 1
        else:
            return int(n), e
    return 0, 999


@numba.njit(**JIT)
def _put_digits(out, end, n, count):
    """The last ``count`` decimal digits of ``n`` into ``out[end - count:end]``."""
    for j in range(end - 1, end - count - 1, -1):
        out[j] = 48 + n % 10
        n //= 10


@numba.njit(**JIT)
def _format_value(x, digits, pow10, out, pos):
    """Writes ``'%.{digits}g' % x`` at ``out[pos:]``; returns its length, or 0 where this kernel
    leaves the value to Python (NaN, infinities, the exponents :func:`_round_digits` refuses)."""
    if not np.isfinite(x):
        return 0
    neg = np.signbit(x)  # -0.0 prints as "-0"
    k = pos
    if neg:
        out[k] = 45
        k += 1
    ax = -x if neg else x
    if ax == 0.0:
        out[k] = 48
        return k + 1 - pos
    n, e = _round_digits(ax, digits, pow10)
    if e == 999:
        return 0
    scientific = e < -4 or e >= digits
    # n has ``digits`` digits; the zeros ending its fraction are dropped, as %g drops them
    kept = digits
    whole = 1 if scientific else e + 1  # digits before the point
    while kept > 1 and kept > whole and n % 10 == 0:
        n //= 10
        kept -= 1
    if whole <= 0:  # "0.", -e - 1 zeros, the digits
        out[k] = 48
        out[k + 1] = 46
        k += 2
        for _ in range(-e - 1):
            out[k] = 48
            k += 1
        _put_digits(out, k + kept, n, kept)
        k += kept
    else:
        frac = kept - whole
        if frac > 0:
            _put_digits(out, k + kept + 1, n, frac)
            out[k + whole] = 46
            _put_digits(out, k + whole, n // 10 ** frac, whole)
            k += kept + 1
        else:
            _put_digits(out, k + whole, n, whole)
            k += whole
    if scientific:  # "e", the sign, at least two digits
        out[k] = 101
        out[k + 1] = 45 if e < 0 else 43
        ae = -e if e < 0 else e
        width = 3 if ae >= 100 else 2
        _put_digits(out, k + 2 + width, ae, width)
        k += 2 + width
    return k - pos


@numba.njit(**JIT)
def _format_run(flat, start, n_channels, digits, pow10, out, pos):
    """Values ``flat[start:]`` as MOTION text into ``out[pos:]`` (a space after each value, a
    line break after each frame's last), until the end, a value left to Python, or ``out``
    too full for one more value (:data:`_SLOT` bytes); returns (position, next value)."""
    n = flat.size
    limit = out.size - _SLOT
    i = start
    while i < n and pos <= limit:
        length = _format_value(flat[i], digits, pow10, out, pos)
        if length == 0:
            return pos, i
        pos += length
        out[pos] = 10 if i % n_channels == n_channels - 1 else 32
        pos += 1
        i += 1
    return pos, i


#: Bytes one formatted value and its separator can take (``'%.15g'``'s longest is 23).
_SLOT = 32
#: Bytes of text the writer fills before handing them over.
_WRITE_CHUNK = 1 << 22


def format_block_compiled(motion: np.ndarray, digits: int) -> Optional[bytes]:
    """The MOTION lines of ``motion`` (frames x channels, float64): each value as
    ``'%.{digits}g' % value`` gives it, a space between values, a line break after each frame;
    ``None`` unless ``1 <= digits <= MAX_WRITE_DIGITS``. The decimal digits are rounded from the exact
    binary value, ties to even, as Python rounds them (Dekker's exact product by a power of
    ten); NaN, infinities and the few exponents where that power is inexact go to Python."""
    if not 1 <= digits <= MAX_WRITE_DIGITS:
        return None
    motion = np.ascontiguousarray(motion, dtype=np.float64)
    pieces: list = []

    def part(lo, hi):  # frames are independent lines of text
        pieces.append((lo, _format_rows(motion[lo:hi], digits)))

    split(part, motion.shape[0])
    return b"".join(text for _, text in sorted(pieces, key=lambda p: p[0]))


def _format_rows(motion: np.ndarray, digits: int) -> bytes:
    """:func:`format_block_compiled`'s text of the frames ``motion``."""
    flat = motion.ravel()
    n_channels = motion.shape[1]
    fmt = f"%.{digits}g"
    out = np.empty(min(_WRITE_CHUNK, flat.size * _SLOT + _SLOT), dtype=np.uint8)
    parts = []
    i = pos = 0
    while i < flat.size:
        pos, i = _format_run(flat, i, n_channels, digits, _POW10, out, pos)
        if i < flat.size and pos <= out.size - _SLOT:  # a value left to Python
            text = (fmt % flat[i]).encode("ascii") + (b"\n" if i % n_channels == n_channels - 1 else b" ")
            out[pos:pos + len(text)] = np.frombuffer(text, dtype=np.uint8)
            pos += len(text)
            i += 1
        elif i < flat.size:  # the buffer is full
            parts.append(out[:pos].tobytes())
            pos = 0
    parts.append(out[:pos].tobytes())
    return b"".join(parts)
