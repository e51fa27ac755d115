"""Classical filtering denoisers, each as a careful practitioner would run it.

Registered names:

``butterworth``
    zero-phase low-pass (offline), cutoff chosen on validation data, by Winter's residual
    analysis, or given.
``butterworth-causal``
    the same filter run once, forward (causal).
``savgol``
    Savitzky-Golay smoothing, window 31 frames, order 2 (offline).
``gaussian``
    Gaussian smoothing, sigma 3 frames (offline).
``one-euro``
    the 1-euro filter of Casiez et al. (CHI 2012), speed-adaptive (causal).
``spline-fill``
    PCHIP interpolation over gaps, no smoothing (offline).

What every filter here does, unless its docstring says otherwise:

Mask
    Unobserved entries carry no information and are never read; a joint never observed in
    the clip takes the skeleton's rest pose (:func:`mocapbench.methods._gapfill.rest_pose`).
Outliers
    Observed entries that :func:`mocapbench.methods._robust.detect_outliers` finds
    implausible (bursts of noise) are not trusted (``reject_outliers=False`` turns this off;
    causal filters use the causal detector), so a filter does not smear them over their
    neighbours. By default they are down-weighted rather than thrown away (``outlier_weight``
    in the smoothing fill below), since a burst of zero-mean noise still carries the motion;
    ``fill="pchip"`` throws them away and interpolates from trusted samples only.
    ``bench/test_bench_design.py::test_outliers_down_weighted`` compares the three
    (rejecting and filling by PCHIP, not rejecting, down-weighting) on the Bandai-Namco clips.
Gap filling (before filtering)
    Offline (``fill="smooth"``, default): unobserved and rejected entries take the values of a
    weighted smoothing spline (:func:`mocapbench.methods._gapfill.fill_smooth`: weight 1 on
    trusted samples, ``outlier_weight`` on rejected ones, 0 on unobserved ones, -3 dB at
    ``fill_cutoff`` Hz); trusted samples are kept. ``fill="pchip"`` or ``"linear"``
    interpolate over both from trusted samples only. Causal (``fill="track"``, default): an
    unobserved entry holds the last value, a rejected one moves it towards itself through a
    first-order low-pass at ``fill_cutoff`` Hz (:func:`mocapbench.methods._gapfill.fill_track`);
    ``fill="hold"`` holds the last trusted value over both.
Root row
    The root's row is its displacement from the previous frame, filtered like any other row
    (filtering is linear, so this equals differencing the filtered trajectory, away from the
    ends). Its frame-0 entry is zero by definition, not a sample of the displacement: it is
    left out of filling and filtering (offline filters smooth the root row over frames 1..
    as a signal of its own) and is zero in the output.
Edges
    Offline filters remove the line through the clip's first and last (filled) samples, pad
    the rest by odd reflection, filter, crop and add the line back: a constant or linear
    signal comes out unchanged to the last sample, and the first and last frames continue the
    motion rather than a step to zero. Causal filters start from the first observed value of
    each joint (the steady state for a constant), so a clip's start is not a transient from
    zero.
"""

from __future__ import annotations

import copy
import math
from typing import Optional, Sequence, Tuple

import numpy as np
from scipy import ndimage, signal

from mocapbench.errors import InputError

from ._gapfill import crop_edges, fill_gaps, fill_hold, fill_smooth, fill_track, pad_edges, rest_pose
from ._robust import CausalDetector, detect_outliers
from .base import Method, check_frame, register_method

#: The design cutoff is clamped to this fraction of the Nyquist frequency.
MAX_WN = 0.98
#: Edge padding of the Butterworth filters, in periods of the design cutoff.
PAD_PERIODS = 3.0
#: The cutoffs (Hz) the tuner tries for the Butterworth filters when ``cutoff=None``.
CUTOFF_GRID = (2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0)
#: The field's default for human motion, used when nothing tunes the cutoff.
DEFAULT_CUTOFF = 6.0
#: Gap fill of the offline filters: the weighted smoother's cutoff (Hz) and the weight of a
#: rejected sample (trusted = 1); chosen on training clips under the thesis's noise.
FILL_CUTOFF = 3.5
OUTLIER_WEIGHT = 0.03
#: Causal fill: rejected samples are followed by a first-order low-pass at this cutoff (Hz).
TRACK_CUTOFF = 1.5


