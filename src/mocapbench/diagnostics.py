"""Did a denoiser help on a capture that has no ground truth? Compare its output with its input.

All functions are pure, on world positions ``(T, J, 3)`` in metres (Y up) with the skeleton's
``parents`` (-1 for the root) and the frame rate; results are in millimetres. Per joint,
before and after:

bone-length spread
    the standard deviation over frames of the distance to the parent joint (a clean capture of
    a rigid skeleton has none; noise and glitches show up here first).
velocity / acceleration outliers
    frames whose speed (or acceleration) into or out of the frame exceeds the joint's robust
    threshold, taken from the *input* (median plus 6 robust standard deviations, at least
    0.5 m/s or 20 m/s^2 above the median), so before and after are counted against the same bar.
jitter
    the RMS of the motion above ``cutoff_hz`` (the line through the first and last frames
    removed, then an FFT high-pass): human movement lies mostly below 6 Hz, so this is noise.
change
    how far the method moved the joint (mean, max, the frame of the max), and the part of that
    change below ``cutoff_hz``, the *motion change*: a smoother that only removes jitter moves
    a joint by the jitter it removes, all of it above the cut-off; a method that also shifts,
    lags or reshapes the movement shows it here.

A joint-frame is *clean-looking* when the input has no velocity or acceleration outlier within
``CLEAN_MARGIN`` frames of it, its bone length is within ``BONE_TOL`` of its median and it was
not missing. A method whose motion change on clean-looking stretches is more than
``clean_tol_mm`` on average is changing motion that needed no help; one that moves the root by
more than ``root_tol_mm`` changed where the performer went. Both raise a warning.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
from scipy.ndimage import maximum_filter1d

from mocapbench.compiled import concurrently

#: Robust standard deviations above the median that make a speed or acceleration an outlier.
OUTLIER_SIGMAS = 6.0
#: Smallest margins above the median for outliers: m/s and m/s^2.
MIN_SPEED_MARGIN = 0.5
MIN_ACCEL_MARGIN = 20.0
#: Frames on either side of an outlier that are not clean-looking.
CLEAN_MARGIN = 2
#: Bone-length deviation (metres) beyond which a joint-frame is not clean-looking.
BONE_TOL = 0.01
#: Defaults of the warnings and the jitter band.
CUTOFF_HZ = 6.0
CLEAN_TOL_MM = 5.0
ROOT_TOL_MM = 50.0
_MAD = 1.4826  # MAD to standard deviation for a normal distribution


def _check(x: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 3:
        raise ValueError(f"{name} must be (T, J, 3), got {x.shape}")
    return x


def _norm(v: np.ndarray) -> np.ndarray:
    """Length of each 3-vector on the last axis (einsum: several times faster than
    ``np.linalg.norm`` on so short an axis)."""
    return np.sqrt(np.einsum("...c,...c->...", v, v))


def bone_lengths(x: np.ndarray, parents: Sequence[int]) -> np.ndarray:
    """(T, J) distance of every joint to its parent; NaN for the root."""
    parents = np.asarray(parents)
    out = np.full(x.shape[:2], np.nan)
    child = np.flatnonzero(parents >= 0)
    out[:, child] = _norm(x[:, child] - x[:, parents[child]])
    return out


def bone_spread(x: np.ndarray, parents: Sequence[int], lengths: Optional[np.ndarray] = None) -> np.ndarray:
    """(J,) standard deviation over frames of each joint's bone length (NaN for the root);
    ``lengths``: ``x``'s :func:`bone_lengths` where the caller has them."""
    lengths = bone_lengths(x, parents) if lengths is None else lengths
    out = np.full(x.shape[1], np.nan)
    child = ~np.isnan(lengths[0]) if len(lengths) else np.zeros(x.shape[1], dtype=bool)
    out[child] = lengths[:, child].std(axis=0)
    return out


def speeds(x: np.ndarray, fps: float) -> np.ndarray:
    """(T-1, J) speed between consecutive frames, m/s."""
    return _norm(np.diff(x, axis=0)) * fps


