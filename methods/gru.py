"""The thesis's GRU denoisers (chapter 4), trained and served for real, and variants.

Registered names:

- ``gru-{1,2,3}x{512,1024,2048}``: the thesis's sweep of layers x units, causal.
- ``gru-mask-1x512``: the mask as J extra input channels.
- ``bigru-2x512``: a bidirectional GRU, offline (not causal).
- ``gru-gated-1x256``: beyond the thesis: per joint, the probability that the observation is
  corrupted plus a residual correction, blended so that observations judged clean pass
  through untouched; trained with an extra BCE loss on the known corruption mask.
- ``gru-gated-long-1x256``: the gated variant trained statefully along whole clips
  (``stateful=True``, see "Long clips" below), causal.
- ``bigru-gated-long-1x256``: a bidirectional gated variant trained on 120-frame windows
  (batch 32), offline.

Every name but the two ``-long`` ones has the thesis's training defaults (Adam, batch 128,
lr 0.01 x 0.8 every 6,000 iterations, 60,000 iterations, 30-frame windows, every window
from a zero hidden state, the ``paper`` noise) and every hyperparameter is an ``__init__``
parameter. Gradients are clipped to norm ``clip_grad=1.0``
by default, a guard the thesis does not state (``clip_grad=None`` trains without it): at the
paper's learning rate of 0.01 a GRU's first steps give gradient spikes (norms up to ~11 at
the start of a 1x1024 run on bandai-namco-1, median ~0.13 later), the usual start of a
divergence; clipping touches those spikes only. Short CPU runs did not diverge either way;
whether the full 60,000-iteration budget does without clipping is untested here. Full-budget training wants a GPU (``device="auto"`` takes one where present);
tests use :meth:`GRUMethod.conformance_params`-sized networks.

Long clips. Training windows are 30 frames, each from a zero hidden state, while
``denoise`` runs a whole clip from one zero state (bandai-namco-1's validation split has a
1,901-frame clip, its test clips run to 478 frames). Three remedies are parameters, off by
default: ``stateful`` (truncated back-propagation through time along whole clips, the state
carried from window to window; causal GRUs only), ``window`` (longer windows) and
``h0_std`` (windows start from a random hidden state); ``vel_weight`` adds eq. 4 on
frame-to-frame differences to the loss. Measured on the 17 validation clips of
bandai-namco-1 (eq. 4 in m^2 per frame, 1x256 networks, 2,000 CPU iterations with the
schedule compressed, paper noise), by frame range 0-30 / 30-120 / 120-240 / 240+ on the 16
clips other than the 1,901-frame one, then all 17 clips' frames together:

- the plain GRU does not drift: its excess past frame 240 is the one dance clip, a motion no
  training clip has (0.22 there past frame 480); restarting its state every 30 frames does
  not remove it, and 120-frame windows (0.115 in all) or stateful training (0.102) did worse
  than the thesis's windows (0.087): its default stays;
- the gated variant does drift: 0.028 / 0.038 / 0.056 / 0.055, 0.076 in all; stateful
  training flattens it to 0.028 / 0.022 / 0.022 / 0.018, 0.049 in all; 120-frame windows
  give 0.033 / 0.025 / 0.027 / 0.021, 0.058; ``h0_std=0.5`` 0.027 / 0.029 / 0.033 / 0.028,
  0.044 (better on the dance clip, worse on the others); ``vel_weight=1`` on top of
  stateful training lowers the gradient error (0.37 -> 0.28) but raises MPJPE (20.0 ->
  20.9 mm). Hence ``gru-gated-long-1x256`` = gated + stateful;
- the bidirectional gated variant on 120-frame windows: 0.019 / 0.015 / 0.013 / 0.012,
  0.041 in all.

``threads`` sets torch's intra-op threads while training (None leaves torch's setting); the
number used is recorded in the checkpoint and its budget note.

``checkpoint=PATH`` loads a trained model instead of training; the checkpoint records the
skeleton it was trained on and refuses any other. Inference runs on a whole clip
(:meth:`denoise`) or frame by frame with the hidden state carried (:meth:`stream`); the two
agree.

Torch is an optional dependency (the ``learned`` extra): it is imported lazily, through
:func:`mocapbench._optional.require`, inside fit/denoise/stream, so that listing and creating
the methods never loads it, and without it they fail with one line naming the extra.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any, Callable, Dict, Optional, Sequence

import numpy as np

from mocapbench._optional import require
from mocapbench.errors import InputError, MocapbenchError
from mocapbench.hints import joint_difference
from mocapbench.noise import NOISE, create_noise

from .base import Method, register_method

PAPER_ITERATIONS = 60_000  # the thesis's training budget
ARCHITECTURE = ("layers", "hidden", "bidirectional", "gated", "mask_input")
# Parameters added after the first checkpoints: at these values they enter no hash, so
# checkpoints trained before they existed keep their hashes (and can be resumed).
LATER = {"stateful": False, "h0_std": 0.0, "vel_weight": 0.0, "precision": "auto", "loss": "eq4"}
#: training precisions: ``auto`` is mixed precision on CUDA, float32 on the CPU
#: (:func:`mocapbench.methods._gru_train.resolve_precision`)
PRECISIONS = ("auto", "fp32", "bf16", "fp16")
#: training losses (:func:`mocapbench.methods._gru_train.estimate_loss`): ``eq4`` is the
#: thesis's; ``log`` is the mean over windows of the log of each window's eq. 4
LOSSES = ("eq4", "log")
# Parameters that change neither the trained weights nor their meaning.
RUNTIME = ("val_every", "checkpoint_every", "device", "checkpoint", "progress", "threads")


def _torch():
    return require("torch", extra="learned", purpose="the learned methods")


class GRUMethod(Method):
    """GRU denoiser; see the module docstring. Fitted state: ``net_`` and ``meta_``.

    The class attributes below are what another learned family (a subclass with its own
    network) changes: its architecture parameters, its name in words, its paper budget.
    """

    needs_fit = True
    trainable = True
    #: the optional-dependency extra that installs what this method needs (torch)
    extra = "learned"
    family = "gru"
    #: parameters that decide the network's shape: a checkpoint's values win on loading
    architecture_keys = ARCHITECTURE
    #: the published training budget in iterations (None: none to compare with)
    paper_iterations: Optional[int] = PAPER_ITERATIONS
    #: the noise ``fit`` and ``mocapbench train`` corrupt training windows with by default
    default_noise = "paper"

    def __init__(self, layers: int = 1, hidden: int = 512, *, bidirectional: bool = False,
                 gated: bool = False, mask_input: bool = False, iterations: int = 60_000,
                 batch: int = 128, lr: float = 0.01, lr_decay: float = 0.8, lr_step: int = 6_000,
                 window: int = 30, stateful: bool = False, h0_std: float = 0.0,
                 vel_weight: float = 0.0, clip_grad: Optional[float] = 1.0, bce_weight: float = 0.1,
                 corrupt_tol: float = 0.0, std_floor: float = 0.01, seed: Optional[int] = None,
                 val_every: int = 1_000, checkpoint_every: int = 1_000, device: str = "auto",
                 checkpoint: Optional[str] = None, progress: bool = True, threads: Optional[int] = None,
                 precision: str = "auto", loss: str = "eq4"):
        self.layers, self.hidden = layers, hidden
        self.bidirectional, self.gated, self.mask_input = bidirectional, gated, mask_input
        self.iterations, self.batch, self.lr = iterations, batch, lr
        self.lr_decay, self.lr_step, self.window = lr_decay, lr_step, window
        self.stateful, self.h0_std, self.vel_weight = stateful, h0_std, vel_weight
        self.clip_grad, self.bce_weight, self.corrupt_tol = clip_grad, bce_weight, corrupt_tol
        self.std_floor, self.seed = std_floor, seed
        self.val_every, self.checkpoint_every = val_every, checkpoint_every
        self.device, self.checkpoint, self.progress = device, checkpoint, progress
        self.threads, self.precision, self.loss = threads, precision, loss

    @property
    def causal(self) -> bool:  # type: ignore[override]
        return not self.bidirectional

    @classmethod
    def conformance_params(cls) -> Dict[str, Any]:
        """A network of a few units trained a few iterations: the pipeline, fast."""
        return {"hidden": 8, "iterations": 12, "batch": 8, "window": 16, "lr_step": 6,
                "val_every": 6, "checkpoint_every": 6, "device": "cpu", "progress": False}

    # -- configuration identity ------------------------------------------------
    def _validate(self) -> None:
        bad = self._bad_training_values({"layers": self.layers, "hidden": self.hidden}, window_min=2)
        if isinstance(self.h0_std, bool) or not isinstance(self.h0_std, (int, float)) or not self.h0_std >= 0:
            bad.append("h0_std")
        if self.stateful and self.bidirectional:
            raise InputError(f"{type(self).__name__}: stateful training carries a causal GRU's state "
                             f"forward; a bidirectional GRU cannot be trained statefully")
        self._refuse(bad)

    def _bad_training_values(self, sizes: Dict[str, Any], window_min: int) -> list:
        """The names of bad values among ``sizes`` (positive integers of the architecture) and
        the training settings every learned family shares: batch, schedule, iterations, window,
        learning rate, clipping, threads, velocity weight. Each family checks its own extras."""
        positive = {**sizes, "batch": self.batch, "lr_step": self.lr_step, "val_every": self.val_every,
                    "checkpoint_every": self.checkpoint_every}
        bad = [k for k, v in positive.items() if isinstance(v, bool) or not isinstance(v, int) or v < 1]
        if isinstance(self.iterations, bool) or not isinstance(self.iterations, int) or self.iterations < 0:
            bad.append("iterations")
        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < window_min:
            bad.append("window")
        if not self.lr > 0 or not 0 < self.lr_decay <= 1 or not self.std_floor > 0:
            bad.append("lr/lr_decay/std_floor")
        if self.clip_grad is not None and not self.clip_grad > 0:
            bad.append("clip_grad")
        if self.threads is not None and (isinstance(self.threads, bool) or not isinstance(self.threads, int) or self.threads < 1):
            bad.append("threads")
        if isinstance(self.vel_weight, bool) or not isinstance(self.vel_weight, (int, float)) or not self.vel_weight >= 0:
            bad.append("vel_weight")
        if self.precision not in PRECISIONS:
            bad.append(f"precision (one of {', '.join(PRECISIONS)})")
        if self.loss not in LOSSES:
            bad.append(f"loss (one of {', '.join(LOSSES)})")
        return bad

    def _refuse(self, bad: list) -> None:
        if bad:
            raise InputError(f"{type(self).__name__}: bad value for {', '.join(bad)} in {self.get_params()}")

    def identity(self, train: Sequence, validation: Sequence = (), *, noise: Any = None,
                 seed: int = 0, dataset: Optional[str] = None) -> Dict[str, Any]:
        """What a checkpoint was trained from, and its two hashes: ``config_hash`` (everything
        that decides the final weights: configuration, noise, seed, data set and split) and
        ``resume_hash`` (the same but the iteration budget, which a resumed run may raise)."""
        model = create_noise(self.training_noise(noise))
        params = self.get_params()
        training = {k: v for k, v in params.items() if k not in RUNTIME + ("iterations", "seed")
                    and not (k in LATER and v == LATER[k])}
        ident = {
            "training": training,
            "seed": self._seed(seed),
            "noise": {"class": f"{type(model).__module__}.{type(model).__qualname__}",
                      "params": model.get_params()},
            "data": _data_identity(train, validation, dataset),
        }
        resume_hash = _hash(ident)
        return {**ident, "resume_hash": resume_hash,
                "config_hash": _hash({"resume_hash": resume_hash, "iterations": self.iterations})}

    def _seed(self, seed: int) -> int:
        return int(self.seed if self.seed is not None else seed)

    # -- training --------------------------------------------------------------
    def training_noise(self, noise: Any = None) -> Any:
        """``noise``, or this method's default training noise when it is None."""
        return self.default_noise if noise is None else noise

    def fit(self, train, validation=(), *, noise=None, seed=0):
        if self.checkpoint:
            return self.load(self.checkpoint)
        return self.train_model(train, validation, noise=noise, seed=seed)

    def train_model(self, train: Sequence, validation: Sequence = (), *, noise: Any = None,
                    seed: int = 0, out=None, resume: bool = False, dataset: Optional[str] = None,
                    on_step: Optional[Callable[[int], None]] = None) -> "GRUMethod":
        """Train (or, with ``resume`` and an existing ``out``, continue) and keep the result.

        ``out`` is written every ``checkpoint_every`` iterations, at the end, and when the run
        is interrupted (KeyboardInterrupt); ``dataset`` names the data in the checkpoint.
        """
        torch = _torch()

        from . import _checkpoint as ck  # imports torch (the learned extra)
        from . import _gru_train as tr  # imports torch (the learned extra)

        self._validate()
        train, validation = list(train), list(validation)
        if not train:
            raise MocapbenchError(f"{type(self).__name__} training needs at least one training clip")
        skeleton, fps = train[0].skeleton, float(train[0].fps)
        for clip in train + validation:
            if not clip.skeleton.same_topology(skeleton) or abs(clip.fps - fps) > 1e-6 * fps:
                raise MocapbenchError(f"clip {clip.name!r} has another skeleton or frame rate than "
                                      f"{train[0].name!r}: one model serves one skeleton at one fps")
        noise_model = create_noise(self.training_noise(noise))
        ident = self.identity(train, validation, noise=noise_model, seed=seed, dataset=dataset)
        device = tr.resolve_device(self.device)
        net = self._build(skeleton.n_joints, ident["seed"])
        net.set_normalisation(*self._normalisation(train))
        net.to(device)
        optimizer = torch.optim.Adam(net.parameters(), lr=self.lr)
        rng = np.random.default_rng([ident["seed"], 0x6752])
        sampler = self._sampler(train)
        state = tr.TrainState()
        if resume and out is not None and Path(out).exists():
            state = self._restore(out, ident, net, optimizer, rng, sampler)
        params = self.get_params()
        cfg = tr.TrainConfig(**{k: params[k] for k in tr.TrainConfig.__dataclass_fields__ if k in params})
        threads = int(self.threads or torch.get_num_threads())
        precision = tr.resolve_precision(self.precision, device)
        base = {"skeleton": _skeleton_record(skeleton), "fps": fps, "device": str(device),
                "device_name": tr.device_name(device), "threads": threads, "precision": precision,
                "normalisation": {"source": "training clips", "frames": int(sum(c.n_frames for c in train)),
                                  "std_floor": self.std_floor}, **ident}

        def save(st) -> None:
            carried = {"hidden": st.hidden} if st.hidden is not None else None
            ck.save_checkpoint(out, self._meta(base, st), net.state_dict(), optimizer.state_dict(), carried)

        val_set = tr.validation_set(validation, noise_model, ident["seed"], device, cfg.corrupt_tol)
        with tr.torch_threads(threads):
            state = tr.train_loop(net, optimizer, cfg, sampler, noise_model,
                                  skeleton, fps, rng, state, val_set, device,
                                  save=save if out is not None else None, progress=bool(self.progress),
                                  desc=f"{self.family} {self.describe(vars(self))}", on_step=on_step,
                                  precision=precision)
        self.net_ = net.eval()
        self.meta_ = self._meta(base, state)
        return self

    def _normalisation(self, train):
        """The (mean, scale) pair the network's inputs are normalised by."""
        from . import _gru_train as tr  # imports torch (the learned extra)

        return tr.normalisation(train, self.std_floor)

    def _sampler(self, train):
        from . import _gru_train as tr  # imports torch (the learned extra)

        return (tr.ClipSampler if self.stateful else tr.WindowSampler)(train, self.window)

    @staticmethod
    def describe(arch: Dict[str, Any]) -> str:
        """The network of an architecture record in words (\"bidirectional 1x256 (gated)\")."""
        return _describe(arch)

    def _build(self, n_joints: int, seed: int):
        torch = _torch()

        from ._gru_model import GRUDenoiser  # imports torch (the learned extra)

        with torch.random.fork_rng(devices=[]):  # seed the initial weights, leave global state alone
            torch.manual_seed(seed)
            return GRUDenoiser(n_joints, self.hidden, self.layers, bidirectional=self.bidirectional,
                               gated=self.gated, mask_input=self.mask_input)

    def _meta(self, base: Dict[str, Any], state) -> Dict[str, Any]:
        torch = _torch()

        params = {k: (str(v) if isinstance(v, Path) else v) for k, v in self.get_params().items()}
        return {**base, "method": f"{type(self).__module__}.{type(self).__name__}", "params": params,
                "architecture": {"n_joints": base["skeleton"]["n_joints"],
                                 **{k: getattr(self, k) for k in self.architecture_keys}},
                "training": {"iterations_done": state.iteration, "iterations": self.iterations,
                             "complete": state.iteration >= self.iterations,
                             "wall_time_s": round(state.wall_time_s, 3), "history": state.history,
                             "running": [state.running, state.n_running],
                             "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                             "torch": torch.__version__},
                "rng": state.rng_state, "lanes": state.lanes,
                **({"scaler": state.scaler} if state.scaler else {})}

    def _restore(self, path, ident, net, optimizer, rng, sampler):
        from . import _checkpoint as ck  # imports torch (the learned extra)
        from . import _gru_train as tr  # imports torch (the learned extra)

        payload = ck.load_checkpoint(path)
        meta = payload["meta"]
        if meta.get("resume_hash") != ident["resume_hash"]:
            diff = sorted(k for k in ("training", "seed", "noise", "data") if meta.get(k) != ident[k])
            raise MocapbenchError(f"{path}: cannot resume: it was trained with another "
                                  f"{' / '.join(diff) or 'configuration'} than asked for now")
        if not payload["optimizer"]:
            raise MocapbenchError(f"{path}: cannot resume: the checkpoint holds no optimizer state")
        net.load_state_dict(payload["model"])
        optimizer.load_state_dict(payload["optimizer"])
        rng.bit_generator.state = meta["rng"]
        if hasattr(sampler, "restore"):
            sampler.restore(meta.get("lanes"))
        hidden = payload["state"].get("hidden")
        t = meta["training"]
        return tr.TrainState(iteration=t["iterations_done"], wall_time_s=t["wall_time_s"],
                             history=list(t["history"]), rng_state=meta["rng"],
                             running=t["running"][0], n_running=t["running"][1],
                             lanes=meta.get("lanes"), hidden=None if hidden is None else hidden.to(net.mean.device),
                             scaler=meta.get("scaler"))

    # -- what a results table says about the training ----------------------------
    def training_info(self) -> Dict[str, Any]:
        """How the fitted model was trained, as plain JSON data (the leaderboard stores it in
        every results record): iterations done against the paper's budget, batch, window,
        device, wall time, data set and split, noise. ``note`` is a one-line footnote such as
        "2,000 of the paper's 60,000 iterations (lr schedule compressed to match), CPU, 11.5
        min, trained on paper noise" when the model had less than the paper's budget, and
        None when it had the full budget."""
        self._fitted()
        meta = self.meta_
        t = meta.get("training", {})
        params = meta.get("params", {})
        data = meta.get("data", {})
        done = int(t.get("iterations_done", 0))
        noise = noise_label(meta.get("noise"))
        info = {
            "iterations_done": done,
            "paper_iterations": self.paper_iterations,
            "batch": params.get("batch"),
            "window": params.get("window"),
            "stateful": bool(params.get("stateful", False)),
            "h0_std": params.get("h0_std", 0.0),
            "vel_weight": params.get("vel_weight", 0.0),
            "loss": params.get("loss", "eq4"),
            "lr_step": params.get("lr_step"),
            "device": meta.get("device"),
            "device_name": meta.get("device_name"),
            "threads": meta.get("threads"),
            "precision": meta.get("precision", "fp32"),
            "wall_time_s": t.get("wall_time_s"),
            "dataset": data.get("dataset"),
            "split": {"train": len(data.get("train", [])), "validation": len(data.get("validation", []))},
            "noise": noise,
            "val_loss": next((h["val_loss"] for h in reversed(t.get("history", []))
                              if h.get("val_loss") is not None), None),
            "checkpoint": str(self.checkpoint) if self.checkpoint else None,
        }
        paper = self.paper_iterations
        info["note"] = None if paper is not None and done >= paper else _budget_note(info)
        return info

    # -- checkpoints ------------------------------------------------------------
    def save(self, path) -> Path:
        """Write the fitted model (weights, configuration, normalisation, metadata)."""
        from . import _checkpoint as ck  # imports torch (the learned extra)

        net = self._fitted()
        return ck.save_checkpoint(path, self.meta_, net.state_dict())

    def load(self, path) -> "GRUMethod":
        """Take weights from a checkpoint of this method's class. The checkpoint's architecture
        (``architecture_keys``: the parameters the weights only fit) replaces this method's;
        :func:`mocapbench.methods._checkpoint.resolve_checkpoint` is where parameters a user
        set explicitly are checked against it."""
        from . import _checkpoint as ck  # imports torch (the learned extra)

        payload = ck.load_checkpoint(path)
        meta = payload["meta"]
        mine = f"{type(self).__module__}.{type(self).__name__}"
        theirs = meta.get("method", mine)
        if theirs != mine:
            raise MocapbenchError(f"{path} holds a {theirs.rsplit('.', 1)[-1]} model, not a "
                                  f"{type(self).__name__}: load it with a method of its family")
        arch = meta.get("architecture", {})
        lacking = [k for k in self.architecture_keys if k not in arch]
        if lacking:
            raise MocapbenchError(f"{path}: the checkpoint records no {', '.join(lacking)} of its network")
        for key in self.architecture_keys:
            setattr(self, key, arch[key])
        net = self._build(int(arch["n_joints"]), 0)
        try:
            net.load_state_dict(payload["model"])
        except RuntimeError as exc:
            raise MocapbenchError(f"{path}: weights do not fit the recorded architecture ({exc})") from None
        from ._gru_train import resolve_device  # imports torch (the learned extra)

        self.net_ = net.to(resolve_device(self.device)).eval()
        self.meta_ = meta
        return self

    def _fitted(self):
        if getattr(self, "net_", None) is None:
            if self.checkpoint:
                self.load(self.checkpoint)
            else:
                raise MocapbenchError(f"{type(self).__name__} is not trained: call fit() or pass checkpoint=PATH")
        return self.net_

    # -- inference --------------------------------------------------------------
    def _check_skeleton(self, skeleton, fps) -> None:
        rec = self.meta_["skeleton"]
        source = self.checkpoint or "the training data"
        if skeleton.fingerprint() != rec["fingerprint"]:
            what = joint_difference(rec["names"], rec["parents"], skeleton.names, skeleton.parents,
                                    "the model", "the clip") or "same joints, other bone lengths"
            raise MocapbenchError(
                f"{source}: trained on skeleton {rec['fingerprint']} ({rec['n_joints']} joints), asked to "
                f"denoise skeleton {skeleton.fingerprint()} ({skeleton.n_joints} joints): {what}; a GRU "
                f"model only serves the skeleton it was trained on")
        if fps is not None and abs(float(fps) - self.meta_["fps"]) > 1e-3 * self.meta_["fps"]:
            raise MocapbenchError(f"{source}: trained at {self.meta_['fps']:g} fps, asked to denoise {fps:g} fps")

    def _denoise_inputs(self, noisy, mask, skeleton, fps):
        """The fitted network and ``noisy``, ``mask`` as arrays, checked against the skeleton
        and rate it was trained on: the shared start of every learned family's denoise."""
        net = self._fitted()
        self._check_skeleton(skeleton, fps)
        noisy, mask = np.asarray(noisy), np.asarray(mask, dtype=bool)
        j = skeleton.n_joints
        if noisy.ndim != 3 or noisy.shape[1:] != (j, 3) or mask.shape != noisy.shape[:2]:
            raise InputError(f"denoise needs noisy (T, {j}, 3) and mask (T, {j}), got {noisy.shape} and {mask.shape}")
        return net, noisy, mask

    def denoise(self, noisy, mask, skeleton, fps):
        torch = _torch()
        net, noisy, mask = self._denoise_inputs(noisy, mask, skeleton, fps)
        device = next(net.parameters()).device
        with torch.no_grad():
            x = torch.as_tensor(noisy, dtype=torch.float32, device=device)[None]
            est, _, _ = net(x, torch.as_tensor(mask, device=device)[None])
        return est[0].double().cpu().numpy()

    def stream(self, skeleton=None, fps=None):
        """A :class:`~mocapbench.methods._gru_model.Stream`: ``step(frame, mask)`` one frame at a time."""
        from ._gru_model import Stream  # imports torch (the learned extra)

        net = self._fitted()
        if skeleton is not None:
            self._check_skeleton(skeleton, fps)
        return Stream(net, next(net.parameters()).device)

    def initialise(self, skeleton, fps: float, seed: int = 0) -> "GRUMethod":
        """Untrained weights and identity normalisation: for timing and smoke tests only."""
        from ._gru_train import resolve_device  # imports torch (the learned extra)

        self.net_ = self._build(skeleton.n_joints, seed).to(resolve_device(self.device)).eval()
        self.meta_ = {"skeleton": _skeleton_record(skeleton), "fps": float(fps), "training": {"iterations_done": 0}}
        return self


def from_checkpoint(path, **overrides) -> GRUMethod:
    """The method a checkpoint was trained as (its registered class, with its recorded
    parameters), loaded from it; ``overrides`` set runtime parameters such as ``device``."""
    from . import _checkpoint as ck  # imports torch (the learned extra)

    meta = ck.load_checkpoint(path)["meta"]
    cls = ck.checkpoint_class(path, meta)
    params = {k: v for k, v in meta.get("params", {}).items() if k in cls._param_names()}
    return cls(**{**params, **overrides, "checkpoint": str(path)}).load(path)


def _hash(obj) -> str:
    text = json.dumps(obj, sort_keys=True, default=repr, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _data_identity(train, validation, dataset) -> Dict[str, Any]:
    h = hashlib.sha256()
    for clip in list(train) + list(validation):
        h.update(clip.name.encode("utf-8"))
        h.update(np.ascontiguousarray(clip.positions, dtype=np.float64).tobytes())
    return {"dataset": dataset, "train": [c.name for c in train],
            "validation": [c.name for c in validation], "content": h.hexdigest()[:32]}


def noise_label(record: Optional[Dict[str, Any]]) -> Optional[str]:
    """A checkpoint's noise record (class and parameters) in words: the registered name when
    it is a registered model with its default parameters, else ``Class(params)``."""
    if not record:
        return None
    params = json.loads(json.dumps(record.get("params", {}), default=repr))  # tuples as lists, as stored
    for name in NOISE.list():
        factory = NOISE.get(name)
        if f"{factory.__module__}.{factory.__qualname__}" != record.get("class"):
            continue
        try:
            defaults = json.loads(json.dumps(factory().get_params(), default=repr))
        except TypeError:  # a model without default parameters
            continue
        if defaults == params:
            return name
    cls = record.get("class", "?").rsplit(".", 1)[-1]
    return f"{cls}({', '.join(f'{k}={v!r}' for k, v in sorted(params.items()))})"


def _duration(seconds: Optional[float]) -> str:
    if seconds is None:
        return "time unknown"
    if seconds < 10:
        return f"{seconds:.1f} s"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def _budget_note(info: Dict[str, Any]) -> str:
    """One line: iterations against the paper's, schedule, device, wall time, noise."""
    done, step = info["iterations_done"], info.get("lr_step")
    paper = info.get("paper_iterations", PAPER_ITERATIONS)
    parts = [f"{done:,} of the paper's {paper:,} iterations" if paper else f"{done:,} iterations"]
    if step and done and step * 10 == done:
        parts[0] += " (lr schedule compressed to match)"
    elif step and step != 6_000:
        parts[0] += f" (lr decay every {step:,})"
    device = (info.get("device") or "unknown device").split(":")[0]
    if device == "cuda":
        device = f"GPU ({info['device_name']})" if info.get("device_name") else "GPU"
    threads = info.get("threads")
    parts.append(("CPU" if device == "cpu" else device)
                 + (f" ({threads} thread{'s' if threads > 1 else ''})" if threads and device == "cpu" else ""))
    if info.get("precision") not in (None, "fp32"):
        parts[-1] += f", {info['precision']} mixed precision"
    parts.append(_duration(info.get("wall_time_s")))
    if info.get("window") not in (None, 30) or info.get("stateful"):
        parts.append(f"{info['window']}-frame windows" + (", state carried along clips" if info.get("stateful") else ""))
    if info.get("noise"):
        parts.append(f"trained on {info['noise']} noise")
    return ", ".join(parts)


def _skeleton_record(skeleton) -> Dict[str, Any]:
    return {"fingerprint": skeleton.fingerprint(), "n_joints": skeleton.n_joints,
            "names": list(skeleton.names), "parents": skeleton.parents.tolist(), "root": int(skeleton.root)}


def _describe(arch: Dict[str, Any]) -> str:
    kind = "bidirectional " if arch.get("bidirectional") else ""
    extras = [k for k in ("gated", "mask_input") if arch.get(k)]
    return f"{kind}{arch.get('layers')}x{arch.get('hidden')}" + (f" ({', '.join(extras)})" if extras else "")


for _layers in (1, 2, 3):
    for _hidden in (512, 1024, 2048):
        register_method(f"gru-{_layers}x{_hidden}", layers=_layers, hidden=_hidden)(GRUMethod)
register_method("gru-mask-1x512", layers=1, hidden=512, mask_input=True)(GRUMethod)
register_method("bigru-2x512", causal=False, layers=2, hidden=512, bidirectional=True)(GRUMethod)
register_method("gru-gated-1x256", layers=1, hidden=256, gated=True, mask_input=True)(GRUMethod)
# Beyond the thesis: the gated variant trained statefully along whole clips (see the module
# docstring, "Long clips").
register_method("gru-gated-long-1x256", layers=1, hidden=256, gated=True, mask_input=True,
                stateful=True)(GRUMethod)
# ... and its offline counterpart: a bidirectional GRU cannot carry a state along a clip, so it
# trains on 120-frame windows (batch 32: the paper's 3,840 frames an iteration).
register_method("bigru-gated-long-1x256", causal=False, layers=1, hidden=256, bidirectional=True,
                gated=True, mask_input=True, window=120, batch=32)(GRUMethod)