# -- input checks and shared steps ---------------------------------------------------------
def _check_inputs(noisy, mask, skeleton, fps) -> Tuple[np.ndarray, np.ndarray, float]:
    x = np.asarray(noisy, dtype=np.float64)
    m = np.asarray(mask)
    if x.ndim != 3 or x.shape[2] != 3:
        raise InputError(f"noisy positions must have shape (T, J, 3), got {x.shape}")
    if m.shape != x.shape[:2]:
        raise InputError(f"mask has shape {m.shape}, positions {x.shape} need {x.shape[:2]}")
    if m.dtype != bool:
        if not np.isin(m, (0, 1)).all():
            raise InputError("mask must be boolean (True = observed)")
        m = m.astype(bool)
    if x.shape[1] != skeleton.n_joints:
        raise InputError(f"positions have {x.shape[1]} joints, the skeleton has {skeleton.n_joints}")
    if x.shape[0] == 0:
        raise InputError("the clip has no frames")
    try:
        rate = float(fps)
    except (TypeError, ValueError):
        raise InputError(f"fps must be a number, got {fps!r}") from None
    if not np.isfinite(rate) or rate <= 0:
        raise InputError(f"fps must be positive, got {fps!r}")
    if not np.all(np.isfinite(x[m])):
        raise InputError("observed entries contain NaN or inf")
    return x, m, rate


def _usable(method, x, mask, skeleton, fps, causal: bool) -> np.ndarray:
    """The entries a filter may read: observed, not rejected, not the root's frame-0 zero."""
    use = detect_outliers(x, mask, skeleton, fps, causal=causal) if method.reject_outliers else mask.copy()
    use[0, skeleton.root] = False
    return use


def _finish(out: np.ndarray, skeleton) -> np.ndarray:
    out[0, skeleton.root] = 0.0  # the representation's frame-0 displacement
    return out


def _zero_phase(x: np.ndarray, pad: int, apply) -> np.ndarray:
    """``apply`` (a function filtering along axis 0) run with the edge handling of the
    module docstring: endpoint line removed, odd padding of ``pad`` samples, line restored."""
    n = x.shape[0]
    if n < 2:
        return x.copy()
    ramp = np.linspace(0.0, 1.0, n).reshape((n,) + (1,) * (x.ndim - 1))
    line = x[:1] + (x[-1:] - x[:1]) * ramp
    padded = pad_edges(x - line, pad, mode="odd")
    return line + crop_edges(apply(padded), pad, n)


OFFLINE_FILLS = ("smooth", "pchip", "linear")
CAUSAL_FILLS = ("track", "hold")


def _check_choice(name, value, choices):
    if value not in choices:
        raise InputError(f"{name} must be one of {choices}, got {value!r}")


def _check_fill_params(method):
    if not (isinstance(method.fill_cutoff, (int, float)) and np.isfinite(method.fill_cutoff) and method.fill_cutoff >= 0):
        raise InputError(f"fill_cutoff must be a non-negative number of Hz, got {method.fill_cutoff!r}")
    weight = getattr(method, "outlier_weight", 0.0)
    if not (isinstance(weight, (int, float)) and np.isfinite(weight) and weight >= 0):
        raise InputError(f"outlier_weight must be a non-negative number, got {weight!r}")


def _observed(mask, skeleton):
    obs = mask.copy()
    obs[0, skeleton.root] = False
    return obs


def _blind_to_rest(filled, observed, skeleton):
    """Joints never observed in the clip take the rest pose on every frame."""
    blind = ~observed.any(axis=0)
    if blind.any():
        filled[:, blind] = rest_pose(skeleton)[blind]
    return filled


# -- Butterworth design --------------------------------------------------------------------
def dual_pass_cutoff(cutoff: float, fps: float, order: int) -> float:
    """The design cutoff (Hz) whose forward-backward filter has its -3 dB point at ``cutoff``.

    A digital Butterworth low-pass of order n designed at f_d has, with the bilinear
    transform's prewarping, the exact magnitude response

        |H(f)|^2 = 1 / (1 + (tan(pi f / fs) / tan(pi f_d / fs))^(2 n)).

    Filtering forward and backward squares it, so the combined gain at f_d is 1/2 (-6 dB),
    not 1/sqrt(2). Asking |H(f_c)|^4 = 1/2 gives

        tan(pi f_d / fs) = tan(pi f_c / fs) / C,   C = (sqrt(2) - 1)^(1 / (2 n)),

    i.e. f_d = (fs / pi) * arctan(tan(pi f_c / fs) / C): Winter's correction of the cutoff
    for a dual pass (C = 0.802 for n = 2), here in the warped frequency, so it is exact at
    any cutoff, not only far below Nyquist.
    """
    c = (math.sqrt(2.0) - 1.0) ** (1.0 / (2 * order))
    return fps / math.pi * math.atan(math.tan(math.pi * cutoff / fps) / c)


