"""Training of the GRU denoisers (thesis, chapter 4).

Each iteration draws ``batch`` windows of ``window`` frames uniformly from all windows of
the training clips, corrupts them on the fly with the shared noise generator (its vectorized
``batch`` call when it has one: rotation and mirroring augmentation reach clean and noisy
alike, so ``sample.clean`` is the target), and takes one Adam step on the loss of eq. 4:
squared error summed over the 3J coordinates, averaged over frames, back-propagated
through time (``loss="log"``: the mean over windows of the log of each window's eq. 4,
:func:`estimate_loss`). The learning rate is ``lr * lr_decay ** (iteration // lr_step)``, computed
from the iteration count so that a resumed run follows the same schedule.

Every window starts from a zero hidden state, while ``denoise`` runs a whole clip, hundreds
of frames, from one zero state; two options close that gap (beyond the thesis, off by
default): ``stateful`` (:class:`ClipSampler`: truncated back-propagation through time along
whole clips, the hidden state carried from one window of a clip to the next) and
``h0_std`` (windows start from a random hidden state, so the network learns not to lean on
its initial state). ``vel_weight`` adds eq. 4 on frame-to-frame differences to the loss.

One numpy generator drives window choice and noise; its state goes into every checkpoint
(with a stateful run's lanes and carried hidden state), so a run interrupted and resumed
ends with the same weights as an uninterrupted one.
Validation clips are corrupted once, up front, from their own seed and never touch that
generator; the validation loss is eq. 4 over whole clips, as ``denoise`` serves them.

Mixed precision (:func:`resolve_precision`): on a CUDA GPU the forward pass and loss run under
``torch.autocast`` by default, in bfloat16 where the GPU has it and float16 (with a gradient
scaler, whose state the checkpoint keeps) where not; weights, optimizer state, validation
and inference stay float32. On the CPU training is float32 unless asked otherwise.

Imports torch (the ``learned`` extra): only load it from inside fit.
"""

from __future__ import annotations

import math
import platform
import signal
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
from tqdm.auto import tqdm

from mocapbench._optional import require
from mocapbench.errors import MocapbenchError
from mocapbench.noise import NoisySample, sample_rng

from .gru import PRECISIONS

torch = require("torch", extra="learned", purpose="the learned methods")
F = torch.nn.functional


@dataclass
class TrainConfig:
    """The schedule and loss settings (defaults live in one place: GRUMethod's __init__)."""

    iterations: int
    batch: int
    lr: float
    lr_decay: float
    lr_step: int
    window: int
    clip_grad: Optional[float]
    val_every: int
    checkpoint_every: int
    bce_weight: float = 0.0  # the gated GRU's; a network without a gate ignores it
    corrupt_tol: float = 0.0
    stateful: bool = False
    h0_std: float = 0.0
    vel_weight: float = 0.0
    loss: str = "eq4"

    def lr_at(self, iteration: int) -> float:
        return self.lr * self.lr_decay ** (iteration // self.lr_step)


@dataclass
class TrainState:
    """What a resumed run needs besides weights and optimizer: where it stopped."""

    iteration: int = 0
    wall_time_s: float = 0.0
    history: List[Dict[str, Any]] = field(default_factory=list)
    rng_state: Optional[Dict[str, Any]] = None
    running: float = 0.0  # training loss summed since the last history entry
    n_running: int = 0
    lanes: Optional[Dict[str, Any]] = None  # a stateful sampler's lanes (plain data)
    hidden: Optional[torch.Tensor] = None  # the hidden state those lanes carry
    scaler: Optional[Dict[str, Any]] = None  # a float16 run's gradient scaler (plain numbers)


@contextmanager
def torch_threads(n: Optional[int]):
    """torch's intra-op threads set to ``n`` (None: left as they are) for the block. On a
    shared CPU fewer threads than cores train faster: bench/test_bench_train.py measures it."""
    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def resolve_device(spec: str = "auto") -> torch.device:
    if spec in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(spec)
    except RuntimeError as exc:
        raise MocapbenchError(f"unknown device {spec!r} ({exc}); use auto, cpu or cuda[:N]") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise MocapbenchError(f"device {spec!r} asked for, but this torch sees no CUDA GPU")
    return device


_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}