def accelerations(x: np.ndarray, fps: float) -> np.ndarray:
    """(T-2, J) magnitude of the second difference, m/s^2."""
    return _norm(np.diff(x, n=2, axis=0)) * fps * fps


def robust_threshold(values: np.ndarray, min_margin: float) -> np.ndarray:
    """Per column: median + max(OUTLIER_SIGMAS robust sigmas, ``min_margin``)."""
    if len(values) == 0:
        return np.full(values.shape[1:], np.inf)
    med = np.median(values, axis=0)
    sigma = _MAD * np.median(np.abs(values - med), axis=0)
    return med + np.maximum(OUTLIER_SIGMAS * sigma, min_margin)


def _frames_touching(flags: np.ndarray, n_frames: int, lag: int) -> np.ndarray:
    """(T, J): a frame is flagged when any difference it takes part in is (``lag`` = order)."""
    out = np.zeros((n_frames,) + flags.shape[1:], dtype=bool)
    for k in range(lag + 1):
        out[k:k + len(flags)] |= flags
    return out


def outlier_frames(x: np.ndarray, fps: float, speed_thr: np.ndarray, accel_thr: np.ndarray):
    """((T, J), (T, J)) frames with a speed, and with an acceleration, above the thresholds."""
    return _outlier_flags(speeds(x, fps), accelerations(x, fps), len(x), speed_thr, accel_thr)


def _outlier_flags(speed, accel, n_frames, speed_thr, accel_thr):
    """:func:`outlier_frames` from the track's speeds and accelerations."""
    return _frames_touching(speed > speed_thr, n_frames, 1), _frames_touching(accel > accel_thr, n_frames, 2)


def split_bands(x: np.ndarray, fps: float, cutoff_hz: float = CUTOFF_HZ):
    """(low, high) with ``low + high == x``: ``high`` the content of each (T, ...) track above
    ``cutoff_hz`` (FFT, after removing the line through the first and last frames, so the
    wrap-around has no step), ``low`` the rest, the line included."""
    high = high_band(x, fps, cutoff_hz)
    return x - high, high


def high_band(x: np.ndarray, fps: float, cutoff_hz: float = CUTOFF_HZ) -> np.ndarray:
    """``split_bands(x)[1]``: the content of each (T, ...) track above ``cutoff_hz``."""
    t = len(x)
    if t < 4:
        return np.zeros_like(x)
    ramp = np.linspace(0.0, 1.0, t).reshape((t,) + (1,) * (x.ndim - 1))
    detrended = x - x[:1]
    detrended -= ramp * (x[-1:] - x[:1])  # x minus the line through its first and last frames
    spec = np.fft.rfft(detrended, axis=0)
    spec[: np.count_nonzero(np.fft.rfftfreq(t, d=1.0 / fps) <= cutoff_hz)] = 0.0  # the frequencies ascend
    return np.fft.irfft(spec, n=t, axis=0)


def jitter_rms(x: np.ndarray, fps: float, cutoff_hz: float = CUTOFF_HZ, high: Optional[np.ndarray] = None) -> np.ndarray:
    """(J,) RMS (same unit as ``x``) of each joint's motion above ``cutoff_hz``; ``high``:
    ``split_bands(x)[1]`` where the caller has it."""
    if len(x) < 4:
        return np.zeros(x.shape[1])
    high = high_band(x, fps, cutoff_hz) if high is None else high
    return np.sqrt(np.einsum("tjc,tjc->j", high, high) / len(high))


