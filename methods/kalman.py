"""Kalman denoisers: ``kalman`` (Rauch-Tung-Striebel smoother, offline) and ``kalman-causal``
(the forward filter).

Every coordinate of every joint is an independent track under a constant-velocity
(``model="cv"``) or constant-acceleration (``"ca"``) model driven by continuous white noise of
spectral density ``q``, discretised at the clip's fps, and measured with noise of standard
deviation ``r`` metres (:mod:`mocapbench.methods._kalman_core`). A joint the mask marks
unobserved skips its measurement update. With ``gate`` an observed measurement whose
normalised innovation squared (the joint's 3 coordinates) exceeds the chi-square quantile
``gate`` is treated as missing, guarded against the gate widening during a long run of gated
frames (see the core module).

The root row (index ``skeleton.root``) holds the root's displacement from the previous frame,
the other rows root-relative positions. Both are smooth signals, so both get the same model:
the displacement row is filtered as a track of its own (its ``q`` fitted on displacements).
Its frame 0 is the representation's placeholder zero, not a measurement: it is never used
and the output there is zero.

Parameters (``None``: learned or tuned; a value given is used as it is):

``process_noise`` (q, m^2/s^3 for ``cv``, m^2/s^5 for ``ca``), one per joint
    Learned in ``fit`` by maximum likelihood on the clean training clips: under the model the
    n-th difference of a sampled track is a known moving average scaled by ``q``, so ``q`` has
    a closed-form ML estimate (:func:`~mocapbench.methods._kalman_core.ml_process_noise`),
    pooled over the joint's 3 coordinates and all training clips. Before any fit:
    :data:`DEFAULT_Q`. Fitted value: ``process_noise_`` (J,).
``robust``, ``outlier_noise`` (metres, or ``"drop"``), ``measurement_noise`` (r, metres), ``gate`` (a probability, or ``"off"``)
    Chosen by the tuner (:mod:`mocapbench.tuning`) from ``search_space``; untuned, the values
    in ``param_defaults``. ``robust`` down-weights the samples the shared outlier detector
    flags to a measurement noise of ``outlier_noise`` (``"drop"``: treated as missing).
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from mocapbench.errors import InputError, MocapbenchError

from . import _kalman_core as core
from ._robust import CausalDetector, detect_outliers
from .base import Method, check_frame, register_method

#: q before any fit: about the median joint of the Bandai-Namco training clips (torso joints
#: are near 0.05 m^2/s^3, hands up to 3 under ``cv``).
DEFAULT_Q = {"cv": 0.2, "ca": 150.0}
#: the other parameters before any fit: what fit picks for ``kalman`` (cv) on the Bandai-Namco
#: validation clips with the thesis's noise. The gate is off: behind the detector it rejects
#: real fast motion more often than it catches a burst the detector missed (against its best
#: value there, 0.9999: bench/test_bench_design.py::test_kalman_gate_off); fit turns it on
#: where it helps.
DEFAULTS = {"robust": True, "outlier_noise": 0.05, "measurement_noise": 0.01, "gate": "off"}
#: the tuner's candidates, searched in this order
SEARCH_SPACE = {
    "robust": (False, True),
    "outlier_noise": ("drop", 0.03, 0.05, 0.1, 0.2),
    "measurement_noise": (1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2),
    "gate": ("off", 0.99, 0.999, 0.9999),
}


def _gate(value) -> Optional[float]:
    """The core's gate: None for ``"off"``."""
    return None if value == "off" else value


def _outlier_noise(value) -> Optional[float]:
    """The core's outlier noise: None (flagged samples treated as missing) for ``"drop"``."""
    return None if value == "drop" else value


def _check_params(model, process_noise, measurement_noise, gate, outlier_noise, robust) -> None:
    core.state_dim(model)
    if process_noise is not None:
        try:
            q = np.asarray(process_noise, dtype=float)
        except (TypeError, ValueError):
            q = np.array([np.nan])
        if not np.all(q > 0) or not np.all(np.isfinite(q)):
            raise InputError(f"process_noise must be None (learned) or positive, got {process_noise!r}")
    for name, value, word in (("measurement_noise", measurement_noise, None), ("outlier_noise", outlier_noise, "drop")):
        if value is None or (word is not None and value == word):
            continue
        try:
            ok = not isinstance(value, str) and np.isfinite(float(value)) and float(value) >= 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            extra = f", {word!r}" if word else ""
            raise InputError(f"{name} must be None (tuned){extra} or a non-negative number of metres, got {value!r}")
    if gate is not None and gate != "off":
        core.gate_threshold(gate)
    if not (robust is None or isinstance(robust, (bool, np.bool_))):
        raise InputError(f"robust must be None (tuned), True or False, got {robust!r}")