def butterworth_sos(cutoff: float, fps: float, order: int = 4, dual_pass: bool = False) -> np.ndarray:
    """Second-order sections of a Butterworth low-pass; the requested and the design cutoff
    are both clamped below Nyquist (``MAX_WN`` of it)."""
    nyquist = fps / 2.0
    fc = min(float(cutoff), MAX_WN * nyquist)
    if dual_pass:
        fc = dual_pass_cutoff(fc, fps, order)
    fc = min(fc, MAX_WN * nyquist)
    return signal.butter(int(order), fc, btype="low", fs=fps, output="sos")


def _pad_length(cutoff: float, fps: float) -> int:
    return int(math.ceil(PAD_PERIODS * fps / max(min(cutoff, MAX_WN * fps / 2), 1e-6)))


def filtfilt_butterworth(x: np.ndarray, fps: float, cutoff: float, order: int = 4, dual_pass: bool = True) -> np.ndarray:
    """Zero-phase Butterworth low-pass of ``x`` along axis 0 (edges as in the module
    docstring; padding of three periods of the cutoff)."""
    sos = butterworth_sos(cutoff, fps, order, dual_pass)
    return _zero_phase(x, _pad_length(cutoff, fps), lambda y: signal.sosfiltfilt(sos, y, axis=0, padtype=None))


def winter_cutoff(
    x: np.ndarray,
    fps: float,
    order: int = 4,
    dual_pass: bool = True,
    freqs: Optional[Sequence[float]] = None,
    return_details: bool = False,
):
    """Winter's residual analysis (D. A. Winter, *Biomechanics and Motor Control of Human
    Movement*, the chapter on kinematics): a cutoff (Hz) per coordinate group, here per joint
    (its three coordinates pooled), for a (T, J, 3) signal with no gaps.

    For each trial cutoff f the residual R(f) = RMS(x - filtered(x, f)) is computed. Above
    the signal's band the residual is noise and falls on a straight line; its intercept at
    f = 0, ``a``, estimates the noise RMS. The chosen cutoff is the lowest f with
    R(f) <= a: there, what the filter removes is as large as the noise and no larger. The line
    is fitted by least squares to the top third of the trial cutoffs (default: 0.5 Hz to
    0.45 fs in 0.5 Hz steps). With ``return_details`` also returns (freqs, residuals (F, J),
    intercepts (J,)).
    """
    x = np.asarray(x, dtype=np.float64)
    n_frames, n_joints, _ = x.shape
    if freqs is None:
        freqs = np.arange(0.5, 0.45 * fps + 1e-9, 0.5)
    freqs = np.asarray(freqs, dtype=np.float64)
    if freqs.size < 3:
        raise InputError("Winter's residual analysis needs at least three trial cutoffs")
    resid = np.empty((freqs.size, n_joints))
    for i, f in enumerate(freqs):  # all joints at once for each trial cutoff
        d = x - filtfilt_butterworth(x, fps, f, order, dual_pass)
        resid[i] = np.sqrt(np.mean(d * d, axis=(0, 2)))
    top = freqs >= freqs[-1] - (freqs[-1] - freqs[0]) / 3.0
    _, intercept = np.polyfit(freqs[top], resid[top], 1)
    intercept = np.maximum(intercept, 0.0)
    below = resid <= intercept[None, :]
    first = np.where(below.any(axis=0), np.argmax(below, axis=0), freqs.size - 1)
    cutoffs = freqs[first]
    if return_details:
        return cutoffs, (freqs, resid, intercept)
    return cutoffs


# -- the methods ---------------------------------------------------------------------------
class _OfflineFilter(Method):
    """Shared steps of the offline filters: reject outliers, fill gaps, filter, restore."""

    causal = False

    def _filled(self, noisy, mask, skeleton, fps):
        x, mask, fps = _check_inputs(noisy, mask, skeleton, fps)
        _check_choice("fill", self.fill, OFFLINE_FILLS)
        _check_fill_params(self)
        use = _usable(self, x, mask, skeleton, fps, causal=False)
        if self.fill == "smooth":
            observed = _observed(mask, skeleton)
            filled = fill_smooth(x, observed, use, fps, float(self.fill_cutoff), float(self.outlier_weight))
            return _blind_to_rest(filled, observed, skeleton), fps
        return fill_gaps(x, use, self.fill, never=rest_pose(skeleton)), fps

    def _smooth(self, filled: np.ndarray, fps: float) -> np.ndarray:
        raise NotImplementedError

    def _smooth_clip(self, filled: np.ndarray, fps: float, root: int) -> np.ndarray:
        out = self._smooth(filled, fps)
        if filled.shape[0] > 1:  # the root's displacement is a signal of frames 1.. only
            out[1:, root : root + 1] = self._smooth(filled[1:, root : root + 1], fps)
        return out

    def denoise(self, noisy, mask, skeleton, fps):
        filled, fps = self._filled(noisy, mask, skeleton, fps)
        return _finish(self._smooth_clip(filled, fps, skeleton.root), skeleton)


