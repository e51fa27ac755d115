"""Noise models closer to what an optical capture system gets wrong than the thesis's rule.

Raw optical capture data suffers occluded markers, mislabelled (swapped) markers and high-
frequency jitter; Holden (2018), "Robust Solving of Optical Motion Capture Data by Denoising",
ACM Transactions on Graphics, names these error kinds and trains a solver on clean data
corrupted by randomly removing and shifting markers. Gløersen & Federolf (2016), "Predicting
Missing Marker Trajectories in Human Motion Data Using Marker Intercorrelations", PLoS ONE
11(3): e0152616, treat gaps from occlusion or marker detachment, testing on data with gaps
placed at random times in random markers. The models here apply those error kinds to joint
positions (the benchmark representation, not markers). The distribution shapes and every
default number are our judgement, stated per model; neither paper gives them for joints.

Every parameter is in metres and seconds, never frames, so a model means the same at 30 and
at 120 fps: event rates are per second (a Poisson process in continuous time, or a per-frame
chance of ``rate / fps``), durations are drawn in seconds and rounded to whole frames (at
least one). Events that are already under way when a clip begins are included (onsets are
drawn from ``max_duration`` seconds before the first frame), so a short training window sees
the same statistics as a long clip. Nothing augments the body (no rotation or mirroring):
``sample.clean`` is a copy of the input.

The root's row (``skeleton.root``) holds the root's displacement from the previous frame. A
model that touches it (``root=True``) puts its error on the root's *trajectory* and writes the
difference of successive errors into that row, so the integrated trajectory carries the error
without drifting; the first frame is exact (it defines the clip's origin).

``model(clip)`` equals ``model.batch(clip[None])`` for the same generator state.
"""

from __future__ import annotations

import numpy as np

from mocapbench.compiled import MIN_WORK, load, loaded
from mocapbench.errors import InputError

from mocapbench.validation import check_fps

from . import NoiseModel, NoisySample, register_noise
from .paper import as_generator, check_clip

KERNELS = "mocapbench.noise._kernels"  # the swap's composition compiled (numba), loaded on first use


class _SecondsModel(NoiseModel):
    """Shared call paths: a clip is a batch of one."""

    def __call__(self, clean, skeleton, fps, rng) -> NoisySample:
        x = check_clip(clean, skeleton, ndim=3)
        s = self._corrupt(x[None], skeleton, check_fps(fps), as_generator(rng))
        return NoisySample(s.clean[0], s.noisy[0], s.mask[0])

    def batch(self, clean, skeleton, fps, rng) -> NoisySample:
        """(B, W, J, 3) windows, each corrupted independently."""
        x = check_clip(clean, skeleton, ndim=4)
        return self._corrupt(x, skeleton, check_fps(fps), as_generator(rng))

    def _corrupt(self, x, skeleton, fps, rng) -> NoisySample:  # x is a private copy, (B, T, J, 3)
        raise NotImplementedError

    def _positive(self, *names):
        for name in names:
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.floating, np.integer)) and np.isfinite(value) and value >= 0):
                raise InputError(f"{type(self).__name__}: {name} must be a number >= 0, got {value!r}")


# -- shared pieces ---------------------------------------------------------------------------


def event_spans(rng, rates, n_frames, fps, median, sigma, max_duration):
    """Spans of a Poisson process per cell, as a (cells..., T) bool coverage.

    ``rates`` (cells...) are events per second. Onsets are uniform in continuous time over
    [-max_duration, T / fps); durations are log-normal with the given ``median`` (seconds)
    and ``sigma`` (of the log), capped at ``max_duration`` and rounded to whole frames, at
    least one. Overlapping spans of one cell merge. Draw order: counts (cells...), onsets,
    durations (one each per event, cells in C order).
    """
    rates = np.asarray(rates, dtype=np.float64)
    lead = float(max_duration)
    counts = rng.poisson(rates * (n_frames / fps + lead))
    n = int(counts.sum())
    onset = rng.uniform(-lead, n_frames / fps, size=n)
    seconds = np.minimum(rng.lognormal(np.log(median), sigma, size=n), lead)
    first = np.floor(onset * fps).astype(np.int64)
    length = np.maximum(1, np.rint(seconds * fps).astype(np.int64))
    cell = np.repeat(np.arange(counts.size), counts.ravel())
    begin = np.clip(first, 0, n_frames)
    end = np.clip(first + length, 0, n_frames)
    keep = end > begin
    # Difference array over (cells, T + 1): +1 at a span's first frame, -1 after its last.
    width = n_frames + 1
    size = counts.size * width
    diff = (np.bincount(cell[keep] * width + begin[keep], minlength=size)
            - np.bincount(cell[keep] * width + end[keep], minlength=size))
    cover = np.cumsum(diff.reshape(counts.size, width), axis=1)[:, :n_frames] > 0
    return cover.reshape(rates.shape + (n_frames,))