def resolve_precision(spec: str, device: torch.device) -> str:
    """``fp32``, ``bf16`` or ``fp16``: what ``spec`` means on ``device``. ``auto`` is mixed
    precision on CUDA (bf16 where the GPU supports it, else fp16) and fp32 elsewhere."""
    if spec not in PRECISIONS:
        raise MocapbenchError(f"unknown precision {spec!r}; use one of {', '.join(PRECISIONS)}")
    if spec != "auto":
        return spec
    if device.type != "cuda":
        return "fp32"
    return "bf16" if torch.cuda.is_bf16_supported() else "fp16"


class MixedPrecision:
    """The autocast context of the forward pass and the gradient scaler of one training run
    (both inert at fp32, so a float32 run is the plain loop)."""

    def __init__(self, precision: str, device, scaler_state: Optional[Dict[str, Any]] = None):
        device = torch.device(device)
        self.precision, self.device_type = precision, device.type
        self.dtype = _DTYPES.get(precision)
        # float16's narrow range needs loss scaling; bfloat16 has float32's range
        self.scaler = torch.amp.GradScaler(device.type, enabled=precision == "fp16")
        if scaler_state and self.scaler.is_enabled():
            self.scaler.load_state_dict(scaler_state)

    def autocast(self):
        return torch.autocast(self.device_type, dtype=self.dtype or torch.float32, enabled=self.dtype is not None)

    def state(self) -> Optional[Dict[str, Any]]:
        """The scaler's state as plain numbers (None when there is no scaler)."""
        return dict(self.scaler.state_dict()) if self.scaler.is_enabled() else None


