"""A robust outlier detector shared by the denoisers: which observed entries to distrust.

Mocap noise is not all small and Gaussian: the thesis's noise adds bursts of 0.1 m noise per
coordinate to single joints for 5-20 frames, marked observed (about a third of every joint's
frames). A linear filter smears such a burst over its neighbours; a careful practitioner
finds it first. :func:`detect_outliers` returns the refined mask: ``mask`` with implausible
observed entries set to False (what a method then does with them is its own choice: the
filters of :mod:`mocapbench.methods.filters` down-weight them). Thresholds are in metres,
never in frames of a particular rate.

Temporal test, offline (:func:`temporal_outliers`)
    Hampel-style, but against lines rather than a running median: a sample is flagged when
    it is farther than the threshold from *all three* of the extrapolation of its joint's two
    earlier samples, the extrapolation of its two later samples and the interpolation between
    its nearest earlier and later sample. Within a burst every neighbour is noise, so all
    three miss; the clean sample just before or after a burst is explained by its clean side.
    The threshold is ``max(jump_tol, n_sigmas * sigma_j)`` per joint, ``sigma_j`` the MAD-based
    scale (1.4826 MAD) of the joint's interpolation residuals over the samples a first pass at
    ``jump_tol`` kept: a joint-wide scale, because inside a 20-frame burst a local MAD would be
    the burst's own spread and hide it, and a per-joint one, because a fast hand's clean
    curvature is larger than a hip's. (A running-median reference, window 0.25 s, with the
    same joint-wide MAD threshold caught 79% of the burst entries above 5 cm on ten training
    clips of the Bandai-Namco set under the thesis's noise, three seeds; this test catches 98%
    at about the same false-alarm rate, 0.4%, both without the bone test.)

Temporal test, causal (:func:`causal_temporal_outliers`)
    The forward extrapolation alone, at ``jump_tol``.

Confirmation by the bones (:func:`bone_confirmed`)
    A sample either temporal test flags is cleared again when every observed bone at its
    joint (one at least) has its canonical length to within ``confirm_tol``: rigid bones of
    clean data are exact to the millimetre, and a burst of noise almost never lands on that
    sphere. This is what lets the causal test accept the first clean samples after a burst
    (their predecessors are noise, so the extrapolation cannot), and what keeps a sprinter's
    clean toes, whose curvature at 30 fps is beyond any sane threshold, from being flagged.
    Where the data's bones are not exact (marker jitter) it simply never fires.

Bone lengths (:func:`bone_outliers`)
    A rigid bone's length is known: ``skeleton.bone_lengths`` (canonical, metres). In every
    frame a bone whose two ends are observed is *broken* when its length differs from its
    reference by more than ``bone_tol``. The error is attributed greedily to the joint that
    explains most broken bones (ties: the joint with the larger share of its bones broken, so
    a lone broken bone to a leaf blames the leaf); that joint is blamed, its bones are taken
    out and the next is sought until no broken bone is left. The root is never blamed: its
    position in the representation is the origin by definition. A bone is tested only where
    at least ``min_agree`` of its observed frames (so far, causally) agree with its reference
    within ``bone_tol / 2``, so a bone that is not rigid in the data (a BVH root's travelling
    child) is left alone rather than flagged wholesale (causally, until its history shows it);
    offline, a bone whose canonical length the clip does not support falls back to the clip's
    median length (another performer's proportions). Attribution is often ambiguous (a noisy elbow that breaks only its forearm
    bone blames the hand), so a blamed entry is flagged only when the temporal test, at half
    its thresholds, also doubts it. One frame at a time: causal as it stands.

The root's row is its displacement from the previous frame, not a position: it takes no part
in the bone test, and on frame 0 it is zero by definition, so that entry is never flagged and
never used as a neighbour. Unobserved entries are never read (they carry no information);
they stay unobserved. Everything is vectorized over frames and joints.
"""

from __future__ import annotations

from typing import List, Optional, Sequence

import numpy as np

from mocapbench.compiled import joint_part, split
from mocapbench.errors import InputError
from mocapbench.validation import check_fps, check_positions

MAD_TO_SIGMA = 1.4826  # the MAD of a Gaussian times this is its standard deviation
SHARE_WEIGHT = 0.5  # < 1: in the bone attribution the share of broken bones only breaks ties
LINE_BLOCK = 2048  # frames per block of the temporal line tests (temporaries stay in cache)


