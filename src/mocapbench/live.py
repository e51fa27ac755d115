"""Live mode: denoise a motion-capture stream frame by frame, as it is captured.

Three layers, each usable on its own:

:class:`StreamDenoiser`
    The per-frame API in the benchmark representation: ``step(frame (J, 3), mask (J,)) ->
    (J, 3)`` and ``reset()``. A causal method streams through its own ``stream(skeleton,
    fps)`` stepper (``kalman-causal``, ``butterworth-causal``, ``one-euro``, ``pca``, the
    causal GRUs, ``smoothnet-causal-*``, ``identity``, and chains of them; a plain function
    registered as a method carries it as its ``stream`` attribute), which equals the
    method's whole-clip ``denoise`` on the frames stepped so far. An offline method is refused, or runs with a declared look-ahead of
    N frames (``lookahead=N``): each step then returns the estimate of the frame N steps back,
    from ``denoise`` on a sliding window of the last ``history + N + 1`` frames (that is an
    approximation of the whole-clip result, not equal to it; its latency is N frame periods
    plus the compute).
:class:`WorldCodec`
    World joint positions (metres, NaN where a joint is lost) to the representation and back,
    causally: joints relative to the root; the root's row its displacement from the root's
    last seen position. Where the root is lost, its displacement is unobserved and the other
    joints are taken relative to its last seen position (exact for :func:`replay_world`'s
    frames, which hold the root there; a real root dropout makes them approximate).
:class:`LiveProcessor`
    One received sample to one cleaned world frame, with the fault handling a live capture
    needs: a sample of the wrong length, NaN values or values beyond ``max_abs`` metres mark
    joints missing and are counted, never raise.

The Lab Streaming Layer glue (``pylsl``, the optional ``live`` extra) is in
:func:`stream_info`, :func:`describe`, :func:`replay` and :func:`run_stream`, behind the
``mocapbench replay`` and ``mocapbench stream`` commands. The stream description carries
everything a receiver needs: channel labels (``Hips_X`` ...), unit, type ``MoCap``, the
skeleton's names, parents and offsets, the frame rate, the file's units and its BVH hierarchy
(so ``stream --record`` writes a BVH of the same skeleton). Measured latencies:
``bench/live_latency.py``.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

from mocapbench import denoise as dn
from mocapbench._optional import require
from mocapbench.datasets import bvh as bvhfile
from mocapbench.datasets.skeleton import Skeleton
from mocapbench.errors import InputError, MocapbenchError, ParameterError
from mocapbench.methods._gapfill import rest_pose
from mocapbench.methods.base import Chain, FunctionMethod

#: history kept by a look-ahead run before the frames it looks ahead to
LOOKAHEAD_HISTORY = 120
#: a coordinate beyond this many metres from the capture origin is no measurement
MAX_ABS = 100.0
STREAM_TYPE = "MoCap"


class NotStreamableError(MocapbenchError):
    """The method cannot run frame by frame (offline, or without a stepper)."""


# -- the per-frame API -----------------------------------------------------------------
class _ChainStepper:
    """Stages stepped one after another; after the first, every joint counts as observed
    (as :class:`~mocapbench.methods.base.Chain` does)."""

    def __init__(self, steppers: Sequence):
        self.steppers = list(steppers)

    def reset(self) -> None:
        for s in self.steppers:
            s.reset()

    def step(self, frame, mask):
        out = self.steppers[0].step(frame, mask)
        full = np.ones_like(mask, dtype=bool)
        for s in self.steppers[1:]:
            out = s.step(out, full)
        return out


class _LookaheadStepper:
    """An offline method on a sliding window: the estimate of the frame ``lookahead`` steps
    back, from ``denoise`` on the last ``history + lookahead + 1`` frames."""

    def __init__(self, method, skeleton, fps: float, lookahead: int, history: int):
        self.method, self.skeleton, self.fps = method, skeleton, float(fps)
        self.lookahead, self.size = int(lookahead), int(history) + int(lookahead) + 1
        self.reset()

    def reset(self) -> None:
        self.frames: deque = deque(maxlen=self.size)
        self.masks: deque = deque(maxlen=self.size)
        self.t = 0

    def _estimate(self, back: int) -> np.ndarray:
        noisy, mask = np.stack(self.frames), np.stack(self.masks)
        out = np.asarray(self.method.denoise(noisy, mask, self.skeleton, self.fps), dtype=np.float64)
        row = out[len(out) - 1 - back].copy()
        if self.t - 1 - back == 0:
            row[self.skeleton.root] = 0.0
        return row

    def step(self, frame, mask):
        self.frames.append(np.asarray(frame, dtype=np.float64).copy())
        self.masks.append(np.asarray(mask, dtype=bool).copy())
        self.t += 1
        return None if self.t <= self.lookahead else self._estimate(self.lookahead)

    def flush(self) -> List[np.ndarray]:
        """The estimates of the last ``lookahead`` frames (the end of the stream)."""
        n = min(self.lookahead, self.t)
        return [self._estimate(back) for back in range(n - 1, -1, -1)]


def _stream_factory(method) -> Optional[Callable]:
    """``method.stream``; for a plain function registered as a method, its function's own
    ``stream(skeleton, fps, **params)`` attribute; None when there is neither."""
    stream = getattr(method, "stream", None)
    if stream is None and isinstance(method, FunctionMethod):
        own = getattr(method.func, "stream", None)
        if own is not None:
            params = dict(method.params)
            return lambda skeleton, fps: own(skeleton, fps, **params)
    return stream


def _stepper(method, skeleton, fps: float, lookahead: int, history: int):
    label = getattr(method, "name", "") or getattr(getattr(method, "func", None), "__name__", "") or type(method).__name__
    if method.causal:
        if lookahead:
            raise ParameterError(f"{label} is causal: it streams with no look-ahead (drop --lookahead)")
        if isinstance(method, Chain):
            return _ChainStepper([_stepper(s, skeleton, fps, 0, history) for s in method.stages])
        stream = _stream_factory(method)
        if stream is None:
            raise NotStreamableError(f"{label} is causal but has no frame-by-frame stepper yet: it cannot stream")
        return stream(skeleton, fps)
    if lookahead > 0:
        return _LookaheadStepper(method, skeleton, fps, lookahead, history)
    raise NotStreamableError(f"{label} is offline (it reads later frames): it cannot stream as it is; give a "
                             f"look-ahead of N frames (--lookahead N) to run it N frames behind the capture")


class StreamDenoiser:
    """A method run frame by frame (see the module docstring).

    ``step(frame (J, 3), mask (J,) or None)`` takes one frame in the benchmark
    representation; entries that are not finite count as unobserved whatever the mask says
    (``invalid`` counts them). It returns the estimate (J, 3) of the frame ``latency_frames``
    steps back: the same frame for a causal method, None for the first N frames of a
    look-ahead run (:meth:`flush` gives the last N at the end).
    """

    def __init__(self, method, skeleton: Skeleton, fps: float, *, lookahead: int = 0,
                 history: int = LOOKAHEAD_HISTORY):
        if isinstance(lookahead, bool) or int(lookahead) != lookahead or lookahead < 0:
            raise ParameterError(f"lookahead must be a non-negative number of frames, got {lookahead!r}")
        self.method, self.skeleton, self.fps = method, skeleton, float(fps)
        self.J = skeleton.n_joints
        self.latency_frames = int(lookahead)
        self.stepper = _stepper(method, skeleton, self.fps, int(lookahead), int(history))
        self.invalid = 0

    def reset(self) -> None:
        self.stepper.reset()

    def step(self, frame: np.ndarray, mask: Optional[np.ndarray] = None) -> Optional[np.ndarray]:
        frame = np.asarray(frame, dtype=np.float64)
        if frame.shape != (self.J, 3):
            raise InputError(f"a frame must have shape ({self.J}, 3), got {frame.shape}")
        mask = np.ones(self.J, bool) if mask is None else np.asarray(mask, dtype=bool)
        if mask.shape != (self.J,):
            raise InputError(f"a mask must have shape ({self.J},), got {mask.shape}")
        finite = np.isfinite(frame).all(axis=1)
        if np.count_nonzero(finite) < self.J:
            self.invalid += int(np.count_nonzero(mask & ~finite))
            mask = mask & finite
        return self.stepper.step(np.where(mask[:, None], frame, 0.0), mask)

    def flush(self) -> List[np.ndarray]:
        flush = getattr(self.stepper, "flush", None)
        return flush() if flush is not None else []


# -- world positions <-> the representation --------------------------------------------------
class WorldCodec:
    """World frames (J, 3, metres, NaN = lost) to (representation, mask) and back, causally
    (module docstring)."""

    def __init__(self, skeleton: Skeleton):
        self.root = int(skeleton.root)
        self.J = skeleton.n_joints
        self.reset()

    def reset(self) -> None:
        self.last_root: Optional[np.ndarray] = None  # the root's last seen position
        self.origin: Optional[np.ndarray] = None  # its first seen position
        self.trajectory: Optional[np.ndarray] = None  # the cleaned root, for decode

    def encode(self, world: np.ndarray):
        world = np.asarray(world, dtype=np.float64)
        seen = np.isfinite(world).all(axis=1)
        r = self.root
        previous = self.last_root
        if seen[r]:
            if previous is None:
                self.origin = world[r].copy()
            self.last_root = world[r].copy()
        if self.last_root is None:
            return np.zeros((self.J, 3)), np.zeros(self.J, bool)  # no root seen yet: nothing to be relative to
        rep = np.where(seen[:, None], world - self.last_root, 0.0)
        rep[r] = world[r] - previous if seen[r] and previous is not None else 0.0
        return rep, seen

    def decode(self, rep: np.ndarray) -> np.ndarray:
        rep = np.asarray(rep, dtype=np.float64)
        r = self.root
        if self.trajectory is None:
            self.trajectory = np.zeros(3) if self.origin is None else self.origin.copy()
        else:
            self.trajectory = self.trajectory + rep[r]
        world = rep + self.trajectory
        world[r] = self.trajectory
        return world


def replay_world(noisy: np.ndarray, mask: np.ndarray, root: int, origin) -> np.ndarray:
    """(T, J, 3) world frames of a clip in the representation, NaN where unobserved: the
    root integrates its observed displacements (an unobserved one holds it) from ``origin``,
    which frame 0 always shows (its displacement row is a placeholder, not a measurement).
    :class:`WorldCodec` turns these frames back into ``noisy`` and ``mask`` (with
    ``mask[0, root]`` True)."""
    mask = np.array(mask, dtype=bool, copy=True)
    mask[0, root] = True
    rep = np.where(mask[..., None], np.asarray(noisy, dtype=np.float64), 0.0)
    rep[0, root] = 0.0
    trajectory = np.cumsum(rep[:, root], axis=0) + np.asarray(origin, dtype=np.float64)
    world = rep + trajectory[:, None]
    world[:, root] = trajectory
    world[~mask] = np.nan
    return world


# -- one received sample -----------------------------------------------------------------
@dataclass
class LiveStats:
    """Counts of a live run and per-frame latencies (seconds)."""

    frames_in: int = 0
    frames_out: int = 0
    dropped: int = 0
    malformed: int = 0  # samples of the wrong length
    missing: int = 0  # joint entries sent as NaN (lost joints)
    bad_values: int = 0  # joint entries infinite or beyond max_abs
    reconnects: int = 0
    compute: List[float] = field(default_factory=list)  # receive -> cleaned frame ready
    latency: List[float] = field(default_factory=list)  # source timestamp -> published

    @staticmethod
    def _ms(values, q) -> float:
        return float(np.percentile(values, q) * 1e3) if len(values) else float("nan")

    def summary(self) -> Dict[str, Any]:
        out: Dict[str, Any] = {k: getattr(self, k) for k in
                               ("frames_in", "frames_out", "dropped", "malformed", "missing", "bad_values", "reconnects")}
        for name in ("latency", "compute"):
            values = getattr(self, name)
            out[name + "_ms"] = {"p50": self._ms(values, 50), "p99": self._ms(values, 99),
                                 "max": float(np.max(values) * 1e3) if values else float("nan")}
        return out

    def status(self) -> str:
        tail = self.latency[-2000:]
        return (f"in {self.frames_in}  out {self.frames_out}  dropped {self.dropped}  "
                f"malformed {self.malformed}  bad values {self.bad_values}  missing {self.missing}  "
                f"latency p50 {self._ms(tail, 50):.2f} ms p99 {self._ms(tail, 99):.2f} ms")


class LiveProcessor:
    """Received samples (3J floats, metres) to cleaned world frames through a
    :class:`StreamDenoiser`; faults are counted in ``stats``, never raised."""

    def __init__(self, denoiser: StreamDenoiser, *, max_abs: float = MAX_ABS):
        self.denoiser = denoiser
        self.codec = WorldCodec(denoiser.skeleton)
        self.max_abs = float(max_abs)
        self.stats = LiveStats()
        self.frames: List[np.ndarray] = []  # the cleaned world frames, for a record

    def reset(self) -> None:
        """A new segment (the source came back): filter state and root reference restart."""
        self.denoiser.reset()
        self.codec.reset()

    def frame(self, sample) -> np.ndarray:
        """(J, 3) world frame of a sample, NaN where it carries no usable value."""
        J = self.denoiser.J
        values = np.array(sample, dtype=np.float64) if sample is not None else np.empty(0)  # a copy
        if values.size != 3 * J:
            self.stats.malformed += 1
            return np.full((J, 3), np.nan)
        world = values.reshape(J, 3)
        ok = (np.abs(world) <= self.max_abs).all(axis=1)  # False for NaN too
        if np.count_nonzero(ok) < J:
            lost = np.isnan(world).any(axis=1)
            bad = ~(ok | lost)
            self.stats.missing += int(np.count_nonzero(lost))
            n_bad = int(np.count_nonzero(bad))
            if n_bad:
                self.stats.bad_values += n_bad
                world[bad] = np.nan
        return world

    def warm_up(self) -> None:
        """Run one frame of the rest pose through and reset: first calls (imports, caches,
        a network's first pass) are paid before the first real frame."""
        self.denoiser.step(rest_pose(self.denoiser.skeleton), np.ones(self.denoiser.J, bool))
        self.denoiser.flush()
        self.reset()

    def process(self, sample) -> Optional[np.ndarray]:
        """The cleaned world frame (J, 3) for one sample (None while a look-ahead fills)."""
        self.stats.frames_in += 1
        rep, mask = self.codec.encode(self.frame(sample))
        out = self.denoiser.step(rep, mask)
        if out is None:
            return None
        world = self.codec.decode(out)
        self.frames.append(world)
        self.stats.frames_out += 1
        return world

    def finish(self) -> List[np.ndarray]:
        """Cleaned frames still held by a look-ahead, in order."""
        worlds = [self.codec.decode(out) for out in self.denoiser.flush()]
        self.frames.extend(worlds)
        self.stats.frames_out += len(worlds)
        return worlds


# -- Lab Streaming Layer ----------------------------------------------------------------
def pylsl():
    """The ``pylsl`` module, or a one-line error naming the ``live`` extra."""
    return require("pylsl", extra="live", purpose="live streaming (mocapbench replay / stream)")


@dataclass
class StreamDescription:
    """What a MoCap stream's description says: skeleton, rate, file units and hierarchy."""

    skeleton: Skeleton
    fps: float
    scale: Optional[float] = None
    hierarchy: Optional[str] = None
    name: str = ""


def stream_info(name: str, skeleton: Skeleton, fps: float, *, source_id: Optional[str] = None,
                scale: Optional[float] = None, hierarchy: Optional[str] = None):
    """An LSL StreamInfo for world joint positions (metres, double precision) of
    ``skeleton`` at ``fps``, with the description of the module docstring."""
    lsl = pylsl()
    info = lsl.StreamInfo(name, STREAM_TYPE, 3 * skeleton.n_joints, float(fps), lsl.cf_double64,
                          source_id or f"mocapbench-{name}")
    desc = info.desc()
    channels = desc.append_child("channels")
    for joint in skeleton.names:
        for axis in "XYZ":
            ch = channels.append_child("channel")
            ch.append_child_value("label", f"{joint}_{axis}")
            ch.append_child_value("unit", "meters")
            ch.append_child_value("type", f"Position{axis}")
    desc.append_child_value("fps", repr(float(fps)))
    sk = desc.append_child("skeleton")
    sk.append_child_value("root", str(int(skeleton.root)))
    for j, joint in enumerate(skeleton.names):
        node = sk.append_child("joint")
        node.append_child_value("name", joint)
        node.append_child_value("parent", str(int(skeleton.parents[j])))
        node.append_child_value("offset", " ".join(repr(float(v)) for v in skeleton.offsets[j]))
    if scale is not None:
        desc.append_child_value("file_scale", repr(float(scale)))
    if hierarchy is not None:
        desc.append_child_value("bvh_hierarchy", hierarchy)
    return info


def describe(info) -> StreamDescription:
    """The skeleton and rate an LSL stream's description gives (InputError if it lacks them)."""
    desc = info.desc()
    sk = desc.child("skeleton")
    names, parents, offsets = [], [], []
    joint = sk.child("joint")
    while not joint.empty():
        names.append(joint.child_value("name"))
        parents.append(int(joint.child_value("parent")))
        offsets.append([float(v) for v in joint.child_value("offset").split()])
        joint = joint.next_sibling("joint")
    if not names:
        raise InputError(f"stream {info.name()!r} describes no skeleton: give --skeleton FILE.bvh")
    if 3 * len(names) != info.channel_count():
        raise InputError(f"stream {info.name()!r} has {info.channel_count()} channels, its skeleton "
                         f"{len(names)} joints (3 each)")
    fps = float(desc.child_value("fps") or info.nominal_srate())
    scale = desc.child_value("file_scale")
    hierarchy = desc.child_value("bvh_hierarchy") or None
    skeleton = Skeleton(tuple(names), np.array(parents), np.array(offsets), root=int(sk.child_value("root") or 0))
    return StreamDescription(skeleton, fps, float(scale) if scale else None, hierarchy, info.name())


def open_inlet(name: str, timeout: float, *, max_buflen: int = 60):
    """(inlet, full StreamInfo with its description) of the stream called ``name``, or
    (None, None) when none appears within ``timeout`` seconds. The inlet recovers: it
    reconnects by itself when a source with the same source id comes back."""
    lsl = pylsl()
    found = lsl.resolve_byprop("name", name, 1, timeout)
    if not found:
        return None, None
    inlet = lsl.StreamInlet(found[0], max_buflen=max_buflen, recover=True)
    info = inlet.info(timeout=max(timeout, 1.0))
    inlet.open_stream(timeout=max(timeout, 1.0))  # subscribe now, not on the first pull: nothing is missed
    return inlet, info


def _sleep_until(deadline: float, clock: Callable[[], float]) -> None:
    """Sleep to within about a millisecond of ``deadline``, then spin the rest."""
    while True:
        left = deadline - clock()
        if left <= 0:
            return
        time.sleep(left - 1.5e-3 if left > 2e-3 else 0)  # the last 1.5 ms: yield, then look again


def replay(outlet, frames: np.ndarray, fps: float, *, rate: float = 1.0, loop: bool = False,
           stop: Optional[threading.Event] = None, on_frame: Optional[Callable[[int, float], None]] = None) -> int:
    """Push (T, J, 3) world frames to ``outlet`` at ``fps * rate``, each stamped with the
    time it is due (the LSL clock); ``loop`` repeats until ``stop`` is set. Returns the
    number of frames pushed. The schedule is absolute, so a late frame does not delay the
    rest."""
    lsl = pylsl()
    period = 1.0 / (float(fps) * float(rate))
    flat = np.ascontiguousarray(np.asarray(frames, dtype=np.float64).reshape(len(frames), -1))
    start = lsl.local_clock() + 0.05
    pushed = 0
    while True:
        for row in flat:
            if stop is not None and stop.is_set():
                return pushed
            due = start + pushed * period
            _sleep_until(due, lsl.local_clock)
            outlet.push_sample(row, due)
            if on_frame is not None:
                on_frame(pushed, due)
            pushed += 1
        if not loop:
            return pushed


def run_stream(processor: LiveProcessor, inlet, outlet, *, stop: Optional[threading.Event] = None,
               lost_after: float = 1.0, status: Optional[Callable[[str], None]] = None,
               status_every: float = 0.5, max_frames: Optional[int] = None, exit_after: Optional[float] = None,
               log: Callable[[str], None] = lambda s: print(s, file=sys.stderr)) -> LiveStats:
    """Receive samples from ``inlet`` (:func:`open_inlet`), clean them and push them to ``outlet``
    with the source's timestamps, until ``stop`` is set (or ``max_frames`` came in).

    A source silent for ``lost_after`` seconds is reported lost; the inlet reconnects when
    it comes back (same source id), which is reported and starts a new segment
    (:meth:`LiveProcessor.reset`). A timestamp gap of more than 1.5 frame periods counts the
    frames missing in it as dropped. Latency is the LSL clock at publication minus the
    source timestamp (corrected for the source's clock offset). With ``exit_after``, a
    source silent that many seconds ends the run instead. Samples still queued in the inlet
    when ``stop`` is set are left unprocessed; a look-ahead's held frames are flushed.
    """
    lsl = pylsl()
    name = inlet.info().name()
    processor.warm_up()
    inlet.open_stream(timeout=10.0)
    stats = processor.stats
    period = 1.0 / processor.denoiser.fps
    last_ts: Optional[float] = None
    last_seen = time.monotonic()
    lost = False
    pending: deque = deque()  # source timestamps of frames a look-ahead still holds
    next_status = time.monotonic() + status_every
    offset = 0.0
    try:
        while not (stop is not None and stop.is_set()):
            if max_frames is not None and stats.frames_in >= max_frames:
                break
            try:
                sample, ts = inlet.pull_sample(timeout=0.05)
            except lsl.LostError:
                sample, ts = None, None
            now = time.monotonic()
            if sample is None:
                if exit_after is not None and stats.frames_in and now - last_seen > exit_after:
                    log(f"source {name!r} silent for {exit_after:g} s: stopping")
                    break
                if not lost and stats.frames_in and now - last_seen > lost_after:
                    lost = True
                    log(f"source {name!r} lost: waiting for it to come back")
                if status is not None and now >= next_status:
                    status(stats.status())
                    next_status = now + status_every
                continue
            last_seen = now
            if lost:
                lost = False
                stats.reconnects += 1
                processor.reset()
                pending.clear()
                last_ts = None
                offset = inlet.time_correction(timeout=1.0)
                log(f"source {name!r} is back: a new segment starts")
            elif stats.frames_in == 0:
                offset = inlet.time_correction(timeout=1.0)
            received = lsl.local_clock()
            if last_ts is not None:
                gap = ts - last_ts
                if gap > 1.5 * period:
                    stats.dropped += int(round(gap / period)) - 1
                elif gap <= 0:  # out of order or repeated: the stream keeps its order
                    stats.dropped += 1
                    continue
            last_ts = ts
            pending.append(ts)
            world = processor.process(sample)
            if world is not None:
                ready = lsl.local_clock()
                stats.compute.append(ready - received)
                source_ts = pending.popleft()
                outlet.push_sample(world.ravel(), source_ts)
                stats.latency.append(lsl.local_clock() - (source_ts + offset))
            if status is not None and now >= next_status:
                status(stats.status())
                next_status = now + status_every
    finally:
        for world in processor.finish():
            outlet.push_sample(world.ravel(), pending.popleft() if pending else lsl.local_clock())
        inlet.close_stream()
        linger(outlet)
    return stats


#: seconds an outlet is kept open after its last sample, so receivers get it before it closes
LINGER_S = 0.5


def linger(outlet, seconds: float = LINGER_S) -> None:
    """Keep ``outlet`` open ``seconds`` longer while it has consumers: LSL sends in the
    background, and an outlet closed right after its last push can drop that sample."""
    if outlet.have_consumers():
        time.sleep(seconds)


# -- the record ----------------------------------------------------------------------------
def record_bvh(description: StreamDescription, frames: Sequence[np.ndarray], path, *, force: bool = False,
               skeleton_file=None) -> Dict[str, Any]:
    """Write cleaned world frames (metres) as a BVH of the stream's skeleton, through the IK
    writer of ``mocapbench denoise`` (:func:`mocapbench.denoise.positions_to_bvh`), atomically,
    never over an existing file without ``force``. The skeleton comes from ``skeleton_file``
    or the hierarchy in the stream's description."""
    if not frames:
        raise MocapbenchError(f"no cleaned frames to record in {path}")
    if skeleton_file is not None:
        template = bvhfile.load(skeleton_file)
    elif description.hierarchy:
        template = bvhfile.loads(description.hierarchy.rstrip() + "\nMOTION\nFrames: 0\nFrame Time: "
                                 f"{1.0 / description.fps!r}\n", path=f"<stream {description.name}>")
    else:
        raise MocapbenchError("the stream's description has no BVH hierarchy: give --skeleton FILE.bvh to record")
    b = bvhfile.BVH(template.skeleton, np.zeros((len(frames), template.skeleton.n_channels)), 1.0 / description.fps)
    capture = dn.load_capture(b, units=description.scale)
    if capture.skeleton.n_joints != description.skeleton.n_joints:
        raise MocapbenchError(f"the record's skeleton has {capture.skeleton.n_joints} body joints, the stream "
                              f"{description.skeleton.n_joints}")
    world = np.stack(frames) / capture.scale
    out, info = dn.positions_to_bvh(b, world, capture.skeleton, capture.offsets, capture.scale)
    dn.write_outputs({Path(path): bvhfile.dumps(out)}, force=force)
    return {"path": str(path), "frames": len(frames), "notes": info["notes"]}


def hierarchy_text(path) -> str:
    """The HIERARCHY part of a BVH file (everything before MOTION)."""
    text = bvhfile._read_text(path)
    cut = text.find("MOTION")
    if cut < 0:
        raise InputError("no MOTION section", path=str(path))
    return text[:cut]


__all__ = [
    "StreamDenoiser",
    "NotStreamableError",
    "WorldCodec",
    "LiveProcessor",
    "LiveStats",
    "StreamDescription",
    "replay_world",
    "stream_info",
    "describe",
    "open_inlet",
    "replay",
    "run_stream",
    "record_bvh",
    "hierarchy_text",
]
