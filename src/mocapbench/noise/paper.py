"""The thesis's noise (section 3.4): the corruption every learned model was trained on.

Also holds the small helpers the other noise models share: input checks, rotation about the
vertical axis and left/right mirroring of arrays in the benchmark representation.
"""

from __future__ import annotations

import warnings
from typing import Dict, Tuple

import numpy as np

from mocapbench.datasets.kinematics import axis_rotation
from mocapbench.errors import InputError

from . import NoiseModel, NoisySample, register_noise

# -- shared helpers -------------------------------------------------------------


def as_generator(rng) -> np.random.Generator:
    """``rng`` itself when it is a Generator (never copied), else a Generator seeded by it."""
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def check_clip(clean, skeleton, ndim: int = 3) -> np.ndarray:
    """``clean`` as a float64 array of shape (T, J, 3) (``ndim=3``) or (B, W, J, 3) (``ndim=4``)
    that fits ``skeleton``; raises :class:`InputError` otherwise. Returns a new array."""
    x = np.array(clean, dtype=np.float64, copy=True)
    want = "(T, J, 3)" if ndim == 3 else "(B, W, J, 3)"
    if x.ndim != ndim or x.shape[-1] != 3:
        raise InputError(f"clean motion must have shape {want}, got {x.shape}")
    if x.shape[-2] != skeleton.n_joints:
        raise InputError(f"clean motion has {x.shape[-2]} joints, the skeleton has {skeleton.n_joints}")
    if x.shape[-3] == 0:
        raise InputError("clean motion has no frames")
    if not np.all(np.isfinite(x)):
        raise InputError("clean motion contains NaN or inf")
    return x


def rotate_y(x: np.ndarray, angle) -> np.ndarray:
    """Rotate (..., T, J, 3) motion about the vertical axis through the root.

    Every row rotates alike: root-relative rows are vectors from the root, and the root's
    displacement row is a vector too, so the trajectory turns about its first-frame position.
    ``angle`` is a scalar or one angle per leading batch entry.
    """
    x = np.asarray(x, dtype=np.float64)
    rot = axis_rotation("Y", angle, degrees=False)  # (..., 3, 3)
    lead = x.shape[:-3]
    flat = x.reshape(lead + (-1, 3))  # (..., T*J, 3)
    if rot.ndim == 2:
        return (flat @ rot.T).reshape(x.shape)
    out = np.einsum("...nk,...jk->...nj", flat, rot, optimize=True)  # may come back transposed
    return np.ascontiguousarray(out).reshape(x.shape)


_MIRROR_CACHE: Dict[Tuple[Tuple[str, ...], int], Tuple[np.ndarray, Tuple[str, ...]]] = {}
_WARNED: set = set()


def mirror_permutation(skeleton) -> Tuple[np.ndarray, Tuple[str, ...]]:
    """The skeleton's left/right joint swap (cached by joint names), with the root held in
    place so the displacement row stays where it is; warns once per skeleton about joints that
    have a side in their name but no counterpart (they stay in place)."""
    key = (tuple(skeleton.names), int(skeleton.root))
    if key not in _MIRROR_CACHE:
        perm, unpaired = skeleton.mirror_permutation()
        perm = np.array(perm, dtype=np.intp)
        root = int(skeleton.root)
        if perm[root] != root:  # a root named as one side: keep both in place, perm stays a bijection
            other = int(perm[root])
            perm[root], perm[other] = root, other
            unpaired = tuple(unpaired) + (skeleton.names[root], skeleton.names[other])
        _MIRROR_CACHE[key] = (perm, tuple(unpaired))
    perm, unpaired = _MIRROR_CACHE[key]
    if unpaired and key not in _WARNED:
        _WARNED.add(key)
        warnings.warn(
            f"mirroring: joints {', '.join(unpaired)} have a side in their name but no left/right "
            "counterpart (or pair with the root); they stay in place, only X is negated",
            stacklevel=3,
        )
    return perm, unpaired