def _check(x, mask, skeleton, fps):
    x, mask = check_positions(x, mask, skeleton)
    return x, mask, check_fps(fps)


# -- bone lengths -----------------------------------------------------------------------
class _Bones:
    """Bone lengths of a clip, computed once: ``length`` (T, B), ``seen`` (T, B) where both
    ends are observed, ``child`` and ``par`` (B,), ``canonical`` (B,) and the incidence
    ``inc`` (B, J) of bones on joints with the root's column zero (the root is never blamed;
    its position in the representation is the origin by definition)."""

    def __init__(self, x: np.ndarray, mask: np.ndarray, skeleton):
        root = int(skeleton.root)
        self.child = np.asarray(skeleton.bones)
        self.par = np.asarray(skeleton.parents)[self.child]
        self.canonical = np.asarray(skeleton.bone_lengths, dtype=np.float64)[self.child]
        n_joints = mask.shape[1]
        # The root's row is a displacement: the root itself sits at the origin.
        par_pos = x.take(self.par, axis=1)
        par_pos[:, self.par == root] = 0.0
        diff = np.subtract(x.take(self.child, axis=1), par_pos, out=par_pos)
        self.length = np.sqrt(np.einsum("tbc,tbc->tb", diff, diff))
        self.seen = mask[:, self.child] & (mask[:, self.par] | (self.par == root)[None, :])
        inc = np.zeros((len(self.child), n_joints))
        inc[np.arange(len(self.child)), self.child] = 1.0
        inc[np.arange(len(self.child)), self.par] = 1.0
        inc[:, root] = 0.0
        self.inc = inc


def bone_lengths_observed(x: np.ndarray, mask: np.ndarray, skeleton):
    """(T, B) bone lengths, (T, B) whether both ends are observed, and the child and parent
    index of every bone (the root taken at the origin)."""
    b = _Bones(np.asarray(x, dtype=np.float64), np.asarray(mask, dtype=bool), skeleton)
    return b.length, b.seen, b.child, b.par


def _bone_reference(b: _Bones, tol, min_agree, causal):
    """Reference lengths (B,) and where each bone may be tested (T, B)."""
    close = b.seen & (np.abs(b.length - b.canonical) <= tol / 2)
    if causal:
        # Agreement among the observed frames so far (this one included): running counts.
        usable = np.cumsum(close, axis=0) >= min_agree * np.maximum(np.cumsum(b.seen, axis=0), 1)
        return b.canonical, usable & b.seen
    n_seen = b.seen.sum(axis=0)
    ref = b.canonical.copy()
    agree = close.sum(axis=0) >= min_agree * np.maximum(n_seen, 1)
    for k in np.flatnonzero(~agree & (n_seen > 0)):
        # The clip does not support the canonical length: try its own median length.
        ref[k] = np.median(b.length[b.seen[:, k], k])
    close = b.seen & (np.abs(b.length - ref) <= tol / 2)
    agree = (close.sum(axis=0) >= min_agree * np.maximum(n_seen, 1)) & (n_seen > 0)
    return ref, b.seen & agree[None, :]


def _blame(b: _Bones, tol, min_agree, causal) -> np.ndarray:
    ref, testable = _bone_reference(b, tol, min_agree, causal)
    return _attribute(b, ref, testable, tol)


def _attribute(b: _Bones, ref: np.ndarray, testable: np.ndarray, tol: float) -> np.ndarray:
    """(T, J) joints blamed for the ``testable`` bones broken by more than ``tol`` against
    ``ref``: the greedy attribution of the module docstring."""
    n_frames, n_joints = b.length.shape[0], b.inc.shape[1]
    flags = np.zeros((n_frames, n_joints), dtype=bool)
    broken_all = testable & (np.abs(b.length - ref) > tol)
    rows = np.flatnonzero(broken_all.any(axis=1))  # only frames with a broken bone
    broken = broken_all[rows]
    degree = np.maximum(testable[rows].astype(np.float64) @ b.inc, 1.0)  # testable bones per joint
    while rows.size:
        count = broken.astype(np.float64) @ b.inc
        score = np.where(count > 0, count + SHARE_WEIGHT * count / degree, -1.0)
        best = np.argmax(score, axis=1)
        flags[rows, best] = True
        broken &= b.inc[:, best].T == 0
        left = broken.any(axis=1)
        rows, broken, degree = rows[left], broken[left], degree[left]
    return flags


