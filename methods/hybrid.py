"""Hybrid denoisers: keep what is clean, rebuild only what is missing or implausible.

Registered names:

- ``hybrid-causal``: a GRU, the causal outlier detector and the causal fill (each joint's
  last trusted value); causal, and it streams (:meth:`HybridMethod.stream`);
- ``hybrid-causal-log``: ``hybrid-causal`` trained on the per-window log of eq. 4
  (``loss="log"``, see ``hybrid-pca-log`` below); causal, and it streams;
- ``hybrid``: a bidirectional GRU, the offline detector and the offline fill (the straight
  line between a joint's trusted neighbours); offline;
- ``hybrid-pca``: as ``hybrid``, the fill being ``pca-window``'s estimate of the clip
  (:class:`HybridPCAMethod`); offline;
- ``hybrid-pca-log``: ``hybrid-pca`` trained on the per-window log of eq. 4 (``loss="log"``,
  :func:`mocapbench.methods._gru_train.estimate_loss`), which weighs every training window by
  its relative error: with a training noise that mixes severities, eq. 4 is dominated by the
  severe windows, and a network trained on it may make mild noise worse to make severe
  noise better (``bench/checkpoints/hybrid.md`` measures both); offline.

A joint is trusted at a frame when it is observed (the mask) and the shared outlier detector
(:func:`mocapbench.methods._robust.detect_outliers`, the one the robust filters and Kalman
smoothers use) does not flag it. A trusted joint's observation is the output, exactly (bit
for bit: the pass-through is done in float64 on the input array); every other joint is the
network's estimate, a learned correction to the fill, seen with the whole frame's trusted
joints, the mask, the flags and how long each joint has gone untrusted
(:mod:`mocapbench.methods._hybrid_model`). Why this design:

- a learned filter that rewrites every joint (the GRUs, SmoothNet) pays on clean joints for
  what it gains on corrupted ones, and a mocap frame is mostly clean; the pass-through makes
  a clean input come out untouched, so the network's whole capacity goes to the entries
  that need it, and the loss only teaches it there (passed-through entries are constant);
- the detector is the suite's own, tested one, so the method is learned where learning
  pays (rebuilding from the body's other joints and the motion so far) and rule-based where
  a rule is exact (a rigid bone's length, a joint's plausible jump);
- a GRU carries its state frame to frame, so the causal variant streams at one network step
  per frame, equal to the whole-clip output; the correction is residual on a fill that the
  untrained network already returns, so a few minutes of CPU training start from a sound
  baseline rather than from noise.

What it cannot fix: an observation the detector does not flag passes through with its
error (small jitter on every joint is never flagged). The detector runs on every training
window from that window's first frame (in training and validation; ``denoise`` runs it on
the whole clip).

Training is the GRU's pipeline (:mod:`mocapbench.methods._gru_train`: window sampler,
on-the-fly corruption, eq. 4 loss on the estimate, Adam with a stepped learning rate,
validation on whole clips, checkpoints that resume exactly, Ctrl-C saving), with the
``train-mix`` training noise by default (``mixed`` where it is not registered). Every
hyperparameter is an ``__init__`` parameter. Trained budgets and scores: the committed
checkpoints' records, ``bench/checkpoints/hybrid.md``.

Torch is imported lazily (the ``learned`` extra), as for the GRUs.
"""

from __future__ import annotations

from typing import Any, Dict, Optional

import numpy as np

from mocapbench.errors import MocapbenchError
from mocapbench.noise import NOISE

from ._robust import detect_outliers
from .base import register_method
from .gru import GRUMethod, _torch
from .pca import PCAWindowDenoiser