def add_root_trajectory_error(noisy: np.ndarray, error: np.ndarray, root: int) -> None:
    """Put a (B, T, 3) error on the root's trajectory: its displacement row gets
    error[t] - error[t-1]; frame 0 is held exact (error[0] is treated as zero)."""
    e = np.array(error, dtype=np.float64, copy=True)
    e[:, 0] = 0.0
    noisy[:, 1:, root] += e[:, 1:] - e[:, :-1]


def _non_root(n_joints: int, root: int, include_root: bool) -> np.ndarray:
    sel = np.ones(n_joints, dtype=bool)
    if not include_root:
        sel[root] = False
    return sel


# -- the models --------------------------------------------------------------------------------


@register_noise("gaps")
class Gaps(_SecondsModel):
    """Occlusion: joints go missing for contiguous spans, many short and a few long.

    Gap onsets are a Poisson process of ``rate`` gaps per joint per second; a gap lasts a
    log-normal time of median ``median`` seconds and log-spread ``sigma``, capped at
    ``max_duration`` seconds and at least one frame. Overlapping gaps of a joint merge (so
    slightly fewer separate gaps are seen than begin, by about ``rate`` times the mean gap).
    Missing entries have mask False and value zero; the rest equal the clean motion. The
    root's row is left observed unless ``root=True``.

    Shape: Gløersen & Federolf (2016, PLoS ONE) study gaps from occlusion and marker
    detachment placed at random times in random markers; Holden (2018, ACM TOG) removes
    markers at random to mimic occlusion. The log-normal's heavy right tail (defaults: median
    0.15 s, sigma 1.0, so about 1 gap in 20 lasts over 0.8 s and 1 in 200 over 2 s) and the
    rate (0.1 per joint per second, about 2.5% of entries missing) are our judgement.
    """

    def __init__(self, rate=0.1, median=0.15, sigma=1.0, max_duration=5.0, root=False):
        self.rate = rate
        self.median = median
        self.sigma = sigma
        self.max_duration = max_duration
        self.root = root

    def missing(self, n_batch, n_frames, skeleton, fps, rng) -> np.ndarray:
        """(B, T, J) True where a joint is occluded."""
        self._positive("rate", "sigma", "max_duration")
        if not self.median > 0:
            raise InputError(f"Gaps: median must be > 0 seconds, got {self.median!r}")
        rates = np.where(_non_root(skeleton.n_joints, skeleton.root, bool(self.root)), float(self.rate), 0.0)
        rates = np.broadcast_to(rates, (n_batch, skeleton.n_joints))
        cover = event_spans(rng, rates, n_frames, fps, float(self.median), float(self.sigma), float(self.max_duration))
        return np.ascontiguousarray(cover.transpose(0, 2, 1))

    def _corrupt(self, x, skeleton, fps, rng):
        missing = self.missing(x.shape[0], x.shape[1], skeleton, fps, rng)
        noisy = x.copy()
        noisy[missing] = 0.0
        return NoisySample(x, noisy, ~missing)