def clean_looking(x: np.ndarray, parents: Sequence[int], fps: float, missing: Optional[np.ndarray] = None,
                  speed_thr: Optional[np.ndarray] = None, accel_thr: Optional[np.ndarray] = None,
                  flags: Optional[Tuple[np.ndarray, np.ndarray]] = None,
                  lengths: Optional[np.ndarray] = None) -> np.ndarray:
    """(T, J) joint-frames of the input that look clean (see the module docstring).
    ``flags``: :func:`outlier_frames` of ``x`` and ``lengths``: its :func:`bone_lengths`,
    where the caller has them already."""
    x = _check(x, "positions")
    if flags is None:
        if speed_thr is None:
            speed_thr = robust_threshold(speeds(x, fps), MIN_SPEED_MARGIN)
        if accel_thr is None:
            accel_thr = robust_threshold(accelerations(x, fps), MIN_ACCEL_MARGIN)
        flags = outlier_frames(x, fps, speed_thr, accel_thr)
    bad = flags[0] | flags[1]
    lengths = bone_lengths(x, parents) if lengths is None else lengths
    child = np.flatnonzero(np.asarray(parents) >= 0)
    if len(lengths):
        own = lengths[:, child]
        bad[:, child] |= np.abs(own - np.median(own, axis=0)) > BONE_TOL
    if missing is not None:
        bad |= np.asarray(missing, dtype=bool)
    if len(bad):
        bad = maximum_filter1d(bad.astype(np.uint8), size=2 * CLEAN_MARGIN + 1, axis=0, mode="nearest") > 0
    return ~bad


def _mm(a) -> List[Optional[float]]:
    return [None if not np.isfinite(v) else float(v) * 1000.0 for v in np.asarray(a, dtype=np.float64)]


def diagnose(before: np.ndarray, after: np.ndarray, parents: Sequence[int], fps: float,
             names: Optional[Sequence[str]] = None, *, missing: Optional[np.ndarray] = None,
             cutoff_hz: float = CUTOFF_HZ, clean_tol_mm: float = CLEAN_TOL_MM,
             root_tol_mm: float = ROOT_TOL_MM, top: int = 5) -> Dict[str, Any]:
    """Everything the summary and the report say about one capture (see the module docstring).

    ``before``/``after`` (T, J, 3) metres, root first; ``missing`` (T, J) joint-frames the
    input did not observe. Distances in the result are millimetres."""
    before, after = _check(before, "before"), _check(after, "after")
    if before.shape != after.shape:
        raise ValueError(f"before {before.shape} and after {after.shape} differ")
    t, j, _ = before.shape
    names = list(names) if names is not None else [f"joint {i}" for i in range(j)]
    if len(names) != j or len(parents) != j:
        raise ValueError(f"{j} joints but {len(names)} names and {len(parents)} parents")
    def side(x, thresholds: bool):
        """What one side needs of itself alone (the input's side: the outlier thresholds)."""
        sp, ac = speeds(x, fps), accelerations(x, fps)
        thr = (robust_threshold(sp, MIN_SPEED_MARGIN), robust_threshold(ac, MIN_ACCEL_MARGIN)) if thresholds else None
        high = high_band(x, fps, cutoff_hz)
        return sp, ac, thr, bone_lengths(x, parents), high, jitter_rms(x, fps, cutoff_hz, high)

    # the two sides at once, on threads where the process may use several CPUs
    sides = dict(zip(("before", "after"), concurrently(lambda: side(before, True), lambda: side(after, False))))
    speed_thr, accel_thr = sides["before"][2]
    counts, flags = {}, {}
    for label, (sp, ac, *_) in sides.items():
        flags[label] = _outlier_flags(sp, ac, t, speed_thr, accel_thr)
        counts[label] = (flags[label][0].sum(axis=0), flags[label][1].sum(axis=0))
    lengths = {k: v[3] for k, v in sides.items()}
    spread = {k: bone_spread(x, parents, lengths[k]) for k, x in (("before", before), ("after", after))}
    high = {k: v[4] for k, v in sides.items()}
    jitter = {k: v[5] for k, v in sides.items()}
    change = _norm(after - before)  # (T, J) metres
    # The change below the cut-off: split_bands is linear, so the low band of after - before
    # is the difference of the two low bands.
    motion = _norm((after - high["after"]) - (before - high["before"]))
    worst = change.argmax(axis=0) if t else np.zeros(j, dtype=int)

    per_joint = []
    for i in range(j):
        per_joint.append({
            "joint": names[i],
            "change_mean_mm": float(change[:, i].mean() * 1000) if t else 0.0,
            "change_max_mm": float(change[worst[i], i] * 1000) if t else 0.0,
            "change_max_frame": int(worst[i]),
            "motion_change_mm": float(motion[:, i].mean() * 1000) if t else 0.0,
            "bone_spread_mm": [_mm([spread["before"][i]])[0], _mm([spread["after"][i]])[0]],
            "speed_outliers": [int(counts["before"][0][i]), int(counts["after"][0][i])],
            "accel_outliers": [int(counts["before"][1][i]), int(counts["after"][1][i])],
            "jitter_mm": [float(jitter["before"][i] * 1000), float(jitter["after"][i] * 1000)],
        })
    per_frame = change.mean(axis=1) if t else np.zeros(0)
    order = np.argsort(-per_frame, kind="stable")[:top]
    flat_max = int(change.argmax()) if change.size else 0
    clean = clean_looking(before, parents, fps, missing, flags=flags["before"], lengths=lengths["before"])
    clean_change = float(change[clean].mean() * 1000) if clean.any() else None
    clean_motion = float(motion[clean].mean() * 1000) if clean.any() else None
    root_change = change[:, 0] * 1000
    path = {k: float(_norm(np.diff(x[:, 0], axis=0)).sum()) for k, x in
            (("before", before), ("after", after))}
    out = {
        "frames": t, "joints": j, "fps": float(fps),
        "change": {"mean_mm": float(change.mean() * 1000) if change.size else 0.0,
                   "max_mm": float(change.max() * 1000) if change.size else 0.0,
                   "max_joint": names[flat_max % j] if change.size else None,
                   "max_frame": flat_max // j if change.size else None,
                   "motion_mean_mm": float(motion.mean() * 1000) if motion.size else 0.0,
                   "frames": [[int(f), float(per_frame[f] * 1000)] for f in order]},
        "totals": {
            "bone_spread_mm": [float(np.nanmean(spread[k]) * 1000) if np.isfinite(spread[k]).any() else 0.0
                               for k in ("before", "after")],
            "speed_outliers": [int(counts[k][0].sum()) for k in ("before", "after")],
            "accel_outliers": [int(counts[k][1].sum()) for k in ("before", "after")],
            "jitter_mm": [float(jitter[k].mean() * 1000) for k in ("before", "after")],
        },
        "root": {"change_mean_mm": float(root_change.mean()) if t else 0.0,
                 "change_max_mm": float(root_change.max()) if t else 0.0,
                 "path_m": [path["before"], path["after"]]},
        "clean": {"fraction": float(clean.mean()) if clean.size else 0.0, "change_mean_mm": clean_change,
                  "motion_change_mm": clean_motion},
        "per_joint": per_joint,
        "settings": {"cutoff_hz": cutoff_hz, "clean_tol_mm": clean_tol_mm, "root_tol_mm": root_tol_mm},
    }
    out["warnings"] = warnings_for(out)
    return out