def bone_outliers(
    x: np.ndarray,
    mask: np.ndarray,
    skeleton,
    *,
    tol: float = 0.04,
    min_agree: float = 0.2,
    causal: bool = False,
) -> np.ndarray:
    """(T, J) observed entries blamed for broken bones, on the bone evidence alone (see the
    module docstring; :func:`detect_outliers` also asks the temporal test).

    Vectorized over frames; the greedy attribution loops at most once per broken bone of the
    worst frame, over the frames that still have one.
    """
    x = np.asarray(x, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if len(skeleton.bones) == 0 or mask.shape[0] == 0:
        return np.zeros(mask.shape, dtype=bool)
    return _blame(_Bones(x, mask, skeleton), tol, min_agree, causal) & mask


def _confirmed(b: _Bones, mask: np.ndarray, tol: float) -> np.ndarray:
    n_seen = b.seen.astype(np.float64) @ b.inc
    n_off = (b.seen & (np.abs(b.length - b.canonical) > tol)).astype(np.float64) @ b.inc
    return mask & (n_seen > 0) & (n_off == 0)


def bone_confirmed(x: np.ndarray, mask: np.ndarray, skeleton, *, tol: float = 0.002) -> np.ndarray:
    """(T, J) non-root joints with at least one observed bone, every one of whose observed
    bones has its canonical length to within ``tol`` metres (one frame at a time)."""
    x = np.asarray(x, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if len(skeleton.bones) == 0:
        return np.zeros(mask.shape, dtype=bool)
    return _confirmed(_Bones(x, mask, skeleton), mask, tol)


# -- temporal tests ----------------------------------------------------------------------
def _neighbours(base: np.ndarray):
    """For every (t, j): the two latest frames < t and the two earliest frames > t where
    ``base`` is True (-1 and T where there are none)."""
    n_frames, n_joints = base.shape
    t = np.arange(n_frames)[:, None]
    out = [np.empty((n_frames, n_joints), dtype=t.dtype) for _ in range(4)]

    def joints(lo, hi):  # joints are independent (on threads: numpy releases the GIL)
        b = base[:, lo:hi]
        n = hi - lo
        last = np.maximum.accumulate(np.where(b, t, -1), axis=0)
        first = np.minimum.accumulate(np.where(b, t, n_frames)[::-1], axis=0)[::-1]
        prev1 = np.vstack([np.full((1, n), -1), last[:-1]])
        next1 = np.vstack([first[1:], np.full((1, n), n_frames)])
        out[0][:, lo:hi] = prev1
        out[1][:, lo:hi] = np.where(prev1 > 0, np.take_along_axis(prev1, np.maximum(prev1, 0), axis=0), -1)
        out[2][:, lo:hi] = next1
        out[3][:, lo:hi] = np.where(next1 < n_frames - 1,
                                    np.take_along_axis(next1, np.minimum(next1, n_frames - 1), axis=0), n_frames)

    split(joints, n_joints, joint_part(n_frames))
    return tuple(out)


def _x_minus_line(x: np.ndarray, xi: np.ndarray, xk: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``x - (xi + (xk - xi) * w[..., None])``, with one temporary."""
    out = np.subtract(xk, xi)
    out *= w[..., None]
    out += xi
    return np.subtract(x, out, out=out)


class _LineTests:
    """Distances of every sample from lines through its neighbours (entries of ``base``).

    ``"forward"``: the extrapolation of the two latest earlier samples a > b, whose error on
    a smooth trajectory is about f''/2 (t - a)(t - b), so its tolerance is scaled by
    (t - a)(t - b) / 2 (1 for consecutive frames); ``"backward"``: the same from the two
    earliest later samples; ``"centre"``: the interpolation between the nearest earlier and
    later samples p < t < n, scaled by (t - p)(n - t). Scales are capped at ``max_gap_scale``.
    ``dist[d]`` (T, J) is the distance over its scale, ``ok[d]`` where the test exists;
    ``centre_resid`` (T, J, 3) is the scaled interpolation residual, for the MAD.
    """

    def __init__(self, x: np.ndarray, base: np.ndarray, directions: Sequence[str], max_gap_scale: float):
        n_frames, n_joints = base.shape
        prev1, prev2, next1, next2 = _neighbours(base)
        lines = {"forward": (prev1, prev2), "backward": (next1, next2), "centre": (prev1, next1)}
        for d in directions:
            if d not in lines:
                raise ValueError(f"unknown direction {d!r}")
        ok = {"forward": prev2 >= 0, "backward": next2 < n_frames, "centre": (prev1 >= 0) & (next1 < n_frames)}
        self.ok = {d: ok[d] for d in directions}
        self.dist = {d: np.empty((n_frames, n_joints)) for d in directions}
        self.centre_resid = np.empty((n_frames, n_joints, 3)) if "centre" in directions else None
        cols = np.arange(n_joints)[None, :]
        flat = x.reshape(n_frames * n_joints, 3)

        # Block over frames: every entry's lines depend on its own neighbours only, and the
        # temporaries of a block stay in cache. numpy releases the GIL in each operation, so
        # a long clip's blocks are shared out to threads (the same values on any number).
        def blocks(first, last):
            for lo in range(first, last, LINE_BLOCK):
                one_block(lo, min(last, lo + LINE_BLOCK))

        def one_block(lo, hi):
            t = np.arange(lo, hi)[:, None]
            xb = x[lo:hi]
            near = {}

            def at(i):
                key = id(i)
                if key not in near:
                    near[key] = flat.take(np.clip(i[lo:hi], 0, n_frames - 1) * n_joints + cols, axis=0)
                return near[key]

            for d in directions:
                i_all, k_all = lines[d]
                i, k = i_all[lo:hi], k_all[lo:hi]
                if d == "forward":
                    scale = (t - i) * (t - k) / 2.0
                elif d == "backward":
                    scale = (i - t) * (k - t) / 2.0
                else:
                    scale = (t - i) * (k - t) * 1.0
                xi, xk = at(i_all), at(k_all)
                w = (t - i) / np.where(k != i, k - i, 1)
                resid = _x_minus_line(xb, xi, xk, w)
                scale = np.clip(scale, 1.0, max_gap_scale)
                np.divide(np.sqrt(np.einsum("tjc,tjc->tj", resid, resid)), scale, out=self.dist[d][lo:hi])
                if d == "centre":
                    np.divide(resid, scale[..., None], out=self.centre_resid[lo:hi])

        split(blocks, n_frames, LINE_BLOCK)

    def all_exceed(self, thr) -> np.ndarray:
        """Where every available test exceeds ``thr`` (scalar or (J,)), and one at least exists."""
        flags, seen = None, None
        for d, dist in self.dist.items():
            over = np.where(self.ok[d], dist > thr, True)
            flags = over if flags is None else flags & over
            seen = self.ok[d] if seen is None else seen | self.ok[d]
        return flags & seen


def _joint_scale(resid: np.ndarray, use: np.ndarray) -> np.ndarray:
    """(J,) robust per-coordinate scale (1.4826 MAD about zero) of residuals (T, J, 3)."""
    out = np.zeros(resid.shape[1])

    def joints(lo, hi):  # per joint: the entries in use differ (on threads: numpy releases the GIL)
        for j in range(lo, hi):
            r = np.abs(resid[use[:, j], j]).ravel()
            if r.size:
                out[j] = MAD_TO_SIGMA * np.median(r)

    split(joints, resid.shape[1], joint_part(resid.shape[0]))
    return out


def _testable(mask, trusted, root):
    base = mask.copy() if trusted is None else (np.asarray(trusted, dtype=bool) & mask)
    testable = mask.copy()
    if root is not None and mask.shape[0]:
        testable[0, root] = False  # a structural zero, not a sample of the displacement
        base[0, root] = False
    return base, testable


def _offline_temporal(x, mask, trusted, root, jump_tol, n_sigmas, max_gap_scale, factors) -> List[np.ndarray]:
    base, testable = _testable(mask, trusted, root)
    if mask.shape[0] < 3:
        return [np.zeros_like(mask) for _ in factors]
    tests = _LineTests(x, base, ("forward", "backward", "centre"), max_gap_scale)
    first = testable & tests.all_exceed(jump_tol)
    sigma = np.zeros(mask.shape[1])
    if n_sigmas:
        sigma = _joint_scale(tests.centre_resid, testable & ~first & tests.ok["centre"])
    return [testable & tests.all_exceed(f * np.maximum(jump_tol, n_sigmas * sigma)[None, :]) for f in factors]


def temporal_outliers(
    x: np.ndarray,
    mask: np.ndarray,
    *,
    trusted: Optional[np.ndarray] = None,
    root: Optional[int] = None,
    jump_tol: float = 0.04,
    n_sigmas: float = 4.0,
    max_gap_scale: float = 2.0,
) -> np.ndarray:
    """(T, J) observed entries that no line through their neighbours explains (offline).

    An entry is flagged when it is farther than the threshold from all three of: the
    extrapolation of its two earlier neighbours, that of its two later neighbours, and the
    interpolation between the nearest earlier and later one (neighbours: entries in
    ``trusted``, default observed). The threshold is ``max(jump_tol, n_sigmas * sigma_j)``
    (metres, per joint), ``sigma_j`` the MAD-based scale of the joint's interpolation
    residuals over the entries a first pass at ``jump_tol`` kept. Requiring all three keeps the
    clean sample next to a burst (one side of it explains it), and the joint's own scale keeps
    a fast hand's clean curvature from being taken for noise. The test is on neighbouring
    samples (gaps between them enter through the tolerance scales).
    """
    x = np.asarray(x, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    return _offline_temporal(x, mask, trusted, root, jump_tol, n_sigmas, max_gap_scale, (1.0,))[0]


def causal_temporal_outliers(
    x: np.ndarray,
    mask: np.ndarray,
    *,
    trusted: Optional[np.ndarray] = None,
    root: Optional[int] = None,
    jump_tol: float = 0.04,
    max_gap_scale: float = 2.0,
) -> np.ndarray:
    """(T, J) observed entries far from the extrapolation of their joint's two latest
    earlier neighbours (entries in ``trusted``, default observed): the forward test of
    :func:`temporal_outliers` alone, at ``jump_tol``. Reads frames <= t only."""
    x = np.asarray(x, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    base, testable = _testable(mask, trusted, root)
    if mask.shape[0] < 3:
        return np.zeros_like(mask)
    return testable & _LineTests(x, base, ("forward",), max_gap_scale).all_exceed(jump_tol)


# -- the detector ---------------------------------------------------------------------------
def detect_outliers(
    x: np.ndarray,
    mask: np.ndarray,
    skeleton,
    fps: float,
    causal: bool = False,
    *,
    bones: bool = True,
    temporal: bool = True,
    bone_tol: float = 0.04,
    jump_tol: float = 0.04,
    n_sigmas: float = 4.0,
    confirm_tol: float = 0.002,
    min_agree: float = 0.2,
    max_gap_scale: float = 2.0,
    return_parts: bool = False,
):
    """The refined mask (T, J): ``mask`` with implausible observed entries set to False.

    ``x`` (T, J, 3) and ``mask`` (T, J) are in the benchmark representation; ``skeleton``
    gives the parents, the root and the canonical bone lengths; ``fps`` is the clip's rate
    (checked; the tests compare neighbouring samples and need no rate). ``causal=True`` uses
    only the current and earlier frames for each frame's decision. Thresholds are in metres:
    ``jump_tol`` (temporal), ``bone_tol`` (bone lengths), ``confirm_tol`` (confirmation).
    ``bones=False`` or ``temporal=False`` turns a test off (the bone test then flags on its own
    evidence). With ``return_parts`` a dict comes back: the refined ``mask`` and each test's
    flags (``bone``, ``temporal``). See the module docstring.
    """
    x, mask, fps = _check(x, mask, skeleton, fps)
    root = int(skeleton.root)
    n = mask.shape[0]
    use_bones = bones and len(skeleton.bones) > 0 and n > 0
    b = _Bones(x, mask, skeleton) if use_bones else None
    time_flags = np.zeros_like(mask)
    weak = np.ones_like(mask)  # where the temporal test at half its thresholds doubts an entry
    if temporal:
        if causal:
            base, testable = _testable(mask, None, root)
            if n >= 3:
                tests = _LineTests(x, base, ("forward",), max_gap_scale)
                time_flags = testable & tests.all_exceed(jump_tol)
                weak = testable & tests.all_exceed(jump_tol / 2)
        else:
            time_flags, weak = _offline_temporal(x, mask, None, root, jump_tol, n_sigmas, max_gap_scale, (1.0, 0.5))
        if use_bones:
            time_flags &= ~_confirmed(b, mask, confirm_tol)
    bone_flags = _blame(b, bone_tol, min_agree, causal) & weak & mask if use_bones else np.zeros_like(mask)
    refined = mask & ~time_flags & ~bone_flags
    if return_parts:
        return {"mask": refined, "bone": bone_flags, "temporal": time_flags & mask}
    return refined


#: the lag of a joint not yet observed (twice this for its second-latest sample): far
#: beyond any stream's length, and small enough that adding frames to it stays exact
_NEVER = float(2 ** 40)


class CausalDetector:
    """:func:`detect_outliers` with ``causal=True``, one frame at a time.

    ``step(x (J, 3), mask (J,))`` returns the refined mask of that frame, equal to row t of
    ``detect_outliers(X, M, skeleton, fps, causal=True)`` for a clip of three frames or more
    (its decisions read frames <= t only; on a clip of one or two frames the whole-clip
    detector runs the bone test without the temporal doubt). The causal tests need a bounded
    state: each joint's two latest observed samples and how many frames ago they were (the
    forward extrapolation), and each bone's running counts of observed frames and of those
    off its canonical length (the bone test's reference); nothing is re-run over past frames.
    Keyword parameters as :func:`detect_outliers`.

    A live stream calls ``step`` once per frame, and on a skeleton of some 30 joints every
    numpy call costs about as much as its arithmetic: the per-skeleton index tables are built
    once here, the frame goes into buffers allocated once, the joints' extrapolation
    residuals and the bone vectors come out of one gather and one subtraction, and their
    lengths out of one ``einsum``. The greedy attribution runs only on a frame with a broken
    bone, in plain Python over its few broken bones, with :func:`_attribute`'s arithmetic and
    tie-break (so the same decisions).
    """

    def __init__(self, skeleton, fps: float, *, bones: bool = True, temporal: bool = True,
                 bone_tol: float = 0.04, jump_tol: float = 0.04, confirm_tol: float = 0.002,
                 min_agree: float = 0.2, max_gap_scale: float = 2.0):
        check_fps(fps)
        self.skeleton = skeleton
        self.bones, self.temporal = bones and len(skeleton.bones) > 0, temporal
        self.bone_tol, self.jump_tol, self.confirm_tol = bone_tol, jump_tol, confirm_tol
        self.min_agree, self.max_gap_scale = min_agree, max_gap_scale
        J = self.J = skeleton.n_joints
        self.root = root = int(skeleton.root)
        child = np.asarray(skeleton.bones, dtype=np.intp) if self.bones else np.zeros(0, np.intp)
        par = np.asarray(skeleton.parents, dtype=np.intp)[child]
        self.canonical = np.asarray(skeleton.bone_lengths, dtype=np.float64)[child]
        inc = np.zeros((len(child), J))
        inc[np.arange(len(child)), child] = 1.0
        inc[np.arange(len(child)), par] = 1.0
        inc[:, root] = 0.0  # the root is never blamed: it is the origin by definition
        self.inc = inc
        # the attribution's tables: each bone's blameable joints, each joint's bones
        self.ends = [tuple(int(j) for j in (c, p) if j != root) for c, p in zip(child, par)]
        self.bones_at: List[List[int]] = [[] for _ in range(J)]
        for k, ends in enumerate(self.ends):
            for j in ends:
                self.bones_at[j].append(k)
        # Source rows of one frame: 0..J-1 the frame, J the origin (the root's position in
        # the representation, whose own row is a displacement), J+1..2J each joint's
        # extrapolated line. Rows ia - rows ib: the joints' residuals, then the bones.
        origin = J
        self.src = np.zeros((2 * J + 1, 3))
        self.frame, self.line = self.src[:J], self.src[J + 1:]
        self.ia = np.concatenate([np.arange(J), child])
        self.ib = np.concatenate([np.arange(J + 1, 2 * J + 1), np.where(par == root, origin, par)])
        self.da, self.db = np.empty((len(self.ia), 3)), np.empty((len(self.ia), 3))
        self.mpad = np.ones(J + 1, dtype=bool)  # the mask, and the origin always observed
        self.bone_ends = np.stack([child, np.where(par == root, origin, par)])
        # per bone: observed, then off by more than confirm_tol, bone_tol / 2 and bone_tol
        self.bone_thr = np.array([-1.0, confirm_tol, bone_tol / 2, bone_tol])[:, None]
        self.time_thr = np.array([jump_tol / 2, jump_tol])[:, None]  # the doubt, the flag
        self.reset()

    def reset(self) -> None:
        self.t = 0
        self.last_x = np.zeros((2, self.J, 3))  # each joint's latest sample and the one before
        self.lag = np.array([[_NEVER], [2 * _NEVER]]).repeat(self.J, axis=1)  # their ages in frames
        self.counts = np.zeros((3, len(self.ia) - self.J), dtype=np.int64)  # per bone: rows 0-2 of bone_thr

    def _attribute(self, broken: np.ndarray, testable: np.ndarray) -> np.ndarray:
        """(J,) joints blamed for the ``broken`` bones: :func:`_attribute` for one frame.

        The counts of broken bones per joint are kept up to date as bones are taken out
        (exact: they are small integers) rather than recounted; the score and the
        tie-break (the lowest joint, as ``np.argmax``) are :func:`_attribute`'s."""
        degree = np.maximum(testable.astype(np.float64) @ self.inc, 1.0).tolist()
        left = set(np.flatnonzero(broken).tolist())
        count = [0.0] * self.J
        for k in left:
            for j in self.ends[k]:
                count[j] += 1.0
        joints = sorted({j for k in left for j in self.ends[k]})
        flags = np.zeros(self.J, dtype=bool)
        while left:
            best, top = -1, -1.0
            for j in joints:
                c = count[j]
                if c > 0:
                    score = c + SHARE_WEIGHT * c / degree[j]
                    if score > top:
                        best, top = j, score
            flags[best] = True
            for k in self.bones_at[best]:
                if k in left:
                    left.remove(k)
                    for j in self.ends[k]:
                        count[j] -= 1.0
        return flags

    def step(self, x: np.ndarray, mask: np.ndarray) -> np.ndarray:
        mask = np.asarray(mask, dtype=bool)
        J = self.J
        testable = mask.copy()
        if self.t == 0:
            testable[self.root] = False  # a structural zero, not a sample of the displacement
        self.frame.fill(0.0)
        np.copyto(self.frame, x, where=mask[:, None])  # unobserved entries are never read
        lag1, lag2 = self.lag
        x1, x2 = self.last_x
        # the forward line x1 + (x2 - x1) w, as _LineTests computes it
        line = np.subtract(x2, x1, out=self.line)
        line *= (lag1 / (lag1 - lag2))[:, None]
        line += x1
        np.take(self.src, self.ia, axis=0, out=self.da)
        np.take(self.src, self.ib, axis=0, out=self.db)
        d = np.subtract(self.da, self.db, out=self.da)[None]
        norm = np.sqrt(np.einsum("tbc,tbc->tb", d, d))[0]
        weak = time_flags = None
        if self.temporal:
            # scale (t - p1)(t - p2) / 2, at least 1 for two earlier samples, capped
            dist = norm[:J] / np.minimum(lag1 * lag2 / 2.0, self.max_gap_scale)
            weak, time_flags = (dist > self.time_thr) & (testable & (lag2 < _NEVER))
        if self.bones:
            self.mpad[:J] = mask
            ends = self.mpad[self.bone_ends]
            seen = ends[0] & ends[1]
            rows = (np.abs(norm[J:] - self.canonical) > self.bone_thr) & seen
            self.counts += rows[:3]
            if time_flags is not None and np.count_nonzero(time_flags):
                n_seen, n_off = rows[:2] @ self.inc
                time_flags &= (n_seen == 0) | (n_off > 0)  # not confirmed by every bone
            # the reference is usable where min_agree of the observed frames were close to it
            n_seen = self.counts[0]
            usable = seen & ((n_seen - self.counts[2]) >= self.min_agree * np.maximum(n_seen, 1))
            broken = usable & rows[3]
        refined = mask if time_flags is None else np.greater(mask, time_flags)  # mask & ~flags
        if self.bones and np.count_nonzero(broken) and (weak is None or np.count_nonzero(weak)):
            blamed = self._attribute(broken, usable)
            if weak is not None:
                blamed &= weak
            refined = np.greater(refined, blamed)
        elif refined is mask:
            refined = mask.copy()
        # the observed samples are the joints' next neighbours
        tcol = testable[:, None]
        np.copyto(self.last_x[1], self.last_x[0], where=tcol)
        np.copyto(self.last_x[0], self.frame, where=tcol)
        np.copyto(self.lag[1], self.lag[0], where=testable)
        np.copyto(self.lag[0], 0.0, where=testable)
        self.lag += 1.0
        self.t += 1
        return refined


__all__ = [
    "CausalDetector",
    "detect_outliers",
    "bone_outliers",
    "bone_confirmed",
    "temporal_outliers",
    "causal_temporal_outliers",
    "bone_lengths_observed",
]