@register_noise("swap")
class Swap(_SecondsModel):
    """Marker confusion: two nearby joints exchange positions for a while, still 'observed'.

    Candidate pairs are joints (the root's row excluded) whose typical distance in the clean
    motion, the root mean square over the clip's frames (over each window's in
    :meth:`batch`), is below ``threshold`` metres. Each candidate pair swaps as a Poisson
    process of ``rate`` swaps per pair per second, each lasting a log-normal time (median
    ``median`` seconds, log-spread ``sigma``, capped at ``max_duration``, at least a frame);
    overlapping swaps of one pair merge. Pairs sharing a joint that swap at once compose, in
    the order of the pairs' indices, into a cycle of three or more joints. The mask stays True:
    the solver believes what it sees.

    Shape: Holden (2018, ACM TOG) names mislabelled markers among the errors of raw optical
    data. The defaults are our judgement: 0.095 m, just under 10 cm, picks on the Bandai-Namco
    body the spine with the chest, each shoulder with its upper arm and with the neck, and the
    neck with the head (6 pairs; the shoulders are 10.0 cm apart, rigidly), and on the
    ``synthetic`` body the neck with each shoulder and the two shoulders (3 pairs); 0.05 swaps
    per pair per second; median 0.2 s.
    """

    def __init__(self, threshold=0.095, rate=0.05, median=0.2, sigma=0.7, max_duration=2.0):
        self.threshold = threshold
        self.rate = rate
        self.median = median
        self.sigma = sigma
        self.max_duration = max_duration

    def pairs(self, x: np.ndarray, skeleton) -> tuple:
        """Candidate pairs ``(i, k)`` (i < k), and a (B, pairs) bool of where each is close."""
        self._positive("threshold")
        b, t, j, _ = x.shape
        # Mean squared distance over frames from second moments: E|a|^2 + E|b|^2 - 2 E[a.b]
        # (the root's row is no position; pairs with it are dropped below).
        gram = sum(np.swapaxes(x[..., c], 1, 2) @ x[..., c] for c in range(3)) / t  # (B, J, J)
        sq = np.diagonal(gram, axis1=1, axis2=2)
        ms = sq[:, :, None] + sq[:, None, :] - 2.0 * gram
        close = ms < float(self.threshold) ** 2
        upper = np.triu(np.ones((j, j), dtype=bool), 1)
        upper[skeleton.root, :] = upper[:, skeleton.root] = False
        close &= upper
        i, k = np.nonzero(close.any(axis=0))
        return np.stack([i, k], axis=1), close[:, i, k]

    def swapped(self, x, skeleton, fps, rng) -> np.ndarray:
        """(B, T, J) index of the joint whose position each entry shows."""
        self._positive("rate", "sigma", "max_duration")
        if not self.median > 0:
            raise InputError(f"Swap: median must be > 0 seconds, got {self.median!r}")
        n_batch, n_frames, n_joints, _ = x.shape
        pairs, close = self.pairs(x, skeleton)
        perm = np.broadcast_to(np.arange(n_joints), (n_batch, n_frames, n_joints)).copy()
        if not len(pairs):
            return perm
        rates = np.where(close, float(self.rate), 0.0)  # (B, P)
        active = event_spans(rng, rates, n_frames, fps, float(self.median), float(self.sigma),
                             float(self.max_duration))  # (B, P, T)
        kernels = load(KERNELS) if active.size >= MIN_WORK else loaded(KERNELS)
        if kernels is not None:
            kernels.compose_swaps(perm, active, pairs)
            return perm
        # The transpositions compose in the pairs' order, which only matters between pairs that
        # share a joint (disjoint ones commute): so the pairs go in layers of disjoint pairs,
        # each after every earlier pair it shares a joint with, and a layer swaps at once.
        used = np.flatnonzero(active.any(axis=(0, 2)))
        last: dict = {}
        layer = np.empty(len(used), dtype=np.int64)
        for n, p in enumerate(used):
            i, k = int(pairs[p, 0]), int(pairs[p, 1])
            layer[n] = max(last.get(i, -1), last.get(k, -1)) + 1
            last[i] = last[k] = int(layer[n])
        for lv in range(int(layer.max(initial=-1)) + 1):
            sel = used[layer == lv]
            i, k, on = pairs[sel, 0], pairs[sel, 1], np.moveaxis(active[:, sel], 1, -1)  # on: (B, T, n)
            pi, pk = perm[..., i], perm[..., k]
            perm[..., i] = np.where(on, pk, pi)
            perm[..., k] = np.where(on, pi, pk)
        return perm

    def _corrupt(self, x, skeleton, fps, rng):
        perm = self.swapped(x, skeleton, fps, rng)
        noisy = x.copy()
        moved = np.flatnonzero(perm != np.arange(x.shape[2]))  # few entries: index only those
        if moved.size:
            rows = noisy.reshape(-1, 3)
            rows[moved] = x.reshape(-1, 3)[moved - (moved % x.shape[2]) + perm.reshape(-1)[moved]]
        return NoisySample(x, noisy, np.ones(x.shape[:3], dtype=bool))