@register_method("butterworth")
class Butterworth(_OfflineFilter):
    """Zero-phase Butterworth low-pass (offline): ``sosfiltfilt`` of an ``order``-th order
    filter, forward and backward.

    ``cutoff`` (Hz): a number; ``"winter"`` for Winter's residual analysis on each clip, per
    joint (:func:`winter_cutoff`); or ``None`` (default): chosen by the tuner
    (:mod:`mocapbench.tuning`) from :data:`CUTOFF_GRID`, else 6 Hz, the field's default for
    human motion. Cutoffs are normalised by the clip's own ``fps`` and clamped below Nyquist.

    ``dual_pass_correction`` (default on) designs the filter at the cutoff whose squared
    response (forward and backward) is -3 dB at the requested cutoff; see
    :func:`dual_pass_cutoff` for the formula. Mask, outliers (``reject_outliers``), gap fill
    (``fill``, ``fill_cutoff``, ``outlier_weight``), root row and edges (odd padding of three
    cutoff periods after removing the endpoint line) as in the module docstring.
    """

    def __init__(self, cutoff=None, order=4, dual_pass_correction=True, reject_outliers=True,
                 fill="smooth", fill_cutoff=FILL_CUTOFF, outlier_weight=OUTLIER_WEIGHT):
        self.cutoff = cutoff
        self.order = order
        self.dual_pass_correction = dual_pass_correction
        self.reject_outliers = reject_outliers
        self.fill = fill
        self.fill_cutoff = fill_cutoff
        self.outlier_weight = outlier_weight

    search_space = {"cutoff": CUTOFF_GRID}
    param_defaults = {"cutoff": DEFAULT_CUTOFF}

    def _check_params(self):
        if isinstance(self.order, bool) or int(self.order) != self.order or self.order < 1:
            raise InputError(f"butterworth: order must be a positive integer, got {self.order!r}")
        c = self.cutoff
        if c is not None and c != "winter":
            if isinstance(c, str) or not (isinstance(c, (int, float)) and np.isfinite(c) and c > 0):
                raise InputError(f"butterworth: cutoff must be a positive number of Hz, 'winter' or None, got {c!r}")

    def _smooth(self, filled, fps):
        self._check_params()
        cutoff, order, dual = self.resolved("cutoff"), int(self.order), bool(self.dual_pass_correction)
        if cutoff == "winter":
            cutoffs = winter_cutoff(filled, fps, order, dual)
            out = np.empty_like(filled)
            for f in np.unique(cutoffs):  # joints sharing a cutoff are filtered together
                cols = np.flatnonzero(cutoffs == f)
                out[:, cols] = filtfilt_butterworth(filled[:, cols], fps, f, order, dual)
            return out
        return filtfilt_butterworth(filled, fps, float(cutoff), order, dual)

    def candidate_estimator(self, noisy, mask, skeleton, fps):
        # Outlier rejection and gap filling do not depend on the cutoff: once per clip.
        filled, fps = self._filled(noisy, mask, skeleton, fps)

        def estimate(params):
            trial = copy.copy(self).set_params(**params)
            return _finish(trial._smooth_clip(filled, fps, skeleton.root), skeleton)

        return estimate


