"""The MOTION block's numbers, text to float64, vectorised and exact.

:func:`parse_block` reads a whole block of whitespace-separated ASCII decimals in numpy passes
over its bytes (no Python loop over frames or values) and returns the same float64 values
``float()`` gives, bit for bit, or ``None`` when it cannot vouch for the block: then the
caller's exact slow path runs, and reports any defect with its line.

How a value is read exactly: once every byte of the block is known to be a separator, a digit,
'.', '+', '-', 'e' or 'E', a token ``[sign] digits [. digits] [e|E [sign] digits]`` of at most
16 bytes is loaded as two little-endian 64-bit words; bit operations find its dot, its exponent
and its signs and check the grammar, and the classic eight-digits-per-word multiplications turn
its mantissa digits into an integer ``X`` below 10**15 (so an exact double). One IEEE division
by an exact power of ten ``10**q`` (0 <= q <= 22) then rounds ``X / 10**q`` correctly: the
double ``strtod`` (and ``float()``) returns. Tokens outside that (longer, more than 15 mantissa
bytes, values of 10**15 and more, tiny values with many digits, exponents of 4 digits) go through
``float()`` one by one, after the same syntax check the slow path makes.
"""

from __future__ import annotations

import re
from typing import Optional

import numpy as np

from mocapbench.compiled import MIN_WORK, load, loaded

KERNELS = "mocapbench.datasets._kernels"

__all__ = ["parse_block", "parse_block_numpy", "MAX_TOKEN"]

#: Longest token (bytes) the vectorised path reads; longer ones go through ``float()``.
MAX_TOKEN = 16

_U = np.uint64
_ONES = _U(0x0101010101010101)
_NIBBLES = _U(0x0F0F0F0F0F0F0F0F)
_MOVEMASK = _U(0x0102040810204080)  # (flags * this) >> 56: bit i = flag of byte i
_S4, _S6, _S8, _S56 = _U(4), _U(6), _U(8), _U(56)


# Indexed by a length k (0-16): the masks of bytes i < k of a token's first and second words.
_KEEP0 = np.array([(1 << (8 * min(k, 8))) - 1 for k in range(MAX_TOKEN + 1)], dtype=np.uint64)
_KEEP1 = np.array([(1 << (8 * min(max(k - 8, 0), 8))) - 1 for k in range(MAX_TOKEN + 1)], dtype=np.uint64)
_BITS = np.array([(1 << k) - 1 for k in range(MAX_TOKEN + 1)], dtype=np.uint64)  # k low bits
_POPCOUNT = np.array([bin(i).count("1") for i in range(1 << MAX_TOKEN)], dtype=np.int64)
# Indexed by (exponent digits + 1): the nibbles of a token's last 1-3 bytes (none without
# an exponent; more than 3 digits go through float()).
_EXP_KEEP = np.array([0, 0, 0x0F0000, 0x0F0F00, 0x0F0F0F] + [0] * 12, dtype=np.uint64)
# 10**q as an exact double for q in 0..22, NaN elsewhere (the token then goes through float()).
_Q_OFFSET = 1100
_POW10 = np.full(2 * _Q_OFFSET, np.nan)
_POW10[_Q_OFFSET:_Q_OFFSET + 23] = [10.0 ** q for q in range(23)]
_NUMBER_RE = re.compile(rb"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z")


def _movemask(f0: np.ndarray, f1: np.ndarray) -> np.ndarray:
    """16-bit masks from two words of 0x00/0x01 bytes."""
    return ((f0 * _MOVEMASK) >> _S56) | (((f1 * _MOVEMASK) >> _S56) << _S8)


def _digits8(v: np.ndarray) -> np.ndarray:
    """The 8-digit number of a word of digit values (one per byte, the lowest byte the most
    significant), by the usual three multiplications."""
    v = ((v * _U(10 * 256 + 1)) >> _S8) & _U(0x00FF00FF00FF00FF)
    v = ((v * _U(100 * 65536 + 1)) >> _U(16)) & _U(0x0000FFFF0000FFFF)
    return (v * _U(10000 * 2 ** 32 + 1)) >> _U(32)


