"""SmoothNet denoisers (Zeng et al., "SmoothNet: A Plug-and-Play Network for Refining Human
Poses in Videos", ECCV 2022): a residual MLP over the time axis of a window, the temporal
refiner the pose-estimation field compares smoothers against.

Registered names, for window sizes 8, 16, 32 and 64 frames:

- ``smoothnet-causal-{W}``: the window ends at the current frame; causal (streams with a
  delay of zero frames: the output at frame t sees frames t-W+1 .. t);
- ``smoothnet-{W}``: the window is centred, every frame is the average of the W window
  estimates that cover it; offline.

The network (:mod:`mocapbench.methods._smoothnet_model`) treats every coordinate of every joint
as one channel through the same MLP, with the observation mask as extra inputs. Training
reuses the GRU's pipeline (:mod:`mocapbench.methods._gru_train`: window sampler, on-the-fly
corruption by the shared noise generator, eq. 4 loss, Adam with a stepped learning rate,
validation on whole clips, checkpoints that resume exactly, Ctrl-C saving); checkpoints are
data (:mod:`mocapbench.methods._checkpoint`) and carry the architecture they were trained
with. The default training noise is ``train-mix``, the mixture of every noise scenario and
severity the blind protocol trains on (``mixed`` where that model is not registered).

Defaults follow the paper's network (hidden 512, residual blocks of 256, 3 blocks, Adam at
lr 0.001) without its dropout (0.5): dropout draws from torch's global generator, which the
checkpoints do not record, so with ``dropout > 0`` neither two runs of one seed nor an
interrupted and resumed run end with the same weights; at 0 both do. Validation runs every
2,000 iterations: serving a whole clip costs one window per frame, and validating every 500
took a measured share of the training time (bench/test_bench_train.py). ``threads`` sets
torch's threads while training (recorded in the checkpoint; on a shared CPU one thread beat
two, same file). Every one is an ``__init__`` parameter. Timings and trained budgets live in bench/ (``test_bench_train.py``
and the checkpoints' records), not here.

Torch is imported lazily (the ``learned`` extra), as for the GRUs.
"""

from __future__ import annotations

from typing import Any, Dict, Optional

import numpy as np

from mocapbench.errors import MocapbenchError
from mocapbench.noise import NOISE

from .base import register_method
from .gru import GRUMethod, _torch

WINDOWS = (8, 16, 32, 64)


def window_scale(clips, window: int, floor: float) -> np.ndarray:
    """Per coordinate (3J,): the RMS distance of a frame from the mean of the ``window``
    frames ending at it, over every such stretch of the training clips, floored at ``floor``
    metres: how far a coordinate strays within a window, the unit of SmoothNet's input."""
    sums, count = 0.0, 0
    for clip in clips:
        p = clip.positions.reshape(clip.n_frames, -1).astype(np.float64)
        if len(p) < window:
            continue
        cs = np.concatenate([np.zeros((1, p.shape[1])), np.cumsum(p, axis=0)])
        mean = (cs[window:] - cs[:-window]) / window  # (T - window + 1, 3J): windows ending at t
        dev = p[window - 1:] - mean
        sums = sums + np.square(dev).sum(axis=0)
        count += len(dev)
    if not count:
        raise MocapbenchError(f"no training clip has {window} frames; lower window")
    return np.maximum(np.sqrt(sums / count), floor)