@register_method("savgol")
class SavitzkyGolay(_OfflineFilter):
    """Savitzky-Golay smoothing (offline): a least-squares polynomial of order ``polyorder``
    over a sliding window of ``window`` frames (31 and 2, the published settings), via
    ``scipy.signal.savgol_filter``. The window is clamped to the clip (the largest odd
    number of frames it holds; an even window is rounded down to odd); a clip too short for any window above the order is returned
    filled but unsmoothed. Edges: ``mode="interp"``, the polynomial fitted to the first (last)
    window evaluated there, so polynomials up to ``polyorder`` pass unchanged everywhere. Mask,
    outliers, gap fill and root row as in the module docstring.
    """

    def __init__(self, window=31, polyorder=2, reject_outliers=True, fill="smooth",
                 fill_cutoff=FILL_CUTOFF, outlier_weight=OUTLIER_WEIGHT):
        self.window = window
        self.polyorder = polyorder
        self.reject_outliers = reject_outliers
        self.fill = fill
        self.fill_cutoff = fill_cutoff
        self.outlier_weight = outlier_weight

    def _smooth(self, filled, fps):
        if int(self.window) != self.window or self.window < 1 or int(self.polyorder) != self.polyorder or self.polyorder < 0:
            raise InputError(f"savgol: window and polyorder must be non-negative integers, got {self.window!r}, {self.polyorder!r}")
        n = filled.shape[0]
        w = min(int(self.window), n if n % 2 else n - 1)
        w = w if w % 2 else w - 1
        if w <= int(self.polyorder):
            return filled
        return signal.savgol_filter(filled, w, int(self.polyorder), axis=0, mode="interp")


@register_method("gaussian")
class Gaussian(_OfflineFilter):
    """Gaussian smoothing (offline): ``scipy.ndimage.gaussian_filter1d`` along time with
    ``sigma`` frames (3 by default), kernel truncated at ``truncate`` sigmas. Edges: odd
    padding by the kernel's radius after removing the endpoint line (module docstring), so a
    constant or linear signal passes unchanged everywhere. Mask, outliers, gap fill and root
    row as in the module docstring.
    """

    def __init__(self, sigma=3.0, truncate=4.0, reject_outliers=True, fill="smooth",
                 fill_cutoff=FILL_CUTOFF, outlier_weight=OUTLIER_WEIGHT):
        self.sigma = sigma
        self.truncate = truncate
        self.reject_outliers = reject_outliers
        self.fill = fill
        self.fill_cutoff = fill_cutoff
        self.outlier_weight = outlier_weight

    def _smooth(self, filled, fps):
        if not (np.isfinite(self.sigma) and self.sigma > 0):
            raise InputError(f"gaussian: sigma must be a positive number of frames, got {self.sigma!r}")
        sigma, truncate = float(self.sigma), float(self.truncate)
        radius = int(truncate * sigma + 0.5)
        return _zero_phase(filled, radius, lambda y: ndimage.gaussian_filter1d(y, sigma, axis=0, truncate=truncate, mode="nearest"))


@register_method("spline-fill")
class SplineFill(Method):
    """PCHIP interpolation over gaps, no smoothing (offline).

    Observed entries are returned untouched; unobserved ones are interpolated per joint
    coordinate by the shape-preserving piecewise cubic through the joint's observed frames
    (edges hold the nearest observation, a joint never observed takes the rest pose). The root
    row is filled like any other; its frame-0 entry, when unobserved, is the representation's
    zero. With ``reject_outliers=True`` (off by default, which keeps observed entries
    untouched) the detector's rejects are interpolated over too.
    """

    causal = False

    def __init__(self, reject_outliers=False):
        self.reject_outliers = reject_outliers

    def denoise(self, noisy, mask, skeleton, fps):
        x, mask, fps = _check_inputs(noisy, mask, skeleton, fps)
        use = detect_outliers(x, mask, skeleton, fps) if self.reject_outliers else mask.copy()
        frame0 = use[0, skeleton.root]
        use[0, skeleton.root] = False
        out = fill_gaps(x, use, "pchip", never=rest_pose(skeleton))
        out[0, skeleton.root] = x[0, skeleton.root] if frame0 else 0.0
        return out


# -- causal filters ------------------------------------------------------------------------
class _CausalFilter(Method):
    """Shared steps of the causal filters: causal outlier rejection, causal filling, and
    each joint's first usable frame (before it the output is the rest pose)."""

    causal = True

    def _prepared(self, noisy, mask, skeleton, fps):
        x, mask, fps = _check_inputs(noisy, mask, skeleton, fps)
        _check_choice("fill", self.fill, CAUSAL_FILLS)
        _check_fill_params(self)
        use = _usable(self, x, mask, skeleton, fps, causal=True)
        rest = rest_pose(skeleton)
        if self.fill == "track":
            filled = fill_track(x, _observed(mask, skeleton), use, fps, float(self.fill_cutoff), before=rest)
        else:
            filled = fill_hold(x, use, before=rest)
        first = np.where(use.any(axis=0), np.argmax(use, axis=0), x.shape[0])
        return filled, first, fps

    def stream(self, skeleton, fps):
        """A stepper (``step(frame (J, 3), mask (J,)) -> (J, 3)``, ``reset()``) equal to
        ``denoise`` frame by frame (:class:`_CausalStream`)."""
        self._check_params()
        _check_choice("fill", self.fill, CAUSAL_FILLS)
        _check_fill_params(self)
        rate = float(_check_inputs(np.zeros((1, skeleton.n_joints, 3)), np.ones((1, skeleton.n_joints), bool),
                                   skeleton, fps)[2])
        return _CausalStream(self, skeleton, rate, self._recursion(rate))