@register_noise("spikes")
class Spikes(_SecondsModel):
    """Single-frame outliers: a joint jumps ``magnitude`` metres in a random direction.

    Each (frame, joint) is hit with probability ``rate / fps``, so ``rate`` spikes per joint
    per second at any frame rate; the direction is uniform on the sphere; the mask stays True.
    The root is spared unless ``root=True`` (then the spike is on its trajectory, never on
    the first frame, and shows in two displacement rows).

    Shape: Holden (2018, ACM TOG) corrupts markers by shifting them at random. Fixed-length
    jumps and the defaults (0.1 m, 0.02 per joint per second) are our judgement.
    """

    def __init__(self, rate=0.02, magnitude=0.1, root=False):
        self.rate = rate
        self.magnitude = magnitude
        self.root = root

    def _corrupt(self, x, skeleton, fps, rng):
        self._positive("rate", "magnitude")
        p = float(self.rate) / fps
        if p > 1:
            raise InputError(f"Spikes: rate {self.rate!r} per second exceeds one per frame at {fps:g} fps")
        n_batch, n_frames, n_joints, _ = x.shape
        hit = rng.random((n_batch, n_frames, n_joints)) < p
        root = skeleton.root
        root_hit = hit[:, :, root].copy() if self.root else None
        hit[:, :, root] = False
        b, t, j = np.nonzero(hit)
        direction = rng.standard_normal((b.size, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        noisy = x.copy()
        noisy[b, t, j] += float(self.magnitude) * direction
        if root_hit is not None:
            root_hit[:, 0] = False
            rb, rt = np.nonzero(root_hit)
            d = rng.standard_normal((rb.size, 3))
            error = np.zeros((n_batch, n_frames, 3))
            error[rb, rt] = float(self.magnitude) * d / np.linalg.norm(d, axis=1, keepdims=True)
            add_root_trajectory_error(noisy, error, root)
        return NoisySample(x, noisy, np.ones(x.shape[:3], dtype=bool))


@register_noise("jitter")
class Jitter(_SecondsModel):
    """Continuous small Gaussian noise on every joint, every frame: ``std`` metres per coordinate.

    Root-relative rows get i.i.d. N(0, std^2) per coordinate. With ``root=True`` (default) the
    root's trajectory gets the same noise, so its displacement row carries the difference of
    successive errors (standard deviation ``std * sqrt(2)``, no drift); with ``root=False``
    it is left exact. The mask stays True.

    Shape: high-frequency jitter is one of the raw-data errors Holden (2018, ACM TOG) lists;
    white Gaussian noise of a few millimetres (default 3 mm) is our judgement of a
    well-calibrated optical system's joint estimate.
    """

    def __init__(self, std=0.003, root=True):
        self.std = std
        self.root = root

    def _corrupt(self, x, skeleton, fps, rng):
        self._positive("std")
        noise = rng.standard_normal(x.shape) * float(self.std)
        root = skeleton.root
        noisy = x + noise
        noisy[:, :, root] = x[:, :, root]
        if self.root:
            add_root_trajectory_error(noisy, noise[:, :, root], root)
        return NoisySample(x, noisy, np.ones(x.shape[:3], dtype=bool))


@register_noise("mixed")
class Mixed(_SecondsModel):
    """All four at moderate rates: swaps, then jitter, then spikes, then gaps.

    Applied in that order to the clean motion (a swapped joint jitters and may spike; a gap
    hides whatever is there), each drawing from the generator in turn. Defaults: swaps of
    joints closer than 0.095 m at 0.02 per pair per second (median 0.2 s); 3 mm jitter; 0.1 m
    spikes at 0.01 per joint per second; gaps at 0.05 per joint per second (median 0.15 s,
    sigma 1.0, at most 5 s). The root's trajectory jitters (see :class:`Jitter`); spikes and
    gaps spare the root's row, swaps never touch it. The mask is the gaps'. The mix and its rates are our judgement
    of a decent but imperfect capture (see :class:`Swap`, :class:`Jitter`, :class:`Spikes`,
    :class:`Gaps` for each part's source). A rate or size of zero switches a part off.
    """

    def __init__(self, jitter_std=0.003, gap_rate=0.05, gap_median=0.15, gap_sigma=1.0, gap_max_duration=5.0,
                 swap_rate=0.02, swap_threshold=0.095, swap_median=0.2, spike_rate=0.01, spike_magnitude=0.1):
        self.jitter_std = jitter_std
        self.gap_rate = gap_rate
        self.gap_median = gap_median
        self.gap_sigma = gap_sigma
        self.gap_max_duration = gap_max_duration
        self.swap_rate = swap_rate
        self.swap_threshold = swap_threshold
        self.swap_median = swap_median
        self.spike_rate = spike_rate
        self.spike_magnitude = spike_magnitude

    def parts(self):
        return [
            Swap(threshold=self.swap_threshold, rate=self.swap_rate, median=self.swap_median),
            Jitter(std=self.jitter_std),
            Spikes(rate=self.spike_rate, magnitude=self.spike_magnitude),
            Gaps(rate=self.gap_rate, median=self.gap_median, sigma=self.gap_sigma,
                 max_duration=self.gap_max_duration),
        ]

    def _corrupt(self, x, skeleton, fps, rng):
        noisy, mask = x, np.ones(x.shape[:3], dtype=bool)
        for part in self.parts():
            s = part._corrupt(noisy, skeleton, fps, rng)
            noisy, mask = s.noisy, mask & s.mask
        return NoisySample(x, noisy, mask)