def _tokens(w0: np.ndarray, w1: np.ndarray, tail: np.ndarray, length: np.ndarray):
    """Values (float64) of tokens of 1-16 bytes from their first two words ``w0``, ``w1`` and
    the word ending at their last byte ``tail``, with NaN where this path cannot vouch for the
    value (the token goes through ``float()``); ``None`` if a token is not a number.

    The caller has checked that every token byte is a digit, '.', '+', '-', 'e' or 'E': then
    bit 4 marks a digit, bit 6 an 'e', bit 1 without bits 0 and 4 a dot, and bit 0 without
    bits 4 and 6 a sign (bit 2 set for '-')."""
    w0 &= _KEEP0[length]
    w1 &= _KEEP1[length]
    flags = []
    for w in (w0, w1):
        hi4, hi6 = w >> _S4, w >> _S6
        e = hi6 & _ONES
        dot = (w >> _U(1)) & ~(w | hi4) & _ONES
        sign = w & ~(hi4 | hi6) & _ONES
        flags.append((e, dot, sign, (w >> _U(2)) & sign))
    (e0, d0, s0, n0), (e1, d1, s1, n1) = flags
    E, P, S, NEG = _movemask(e0, e1), _movemask(d0, d1), _movemask(s0, s1), _movemask(n0, n1)

    # The grammar: [sign] digits [. digits] [e [sign] digits], at least one mantissa digit.
    pre = (E - _U(1)) & _BITS[length]  # the mantissa's bytes (all of them without an 'e')
    n_mant = _POPCOUNT[pre]
    after_e = E << _U(1)
    has_dot = P != 0
    signed = (S & _U(1)).astype(np.int64)
    exp_signed = (S & after_e) != 0
    n_exp = length - n_mant - (E != 0) - exp_signed  # -1 without an exponent
    ok = ((E & (E - _U(1))) == 0) & ((P & (P - _U(1))) == 0) & (P <= pre) & ((S & ~(after_e | _U(1))) == 0)
    ok &= n_mant - signed - has_dot >= 1
    ok &= (E == 0) | (n_exp >= 1)
    if not ok.all():
        return None

    # Take the dot out: the bytes above it move down one.
    low0 = d0 & (~d0 + _U(1))
    below0 = low0 - _U(1)  # all ones without a dot in w0
    w0 = (w0 & below0) | (((w0 >> _S8) | (w1 << _S56)) & ~below0)
    below1 = np.where(low0 != 0, _U(0), (d1 & (~d1 + _U(1))) - _U(1))
    w1 = (w1 & below1) | ((w1 >> _S8) & ~below1)
    # The mantissa's digits (sign and 'e' onwards count as 0), left-aligned over 15 bytes.
    m = n_mant - has_dot
    digits0 = w0 & _NIBBLES & (((w0 >> _S4) & _ONES) * _U(0xFF)) & _KEEP0[m]
    digits1 = w1 & _NIBBLES & (((w1 >> _S4) & _ONES) * _U(0xFF)) & _KEEP1[m] & _U(0x00FFFFFFFFFFFFFF)
    x15 = _digits8(digits0).astype(np.float64) * 1e7 + _digits8(digits1).astype(np.float64) / 10.0
    # The exponent: the token's last 1-3 bytes.
    tail_digits = (tail >> _U(40)) & _EXP_KEEP[n_exp + 1]
    ev = ((tail_digits & _U(0xFF)) * _U(100) + ((tail_digits >> _S8) & _U(0xFF)) * _U(10)
          + (tail_digits >> _U(16))).astype(np.int64)
    ev = np.where((NEG & after_e) != 0, -ev, ev)
    # value = x15 / 10**q, q = 15 - (dot position, or mantissa end) - exponent.
    q = 15 - _POPCOUNT[(P - _U(1)) & pre] - ev
    q[(m > 15) | (n_exp > 3)] = -_Q_OFFSET  # NaN: float() reads these
    value = x15 / _POW10[q.clip(-_Q_OFFSET, _Q_OFFSET - 1) + _Q_OFFSET]
    np.negative(value, out=value, where=(NEG & _U(1)).astype(bool))
    return value


def parse_block(data: bytes, n_frames: int, n_channels: int) -> Optional[np.ndarray]:
    """The (n_frames, n_channels) values of a MOTION block's bytes, or ``None`` when the block
    is not one frame per line of plain numbers (see :func:`parse_block_numpy`). Blocks of at
    least :data:`mocapbench.compiled.MIN_WORK` values take the compiled pass of
    :mod:`mocapbench.datasets._kernels` (where it loads; smaller ones once it is loaded), which gives the same values bit for bit
    (``bench/test_bench_bvh.py::test_motion_text_to_floats`` times both)."""
    if n_frames <= 0 or n_channels <= 0:
        kernels = None
    else:
        kernels = load(KERNELS) if n_frames * n_channels >= MIN_WORK else loaded(KERNELS)
    if kernels is not None:
        return kernels.parse_block_compiled(data, n_frames, n_channels)
    return parse_block_numpy(data, n_frames, n_channels)


