"""The SmoothNet network (Zeng et al., ECCV 2022): a residual MLP over the time axis of a window.

Every coordinate of every joint is a channel, and every channel goes through the same MLP:
its ``window`` values (and, with ``mask_input``, its window of observation flags) are mapped
by a linear layer to ``hidden`` units, through ``blocks`` residual blocks (linear to
``res_hidden``, LeakyReLU, dropout, linear back, LeakyReLU, dropout, plus the block's input),
and by a last linear layer to the estimate. So the network learns a temporal filter, shared
by all joints, that adapts to the signal it sees.

Beyond the paper, so that one network serves every joint of every clip:

- each window of a channel is centred on the mean of its observed values and divided by a
  per-coordinate scale (how far a coordinate strays from its window mean in the training
  clips); the output is a residual added to the centred input and mapped back to metres. A
  window with no observed value of a channel is centred on the channel's last observation
  at or before the frame the window serves (offline: before, else after), so a long gap holds
  the last known position rather than falling back to the training mean (which it takes only
  when the clip has no such observation, and which a training window, drawn without its
  clip around it, always takes);
- unobserved values (mask False) enter as the centre, and their flags as extra inputs.

Two kinds of window. ``causal``: the window ends at the current frame and the network
estimates that last frame only, so the output at frame t sees frames t-window+1 .. t (the
clip's first frame stands in for frames before it). Offline: the network estimates the whole
window, every window position is served, and each frame is the average of the ``window``
estimates that cover it (the clip's first and last frames stand in beyond its ends), as in
the paper.

Imports torch (the ``learned`` extra): only load it from inside fit/denoise.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

from mocapbench._optional import require
from mocapbench.errors import InputError, MocapbenchError

torch = require("torch", extra="learned", purpose="the learned methods")
nn = torch.nn

#: windows per forward pass when serving a whole clip (bounds the memory of long clips)
CHUNK = 256


class _Block(nn.Module):
    def __init__(self, hidden: int, res_hidden: int, dropout: float):
        super().__init__()
        self.body = nn.Sequential(nn.Linear(hidden, res_hidden), nn.LeakyReLU(0.2), nn.Dropout(dropout),
                                  nn.Linear(res_hidden, hidden), nn.LeakyReLU(0.2), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class SmoothNet(nn.Module):
    def __init__(self, n_joints: int, window: int, *, hidden: int = 512, res_hidden: int = 256,
                 blocks: int = 3, dropout: float = 0.0, causal: bool = True, mask_input: bool = True):
        super().__init__()
        self.n_joints, self.window, self.causal, self.mask_input = n_joints, window, causal, mask_input
        self.out_frames = 1 if causal else window
        dim = 3 * n_joints
        # Normalisation travels with the weights (state_dict), so a checkpoint is self-contained.
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))
        self.encoder = nn.Sequential(nn.Linear(window * (2 if mask_input else 1), hidden), nn.LeakyReLU(0.2))
        self.blocks = nn.Sequential(*[_Block(hidden, res_hidden, dropout) for _ in range(blocks)])
        self.decoder = nn.Linear(hidden, self.out_frames)

    def set_normalisation(self, mean: np.ndarray, scale: np.ndarray) -> None:
        """``mean`` (3J,): the stand-in of a channel with no observed value in a window;
        ``scale`` (3J,): the metres one unit of the network's input means."""
        self.mean.copy_(torch.as_tensor(mean, dtype=self.mean.dtype))
        self.std.copy_(torch.as_tensor(scale, dtype=self.std.dtype))

    def forward(self, x: torch.Tensor, mask: torch.Tensor, h: Optional[torch.Tensor] = None,
                fallback: Optional[torch.Tensor] = None) -> Tuple[torch.Tensor, None, None]:
        """x (B, window, J, 3) metres, mask (B, window, J) bool -> (estimate (B, out_frames,
        J, 3) of the window's last ``out_frames`` frames, None, None); ``h`` is accepted, and
        ignored, so that the GRU's training loop drives this network unchanged. ``fallback``
        (B, J, 3): the centre of a channel with no observed value in its window (default:
        the training mean)."""
        b, t, j, _ = x.shape
        if t != self.window:
            raise ValueError(f"SmoothNet takes {self.window}-frame windows, got {t}")
        observed = mask.unsqueeze(-1).expand(b, t, j, 3)
        weight = observed.to(x.dtype)
        x0 = torch.where(observed, x, torch.zeros((), dtype=x.dtype, device=x.device))
        count = weight.sum(dim=1)  # (B, J, 3)
        if fallback is None:
            fallback = self.mean.reshape(j, 3).expand(b, j, 3)
        centre = torch.where(count > 0, x0.sum(dim=1) / count.clamp(min=1.0), fallback)
        std = self.std.reshape(j, 3)
        z = torch.where(observed, (x0 - centre.unsqueeze(1)) / std, torch.zeros((), dtype=x.dtype, device=x.device))
        z = z.permute(0, 2, 3, 1).reshape(b * j * 3, t)  # one row per channel, time along it
        inp = torch.cat([z, weight.permute(0, 2, 3, 1).reshape(b * j * 3, t)], dim=-1) if self.mask_input else z
        out = z[:, t - self.out_frames:] + self.decoder(self.blocks(self.encoder(inp)))
        out = out.reshape(b, j, 3, self.out_frames).permute(0, 3, 1, 2)
        return out * std + centre.unsqueeze(1), None, None

    def whole_clip(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The estimate of whole clips x (B, T, J, 3), mask (B, T, J) -> (B, T, J, 3), every
        frame from the windows the module docstring describes."""
        b, t, j, _ = x.shape
        w = self.window
        after = 0 if self.causal else w - 1
        idx = torch.clamp(torch.arange(-(w - 1), t + after, device=x.device), 0, t - 1)  # edge padding
        xp, mp = x[:, idx], mask[:, idx]
        n = xp.shape[1] - w + 1  # window positions
        xw = xp.unfold(1, w, 1).permute(0, 1, 4, 2, 3).reshape(b * n, w, j, 3)
        mw = mp.unfold(1, w, 1).permute(0, 1, 3, 2).reshape(b * n, w, j)
        # the frame each window serves: its last (causal) or its centre (offline), in the clip
        served = torch.clamp(torch.arange(n, device=x.device) + (0 if self.causal else w // 2 - (w - 1)), 0, t - 1)
        fw = self._held(x, mask)[:, served].reshape(b * n, j, 3)
        est = torch.cat([self(xw[i:i + CHUNK], mw[i:i + CHUNK], fallback=fw[i:i + CHUNK])[0]
                         for i in range(0, b * n, CHUNK)])
        if self.causal:
            return est.reshape(b, t, j, 3)
        # Offline: window i estimates padded frames i .. i+w-1; each clip frame has w estimates.
        est = est.reshape(b, n, w, j * 3)
        target = (torch.arange(n, device=x.device)[:, None] + torch.arange(w, device=x.device)).reshape(-1)
        sums = torch.zeros((b, n + w - 1, j * 3), dtype=est.dtype, device=est.device)
        sums.index_add_(1, target, est.reshape(b, n * w, j * 3))
        return (sums[:, w - 1:w - 1 + t] / w).reshape(b, t, j, 3)

    def _held(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(B, T, J, 3): at each frame, each joint's last observed value at or before it (offline,
        failing that, its first one after); the training mean where there is none."""
        b, t, j, _ = x.shape
        idx = torch.arange(t, device=x.device).view(1, t, 1).expand(b, t, j)
        src = torch.where(mask, idx, torch.full_like(idx, -1)).cummax(dim=1).values
        if not self.causal:
            after = torch.where(mask, idx, torch.full_like(idx, t)).flip(1).cummin(dim=1).values.flip(1)
            src = torch.where(src >= 0, src, torch.where(after < t, after, torch.full_like(after, -1)))
        held = torch.gather(x, 1, src.clamp(min=0).unsqueeze(-1).expand(b, t, j, 3))
        return torch.where((src >= 0).unsqueeze(-1), held, self.mean.reshape(j, 3))


class Stream:
    """A causal SmoothNet frame by frame, as a live system runs it: ``step(frame (J, 3), mask
    (J,))`` returns the estimate (J, 3) of that frame, equal to that frame of
    :meth:`SmoothNet.whole_clip` on the frames stepped so far; ``reset()`` starts a new clip.

    The last ``window`` frames and their flags sit in a ring buffer written twice (slots ``k``
    and ``k + window``), so the window ending at the current frame is always one contiguous
    slice, in time order, with no copy. The first frame fills the whole buffer: before
    ``window`` frames have come, the window is padded with the first frame, as the whole
    clip's edge padding does. Each joint's last observed value is carried, the centre of a
    channel with no observation in its window (the training mean before its first one).

    The network runs on ``threads`` torch threads (default 1; torch's own setting is restored
    after each frame): one window's products are too small to gain from more, and on a loaded
    CPU a frame's pass then waits on the threads' barrier (tens of milliseconds where one
    thread takes about one: see bench/live_latency.py).
    """

    def __init__(self, net: SmoothNet, device, threads: int = 1):
        if not net.causal:
            raise MocapbenchError("a centred SmoothNet estimates each frame from later frames too: it cannot stream")
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise InputError(f"threads must be a positive number of torch threads, got {threads!r}")
        self.net, self.device, self.threads = net.eval(), device, threads
        j, w = net.n_joints, net.window
        self._x = torch.zeros((2 * w, j, 3), dtype=torch.float32, device=device)
        self._m = torch.zeros((2 * w, j), dtype=torch.bool, device=device)
        self.reset()

    def reset(self) -> None:
        self.t = 0
        self._held = self.net.mean.reshape(self.net.n_joints, 3).detach().clone().to(self.device)

    @torch.no_grad()
    def step(self, frame, mask=None) -> np.ndarray:
        j, w = self.net.n_joints, self.net.window
        x = np.asarray(frame, dtype=np.float32)
        if x.shape != (j, 3):
            raise InputError(f"a frame must have shape ({j}, 3), got {x.shape}")
        m = np.ones(j, bool) if mask is None else np.asarray(mask, dtype=bool)
        if m.shape != (j,):
            raise InputError(f"a mask must have shape ({j},), got {m.shape}")
        xt = torch.from_numpy(x).to(self.device)
        mt = torch.from_numpy(m).to(self.device)
        k = self.t % w
        if self.t == 0:  # edge padding: the first frame stands in for the frames before it
            self._x[:] = xt
            self._m[:] = mt
        else:
            self._x[k] = self._x[k + w] = xt
            self._m[k] = self._m[k + w] = mt
        self._held = torch.where(mt.unsqueeze(-1), xt, self._held)
        self.t += 1
        before = torch.get_num_threads()
        if before != self.threads:
            torch.set_num_threads(self.threads)
        try:
            est, _, _ = self.net(self._x[None, k + 1:k + 1 + w], self._m[None, k + 1:k + 1 + w],
                                 fallback=self._held[None])
        finally:
            if before != self.threads:
                torch.set_num_threads(before)
        return est[0, 0].double().cpu().numpy()