def warnings_for(d: Dict[str, Any]) -> List[str]:
    """The warnings a diagnosis raises (see the module docstring)."""
    s, out = d["settings"], []
    clean = d["clean"]["motion_change_mm"]
    if clean is not None and clean > s["clean_tol_mm"]:
        out.append(f"the method changed the motion of clean-looking stretches ({d['clean']['fraction']:.0%} of "
                   f"joint-frames) by {clean:.1f} mm on average below {s['cutoff_hz']:g} Hz, more than "
                   f"{s['clean_tol_mm']:g} mm: it reshapes movement that needed no help (try gentler "
                   "parameters or another method)")
    if d["root"]["change_max_mm"] > s["root_tol_mm"]:
        out.append(f"the method moved the root by up to {d['root']['change_max_mm']:.0f} mm (more than "
                   f"{s['root_tol_mm']:g} mm): the performer's path changed")
    b, a = d["totals"]["accel_outliers"]
    if a > b:
        out.append(f"the output has more acceleration outliers than the input ({a} against {b} joint-frames)")
    return out


def most_changed(d: Dict[str, Any], n: int = 3) -> List[Dict[str, Any]]:
    """The ``n`` joints the method moved most on average."""
    return sorted(d["per_joint"], key=lambda r: -r["change_mean_mm"])[:n]