def device_name(device: torch.device) -> str:
    """What the device is, in words: the GPU's model, or the CPU's."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    try:  # Linux names the model; platform only names the architecture
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "cpu"


def normalisation(clips: Sequence, std_floor: float) -> Tuple[np.ndarray, np.ndarray]:
    """Per-coordinate (3J,) mean and std over every frame of the training clips.

    The std is floored at ``std_floor`` metres: a coordinate that barely moves in training
    (a root that stays put) would otherwise blow its noise up by orders of magnitude."""
    frames = np.concatenate([c.positions for c in clips]).reshape(-1, 3 * clips[0].skeleton.n_joints)
    return frames.mean(axis=0), np.maximum(frames.std(axis=0), std_floor)


class WindowSampler:
    """Uniform draws over every ``window``-frame stretch of the training clips."""

    def __init__(self, clips: Sequence, window: int):
        usable = [c for c in clips if c.n_frames >= window]
        if not usable:
            longest = max(c.n_frames for c in clips)
            raise MocapbenchError(f"no training clip has {window} frames (the longest has {longest}); lower window")
        self.window = window
        self.frames = np.concatenate([c.positions for c in usable])
        lengths = np.array([c.n_frames for c in usable])
        counts = lengths - window + 1
        offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        self.starts = np.repeat(offsets, counts) + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))

    def draw(self, rng: np.random.Generator, batch: int) -> np.ndarray:
        first = self.starts[rng.integers(0, len(self.starts), size=batch)]
        return self.frames[first[:, None] + np.arange(self.window)]  # (B, W, J, 3)

    def batch(self, rng: np.random.Generator, batch: int, noise, skeleton, fps: float):
        """(corrupted windows, None): every window starts from a zero hidden state."""
        return corrupt_batch(noise, self.draw(rng, batch), skeleton, fps, rng), None


class ClipSampler:
    """Truncated back-propagation through time over whole clips, for stateful training.

    Each of ``batch`` lanes plays one training clip from its first frame, ``window`` frames
    per iteration, and the network's hidden state is carried from one window of a lane to
    the next (detached: gradients stop at window boundaries). So the network learns to run
    as ``denoise`` runs it: from a zero state at frame 0 of a clip, for as long as the clip
    lasts, not only for 30 frames. A lane whose clip has fewer than ``window`` frames left
    starts another (its hidden state is zeroed); the clip is drawn with probability
    proportional to its usable frames, so every frame is about equally likely, and it is
    corrupted whole, once, by a generator seeded from the training generator: the noise's
    augmentation (rotation, mirroring) stays the same along the clip and its 30-frame blocks
    start at frame 0, as at evaluation. The last ``n_frames mod window`` frames of a clip are
    never trained on.

    ``state()`` is plain data (clip index, noise seed and position of every lane); with the
    carried hidden state it is all a resumed run needs to continue exactly.
    """

    def __init__(self, clips: Sequence, window: int):
        self.clips = [c for c in clips if c.n_frames >= window]
        if not self.clips:
            longest = max(c.n_frames for c in clips)
            raise MocapbenchError(f"no training clip has {window} frames (the longest has {longest}); lower window")
        self.window = window
        usable = np.array([c.n_frames - c.n_frames % window for c in self.clips], dtype=np.float64)
        self.weights = usable / usable.sum()
        self.clip = self.seed = self.pos = None  # (B,) arrays once the first batch is drawn
        self._corrupted: Dict[int, NoisySample] = {}  # lane -> its corrupted clip

    def state(self) -> Optional[Dict[str, Any]]:
        if self.clip is None:
            return None
        return {"clip": self.clip.tolist(), "seed": self.seed.tolist(), "pos": self.pos.tolist()}

    def restore(self, state: Optional[Dict[str, Any]]) -> None:
        if state is None:
            return
        self.clip, self.pos = (np.array(state[k], dtype=np.int64) for k in ("clip", "pos"))
        self.seed = np.array(state["seed"], dtype=np.uint64)
        self._corrupted = {}  # corrupted again, from the seeds, when next needed

    def _sample(self, lane: int, noise, skeleton, fps) -> NoisySample:
        if lane not in self._corrupted:
            clip = self.clips[int(self.clip[lane])]
            self._corrupted[lane] = noise(clip.positions, skeleton, fps, np.random.default_rng(int(self.seed[lane])))
        return self._corrupted[lane]

    def batch(self, rng: np.random.Generator, batch: int, noise, skeleton, fps: float):
        """(corrupted windows (B, W, J, 3), fresh (B,) bool: lanes that start a clip now)."""
        if self.clip is None:
            self.clip = np.zeros(batch, dtype=np.int64)
            self.seed = np.zeros(batch, dtype=np.uint64)
            self.pos = np.full(batch, -1, dtype=np.int64)
        lengths = np.array([c.n_frames for c in self.clips])
        fresh = (self.pos < 0) | (self.pos + self.window > lengths[self.clip])
        n = int(fresh.sum())
        if n:
            self.clip[fresh] = rng.choice(len(self.clips), size=n, p=self.weights)
            self.seed[fresh] = rng.integers(0, 2**63, size=n, dtype=np.uint64)
            self.pos[fresh] = 0
            for lane in np.flatnonzero(fresh):
                self._corrupted.pop(int(lane), None)
        parts = [self._sample(lane, noise, skeleton, fps) for lane in range(batch)]
        cut = [slice(int(p), int(p) + self.window) for p in self.pos]
        out = NoisySample(np.stack([s.clean[c] for s, c in zip(parts, cut)]),
                          np.stack([s.noisy[c] for s, c in zip(parts, cut)]),
                          np.stack([s.mask[c] for s, c in zip(parts, cut)]))
        self.pos += self.window
        return out, fresh


def corrupt_batch(noise, clean: np.ndarray, skeleton, fps: float, rng: np.random.Generator) -> NoisySample:
    """The noise model's vectorized ``batch`` call, or one call per window for a model without it."""
    if hasattr(noise, "batch"):
        return noise.batch(clean, skeleton, fps, rng)
    parts = [noise(w, skeleton, fps, rng) for w in clean]
    return NoisySample(np.stack([p.clean for p in parts]), np.stack([p.noisy for p in parts]),
                       np.stack([p.mask for p in parts]))