class _CausalStream:
    """A causal filter one frame at a time: the causal detector stepped
    (:class:`~mocapbench.methods._robust.CausalDetector`), the causal fill's recursion
    (:func:`~mocapbench.methods._gapfill.fill_track`; ``fill="hold"`` is its ``alpha = 0``)
    and the filter's own recursion (``recursion.step(filled, used_before, use)``), so ``step``
    equals row t of the method's ``denoise`` on the frames stepped so far."""

    def __init__(self, method, skeleton, fps: float, recursion):
        self.skeleton, self.J, self.root = skeleton, skeleton.n_joints, int(skeleton.root)
        self.detector = CausalDetector(skeleton, fps) if method.reject_outliers else None
        cutoff = float(method.fill_cutoff) if method.fill == "track" else 0.0
        self.alpha = 1.0 / (1.0 + fps / (2.0 * np.pi * cutoff)) if cutoff > 0 else 0.0
        self.rest = rest_pose(skeleton)
        self.recursion = recursion
        self.reset()

    def reset(self) -> None:
        self.t = 0
        self.est = self.rest.copy()
        self.used = np.zeros(self.J, dtype=bool)  # a usable observation seen before this frame
        self.recursion.reset()
        if self.detector is not None:
            self.detector.reset()

    def step(self, frame: np.ndarray, mask: np.ndarray) -> np.ndarray:
        x, mask = check_frame(frame, mask, self.J)
        x = np.where(mask[:, None], x, 0.0)
        use = self.detector.step(x, mask) if self.detector is not None else mask.copy()
        observed = mask.copy()
        if self.t == 0:
            use[self.root] = observed[self.root] = False
        trusted = use & observed
        move = observed & ~trusted & (self.used | trusted)
        a = np.where(trusted, 0.0, np.where(move, 1.0 - self.alpha, 1.0))[:, None]
        b = np.where(trusted[:, None], x, np.where(move[:, None], self.alpha * x, 0.0))
        self.est = a * self.est + b
        out = self.recursion.step(self.est, self.used, use)
        self.used |= use
        if self.t == 0:
            out[self.root] = 0.0
        self.t += 1
        return out


@register_method("butterworth-causal")
class ButterworthCausal(_CausalFilter):
    """Butterworth low-pass run once, forward (``sosfilt``): causal, with the filter's lag.

    Each joint's filter starts at its first usable observation with the state of a steady
    input at that value (``sosfilt_zi`` times it), so the clip's start is not a transient from
    zero; before it the output is the rest pose. ``cutoff`` (Hz, single pass: -3 dB there) or
    ``None``: chosen by the tuner as for ``butterworth``. Outliers (causal detector), gap fill (``fill``, ``fill_cutoff``) and root
    row as in the module docstring.
    """

    def __init__(self, cutoff=None, order=4, reject_outliers=True, fill="track",
                 fill_cutoff=TRACK_CUTOFF):
        self.cutoff = cutoff
        self.order = order
        self.reject_outliers = reject_outliers
        self.fill = fill
        self.fill_cutoff = fill_cutoff

    search_space = {"cutoff": CUTOFF_GRID}
    param_defaults = {"cutoff": DEFAULT_CUTOFF}

    def _check_params(self):
        if isinstance(self.order, bool) or int(self.order) != self.order or self.order < 1:
            raise InputError(f"butterworth-causal: order must be a positive integer, got {self.order!r}")
        c = self.cutoff
        if c is not None and (isinstance(c, str) or not (isinstance(c, (int, float)) and np.isfinite(c) and c > 0)):
            raise InputError(f"butterworth-causal: cutoff must be a positive number of Hz or None, got {c!r}")

    def _run(self, filled, first, fps, cutoff):
        sos = butterworth_sos(cutoff, fps, int(self.order), dual_pass=False)
        zi = signal.sosfilt_zi(sos)  # (sections, 2): the state for a unit steady input
        out = filled.copy()
        for t0 in np.unique(first):  # joints starting on the same frame are filtered together
            if t0 >= filled.shape[0]:
                continue
            cols = np.flatnonzero(first == t0)
            seg = filled[t0:, cols]  # (T - t0, k, 3)
            state = zi[:, :, None, None] * seg[0][None, None]  # (sections, 2, k, 3)
            out[t0:, cols], _ = signal.sosfilt(sos, seg, axis=0, zi=state)
        return out

    def denoise(self, noisy, mask, skeleton, fps):
        self._check_params()
        filled, first, fps = self._prepared(noisy, mask, skeleton, fps)
        return _finish(self._run(filled, first, fps, float(self.resolved("cutoff"))), skeleton)

    def _recursion(self, fps):
        return _SosStep(butterworth_sos(float(self.resolved("cutoff")), fps, int(self.order), dual_pass=False))

    def candidate_estimator(self, noisy, mask, skeleton, fps):
        self._check_params()
        filled, first, fps = self._prepared(noisy, mask, skeleton, fps)  # the cutoff changes none of it
        return lambda params: _finish(self._run(filled, first, fps, float(params["cutoff"])), skeleton)


