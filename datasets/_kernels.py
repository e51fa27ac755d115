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
temporaries, so the same values bit for bit (tests compare them).

Callers load this module through :func:`mocapbench.compiled.load` (it imports numba); where
that gives nothing (numba missing, or ``MOCAPBENCH_NUMBA=0``) the numpy code serves.
"""

from __future__ import annotations

from typing import Optional

import numba
import numpy as np

from mocapbench.compiled import JIT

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
            x = 0
            sig = 0  # significant digits taken into x (from its first non-zero digit)
            digits = 0  # mantissa digits seen
            frac = 0  # digits after the dot taken into x (leading zeros included)
            dropped = 0  # significant digits beyond 15 (the token goes to float())
            while i < n:  # the integer part
                d = np.int64(buf[i]) - 48
                if d < 0 or d > 9:
                    break
                digits += 1
                if sig < 15:
                    x = x * 10 + d
                    if x != 0:
                        sig += 1
                else:
                    dropped += 1
                i += 1
            if i < n and buf[i] == 46:  # the dot, then the fraction: the same loop, counting its digits
                i += 1
                while i < n:
                    d = np.int64(buf[i]) - 48
                    if d < 0 or d > 9:
                        break
                    digits += 1
                    if sig < 15:
                        x = x * 10 + d
                        frac += 1
                        if x != 0:
                            sig += 1
                    else:
                        dropped += 1
                    i += 1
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
            if dropped == 0 and exp_digits <= 3:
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
        for a in range(3):
            for c in range(4):
                for t in range(n):
                    v = world[a, 0, p, t] * local[0, c, j, t] + world[a, 1, p, t] * local[1, c, j, t]
                    v = v + world[a, 2, p, t] * local[2, c, j, t]
                    if c == 3:
                        v = v + world[a, 3, p, t]
                    world[a, c, j, t] = v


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