def estimate(noisy: np.ndarray, mask: np.ndarray, roots: np.ndarray, fps: float, q, r, model: str,
             gate: Optional[float], smoother: bool, flagged: Optional[np.ndarray] = None,
             outlier_noise: Optional[float] = None) -> np.ndarray:
    """Positions for (T, J, 3) ``noisy``: the filter or smoother with the rows ``roots``
    treated as displacement rows (frame 0 unused, output zero there)."""
    m = np.array(mask, dtype=bool, copy=True)
    m[0, roots] = False
    out = core.kalman(noisy, m, fps, q, r, model=model, gate=gate, smoother=smoother, flagged=flagged,
                      outlier_noise=outlier_noise)
    out[0, roots] = 0.0
    return out


def flag_outliers(noisy, mask, skeleton, fps, causal: bool) -> Optional[np.ndarray]:
    """(T, J) observed entries the shared detector distrusts."""
    mask = np.asarray(mask, bool)
    noisy = np.where(mask[..., None], noisy, 0.0)  # what unobserved entries hold never matters
    return mask & ~np.asarray(detect_outliers(noisy, mask, skeleton, fps, causal=causal), bool)


class _Kalman(Method):
    smoother: bool = True

    search_space = SEARCH_SPACE
    param_defaults = DEFAULTS

    def __init__(self, model: str = "cv", process_noise=None, measurement_noise=None, gate=None,
                 outlier_noise=None, robust=None):
        self.model = model
        self.process_noise = process_noise
        self.measurement_noise = measurement_noise
        self.gate = gate
        self.outlier_noise = outlier_noise
        self.robust = robust

    def _check(self) -> None:
        _check_params(self.model, self.process_noise, self.measurement_noise, self.gate, self.outlier_noise,
                      self.robust)

    # -- resolved parameters ------------------------------------------------------------
    def _q(self, n_joints: int) -> np.ndarray:
        if self.process_noise is not None:
            q = np.asarray(self.process_noise, dtype=float)
            if q.ndim > 1 or q.size not in (1, n_joints):
                raise InputError(f"process_noise must be one value or one per joint ({n_joints}), got shape {q.shape}")
            return np.broadcast_to(q.reshape(-1), (n_joints,))
        fitted = getattr(self, "process_noise_", None)
        if fitted is None:
            return np.full(n_joints, DEFAULT_Q[self.model])
        if len(fitted) != n_joints:
            raise InputError(f"{type(self).__name__} was fitted on a skeleton of {len(fitted)} joints, "
                             f"this clip has {n_joints}")
        return fitted

    # -- the interface --------------------------------------------------------------------
    def fit(self, train: Sequence, validation: Sequence = (), *, noise="paper", seed: int = 0):
        """Learns the process noise from the clean training clips (when not given)."""
        self._check()
        train = list(train)
        clips = train + list(validation)
        if clips:
            n_joints = {c.skeleton.n_joints for c in clips}
            if len(n_joints) != 1:
                raise InputError(f"clips of one skeleton expected, got joint counts {sorted(n_joints)}")
        if self.process_noise is None:
            if not train:
                raise InputError("fitting the process noise needs training clips")
            self.process_noise_ = fit_process_noise(train, self.model)
        return self

    def _inputs(self, noisy, mask, skeleton):
        self._check()
        noisy = np.asarray(noisy, dtype=np.float64)
        mask = np.asarray(mask, dtype=bool)
        if noisy.ndim != 3 or noisy.shape[2] != 3 or noisy.shape[1] != skeleton.n_joints:
            raise InputError(f"noisy must be (T, {skeleton.n_joints}, 3), got {noisy.shape}")
        if mask.shape != noisy.shape[:2]:
            raise InputError(f"mask must be {noisy.shape[:2]}, got {mask.shape}")
        if noisy.shape[0] and not np.all(np.isfinite(noisy[mask])):
            raise InputError("noisy has NaN or inf at entries the mask marks observed")
        return noisy, mask

    def _estimate(self, noisy, mask, skeleton, fps, flags, params):
        flagged = flags() if params["robust"] else None
        return estimate(noisy, mask, np.array([skeleton.root]), fps, self._q(skeleton.n_joints),
                        float(params["measurement_noise"]), self.model, _gate(params["gate"]), self.smoother,
                        flagged, _outlier_noise(params["outlier_noise"]))

    def candidate_estimator(self, noisy, mask, skeleton, fps):
        noisy, mask = self._inputs(noisy, mask, skeleton)
        flags = _once(lambda: flag_outliers(noisy, mask, skeleton, fps, causal=not self.smoother))
        fixed = {k: self.resolved(k) for k in SEARCH_SPACE}
        return lambda params: self._estimate(noisy, mask, skeleton, fps, flags, {**fixed, **params})

    def denoise(self, noisy, mask, skeleton, fps):
        noisy, mask = self._inputs(noisy, mask, skeleton)
        if noisy.shape[0] == 0:
            return noisy.copy()
        params = {k: self.resolved(k) for k in SEARCH_SPACE}
        flags = lambda: flag_outliers(noisy, mask, skeleton, fps, causal=not self.smoother)  # noqa: E731
        return self._estimate(noisy, mask, skeleton, fps, flags, params)

    def stream(self, skeleton, fps):
        """A stepper (``step(frame (J, 3), mask (J,)) -> (J, 3)``, ``reset()``) equal to
        ``denoise`` frame by frame: the forward filter only (the smoother needs the future)."""
        if self.smoother:
            raise MocapbenchError(f"{type(self).__name__} smooths over the whole clip: it cannot stream "
                                  f"(use kalman-causal, or a look-ahead)")
        self._check()
        return _KalmanStream(self, skeleton, fps)