def corruption_labels(clean: np.ndarray, noisy: np.ndarray, mask: np.ndarray, tol: float = 0.0) -> np.ndarray:
    """(..., J) True where a joint's observation is corrupted: unobserved, or off the clean
    value by more than ``tol`` metres in any coordinate."""
    return ~np.asarray(mask, dtype=bool) | np.any(np.abs(noisy - clean) > tol, axis=-1)


def eq4_loss(estimate: torch.Tensor, clean: torch.Tensor) -> torch.Tensor:
    """Eq. 4: squared error summed over the 3J coordinates of a frame, averaged over frames."""
    return (estimate - clean).pow(2).sum(dim=(-2, -1)).mean()


#: m^2 (eq. 4 of one frame, summed over its coordinates) added to each window's error before
#: the log of ``loss="log"``, so that a window with almost nothing to rebuild does not take
#: an unbounded weight; well below a window's error under ``paper`` noise
LOG_FLOOR = 1e-3


def estimate_loss(estimate: torch.Tensor, clean: torch.Tensor, kind: str = "eq4") -> torch.Tensor:
    """The training loss of a batch of windows (B, T, J, 3): ``eq4`` (:func:`eq4_loss`), or
    ``log``, the mean over windows of ``log(eq4(window) + LOG_FLOOR)``.

    Why ``log``: its gradient is each window's eq. 4 gradient divided by that window's error,
    so every window weighs by its relative error, not its absolute one. With a training noise
    that mixes severities, eq. 4 is dominated by the severe windows (errors a hundred times
    those of mild ones), and a network trained on it may trade a small loss on mild noise
    for a gain on severe noise; under ``log`` halving a mild window's error is worth as much
    as halving a severe one's."""
    if kind == "eq4":
        return eq4_loss(estimate, clean)
    if kind == "log":
        per_window = (estimate - clean).pow(2).sum(dim=(-2, -1)).mean(dim=1)
        return torch.log(per_window + LOG_FLOOR).mean()
    raise MocapbenchError(f"unknown training loss {kind!r}")


def _tensors(sample: NoisySample, device, corrupt_tol: float):
    labels = corruption_labels(sample.clean, sample.noisy, sample.mask, corrupt_tol)
    as32 = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32), device=device)  # noqa: E731
    return (as32(sample.clean), as32(sample.noisy),
            torch.as_tensor(np.asarray(sample.mask, dtype=bool), device=device), as32(labels))


def velocity_loss(estimate: torch.Tensor, clean: torch.Tensor) -> torch.Tensor:
    """Eq. 4 on frame-to-frame differences: squared error of the estimated motion between
    consecutive frames, summed over the 3J coordinates, averaged over frame pairs."""
    return eq4_loss(estimate.diff(dim=1), clean.diff(dim=1))


def loss_of(net, clean, noisy, mask, labels, bce_weight: float, h0: Optional[torch.Tensor] = None,
            vel_weight: float = 0.0, loss_kind: str = "eq4"):
    """(loss, final hidden state) of one batch of windows started from hidden state ``h0``:
    eq. 4 (or its per-window log, :func:`estimate_loss`), plus ``vel_weight`` times
    :func:`velocity_loss`, plus the gate's BCE. A network
    whose estimate covers only the last frames of its windows (the causal SmoothNet: the
    last one) is scored on those frames."""
    estimate, logits, h = net(noisy, mask, h0)
    if estimate.shape[1] != clean.shape[1]:  # a network that estimates its window's last frames only
        clean = clean[:, clean.shape[1] - estimate.shape[1]:]
    loss = estimate_loss(estimate, clean, loss_kind)
    if vel_weight:
        loss = loss + vel_weight * velocity_loss(estimate, clean)
    if logits is not None and bool(mask.any()):
        # The gate of an unobserved joint is fixed at 1, so only observed joints teach it.
        loss = loss + bce_weight * F.binary_cross_entropy_with_logits(logits[mask], labels[mask])
    return loss, h