class SmoothNetMethod(GRUMethod):
    """SmoothNet denoiser; see the module docstring. Fitted state: ``net_`` and ``meta_``."""

    family = "smoothnet"
    architecture_keys = ("window", "centred", "hidden", "res_hidden", "blocks", "mask_input")
    paper_iterations = None
    default_noise = "train-mix"

    def __init__(self, window: int = 32, *, centred: bool = True, hidden: int = 512,
                 res_hidden: int = 256, blocks: int = 3, dropout: float = 0.0, mask_input: bool = True,
                 iterations: int = 20_000, batch: int = 64, lr: float = 0.001, lr_decay: float = 0.5,
                 lr_step: int = 5_000, clip_grad: Optional[float] = 1.0, vel_weight: float = 0.0,
                 std_floor: float = 0.005, seed: Optional[int] = None, val_every: int = 2_000,
                 checkpoint_every: int = 500, device: str = "auto", checkpoint: Optional[str] = None,
                 progress: bool = True, threads: Optional[int] = None, precision: str = "auto",
                 loss: str = "eq4"):
        self.window, self.centred, self.hidden = window, centred, hidden
        self.res_hidden, self.blocks, self.dropout, self.mask_input = res_hidden, blocks, dropout, mask_input
        self.iterations, self.batch, self.lr = iterations, batch, lr
        self.lr_decay, self.lr_step, self.clip_grad, self.vel_weight = lr_decay, lr_step, clip_grad, vel_weight
        self.std_floor, self.seed = std_floor, seed
        self.val_every, self.checkpoint_every = val_every, checkpoint_every
        self.device, self.checkpoint, self.progress = device, checkpoint, progress
        self.threads, self.precision, self.loss = threads, precision, loss

    @property
    def causal(self) -> bool:  # type: ignore[override]
        return not self.centred

    @classmethod
    def conformance_params(cls) -> Dict[str, Any]:
        """A network of a few units trained a few iterations: the pipeline, fast."""
        return {"hidden": 16, "res_hidden": 8, "blocks": 1, "iterations": 12, "batch": 8,
                "lr_step": 6, "val_every": 6, "checkpoint_every": 6, "device": "cpu", "progress": False}

    def training_noise(self, noise: Any = None) -> Any:
        """``noise``, or ``train-mix`` (``mixed`` where ``train-mix`` is not registered)."""
        if noise is not None:
            return noise
        return self.default_noise if self.default_noise in NOISE else "mixed"

    # -- configuration --------------------------------------------------------
    def _validate(self) -> None:
        bad = self._bad_training_values({"hidden": self.hidden, "res_hidden": self.res_hidden}, window_min=1)
        if isinstance(self.blocks, bool) or not isinstance(self.blocks, int) or self.blocks < 0:
            bad.append("blocks")
        if not 0 <= self.dropout < 1:
            bad.append("dropout")
        self._refuse(bad)

    @staticmethod
    def describe(arch: Dict[str, Any]) -> str:
        kind = "centred" if arch.get("centred") else "causal"
        return (f"{kind} {arch.get('window')}-frame SmoothNet {arch.get('hidden')}/{arch.get('res_hidden')}"
                f"x{arch.get('blocks')}" + (" (mask_input)" if arch.get("mask_input") else ""))

    # -- the network ------------------------------------------------------------
    def _normalisation(self, train):
        from . import _gru_train as tr  # imports torch (the learned extra)

        mean, _ = tr.normalisation(train, self.std_floor)
        return mean, window_scale(train, self.window, self.std_floor)

    def _sampler(self, train):
        from . import _gru_train as tr  # imports torch (the learned extra)

        return tr.WindowSampler(train, self.window)

    def _build(self, n_joints: int, seed: int):
        torch = _torch()

        from ._smoothnet_model import SmoothNet  # imports torch (the learned extra)

        with torch.random.fork_rng(devices=[]):  # seed the initial weights, leave global state alone
            torch.manual_seed(seed)
            return SmoothNet(n_joints, self.window, hidden=self.hidden, res_hidden=self.res_hidden,
                             blocks=self.blocks, dropout=self.dropout, causal=not self.centred,
                             mask_input=self.mask_input)

    def denoise(self, noisy, mask, skeleton, fps):
        torch = _torch()
        net, noisy, mask = self._denoise_inputs(noisy, mask, skeleton, fps)
        device = net.mean.device
        with torch.no_grad():
            x = torch.as_tensor(noisy, dtype=torch.float32, device=device)[None]
            est = net.whole_clip(x, torch.as_tensor(mask, device=device)[None])
        return est[0].double().cpu().numpy()

    def stream(self, skeleton=None, fps=None):
        """A :class:`~mocapbench.methods._smoothnet_model.Stream` (causal SmoothNets only):
        ``step(frame, mask)`` one frame at a time, equal to ``denoise`` frame by frame."""
        if self.centred:
            raise MocapbenchError(f"{type(self).__name__}: a centred window reads later frames, so it cannot "
                                  f"stream (use a smoothnet-causal-* model, or a look-ahead)")
        from ._smoothnet_model import Stream  # imports torch (the learned extra)

        net = self._fitted()
        if skeleton is not None:
            self._check_skeleton(skeleton, fps)
        return Stream(net, net.mean.device)


for _w in WINDOWS:
    register_method(f"smoothnet-causal-{_w}", window=_w, centred=False)(SmoothNetMethod)
    register_method(f"smoothnet-{_w}", window=_w, centred=True)(SmoothNetMethod)