class _KalmanStream:
    """The causal filter of :class:`KalmanFilter`, one frame at a time (its ``stream``): the
    causal detector stepped (:class:`~mocapbench.methods._robust.CausalDetector`) and the
    filter's recursion stepped (:class:`~mocapbench.methods._kalman_core.FilterStepper`), so
    ``step`` equals row t of ``denoise`` on the frames stepped so far."""

    def __init__(self, method: "_Kalman", skeleton, fps: float):
        self.root, self.J = int(skeleton.root), skeleton.n_joints
        params = {k: method.resolved(k) for k in SEARCH_SPACE}
        self.detector = None
        if params["robust"]:
            self.detector = CausalDetector(skeleton, fps)
        self.filter = core.FilterStepper(method.model, fps, method._q(self.J), float(params["measurement_noise"]),
                                         self.J, _gate(params["gate"]), _outlier_noise(params["outlier_noise"]))
        self.reset()

    def reset(self) -> None:
        self.t = 0
        self.filter.reset()
        if self.detector is not None:
            self.detector.reset()

    def step(self, frame: np.ndarray, mask: np.ndarray) -> np.ndarray:
        frame, mask = check_frame(frame, mask, self.J)
        flagged = None
        if self.detector is not None:  # it reads observed entries only
            flagged = np.greater(mask, self.detector.step(frame, mask))  # mask & ~refined
        m = mask
        if self.t == 0:
            m = mask.copy()
            m[self.root] = False  # frame 0's displacement is a placeholder, not a measurement
        out = self.filter.step(frame, m, flagged)
        if self.t == 0:
            out[self.root] = 0.0
        self.t += 1
        return out


def _once(func):
    """``func`` computed on the first call only (the detector's flags, shared by candidates)."""
    box = []

    def get():
        if not box:
            box.append(func())
        return box[0]

    return get


def fit_process_noise(clips: Sequence, model: str) -> np.ndarray:
    """(J,) ML spectral density per joint from clean clips (the module docstring); the root's
    displacement row from frame 1 on. A joint that never moves gets a floor of 1e-6 of the
    largest value, so the filter stays well posed."""
    num = cnt = None
    for clip in clips:
        x = clip.positions
        root = clip.skeleton.root
        dt = 1.0 / float(clip.fps)
        a, c = core.ml_process_noise([x.reshape(len(x), -1)], model, dt)
        a, c = a.reshape(-1, 3).sum(1), c.reshape(-1, 3).sum(1)
        ar, cr = core.ml_process_noise([x[1:, root]], model, dt)
        a[root], c[root] = ar.sum(), cr.sum()
        num = a if num is None else num + a
        cnt = c if cnt is None else cnt + c
    q = np.where(cnt > 0, num / np.maximum(cnt, 1), np.nan)
    if not np.any(np.isfinite(q) & (q > 0)):
        raise InputError("the training clips are too short or too still to fit the process noise")
    top = np.nanmax(q)
    return np.where(np.isfinite(q), np.maximum(q, 1e-6 * top), top)


@register_method("kalman")
class KalmanSmoother(_Kalman):
    """Rauch-Tung-Striebel smoother (offline) under a constant-velocity or -acceleration model."""

    causal = False
    smoother = True


@register_method("kalman-causal")
class KalmanFilter(_Kalman):
    """The forward Kalman filter (causal) under a constant-velocity or -acceleration model."""

    causal = True
    smoother = False
