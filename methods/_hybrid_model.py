"""The hybrid network: a GRU that rebuilds only the joints the observation does not vouch for.

Per frame and joint the network is told three things besides positions: whether the joint is
observed (the mask), whether the shared outlier detector
(:func:`mocapbench.methods._robust.detect_outliers`) flags its observation, and how long ago
its last trusted observation was. A joint is *trusted* when it is observed and not flagged.
The positions it sees are the trusted ones, with every other entry *filled*: causally by the
joint's last trusted value (its training mean before there is one), offline by the straight
line between its trusted neighbours before and after (the one side's value where only one
exists). A flagged observation also goes in, as its offset from that fill, so that the
network can take back a false alarm. The GRU's output is a correction to the fill (the head
starts at zero, so the untrained network is the fill itself); the estimate is

    observed value      where the joint is trusted (passed through, exactly),
    fill + correction   everywhere else.

So a clean observation is never touched, and the loss (eq. 4 on the estimate) teaches the
network on the rebuilt entries only: the passed-through ones add a constant.

The detector is numpy and needs the skeleton and the frame rate: ``forward`` takes its flags
as an argument (``denoise`` and :class:`Stream` compute them, the latter one frame at a
time with :class:`~mocapbench.methods._robust.CausalDetector`), or, when none are given,
runs it on every clip of the batch with the skeleton :meth:`HybridNet.attach` gave (the
training loop's windows and validation clips). Causal networks use the causal detector and
the causal fill, so the estimate at frame t reads frames <= t only.

Imports torch (the ``learned`` extra): only load it from inside fit/denoise.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

from mocapbench._optional import require
from mocapbench.errors import MocapbenchError

from ._robust import CausalDetector, detect_outliers
from .base import check_frame

torch = require("torch", extra="learned", purpose="the learned methods")
nn = torch.nn

#: frames since the last trusted observation at which the age input saturates (1.0)
AGE_CAP = 30
#: a flagged observation's offset from its fill is clipped to this many units of the scale
DEV_CLIP = 10.0


def detector_flags(x: np.ndarray, mask: np.ndarray, skeleton, fps: float, causal: bool) -> np.ndarray:
    """(T, J) bool: observed entries of one clip x (T, J, 3) the shared detector distrusts."""
    x = np.where(mask[..., None], np.asarray(x, dtype=np.float64), 0.0)
    return mask & ~np.asarray(detect_outliers(x, mask, skeleton, fps, causal=causal), dtype=bool)


class HybridNet(nn.Module):
    """``subspace=(k, units)``: the fill is a classical estimate (``pca-window``'s, whose
    fitted state of ``k`` axes over ``units`` joint-frames travels in the ``fill_*`` buffers)
    instead of the line; ``forward`` takes it as ``prior``, or computes it with the estimator
    :meth:`attach_estimator` gave."""

    def __init__(self, n_joints: int, hidden: int, layers: int, *, bidirectional: bool = False,
                 subspace: Optional[Tuple[int, int]] = None):
        super().__init__()
        self.n_joints, self.hidden, self.layers, self.bidirectional = n_joints, hidden, layers, bidirectional
        self.causal = not bidirectional
        dim = 3 * n_joints
        # Normalisation travels with the weights (state_dict), so a checkpoint is self-contained.
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))
        # inputs: filled positions, flagged offsets (3J each), trusted, flagged, age (J each)
        self.gru = nn.GRU(2 * dim + 3 * n_joints, hidden, layers, batch_first=True, bidirectional=bidirectional)
        self.head = nn.Linear(hidden * (2 if bidirectional else 1), dim)
        with torch.no_grad():  # the untrained network returns the fill
            self.head.weight.zero_()
            self.head.bias.zero_()
        self._detect_on: Optional[Tuple[object, float]] = None
        self.subspace = subspace
        self._estimator = None  # numpy (x (T, J, 3), mask (T, J), skeleton, fps) -> (T, J, 3)
        if subspace is not None:
            k, units = subspace
            # float64: the classical stage computes in numpy exactly as the method alone does
            self.register_buffer("fill_basis", torch.zeros(k, 3 * units, dtype=torch.float64))
            self.register_buffer("fill_variance", torch.zeros(k, dtype=torch.float64))
            self.register_buffer("fill_ratio", torch.zeros(k, dtype=torch.float64))
            self.register_buffer("fill_mean", torch.zeros(units, 3, dtype=torch.float64))

    def set_normalisation(self, mean: np.ndarray, std: np.ndarray) -> None:
        self.mean.copy_(torch.as_tensor(mean, dtype=self.mean.dtype))
        self.std.copy_(torch.as_tensor(std, dtype=self.std.dtype))

    def attach(self, skeleton, fps: float) -> "HybridNet":
        """The skeleton and rate the detector runs with when ``forward`` is given no flags."""
        self._detect_on = (skeleton, float(fps))
        return self

    def attach_estimator(self, estimator) -> "HybridNet":
        """The classical estimate of a subspace fill: ``estimator(x, mask, skeleton, fps)``."""
        self._estimator = estimator
        return self

    def fill_state(self):
        """The ``fill_*`` buffers as numpy arrays (``basis``, ``variance``, ``ratio``, ``mean``)."""
        return {k: getattr(self, f"fill_{k}").detach().cpu().numpy() for k in ("basis", "variance", "ratio", "mean")}

    def priors(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(B, T, J, 3) classical estimates of every clip of a batch (numpy, one call per clip)."""
        if self._estimator is None or self._detect_on is None:
            raise MocapbenchError("a subspace-filled hybrid needs its estimate, or attach() and attach_estimator()")
        skeleton, fps = self._detect_on
        xs, ms = x.detach().cpu().double().numpy(), mask.detach().cpu().numpy()
        out = np.stack([self._estimator(xi, mi, skeleton, fps) for xi, mi in zip(xs, ms)])
        return torch.as_tensor(out, dtype=x.dtype, device=x.device)

    def flags(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(B, T, J) bool detector flags of every clip of a batch (numpy, one call per clip)."""
        if self._detect_on is None:
            raise MocapbenchError("the hybrid network needs the detector's flags, or attach(skeleton, fps)")
        skeleton, fps = self._detect_on
        xs, ms = x.detach().cpu().double().numpy(), mask.detach().cpu().numpy()
        out = np.stack([detector_flags(xi, mi, skeleton, fps, self.causal) for xi, mi in zip(xs, ms)])
        return torch.as_tensor(out, device=x.device)

    # -- the fill ---------------------------------------------------------------
    def fill(self, x: torch.Tensor, trusted: torch.Tensor,
             prior: Optional[torch.Tensor] = None) -> Tuple[torch.Tensor, torch.Tensor]:
        """(filled (B, T, J, 3), age (B, T, J) in [0, 1]) from x and its trusted entries
        (B, T, J): see the module docstring; with ``prior`` (a subspace fill) the untrusted
        entries take it instead of the line."""
        b, t, j, _ = x.shape
        idx = torch.arange(t, device=x.device).view(1, t, 1).expand(b, t, j)
        prev = torch.where(trusted, idx, torch.full_like(idx, -1)).cummax(dim=1).values
        has_prev = prev >= 0
        at_prev = torch.gather(x, 1, prev.clamp(min=0).unsqueeze(-1).expand(b, t, j, 3))
        mean = self.mean.reshape(j, 3).to(x.dtype)
        cap = torch.full_like(idx, AGE_CAP)
        if self.causal:
            filled = torch.where(has_prev.unsqueeze(-1), at_prev, mean)
            age = torch.where(has_prev, idx - prev, cap)
        else:
            nxt = torch.where(trusted, idx, torch.full_like(idx, t)).flip(1).cummin(dim=1).values.flip(1)
            has_next = nxt < t
            at_next = torch.gather(x, 1, nxt.clamp(max=t - 1).unsqueeze(-1).expand(b, t, j, 3))
            w = ((idx - prev).to(x.dtype) / (nxt - prev).clamp(min=1).to(x.dtype)).unsqueeze(-1)
            line = at_prev + (at_next - at_prev) * w
            one_side = torch.where(has_prev.unsqueeze(-1), at_prev, torch.where(has_next.unsqueeze(-1), at_next, mean))
            filled = torch.where((has_prev & has_next).unsqueeze(-1), line, one_side)
            if prior is not None:
                filled = torch.where(trusted.unsqueeze(-1), x, prior)
            age = torch.minimum(torch.where(has_prev, idx - prev, cap), torch.where(has_next, nxt - idx, cap))
        return filled, age.clamp(max=AGE_CAP).to(x.dtype) / AGE_CAP

    # -- the network --------------------------------------------------------------
    def core(self, x, filled, age, trusted, flagged, h=None):
        """The estimate (B, T, J, 3) from the fill and the flags, and the final hidden state;
        ``x`` (zeros where unobserved) enters only at flagged entries."""
        b, t, j, _ = x.shape
        std = self.std.reshape(j, 3)
        z = (filled - self.mean.reshape(j, 3)) / std
        dev = torch.where(flagged.unsqueeze(-1), ((x - filled) / std).clamp(-DEV_CLIP, DEV_CLIP),
                          torch.zeros((), dtype=x.dtype, device=x.device))
        inp = torch.cat([z.reshape(b, t, 3 * j), dev.reshape(b, t, 3 * j), trusted.to(x.dtype),
                         flagged.to(x.dtype), age], dim=-1)
        y, h = self.gru(inp, h)
        est = filled + self.head(y).reshape(b, t, j, 3) * std
        return torch.where(trusted.unsqueeze(-1), x, est), h

    def forward(self, x: torch.Tensor, mask: torch.Tensor, h: Optional[torch.Tensor] = None,
                flags: Optional[torch.Tensor] = None,
                prior: Optional[torch.Tensor] = None) -> Tuple[torch.Tensor, None, torch.Tensor]:
        """x (B, T, J, 3) metres, mask (B, T, J) bool, flags (B, T, J) bool or None (then the
        detector runs), prior (B, T, J, 3): a subspace fill's estimate, or None (then it is
        computed, for a network with a subspace) -> (estimate (B, T, J, 3), None, final
        hidden state)."""
        x = torch.where(mask.unsqueeze(-1), x, torch.zeros((), dtype=x.dtype, device=x.device))
        flagged = mask & (self.flags(x, mask) if flags is None else flags.to(torch.bool))
        trusted = mask & ~flagged
        if self.subspace is not None and prior is None:
            prior = self.priors(x, mask)
        filled, age = self.fill(x, trusted, prior)
        est, h = self.core(x, filled, age, trusted, flagged, h)
        return est, None, h

    def whole_clip(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self(x, mask)[0]


class Stream:
    """Frame-by-frame inference of a causal hybrid: the causal detector stepped, the fill's
    last trusted value and age carried per joint, the GRU's hidden state carried. ``step``
    equals row t of the method's ``denoise`` on the frames stepped so far."""

    def __init__(self, net: HybridNet, skeleton, fps: float, device):
        if not net.causal:
            raise MocapbenchError("an offline hybrid reads later frames: it cannot stream")
        self.net, self.device = net.eval(), device
        self.detector = CausalDetector(skeleton, fps)
        self.reset()

    def reset(self) -> None:
        j = self.net.n_joints
        self.detector.reset()
        self.h = None
        self.last = self.net.mean.detach().reshape(1, 1, j, 3).to(self.device).clone()
        self.seen = torch.zeros((1, 1, j), dtype=torch.bool, device=self.device)
        self.since = torch.zeros((1, 1, j), dtype=torch.long, device=self.device)

    @torch.no_grad()
    def step(self, frame, mask=None) -> np.ndarray:
        j = self.net.n_joints
        if mask is None:
            mask = np.ones(j, dtype=bool)
        frame, mask = check_frame(frame, mask, j)
        frame = np.where(mask[:, None], frame, 0.0)
        trusted_np = self.detector.step(frame, mask)
        flagged_np = mask & ~trusted_np
        x = torch.as_tensor(frame, dtype=torch.float32, device=self.device).reshape(1, 1, j, 3)
        trusted = torch.as_tensor(trusted_np, device=self.device).reshape(1, 1, j)
        flagged = torch.as_tensor(flagged_np, device=self.device).reshape(1, 1, j)
        self.since = torch.where(trusted, torch.zeros_like(self.since), self.since + 1)
        self.last = torch.where(trusted.unsqueeze(-1), x, self.last)
        self.seen = self.seen | trusted
        age = torch.where(self.seen, self.since.clamp(max=AGE_CAP), torch.full_like(self.since, AGE_CAP))
        est, self.h = self.net.core(x, self.last, age.to(x.dtype) / AGE_CAP, trusted, flagged, self.h)
        return np.where(trusted_np[:, None], frame, est[0, 0].double().cpu().numpy())


__all__ = ["AGE_CAP", "HybridNet", "Stream", "detector_flags"]