def _smoothing_factor(fc, fps):
    """The 1-euro filter's alpha = 1 / (1 + tau / T_e), tau = 1 / (2 pi fc), T_e = 1 / fps."""
    return 1.0 / (1.0 + fps / (2.0 * np.pi * fc))


def one_euro(x: np.ndarray, fps: float, min_cutoff: float, beta: float, d_cutoff: float = 1.0,
             first: Optional[np.ndarray] = None) -> np.ndarray:
    """The 1-euro filter (Casiez, Roussel and Vogel, CHI 2012) of a (T, ...) signal along
    axis 0, every coordinate on its own, as in the paper's equations:

        dx_t  = (x_t - xh_{t-1}) * fps
        dxh_t = a(d_cutoff) dx_t + (1 - a(d_cutoff)) dxh_{t-1}
        fc_t  = min_cutoff + beta |dxh_t|
        xh_t  = a(fc_t) x_t + (1 - a(fc_t)) xh_{t-1},     a(f) = 1 / (1 + fps / (2 pi f))

    starting with xh = x and dxh = 0 on each coordinate's first frame (``first``, (J,) per
    joint for (T, J, 3) input; default 0); earlier frames are returned as they are. Cutoffs in
    Hz, ``beta`` in 1 / (signal unit). The recursion is truly sequential (the cutoff depends on
    the state), so this loops over frames, vectorized over all coordinates.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    out = x.copy()
    if n == 0:
        return out
    start = np.zeros(x.shape[1:], dtype=np.int64)
    if first is not None:
        start = np.broadcast_to(np.asarray(first).reshape(np.shape(first) + (1,) * (x.ndim - 1 - np.ndim(first))), x.shape[1:])
    a_d = _smoothing_factor(d_cutoff, fps)
    tau_rate = fps / (2.0 * np.pi)  # tau / T_e = tau_rate / fc
    xh = x[0].copy()
    dxh = np.zeros(x.shape[1:])
    last_start = int(start.max()) if start.size else 0
    for t in range(1, n):
        xt = x[t]
        dxh += a_d * ((xt - xh) * fps - dxh)
        fc = min_cutoff + beta * np.abs(dxh)
        xh += fc / (fc + tau_rate) * (xt - xh)  # alpha(fc) = 1 / (1 + tau_rate / fc)
        if t <= last_start:  # joints not started yet, or starting now: the state is the sample
            fresh = start >= t
            xh[fresh] = xt[fresh]
            dxh[fresh] = 0.0
        out[t] = xh
    return out


@register_method("one-euro")
class OneEuro(_CausalFilter):
    """The 1-euro filter (Casiez et al., CHI 2012): a first-order low-pass whose cutoff rises
    with speed, ``min_cutoff + beta * |speed|`` (Hz; speed in m/s from a derivative low-passed
    at ``d_cutoff`` Hz), so slow motion is smoothed hard and fast motion lags little. Causal;
    every coordinate filtered on its own, as in the paper (:func:`one_euro`).

    ``min_cutoff`` and ``beta`` left ``None`` are chosen by the tuner (:mod:`mocapbench.tuning`)
    from ``search_space``; untuned, 1 Hz and ``beta = 1`` per m/s. Each joint's filter starts at its first usable observation (the
    paper's initial state); before it the output is the rest pose. Outliers (causal detector),
    gap fill (``fill``, ``fill_cutoff``; a held value is, to the filter, a joint standing still)
    and root row as in the module docstring.
    """

    search_space = {"min_cutoff": (0.5, 1.0, 2.0, 4.0, 8.0), "beta": (0.0, 0.3, 1.0, 3.0, 10.0, 30.0)}
    param_defaults = {"min_cutoff": 1.0, "beta": 1.0}

    def __init__(self, min_cutoff=None, beta=None, d_cutoff=1.0, reject_outliers=True, fill="track",
                 fill_cutoff=TRACK_CUTOFF):
        self.min_cutoff = min_cutoff
        self.beta = beta
        self.d_cutoff = d_cutoff
        self.reject_outliers = reject_outliers
        self.fill = fill
        self.fill_cutoff = fill_cutoff

    def _check_params(self):
        for name in ("min_cutoff", "d_cutoff"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise InputError(f"one-euro: {name} must be a positive number of Hz, got {v!r}")
        if self.beta is not None and not (isinstance(self.beta, (int, float)) and np.isfinite(self.beta) and self.beta >= 0):
            raise InputError(f"one-euro: beta must be a non-negative number, got {self.beta!r}")

    def _params(self):
        return float(self.resolved("min_cutoff")), float(self.resolved("beta"))

    def _run(self, filled, first, fps, min_cutoff, beta):
        return one_euro(filled, fps, min_cutoff, beta, float(self.d_cutoff), first=first)

    def _recursion(self, fps):
        return _OneEuroStep(fps, *self._params(), float(self.d_cutoff))

    def denoise(self, noisy, mask, skeleton, fps):
        self._check_params()
        filled, first, fps = self._prepared(noisy, mask, skeleton, fps)
        out = self._run(filled, first, fps, *self._params())
        return _finish(out, skeleton)

    def candidate_estimator(self, noisy, mask, skeleton, fps):
        self._check_params()
        filled, first, fps = self._prepared(noisy, mask, skeleton, fps)  # no searched value changes it
        fixed = {k: self.resolved(k) for k in self.search_space}
        return lambda p: _finish(self._run(filled, first, fps, *(float({**fixed, **p}[k]) for k in ("min_cutoff", "beta"))),
                                 skeleton)


class _SosStep:
    """``ButterworthCausal._run`` one frame at a time: a joint's sections start at its first
    usable frame from the steady state of that value; before it the filled value passes."""

    def __init__(self, sos: np.ndarray):
        self.sos, self.zi = sos, signal.sosfilt_zi(sos)
        self.state = None

    def reset(self) -> None:
        self.state = None

    def step(self, filled, used_before, use):
        if self.state is None:
            self.state = np.zeros(self.zi.shape + filled.shape)
        start = use & ~used_before
        if start.any():
            self.state[:, :, start] = self.zi[:, :, None, None] * filled[start][None, None]
        y, self.state = signal.sosfilt(self.sos, filled[None], axis=0, zi=self.state)
        return np.where((used_before | use)[:, None], y[0], filled)


class _OneEuroStep:
    """:func:`one_euro` one frame at a time: a coordinate whose joint had no usable frame
    before this one takes the sample as its state (``xh = x``, ``dxh = 0``)."""

    def __init__(self, fps: float, min_cutoff: float, beta: float, d_cutoff: float):
        self.fps, self.min_cutoff, self.beta = fps, min_cutoff, beta
        self.a_d = _smoothing_factor(d_cutoff, fps)
        self.tau_rate = fps / (2.0 * np.pi)
        self.reset()

    def reset(self) -> None:
        self.xh = self.dxh = None

    def step(self, filled, used_before, use):
        if self.xh is None:
            self.xh, self.dxh = filled.copy(), np.zeros_like(filled)
            return filled.copy()
        self.dxh += self.a_d * ((filled - self.xh) * self.fps - self.dxh)
        fc = self.min_cutoff + self.beta * np.abs(self.dxh)
        self.xh += fc / (fc + self.tau_rate) * (filled - self.xh)
        fresh = ~used_before
        self.xh[fresh] = filled[fresh]
        self.dxh[fresh] = 0.0
        return self.xh.copy()


__all__ = [
    "Butterworth",
    "ButterworthCausal",
    "SavitzkyGolay",
    "Gaussian",
    "OneEuro",
    "SplineFill",
    "butterworth_sos",
    "dual_pass_cutoff",
    "filtfilt_butterworth",
    "winter_cutoff",
    "one_euro",
]
