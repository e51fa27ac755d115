"""The GRU denoiser network of the thesis, its variants, and frame-by-frame streaming.

At each frame the pose vector (3J values in the benchmark representation) is normalised by
per-coordinate training statistics, passed through a stack of GRU layers and mapped back to
3J values by a linear layer; the output sequence estimates the clean sequence.

Unobserved entries (mask False) are replaced by zeros before anything else, as the thesis's
data has them, so the network never sees values the mask says carry no information.

Variants (constructor flags):

- ``mask_input``: the (T, J) mask goes in as J extra input channels.
- ``bidirectional``: a bidirectional GRU (offline; no streaming).
- ``gated``: besides the correction, a per-joint head predicts the probability ``p`` that
  the observation is corrupted; the estimate is ``observation + p * correction``, so an
  observation judged clean (p -> 0) passes through untouched. An unobserved joint is
  corrupted by definition (p = 1), and its observation is taken as the training mean.

Imports torch (the ``learned`` extra): only load it from inside fit/denoise.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

from mocapbench._optional import require
from mocapbench.errors import InputError, MocapbenchError

torch = require("torch", extra="learned", purpose="the learned methods")
nn = torch.nn


class GRUDenoiser(nn.Module):
    def __init__(self, n_joints: int, hidden: int, layers: int, *, bidirectional: bool = False,
                 gated: bool = False, mask_input: bool = False):
        super().__init__()
        self.n_joints, self.gated, self.mask_input = n_joints, gated, mask_input
        self.bidirectional = bidirectional
        dim = 3 * n_joints
        # Normalisation travels with the weights (state_dict), so a checkpoint is self-contained.
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))
        self.gru = nn.GRU(dim + (n_joints if mask_input else 0), hidden, layers,
                          batch_first=True, bidirectional=bidirectional)
        width = hidden * (2 if bidirectional else 1)
        self.head = nn.Linear(width, dim)
        self.gate = nn.Linear(width, n_joints) if gated else None

    def set_normalisation(self, mean: np.ndarray, std: np.ndarray) -> None:
        self.mean.copy_(torch.as_tensor(mean, dtype=self.mean.dtype))
        self.std.copy_(torch.as_tensor(std, dtype=self.std.dtype))

    def forward(self, x: torch.Tensor, mask: torch.Tensor, h: Optional[torch.Tensor] = None
                ) -> Tuple[torch.Tensor, Optional[torch.Tensor], torch.Tensor]:
        """x (B, T, J, 3) metres, mask (B, T, J) bool -> (estimate (B, T, J, 3),
        gate logits (B, T, J) or None, final hidden state)."""
        b, t, j, _ = x.shape
        observed = mask.unsqueeze(-1)
        x = torch.where(observed, x, torch.zeros((), dtype=x.dtype, device=x.device))
        z = (x.reshape(b, t, 3 * j) - self.mean) / self.std
        if self.mask_input:
            z = torch.cat([z, mask.to(z.dtype)], dim=-1)
        y, h = self.gru(z, h)
        correction = self.head(y) * self.std  # back to metres
        if self.gate is None:
            return (correction + self.mean).reshape(b, t, j, 3), None, h
        logits = self.gate(y)
        p = torch.where(mask, torch.sigmoid(logits), torch.ones((), dtype=logits.dtype, device=logits.device))
        base = torch.where(observed, x, self.mean.reshape(j, 3))
        return base + p.unsqueeze(-1) * correction.reshape(b, t, j, 3), logits, h

    def whole_clip(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The estimate of whole clips (B, T, J, 3), as ``denoise`` serves them: one run
        from a zero hidden state."""
        return self(x, mask)[0]


class Stream:
    """Frame-by-frame inference with the hidden state carried, as a live system runs it.

    ``step(frame (J, 3), mask (J,))`` returns the estimate (J, 3) of that frame, which depends
    on it and the frames stepped before; ``reset()`` starts a new clip.
    """

    def __init__(self, net: GRUDenoiser, device: torch.device):
        if net.bidirectional:
            raise MocapbenchError("a bidirectional GRU needs the whole clip: it cannot stream")
        self.net, self.device = net.eval(), device
        self.h: Optional[torch.Tensor] = None
        j = net.n_joints
        # One pair of input buffers reused every frame keeps the per-frame cost to the network.
        self._x = torch.zeros((1, 1, j, 3), dtype=torch.float32)
        self._m = torch.zeros((1, 1, j), dtype=torch.bool)

    def reset(self) -> None:
        self.h = None

    @torch.no_grad()
    def step(self, frame, mask=None) -> np.ndarray:
        j = self.net.n_joints
        frame = np.asarray(frame, dtype=np.float32)
        if frame.shape != (j, 3):
            raise InputError(f"a frame must have shape ({j}, 3), got {frame.shape}")
        self._x[0, 0] = torch.from_numpy(frame)
        self._m[0, 0] = True if mask is None else torch.from_numpy(np.asarray(mask, dtype=bool).reshape(j))
        est, _, self.h = self.net(self._x.to(self.device), self._m.to(self.device), self.h)
        return est[0, 0].double().cpu().numpy()