def initial_state(net, batch: int, carried: Optional[torch.Tensor], fresh: Optional[np.ndarray],
                  h0_std: float, rng: np.random.Generator, device) -> Optional[torch.Tensor]:
    """The hidden state a batch starts from: the carried state of lanes that go on with their
    clip (detached), zeros for lanes that start one, plus, with ``h0_std``, Gaussian noise of
    that standard deviation on the starting lanes (clipped to the GRU's range [-1, 1]), so
    that the network learns not to lean on its initial state. None means zeros throughout."""
    if carried is None and not h0_std:
        return None
    rows = net.gru.num_layers * (2 if net.gru.bidirectional else 1)
    shape = (rows, batch, net.gru.hidden_size)
    start = np.ones(batch, dtype=bool) if fresh is None else np.asarray(fresh, dtype=bool)
    h = torch.zeros(shape, device=device) if carried is None else carried.detach().clone().to(device)
    h[:, torch.as_tensor(start, device=device)] = 0.0
    if h0_std and start.any():
        noise = np.clip(h0_std * rng.standard_normal((rows, int(start.sum()), shape[2])), -1.0, 1.0)
        h[:, torch.as_tensor(start, device=device)] = torch.as_tensor(noise, dtype=h.dtype, device=device)
    return h


def validation_set(clips: Sequence, noise, seed: int, device, corrupt_tol: float) -> List[tuple]:
    """Every validation clip corrupted once, by its own (seed, name) generator."""
    out = []
    for clip in clips:
        s = noise(clip.positions, clip.skeleton, clip.fps, sample_rng(seed, "validation:" + clip.name))
        out.append(tuple(t.unsqueeze(0) for t in _tensors(s, device, corrupt_tol)))
    return out


@torch.no_grad()
def validation_loss(net, val_set: List[tuple]) -> Optional[float]:
    """Eq. 4 over whole validation clips, each frame counting once (without the gated
    variant's BCE term, so that every variant's figure means the same)."""
    if not val_set:
        return None
    net.eval()
    total = sum(float(eq4_loss(net.whole_clip(noisy, mask), clean)) * clean.shape[1]
                for clean, noisy, mask, _ in val_set)
    net.train()
    return total / sum(v[0].shape[1] for v in val_set)