class HybridMethod(GRUMethod):
    """Hybrid denoiser; see the module docstring. Fitted state: ``net_`` and ``meta_``."""

    family = "hybrid"
    architecture_keys = ("layers", "hidden", "bidirectional")
    paper_iterations = None
    default_noise = "train-mix"

    def __init__(self, layers: int = 1, hidden: int = 256, *, bidirectional: bool = False,
                 iterations: int = 20_000, batch: int = 32, lr: float = 0.002, lr_decay: float = 0.5,
                 lr_step: int = 5_000, window: int = 60, clip_grad: Optional[float] = 1.0,
                 vel_weight: float = 0.0, std_floor: float = 0.01, seed: Optional[int] = None,
                 val_every: int = 500, checkpoint_every: int = 500, device: str = "auto",
                 checkpoint: Optional[str] = None, progress: bool = True, threads: Optional[int] = None,
                 precision: str = "auto", loss: str = "eq4"):
        self.layers, self.hidden, self.bidirectional = layers, hidden, bidirectional
        self.iterations, self.batch, self.lr = iterations, batch, lr
        self.lr_decay, self.lr_step, self.window = lr_decay, lr_step, window
        self.clip_grad, self.vel_weight, self.std_floor, self.seed = clip_grad, vel_weight, std_floor, seed
        self.val_every, self.checkpoint_every = val_every, checkpoint_every
        self.device, self.checkpoint, self.progress = device, checkpoint, progress
        self.threads, self.precision, self.loss = threads, precision, loss

    # the GRU pipeline's options this family does not offer
    stateful = False
    h0_std = 0.0

    @classmethod
    def conformance_params(cls) -> Dict[str, Any]:
        """A network of a few units trained a few iterations: the pipeline, fast."""
        return {"hidden": 8, "iterations": 12, "batch": 8, "window": 16, "lr_step": 6,
                "val_every": 6, "checkpoint_every": 6, "device": "cpu", "progress": False}

    def training_noise(self, noise: Any = None) -> Any:
        """``noise``, or ``train-mix`` (``mixed`` where ``train-mix`` is not registered)."""
        if noise is not None:
            return noise
        return self.default_noise if self.default_noise in NOISE else "mixed"

    def _validate(self) -> None:
        self._refuse(self._bad_training_values({"layers": self.layers, "hidden": self.hidden}, window_min=3))

    @staticmethod
    def describe(arch: Dict[str, Any]) -> str:
        kind = "offline bidirectional" if arch.get("bidirectional") else "causal"
        return f"{kind} {arch.get('layers')}x{arch.get('hidden')} hybrid GRU"

    # -- the network --------------------------------------------------------------
    def _sampler(self, train):
        from . import _gru_train as tr  # imports torch (the learned extra)

        return tr.WindowSampler(train, self.window)

    def _build(self, n_joints: int, seed: int):
        torch = _torch()

        from ._hybrid_model import HybridNet  # imports torch (the learned extra)

        with torch.random.fork_rng(devices=[]):  # seed the initial weights, leave global state alone
            torch.manual_seed(seed)
            net = HybridNet(n_joints, self.hidden, self.layers, bidirectional=self.bidirectional)
        detect_on = getattr(self, "_detect_on", None)
        return net.attach(*detect_on) if detect_on is not None else net

    def train_model(self, train, validation=(), **kwargs) -> "HybridMethod":
        """As :meth:`GRUMethod.train_model`; the network runs the detector on its training
        windows and validation clips with the training clips' skeleton and rate."""
        train = list(train)
        self._detect_on = (train[0].skeleton, float(train[0].fps)) if train else None
        try:
            return super().train_model(train, validation, **kwargs)
        finally:
            del self._detect_on  # not fitted state: the fitted network keeps its own

    # -- inference --------------------------------------------------------------
    def trusted(self, noisy, mask, skeleton, fps) -> np.ndarray:
        """(T, J) bool: the entries this method passes through (observed, not flagged)."""
        mask = np.asarray(mask, dtype=bool)
        x = np.where(mask[..., None], np.asarray(noisy, dtype=np.float64), 0.0)
        return mask & np.asarray(detect_outliers(x, mask, skeleton, fps, causal=self.causal), dtype=bool)

    def denoise(self, noisy, mask, skeleton, fps):
        torch = _torch()
        net, noisy, mask = self._denoise_inputs(noisy, mask, skeleton, fps)
        trusted = self.trusted(noisy, mask, skeleton, fps)
        device = net.mean.device
        x = np.where(mask[..., None], noisy, 0.0)
        prior = self._prior(net, x, mask, skeleton, fps)
        with torch.no_grad():
            est, _, _ = net(torch.as_tensor(x, dtype=torch.float32, device=device)[None],
                            torch.as_tensor(mask, device=device)[None],
                            flags=torch.as_tensor(mask & ~trusted, device=device)[None],
                            prior=None if prior is None else torch.as_tensor(prior, dtype=torch.float32,
                                                                             device=device)[None])
        return np.where(trusted[..., None], noisy, est[0].double().cpu().numpy())

    def _prior(self, net, x, mask, skeleton, fps) -> Optional[np.ndarray]:
        """The classical estimate a subspace fill starts from (None: this family's fill is the
        network's own)."""
        return None

    def stream(self, skeleton=None, fps=None):
        """A :class:`~mocapbench.methods._hybrid_model.Stream`: ``step(frame, mask)`` one frame
        at a time (the detector needs the skeleton and rate: both are required)."""
        from ._hybrid_model import Stream  # imports torch (the learned extra)

        net = self._fitted()
        if skeleton is None or fps is None:
            raise MocapbenchError("a hybrid stream needs the skeleton and the frame rate (its outlier detector reads them)")
        self._check_skeleton(skeleton, fps)
        return Stream(net, skeleton, fps, net.mean.device)