def mirror_x(x: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """Mirror (..., J, 3) motion in the vertical YZ plane through the root: negate X and swap
    left and right joints by ``perm``. Applying it twice gives the input back."""
    out = np.take(np.asarray(x, dtype=np.float64), perm, axis=-2)
    out[..., 0] *= -1.0
    return out


def augment(x: np.ndarray, skeleton, rng: np.random.Generator, rotate: bool, mirror: float) -> np.ndarray:
    """Per leading entry of (B, W, J, 3): mirroring with probability ``mirror``, then a turn
    about Y by a uniform angle in [0, 2 pi) (when ``rotate``). Draw order: angles (B,), then
    mirror coins (B,); nothing is drawn for a disabled augmentation. ``x`` may be overwritten."""
    b = x.shape[0]
    angles = rng.uniform(0.0, 2.0 * np.pi, size=b) if rotate else None
    flips = rng.random(b) < mirror if mirror > 0 else None
    if flips is not None and flips.any():
        perm, _ = mirror_permutation(skeleton)
        x[flips] = mirror_x(x[flips], perm)
    if angles is not None:
        x = rotate_y(x, angles)
    return x


# -- the thesis's model -----------------------------------------------------------


@register_noise("paper")
class PaperNoise(NoiseModel):
    """The thesis's noise (section 3.4): rotation, mirroring, bursts of 0.1 m noise, 10% zeros.

    Per call (per clip, or per window in :meth:`batch`): a rotation about the vertical (Y)
    axis by a uniform angle in [0, 2 pi), and mirroring with probability ``mirror`` (X negated,
    left and right joints swapped by ``skeleton.mirror_permutation()``). Both apply to clean
    and noisy alike and to every row, the root's displacement row included (it is a vector):
    they turn the body about the vertical axis through the root. ``sample.clean`` is the
    augmented clean motion, the target.

    Then, per consecutive block of ``window`` frames, and for every joint, the root's row
    (index ``skeleton.root``) included like any joint:

    * ``tries`` times, with probability ``p`` each, a span of a uniform integer length in
      ``span`` (inclusive) gets Gaussian noise of standard deviation ``std`` metres added,
      i.i.d. per frame and coordinate;
    * exactly ``round(zero_fraction * window * J)`` (Python's round, half to even) of the block's (frame, joint) entries,
      chosen uniformly without replacement, are set to zero, and the mask is False there.

    Choices the thesis leaves open, made here:

    * A span's start is uniform over the positions where the whole span fits in a window, so
      spans in a full block are always ``span[0]``..``span[1]`` frames long. A last partial
      block of L < window frames is treated as the first L frames of a full window: spans are
      drawn the same way and clipped at its end (the per-frame noise density is that of a
      training window), and it gets exactly ``round(zero_fraction * L * J)`` zeros.
    * Spans of one joint may overlap; a frame under k spans gets noise of standard deviation
      ``std * sqrt(k)``, as k independent draws would sum to. A span's length and start are
      drawn for every try and kept when its coin succeeds.
    * Noisy spans stay observed (mask True: the thesis's denoiser is not told where they are).
      Zeroing is independent of the spans: a zeroed entry may lie in a span. Zeroed entries
      are 0 in ``noisy`` and keep their value in ``clean``.
    * Mirroring comes before rotation (the result has the same distribution either way).
      Joints with a side in their name but no counterpart (``Eye_L`` without ``Eye_R``) stay in
      place with X negated; a warning says so once per skeleton. The root never moves.
    * Units are frames, as in the thesis (30 fps data); ``fps`` is accepted and ignored, so at
      another frame rate the spans last a different time. The realistic models
      (:mod:`mocapbench.noise.realistic`) are in seconds.
    * The noise on the root's displacement row is 0.1 m per frame, as the thesis's rule on
      "all joints" implies; that is large next to a walk's few centimetres per frame.

    Everything is drawn from ``rng``, in a fixed order: augmentation (angles, then mirror
    coins), span coins, span lengths, span starts, zero keys of the full blocks, zero keys of
    a last partial block, then the noise values of the covered entries in C order.
    ``model(clip)`` equals ``model.batch(clip[None])[0]`` for the same generator state.
    """

    def __init__(self, window=30, std=0.1, span=(5, 20), tries=3, p=0.3, zero_fraction=0.1,
                 rotate=True, mirror=0.5):
        self.window = window
        self.std = std
        self.span = span
        self.tries = tries
        self.p = p
        self.zero_fraction = zero_fraction
        self.rotate = rotate
        self.mirror = mirror

    def _checked(self):
        window, tries = int(self.window), int(self.tries)
        lo, hi = (int(v) for v in self.span)
        if window < 1 or window != self.window:
            raise InputError(f"paper noise: window must be a positive integer, got {self.window!r}")
        if not 1 <= lo <= hi <= window:
            raise InputError(f"paper noise: span must satisfy 1 <= min <= max <= window ({window}), got {self.span!r}")
        if tries < 0 or tries != self.tries:
            raise InputError(f"paper noise: tries must be a non-negative integer, got {self.tries!r}")
        for name in ("p", "zero_fraction", "mirror"):
            value = float(getattr(self, name))
            if not 0.0 <= value <= 1.0:
                raise InputError(f"paper noise: {name} must be in [0, 1], got {value!r}")
        if not float(self.std) >= 0.0:
            raise InputError(f"paper noise: std must be >= 0, got {self.std!r}")
        return window, lo, hi, tries

    def __call__(self, clean, skeleton, fps, rng) -> NoisySample:
        x = check_clip(clean, skeleton, ndim=3)
        s = self._corrupt(x[None], skeleton, as_generator(rng))
        return NoisySample(s.clean[0], s.noisy[0], s.mask[0])

    def batch(self, clean, skeleton, fps, rng) -> NoisySample:
        """(B, W, J, 3) windows, each an independent sample (its own rotation and mirroring;
        a window longer than ``window`` frames is cut into blocks as a clip is)."""
        return self._corrupt(check_clip(clean, skeleton, ndim=4), skeleton, as_generator(rng))

    def _corrupt(self, x: np.ndarray, skeleton, rng: np.random.Generator) -> NoisySample:
        window, lo, hi, tries = self._checked()
        n_batch, n_frames, n_joints, _ = x.shape
        x = augment(x, skeleton, rng, bool(self.rotate), float(self.mirror))

        n_blocks = -(-n_frames // window)
        n_full, rest = divmod(n_frames, window)
        shape = (n_batch, n_blocks, n_joints, tries)

        # Bursts: per block, joint and try a coin, a length and a start (the span fits a window).
        hit, length, start = draw_spans(rng, (n_batch, n_blocks, n_joints, tries), lo, hi, window, float(self.p))
        count = span_count(hit, length, start, window)  # (B, blocks, J, window)
        count = np.ascontiguousarray(
            count.transpose(0, 1, 3, 2).reshape(n_batch, n_blocks * window, n_joints)[:, :n_frames])

        # Zeros: exactly n per block, uniformly without replacement (the n smallest random keys),
        # as flat indices into the (B, T, J) entries.
        frac = float(self.zero_fraction)
        first = np.arange(n_batch)[:, None] * (n_frames * n_joints)  # (B, 1): each sample's first entry
        zeros = []
        if n_full:
            keys = rng.random((n_batch, n_full, window * n_joints))
            offset = first + np.arange(n_full) * (window * n_joints)  # (B, blocks)
            zeros.append(_smallest(keys, int(round(frac * window * n_joints))) + offset[..., None])
        if rest:
            keys = rng.random((n_batch, 1, rest * n_joints))
            offset = first + n_full * window * n_joints
            zeros.append(_smallest(keys, int(round(frac * rest * n_joints))) + offset[..., None])
        zeros = np.concatenate([z.ravel() for z in zeros])
        mask = np.ones((n_batch, n_frames, n_joints), dtype=bool)
        mask.reshape(-1)[zeros] = False

        # Noise on the covered entries, one coordinate plane at a time (faster than row indexing);
        # an entry under k spans gets k independent draws, i.e. std * sqrt(k).
        noisy = x.copy()
        rows = noisy.reshape(-1, 3)
        covered = np.flatnonzero(count)  # C order over (B, T, J)
        if covered.size and float(self.std) > 0:
            scale = (float(self.std) * np.sqrt(np.arange(tries + 1)))[count.reshape(-1)[covered]]
            values = rng.standard_normal((covered.size, 3))
            for c in range(3):
                plane = rows[:, c]
                plane[covered] += values[:, c] * scale
        rows[zeros] = 0.0
        return NoisySample(x, noisy, mask)


def draw_spans(rng: np.random.Generator, shape, lo: int, hi: int, window: int, p: float):
    """The thesis's bursts for ``shape`` = (..., tries): a coin of probability ``p`` per try
    (``hit``), a uniform integer ``length`` in [lo, hi] and a uniform ``start`` in
    [0, window - length], drawn in that order whatever the coins say."""
    hit = rng.random(shape) < p
    length = rng.integers(lo, hi + 1, size=shape)
    start = rng.integers(0, window - length + 1)
    return hit, length, start


def span_count(hit: np.ndarray, length: np.ndarray, start: np.ndarray, window: int) -> np.ndarray:
    """(..., window) number of kept spans covering each frame, from (..., tries) spans.

    One try at a time (tries is small). Frame t is inside a span when 0 <= t - start < length;
    viewing t - start as unsigned tests both bounds with one comparison.
    """
    tries = hit.shape[-1]
    t = np.arange(window, dtype=np.int32)
    start32 = start.astype(np.int32)
    kept = np.where(hit, length, 0).astype(np.uint32)
    count = np.zeros(hit.shape[:-1] + (window,), dtype=np.uint8 if tries < 256 else np.uint32)
    for k in range(tries):
        count += (t - start32[..., k, None]).view(np.uint32) < kept[..., k, None]
    return count


def _smallest(keys: np.ndarray, n: int) -> np.ndarray:
    """Indices (..., n) of the ``n`` smallest keys along the last axis, in no particular order."""
    n = min(max(n, 0), keys.shape[-1])
    if n == 0:
        return np.zeros(keys.shape[:-1] + (0,), dtype=np.intp)
    if n == keys.shape[-1]:
        return np.broadcast_to(np.arange(n), keys.shape).copy()
    return np.argpartition(keys, n - 1, axis=-1)[..., :n]