def parse_block_numpy(data: bytes, n_frames: int, n_channels: int) -> Optional[np.ndarray]:
    """The (n_frames, n_channels) values of a MOTION block's bytes (one frame per line, values
    separated by spaces or tabs), or ``None`` when the block is not such a block of plain
    numbers (the caller's slow path then finds and reports the defect).

    The work goes in slices of whole lines, about :data:`_SLICE` bytes each: every temporary
    array stays small (in cache, and reused by the allocator instead of fresh pages)."""
    if n_frames <= 0 or n_channels <= 0:
        return None
    pad = b" " * 8 + data + b" " * (MAX_TOKEN + 1)
    a = np.frombuffer(pad, dtype=np.uint8)
    words = np.ndarray((a.size - 7,), dtype="<u8", buffer=pad, strides=(1,))  # words[i]: bytes i..i+7
    out = np.empty((n_frames, n_channels))
    cuts = [0]  # each slice starts on a line break (or the start)
    while True:
        cut = pad.find(b"\n", cuts[-1] + _SLICE)
        if cut < 0:
            break
        cuts.append(cut)
    cuts.append(a.size)
    done = 0
    for b0, b1 in zip(cuts[:-1], cuts[1:]):
        got = _slice(pad, a, words, b0, b1, n_channels)
        if got is None or done + got.shape[0] > n_frames:
            return None
        out[done:done + got.shape[0]] = got
        done += got.shape[0]
    return out if done == n_frames else None


_SLICE = 1 << 17
_NEWLINE, _TAB, _CR, _SPACE = np.uint8(10), np.uint8(9), np.uint8(13), np.uint8(32)
_ZERO, _TEN, _DOT, _MINUS, _PLUS, _LOWER, _E = (np.uint8(c) for c in (48, 10, 46, 45, 43, 32, 101))


def _slice(pad: bytes, a: np.ndarray, words: np.ndarray, b0: int, b1: int, n_channels: int) -> Optional[np.ndarray]:
    """The frames of the whole lines from byte b0 to byte b1 (both separators, or the ends of
    the padded block), or None."""
    x = a[b0:b1 + 1]
    space = x <= _SPACE
    # Separators are spaces, tabs and line ends; every other byte a digit, '.', '+', '-', 'e' or 'E'.
    n_space = np.count_nonzero(space)
    newlines = np.flatnonzero(x == _NEWLINE)
    if n_space != np.count_nonzero(x == _SPACE) + np.count_nonzero(x == _TAB) + np.count_nonzero(x == _CR) + newlines.size:
        return None
    n_digit = np.count_nonzero((x - _ZERO) < _TEN)
    n_other = np.count_nonzero(x == _DOT) + np.count_nonzero(x == _MINUS) + np.count_nonzero(x == _PLUS)
    if n_space + n_digit + n_other + np.count_nonzero((x | _LOWER) == _E) != x.size:
        return None
    edges = np.flatnonzero(space[1:] != space[:-1])
    edges += b0 + 1
    starts, stops = edges[0::2], edges[1::2]
    if starts.size % n_channels:
        return None
    n = starts.size
    # One frame per line: the first token after each line break starts a frame, and each
    # frame but the first starts right after a line break.
    after = np.searchsorted(starts, newlines + b0)
    after = after[(after > 0) & (after < n)]
    breaks = after[np.r_[True, after[1:] != after[:-1]]] if after.size else after
    if breaks.size != max(n // n_channels - 1, 0) or not np.array_equal(breaks, np.arange(n_channels, n, n_channels)):
        return None
    length = stops - starts
    short = length <= MAX_TOKEN
    k = slice(None) if short.all() else np.flatnonzero(short)  # longer ones: float() below
    got = _tokens(words[starts[k]], words[starts[k] + 8], words[stops[k] - 8], length[k])
    if got is None:
        return None
    value = got if isinstance(k, slice) else np.full(n, np.nan)
    value[k] = got
    for i in np.flatnonzero(np.isnan(value)):
        tok = pad[starts[i]:stops[i]]
        if not _NUMBER_RE.match(tok):
            return None
        value[i] = float(tok)
    return value.reshape(-1, n_channels)