class HybridPCAMethod(HybridMethod):
    """``hybrid-pca``: the offline hybrid whose fill is ``pca-window``'s estimate.

    Where the detector trusts a joint it passes through, as in ``hybrid``; every other entry
    starts from what ``pca-window`` (:class:`~mocapbench.methods.pca.PCAWindowDenoiser`, a
    robust fit of windows of poses to a subspace of clean ones) makes of the clip, and the
    network learns a correction to that. Why: on the rebuilt entries the subspace fill is
    far better than the line (``bench/hybrid_error_split.py``), and the pass-through is
    better than the subspace fit on the trusted ones, so the untrained network (head at
    zero) already starts from the better of both.

    The subspace is fitted on the training clips when the network trains (not tuned: its
    settings are the ``pca_*`` parameters, by default the values the blind protocol's tuner
    chose for ``pca-window`` on bandai-namco-1's validation clips) and travels in the
    checkpoint as buffers, so a checkpoint carries its whole method. Offline only.
    Fitted state: ``net_`` and ``meta_``.
    """

    family = "hybrid-pca"
    architecture_keys = HybridMethod.architecture_keys + (
        "pca_window", "pca_hop", "pca_components", "pca_scale", "pca_ridge", "pca_keep", "pca_root")

    def __init__(self, layers: int = 1, hidden: int = 256, *, bidirectional: bool = True,
                 pca_window: int = 12, pca_hop: int = 6, pca_components: int = 96, pca_scale: float = 0.03,
                 pca_ridge: float = 0.001, pca_keep: float = 0.02, pca_root: float = 0.02,
                 iterations: int = 20_000, batch: int = 32, lr: float = 0.002, lr_decay: float = 0.5,
                 lr_step: int = 5_000, window: int = 60, clip_grad: Optional[float] = 1.0,
                 vel_weight: float = 0.0, std_floor: float = 0.01, seed: Optional[int] = None,
                 val_every: int = 500, checkpoint_every: int = 500, device: str = "auto",
                 checkpoint: Optional[str] = None, progress: bool = True, threads: Optional[int] = None,
                 precision: str = "auto", loss: str = "eq4"):
        super().__init__(layers, hidden, bidirectional=bidirectional, iterations=iterations, batch=batch, lr=lr,
                         lr_decay=lr_decay, lr_step=lr_step, window=window, clip_grad=clip_grad,
                         vel_weight=vel_weight, std_floor=std_floor, seed=seed, val_every=val_every,
                         checkpoint_every=checkpoint_every, device=device, checkpoint=checkpoint,
                         progress=progress, threads=threads, precision=precision, loss=loss)
        self.pca_window, self.pca_hop, self.pca_components = pca_window, pca_hop, pca_components
        self.pca_scale, self.pca_ridge, self.pca_keep, self.pca_root = pca_scale, pca_ridge, pca_keep, pca_root

    @classmethod
    def conformance_params(cls) -> Dict[str, Any]:
        return {**super().conformance_params(), "pca_window": 4, "pca_hop": 2, "pca_components": 8}

    def _validate(self) -> None:
        if not self.bidirectional:
            raise MocapbenchError(f"{type(self).__name__}: pca-window reads later frames; the network must be "
                                  f"bidirectional (offline)")
        super()._validate()
        self._subspace_method()._check_params()

    @staticmethod
    def describe(arch: Dict[str, Any]) -> str:
        return f"offline {arch.get('layers')}x{arch.get('hidden')} hybrid GRU on a pca-window fill"

    def _subspace_method(self):
        return PCAWindowDenoiser(window=self.pca_window, hop=self.pca_hop, n_components=self.pca_components,
                                 scale=self.pca_scale, ridge=self.pca_ridge, keep_threshold=self.pca_keep,
                                 root_threshold=self.pca_root)

    def train_model(self, train, validation=(), **kwargs) -> "HybridPCAMethod":
        """As :meth:`HybridMethod.train_model`, the subspace fitted on the training clips first."""
        train = list(train)
        self._validate()
        self._subspace_fit = self._subspace_method().fit(train) if train else None
        try:
            return super().train_model(train, validation, **kwargs)
        finally:
            del self._subspace_fit  # not fitted state: the network's buffers keep it

    def _build(self, n_joints: int, seed: int):
        torch = _torch()

        from ._hybrid_model import HybridNet  # imports torch (the learned extra)

        units = int(self.pca_window) * (n_joints - 1)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            net = HybridNet(n_joints, self.hidden, self.layers, bidirectional=True,
                            subspace=(int(self.pca_components), units))
        fitted = getattr(self, "_subspace_fit", None)
        if fitted is not None:
            with torch.no_grad():
                for key, value in fitted.fitted_state().items():
                    getattr(net, f"fill_{key}").copy_(torch.as_tensor(value, dtype=torch.float64))
        detect_on = getattr(self, "_detect_on", None)
        net.attach_estimator(_SubspaceEstimate(self._subspace_method(), net))
        return net.attach(*detect_on) if detect_on is not None else net

    def _prior(self, net, x, mask, skeleton, fps) -> np.ndarray:
        if net._estimator is None:  # a network rebuilt from its arguments and state (the fit cache)
            net.attach_estimator(_SubspaceEstimate(self._subspace_method(), net))
        return net._estimator(x, mask, skeleton, fps)


class _SubspaceEstimate:
    """``pca-window``'s estimate from the network's ``fill_*`` buffers, restored on first use
    (after a checkpoint's weights are loaded) for each skeleton it meets."""

    def __init__(self, method, net):
        self.method, self.net, self._for = method, net, None

    def __call__(self, x, mask, skeleton, fps) -> np.ndarray:
        key = skeleton.fingerprint()
        if self._for != key:
            self.method.restore(self.net.fill_state(), skeleton)
            self._for = key
        return self.method.denoise(x, mask, skeleton, fps)


register_method("hybrid-causal", layers=1, hidden=256, bidirectional=False)(HybridMethod)
register_method("hybrid-causal-log", layers=1, hidden=256, bidirectional=False, loss="log")(HybridMethod)
register_method("hybrid", layers=1, hidden=256, bidirectional=True)(HybridMethod)
register_method("hybrid-pca", layers=1, hidden=256, bidirectional=True)(HybridPCAMethod)
register_method("hybrid-pca-log", layers=1, hidden=256, bidirectional=True, loss="log")(HybridPCAMethod)