def train_loop(net, optimizer, cfg: TrainConfig, sampler: WindowSampler, noise, skeleton, fps: float,
               rng: np.random.Generator, state: TrainState, val_set: List[tuple], device,
               save: Optional[Callable[[TrainState], None]] = None, progress: bool = True,
               desc: str = "train", on_step: Optional[Callable[[int], None]] = None,
               precision: str = "fp32") -> TrainState:
    """Run from ``state.iteration`` to ``cfg.iterations``; ``save(state)`` every
    ``checkpoint_every`` iterations, at the end, and on KeyboardInterrupt (then re-raised).

    A first Ctrl-C lets the running iteration finish, so the saved state is one the run
    passed through and resuming ends exactly where an uninterrupted run would; a second
    Ctrl-C stops at once and keeps the last periodic checkpoint. ``precision``: ``fp32``,
    or ``bf16`` / ``fp16`` mixed precision (:class:`MixedPrecision`)."""
    amp = MixedPrecision(precision, device, state.scaler)
    net.train()
    params = [p for p in net.parameters() if p.requires_grad]
    bar = tqdm(total=cfg.iterations, initial=state.iteration, desc=desc, disable=not progress,
               unit="it", dynamic_ncols=True, leave=True)
    started = time.perf_counter()
    last_val = next((h["val_loss"] for h in reversed(state.history) if h.get("val_loss") is not None), None)

    def record(lr: float) -> None:
        nonlocal last_val
        last_val = validation_loss(net, val_set)
        state.history.append({"iteration": state.iteration, "lr": lr, "val_loss": last_val,
                              "train_loss": state.running / state.n_running if state.n_running else None,
                              # training wall time so far (validation included): the learning curve's x
                              "wall_time_s": round(base_wall + time.perf_counter() - started, 3)})
        state.running, state.n_running = 0.0, 0

    base_wall = state.wall_time_s

    def stamp() -> None:
        state.wall_time_s = base_wall + time.perf_counter() - started
        state.rng_state = rng.bit_generator.state
        state.lanes = sampler.state() if hasattr(sampler, "state") else None
        state.scaler = amp.state()

    def checkpoint() -> None:
        stamp()
        if save is not None:
            save(state)

    if not state.history:
        record(cfg.lr_at(0))  # the untrained network's validation loss, for reference
    at_boundary = True  # weights, optimizer and generator agree with state.iteration
    ran = False
    try:
        with _deferred_interrupt() as interrupted:
            while state.iteration < cfg.iterations:
                at_boundary, ran = False, True
                lr = cfg.lr_at(state.iteration)
                for group in optimizer.param_groups:
                    group["lr"] = lr
                sample, fresh = sampler.batch(rng, cfg.batch, noise, skeleton, fps)
                h0 = initial_state(net, cfg.batch, state.hidden, fresh, cfg.h0_std, rng, device)
                with amp.autocast():
                    loss, h = loss_of(net, *_tensors(sample, device, cfg.corrupt_tol), cfg.bce_weight, h0,
                                      cfg.vel_weight, cfg.loss)
                if cfg.stateful:
                    state.hidden = h.detach().float()
                optimizer.zero_grad(set_to_none=True)
                amp.scaler.scale(loss).backward()
                if cfg.clip_grad:
                    amp.scaler.unscale_(optimizer)  # clip the true gradients, not the scaled ones
                    torch.nn.utils.clip_grad_norm_(params, cfg.clip_grad)
                amp.scaler.step(optimizer)  # skips the step when a float16 gradient overflowed
                amp.scaler.update()
                value = float(loss.detach())
                if not math.isfinite(value):
                    raise MocapbenchError(f"training diverged at iteration {state.iteration} "
                                          f"(loss {value}); lower lr or set clip_grad")
                state.iteration += 1
                state.running, state.n_running = state.running + value, state.n_running + 1
                at_boundary = True
                if state.iteration % cfg.val_every == 0 or state.iteration == cfg.iterations:
                    record(lr)
                if state.iteration % cfg.checkpoint_every == 0 or state.iteration == cfg.iterations:
                    checkpoint()
                bar.update(1)
                bar.set_postfix(loss=f"{value:.4g}", lr=f"{lr:.3g}",
                                **({"val": f"{last_val:.4g}"} if last_val is not None else {}), refresh=False)
                if on_step is not None:
                    on_step(state.iteration)
                if interrupted():
                    raise KeyboardInterrupt
    except KeyboardInterrupt:
        if at_boundary:
            checkpoint()
        raise
    finally:
        bar.close()
    if not ran:  # a run that ends in the loop was stamped by its last checkpoint, as saved
        stamp()
    return state


@contextmanager
def _deferred_interrupt():
    """Yields ``interrupted()``: True once Ctrl-C was pressed; a second Ctrl-C raises at once.
    Outside the main thread signals cannot be caught, and Ctrl-C raises as usual."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    pressed = []

    def handler(signum, frame):
        if pressed:
            raise KeyboardInterrupt
        pressed.append(True)
        print("\ninterrupt: finishing this iteration and saving; press Ctrl-C again to stop at once",
              file=sys.stderr, flush=True)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield lambda: bool(pressed)
    finally:
        signal.signal(signal.SIGINT, previous)
