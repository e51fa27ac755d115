"""``synthetic``: procedural whole-body human motion that needs no download.

The embedded default data set, so the benchmark runs on a fresh machine. Each clip is built
from joint rotations that are smooth functions of continuous time (walk cycles with leg
swing, knee flexion, arm counter-swing and turning paths; waving; squats; reaching; idle
sway), so changing ``fps`` resamples the same motion. Forward kinematics gives positions;
the root is then placed so that the lowest contact point (a heel or a toe tip) touches the
floor, and moved horizontally so that this contact point stays put from frame to frame:
the pelvis bob, lateral sway and travel of a walk follow from the legs, and planted feet
do not slide.

Deterministic by ``seed``: clip ``i`` draws its parameters from
``numpy.random.default_rng([seed, i])`` only. The skeleton is a typical 21-joint mocap body
(the joint names of the Bandai-Namco set without its ``joint_Root``) for a person of about
1.75 m, in metres, Y up, facing +Z, left side on +X, standing upright with the arms hanging
in the rest pose.
"""

from __future__ import annotations

from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from mocapbench.errors import InputError

from .kinematics import axis_rotation
from .registry import Dataset, register_dataset
from .representation import to_representation
from .skeleton import Clip, Skeleton

# name, parent, offset from the parent (metres) in the rest pose
_JOINTS = [
    ("Hips", None, (0.0, 0.0, 0.0)),
    ("Spine", "Hips", (0.0, 0.10, 0.0)),
    ("Chest", "Spine", (0.0, 0.16, 0.0)),
    ("Neck", "Chest", (0.0, 0.23, -0.01)),
    ("Head", "Neck", (0.0, 0.11, 0.02)),
    ("Shoulder_L", "Chest", (0.04, 0.18, -0.01)),
    ("UpperArm_L", "Shoulder_L", (0.15, 0.0, 0.0)),
    ("LowerArm_L", "UpperArm_L", (0.0, -0.29, 0.0)),
    ("Hand_L", "LowerArm_L", (0.0, -0.25, 0.0)),
    ("Shoulder_R", "Chest", (-0.04, 0.18, -0.01)),
    ("UpperArm_R", "Shoulder_R", (-0.15, 0.0, 0.0)),
    ("LowerArm_R", "UpperArm_R", (0.0, -0.29, 0.0)),
    ("Hand_R", "LowerArm_R", (0.0, -0.25, 0.0)),
    ("UpperLeg_L", "Hips", (0.09, -0.06, 0.0)),
    ("LowerLeg_L", "UpperLeg_L", (0.0, -0.43, 0.0)),
    ("Foot_L", "LowerLeg_L", (0.0, -0.42, 0.0)),
    ("Toes_L", "Foot_L", (0.0, -0.06, 0.14)),
    ("UpperLeg_R", "Hips", (-0.09, -0.06, 0.0)),
    ("LowerLeg_R", "UpperLeg_R", (0.0, -0.43, 0.0)),
    ("Foot_R", "LowerLeg_R", (0.0, -0.42, 0.0)),
    ("Toes_R", "Foot_R", (0.0, -0.06, 0.14)),
]
NAMES = tuple(n for n, _, _ in _JOINTS)
J = {n: i for i, n in enumerate(NAMES)}
# Points of the feet that touch the floor, as offsets in a joint's frame: heel below the
# ankle, toe tip ahead of the ball of the foot. Rest pose: both at height 0 with the root
# at 0.99 m.
_CONTACTS = [("Foot_L", (0.0, -0.08, -0.05)), ("Toes_L", (0.0, -0.02, 0.05)),
             ("Foot_R", (0.0, -0.08, -0.05)), ("Toes_R", (0.0, -0.02, 0.05))]

KINDS = ("walk", "wave", "squat", "walk", "reach", "idle")  # clip i has kind KINDS[i % 6]


def synthetic_skeleton() -> Skeleton:
    parents = np.array([-1 if p is None else J[p] for _, p, _ in _JOINTS])
    offsets = np.array([o for _, _, o in _JOINTS], dtype=np.float64)
    return Skeleton(NAMES, parents, offsets, root=0)


SKELETON = synthetic_skeleton()


# -- rotations and the pose ----------------------------------------------------------------
# Written out here rather than through datasets.kinematics (euler_to_matrix, forward_kinematics),
# which give the same values to within 1 ulp: the CI baseline pins the synthetic clips bit for
# bit, and a last-bit change moves the tuned pca and gru rows past the gate's tolerance.
def euler(angles: np.ndarray) -> np.ndarray:
    """(..., 3) angles (x, y, z) in radians -> (..., 3, 3) ``Ry @ Rz @ Rx`` (X applied first).

    Conventions with a limb hanging down (-Y) in a body facing +Z: a negative X angle swings
    it forward (hip or shoulder flexion), a positive one backward (knee flexion); a positive
    X angle tilts an upward bone (the spine) forward and turns the toes down. A positive Z
    angle moves a hanging limb towards +X (outwards on the left, inwards on the right).
    """
    ca, sa = np.cos(angles[..., 0]), np.sin(angles[..., 0])
    cb, sb = np.cos(angles[..., 1]), np.sin(angles[..., 1])
    cc, sc = np.cos(angles[..., 2]), np.sin(angles[..., 2])
    # Rz @ Rx, written out, then Ry on the left (cheaper than stacking three matrices)
    m0 = (cc, -sc * ca, sc * sa)
    m1 = (sc, cc * ca, -cc * sa)
    m2 = (0.0, sa, ca)
    out = np.empty(angles.shape[:-1] + (3, 3))
    for k in range(3):
        out[..., 0, k] = cb * m0[k] + sb * m2[k]
        out[..., 1, k] = m1[k]
        out[..., 2, k] = -sb * m0[k] + cb * m2[k]
    return out


def pose(local: np.ndarray, root_rot: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Positions relative to the root (T, J, 3) and global rotations (T, J, 3, 3) of
    :data:`SKELETON`: :func:`~mocapbench.datasets.kinematics.forward_kinematics` with the
    root's rotation applied and the root at the origin.

    ``local`` (T, J, 3, 3) rotates each joint's children; ``root_rot`` (T, 3, 3) orients the
    root. The loop runs over joints (parents come first), vectorized over frames.
    """
    t = local.shape[0]
    glob = np.empty_like(local)
    pos = np.zeros((t, SKELETON.n_joints, 3))
    for j, p in enumerate(SKELETON.parents):
        if p < 0:
            glob[:, j] = root_rot @ local[:, j]
        else:
            glob[:, j] = glob[:, p] @ local[:, j]
            pos[:, j] = pos[:, p] + glob[:, p] @ SKELETON.offsets[j]
    return pos, glob


def _contact_points(pos, glob) -> np.ndarray:
    """(T, 4, 3) heel and toe tip of both feet, relative to the root."""
    return np.stack([pos[:, J[n]] + glob[:, J[n]] @ np.asarray(o) for n, o in _CONTACTS], axis=1)


def place_on_floor(rel: np.ndarray, glob: np.ndarray, start_xz=(0.0, 0.0)) -> np.ndarray:
    """(T, 3) root trajectory: lowest contact point on the floor, and planted.

    Height: the lowest heel or toe tip is at y = 0 on every frame. Travel: between two
    frames the root moves so that the lowest contact point keeps its horizontal world
    position. When the lowest point changes from ``a`` to ``b`` between frames, the moment
    of the change is interpolated from their heights and the step is split: ``a`` stays
    planted for the first part, ``b`` for the rest; so the path hardly depends on the frame
    rate. The travel is a cumulative sum of those per-frame steps.
    """
    c = _contact_points(rel, glob)
    h = c[:, :, 1]
    frames = np.arange(len(c))
    lowest = np.argmin(h, axis=1)
    root = np.zeros((rel.shape[0], 3))
    root[:, 1] = -h[frames, lowest]
    a, b, now = lowest[:-1], lowest[1:], frames[1:]
    before = now - 1
    d_prev = h[before, a] - h[before, b]  # <= 0: a was the lower one
    d_now = h[now, a] - h[now, b]  # >= 0: b is now
    span = d_now - d_prev
    alpha = np.where(span > 0, -d_prev / np.where(span > 0, span, 1.0), 0.0)  # share of the step on a
    move_a = c[now, a][:, [0, 2]] - c[before, a][:, [0, 2]]
    move_b = c[now, b][:, [0, 2]] - c[before, b][:, [0, 2]]
    step = -(alpha[:, None] * move_a + (1.0 - alpha[:, None]) * move_b)
    root[1:, [0, 2]] = np.cumsum(step, axis=0)
    root[:, 0] += start_xz[0]
    root[:, 2] += start_xz[1]
    return root


# -- smooth time functions ---------------------------------------------------------------------
def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _window(t, start, length, ramp):
    """1 inside [start, start+length], smooth ramps of ``ramp`` seconds at both ends."""
    return _smoothstep((t - start) / ramp) * (1.0 - _smoothstep((t - (start + length - ramp)) / ramp))


def _pulse(t, start, length):
    """sin^2 bump from 0 to 1 and back over [start, start+length] (C1-smooth), 0 outside."""
    x = (t - start) / length
    return np.where((x > 0) & (x < 1), np.sin(np.pi * np.clip(x, 0, 1)) ** 2, 0.0)


def _bump(phase, centre, sharpness):
    """A periodic bump of height 1 at ``centre`` (von Mises shape)."""
    return np.exp(sharpness * (np.cos(phase - centre) - 1.0))


def _events(rng, seconds, dur_range, gap_range, start_range=(0.2, 0.8)) -> List[Tuple[float, float]]:
    """(start, length) of back-to-back motion events filling a clip."""
    out, t = [], rng.uniform(*start_range)
    while True:
        d = rng.uniform(*dur_range)
        if t + d > seconds - 0.1:
            break
        out.append((t, d))
        t += d + rng.uniform(*gap_range)
    if not out:  # a short clip still gets one event
        d = max(0.3, min(dur_range[0], seconds * 0.8))
        out.append((max(0.0, (seconds - d) / 2), d))
    return out


# -- motion ------------------------------------------------------------------------------------
class _Motion:
    """Joint angles (T, J, 3), pelvis angles (T, 3) and heading (T,) being built for one clip."""

    def __init__(self, t: np.ndarray):
        self.t = t
        self.angles = np.zeros((len(t), len(NAMES), 3))
        self.pelvis = np.zeros((len(t), 3))
        self.heading = np.zeros(len(t))

    def add(self, joint: str, x=0.0, y=0.0, z=0.0):
        j = J[joint]
        self.angles[:, j, 0] += x
        self.angles[:, j, 1] += y
        self.angles[:, j, 2] += z

    def side(self, name: str, side: str, x=0.0, y=0.0, z=0.0):
        """Add to ``name_side``; y and z are mirrored (negated) on the right."""
        m = 1.0 if side == "L" else -1.0
        self.add(f"{name}_{side}", x, m * y, m * z)

    def leg(self, side: str, hip, knee, extra_foot=0.0, toe=0.0, pitch=0.0):
        """Hip flexion, knee flexion (radians, positive = anatomical flexion), and the foot
        kept level with the floor plus ``extra_foot`` (positive = heel up). ``pitch`` is the
        forward pelvis tilt this same movement adds, which the foot must also undo."""
        self.side("UpperLeg", side, x=-hip)
        self.side("LowerLeg", side, x=knee)
        self.side("Foot", side, x=hip - knee - pitch + extra_foot)
        self.side("Toes", side, x=toe)


def _stand(m: _Motion, rng, calm: float = 1.0):
    """Quiet standing: weight shift, breathing, looking around, relaxed arms."""
    t = m.t
    # Weight shift: both legs lean the same way and the feet tilt back (a parallelogram), so
    # the pelvis sways sideways over feet that stay flat and planted.
    sway = calm * rng.uniform(0.015, 0.05) * np.sin(2 * np.pi * t / rng.uniform(3.0, 7.0) + rng.uniform(0, 6.3))
    for s in "LR":
        m.add(f"UpperLeg_{s}", z=sway)
        m.add(f"Foot_{s}", z=-sway)
    knee = calm * rng.uniform(0.0, 0.08) * (1 + np.sin(2 * np.pi * t / rng.uniform(4, 9) + rng.uniform(0, 6.3))) / 2
    for s in "LR":
        m.leg(s, hip=0.5 * knee + 0.02, knee=knee + 0.04)
    breathe = 0.02 * np.sin(2 * np.pi * t / rng.uniform(3.0, 5.0) + rng.uniform(0, 6.3))
    m.add("Chest", x=breathe)
    m.add("Spine", x=rng.uniform(-0.02, 0.06), y=calm * 0.08 * np.sin(2 * np.pi * t / rng.uniform(5, 11)))
    look = calm * rng.uniform(0.1, 0.6) * np.sin(2 * np.pi * t / rng.uniform(4, 10) + rng.uniform(0, 6.3))
    m.add("Neck", x=0.05 * np.sin(2 * np.pi * t / rng.uniform(3, 8)), y=0.4 * look)
    m.add("Head", x=rng.uniform(-0.1, 0.1), y=0.6 * look)
    for s in "LR":
        f = 2 * np.pi / rng.uniform(3, 8)
        m.side("UpperArm", s, x=0.05 * np.sin(f * t + rng.uniform(0, 6.3)), z=rng.uniform(0.06, 0.15))
        m.side("LowerArm", s, x=-rng.uniform(0.1, 0.35))
    m.heading[:] = rng.uniform(-np.pi, np.pi)


# Sagittal gait curves of normal walking, in degrees, every 5% of the cycle from heel strike
# (rounded from the textbook averages, e.g. Winter, "Biomechanics and Motor Control of Human
# Movement"): hip flexion, knee flexion, the foot's pitch against the floor (positive: heel
# up) and the toes' bend that keeps them flat while the heel rises.
_GAIT_DEG = {
    "hip": [30, 29, 26, 22, 18, 14, 10, 6, 2, -2, -6, -9, -8, -2, 8, 17, 24, 29, 31, 31],
    "knee": [5, 12, 17, 18, 16, 12, 9, 6, 5, 5, 8, 18, 35, 50, 60, 62, 55, 40, 22, 8],
    "foot": [-18, -8, 0, 0, 0, 0, 0, 0, 2, 6, 12, 22, 35, 40, 30, 15, 5, -5, -12, -17],
    "toes": [0, 0, 0, 0, 0, 0, 0, 0, -2, -6, -12, -20, -28, -20, -5, 0, 0, 0, 0, 0],
}
_HARMONICS = 5  # a truncated Fourier series: smooth and periodic in the phase


def _fourier(samples) -> np.ndarray:
    return np.fft.rfft(np.radians(np.asarray(samples, dtype=np.float64)))[: _HARMONICS + 1] / len(samples)


_GAIT = {k: _fourier(v) for k, v in _GAIT_DEG.items()}


def _gait(name: str, u: np.ndarray) -> np.ndarray:
    """A gait curve (radians) at cycle fraction ``u`` (0 = heel strike), any real u."""
    c = _GAIT[name]
    k = np.arange(1, len(c))
    arg = 2 * np.pi * np.multiply.outer(u, k)
    return c[0].real + 2 * (np.cos(arg) @ c[1:].real - np.sin(arg) @ c[1:].imag)


def _walk(m: _Motion, rng):
    t = m.t
    # Gait phase (cycles): stride frequency f0 (Hz) with a slow speed change, integrated in
    # closed form so the phase is a function of time, whatever the frame rate.
    f0 = rng.uniform(0.8, 1.05)
    mod, period, c = rng.uniform(0.0, 0.12), rng.uniform(4.0, 9.0), rng.uniform(0, 2 * np.pi)
    w = 2 * np.pi / period
    u = rng.random() + f0 * (t - mod / w * (np.cos(w * t + c) - np.cos(c)))
    stride = rng.uniform(0.8, 1.0) + 0.6 * (f0 - 0.8)  # faster walks take longer steps
    knee_gain = rng.uniform(0.85, 1.1)
    tilt = rng.uniform(0.0, 0.12)
    m.pelvis[:, 0] = tilt  # forward tilt
    m.pelvis[:, 1] = -rng.uniform(0.04, 0.09) * np.cos(2 * np.pi * u) * stride  # turns with the swing leg
    roll = rng.uniform(0.03, 0.07) * np.sin(2 * np.pi * u)  # the swing side drops
    m.pelvis[:, 2] = roll
    lateral = -rng.uniform(0.015, 0.035) * np.sin(2 * np.pi * u) / 0.85  # pelvis over the stance foot
    for s, us in (("L", u), ("R", u + 0.5)):
        # The table's thigh angles read against a pelvis tilted ~9 deg forward; ``tilt`` only
        # changes the posture, not where the feet go (with this the heel strikes first).
        hip = tilt - 0.05 + stride * (_gait("hip", us) - 0.1)
        knee = knee_gain * _gait("knee", us)
        m.leg(s, hip=hip, knee=knee, extra_foot=_gait("foot", us), toe=_gait("toes", us), pitch=tilt)
        m.add(f"UpperLeg_{s}", y=-m.pelvis[:, 1], z=-roll + lateral)  # feet keep pointing ahead
        m.add(f"Foot_{s}", z=-lateral)
    # Upper body: the chest turns against the pelvis, the arms swing against the legs.
    m.add("Spine", x=rng.uniform(0.0, 0.08) - 0.5 * tilt, y=0.5 * -m.pelvis[:, 1], z=-0.5 * roll)
    m.add("Chest", x=-0.3 * tilt, y=0.6 * -m.pelvis[:, 1], z=-0.3 * roll)
    m.add("Neck", x=rng.uniform(-0.05, 0.05), y=-0.2 * -m.pelvis[:, 1])
    m.add("Head", x=rng.uniform(-0.1, 0.05) + 0.03 * np.sin(4 * np.pi * u),
          y=rng.uniform(-0.2, 0.2) * np.sin(2 * np.pi * t / rng.uniform(4, 8)))
    arm = rng.uniform(0.2, 0.4) * stride
    elbow = rng.uniform(0.25, 0.45)
    for s, us in (("L", u + 0.5), ("R", u)):
        swing = -arm * np.cos(2 * np.pi * us)  # forward while the opposite leg is
        m.side("UpperArm", s, x=-swing - 0.1, z=rng.uniform(0.08, 0.16))
        m.side("LowerArm", s, x=-(elbow + 0.4 * np.clip(swing, 0, None)))
    # Path: straight, a steady curve or an S-bend.
    kind = rng.integers(3)
    psi0 = rng.uniform(-np.pi, np.pi)
    if kind == 0:
        m.heading[:] = psi0
    elif kind == 1:
        m.heading[:] = psi0 + rng.choice([-1, 1]) * rng.uniform(0.15, 0.45) * t
    else:
        a, p = rng.uniform(0.3, 0.7), rng.uniform(4.0, 8.0)
        m.heading[:] = psi0 + a * p / (2 * np.pi) * (1 - np.cos(2 * np.pi * t / p))


def _wave(m: _Motion, rng, seconds: float):
    _stand(m, rng, calm=0.6)
    t = m.t
    for start, length in _events(rng, seconds, (2.5, 4.0), (0.5, 1.5)):
        sides = ["L", "R", "LR"][rng.choice(3, p=[0.45, 0.45, 0.1])]
        e = _window(t, start, length, 0.9)
        freq, amp = rng.uniform(1.2, 2.5), rng.uniform(0.25, 0.45)
        lift = rng.uniform(1.8, 2.3)  # upper arm out and up
        for s in sides:
            osc = amp * np.sin(2 * np.pi * freq * (t - start))
            m.side("UpperArm", s, x=-rng.uniform(0.1, 0.4) * e, z=lift * e)
            m.side("LowerArm", s, z=e * (np.pi - lift + osc), x=-0.2 * e)  # forearm upright, waving
            m.side("Hand", s, z=0.3 * e * osc)
        m.add("Spine", z=0.05 * e * (1 if sides == "R" else -1 if sides == "L" else 0))


def _squat(m: _Motion, rng, seconds: float):
    _stand(m, rng, calm=0.3)
    t = m.t
    depth_all = rng.uniform(0.55, 1.0)
    arms_forward = rng.random() < 0.6
    for start, length in _events(rng, seconds, (2.0, 3.2), (0.2, 1.0)):
        s = depth_all * rng.uniform(0.8, 1.0) * _pulse(t, start, length)
        m.pelvis[:, 0] += 0.35 * s  # pelvis tips forward, the torso leans to keep balance
        for side in "LR":
            m.leg(side, hip=1.55 * s, knee=2.0 * s, pitch=0.35 * s)
        m.add("Spine", x=0.25 * s)
        m.add("Chest", x=0.1 * s)
        m.add("Neck", x=-0.35 * s)
        for side in "LR":
            m.side("UpperArm", side, x=-(1.4 if arms_forward else 0.4) * s)
            m.side("LowerArm", side, x=-(0.1 if arms_forward else 0.9) * s)


def _reach(m: _Motion, rng, seconds: float):
    _stand(m, rng, calm=0.5)
    t = m.t
    for start, length in _events(rng, seconds, (1.4, 2.4), (0.1, 0.6)):
        e = _pulse(t, start, length)
        s = "L" if rng.random() < 0.5 else "R"
        height = rng.uniform(0.0, 1.0)  # 0 = low (to the floor), 1 = high (overhead)
        flex = 0.6 + 2.0 * height
        across = rng.uniform(-0.3, 0.9)  # negative: across the body
        m.side("UpperArm", s, x=-flex * e, z=across * e)
        m.side("LowerArm", s, x=-0.15 * e)  # straightens from the resting bend
        m.side("Shoulder", s, z=0.15 * height * e)
        lean = (0.45 * (1 - height) + 0.1) * e
        m.add("Spine", x=0.6 * lean, y=(0.25 if s == "L" else -0.25) * across * e)
        m.add("Chest", x=0.4 * lean)
        if height < 0.3:  # a low reach bends the knees too
            bend = (0.3 - height) / 0.3 * 0.9 * e
            m.pelvis[:, 0] += 0.3 * bend
            for side in "LR":
                m.leg(side, hip=0.8 * bend, knee=1.2 * bend, pitch=0.3 * bend)


def _idle(m: _Motion, rng, seconds: float):
    _stand(m, rng, calm=rng.uniform(1.0, 1.6))
    t = m.t
    # now and then a hand goes to the hip or the face
    for start, length in _events(rng, seconds, (1.8, 3.0), (0.5, 2.0), start_range=(0.3, 1.5)):
        e = _window(t, start, length, 0.8)
        s = "L" if rng.random() < 0.5 else "R"
        if rng.random() < 0.5:  # hand on the hip
            m.side("UpperArm", s, z=0.5 * e, x=0.2 * e)
            m.side("LowerArm", s, x=-1.6 * e, y=0.5 * e)
        else:  # hand to the face
            m.side("UpperArm", s, x=-0.5 * e, z=-0.1 * e)
            m.side("LowerArm", s, x=-2.2 * e)


def generate(kind: str, index: int, seed: int = 0, seconds: float = 8.0, fps: float = 30.0) -> np.ndarray:
    """(T, J, 3) world positions of one clip, T = round(seconds * fps)."""
    rng = np.random.default_rng([int(seed), int(index)])
    n = max(1, int(round(seconds * fps)))
    t = np.arange(n) / fps
    m = _Motion(t)
    if kind == "walk":
        _walk(m, rng)
    elif kind == "wave":
        _wave(m, rng, seconds)
    elif kind == "squat":
        _squat(m, rng, seconds)
    elif kind == "reach":
        _reach(m, rng, seconds)
    elif kind == "idle":
        _idle(m, rng, seconds)
    else:
        raise InputError(f"unknown synthetic motion {kind!r}; use one of {sorted(set(KINDS))}")
    local = euler(m.angles)
    pelvis = euler(m.pelvis)
    root_rot = axis_rotation("Y", m.heading, degrees=False) @ pelvis
    rel, glob = pose(local, root_rot)
    start = rng.uniform(-2.0, 2.0, size=2)
    return rel + place_on_floor(rel, glob, start)[:, None, :]


@register_dataset("synthetic")
class SyntheticDataset(Dataset):
    """Procedural whole-body motion (walk, wave, squat, reach, idle) on a 21-joint body;
    no download, deterministic by seed."""

    name = "synthetic"

    def __init__(self, n_clips: int = 24, seconds: float = 8.0, fps: float = 30.0, seed: int = 0,
                 kinds: Optional[Sequence[str]] = None):
        super().__init__()
        if int(n_clips) != n_clips or n_clips < 1:
            raise InputError(f"synthetic: n_clips must be a positive integer, not {n_clips!r}")
        if not seconds > 0 or not fps > 0:
            raise InputError(f"synthetic: seconds and fps must be positive (got {seconds!r}, {fps!r})")
        if seconds * fps < 1:
            raise InputError(f"synthetic: {seconds} s at {fps} fps is less than one frame")
        cycle = KINDS if kinds is None else tuple(kinds)
        unknown = sorted(set(cycle) - set(KINDS))
        if unknown or not cycle:
            raise InputError(f"synthetic: unknown motion kinds {unknown}; use some of {sorted(set(KINDS))}")
        self.n_clips, self.seconds, self.fps, self.seed, self.kinds = int(n_clips), float(seconds), float(fps), int(seed), kinds
        self._names: Dict[str, Tuple[str, int]] = {
            f"synthetic_{cycle[i % len(cycle)]}_{i:03d}": (cycle[i % len(cycle)], i) for i in range(self.n_clips)
        }

    def clip_names(self) -> List[str]:
        return list(self._names)

    def load_clip(self, name: str) -> Clip:
        if name not in self._names:
            raise InputError(f"synthetic: no clip {name!r} (there are {self.n_clips}, e.g. {next(iter(self._names))})")
        kind, index = self._names[name]
        world = generate(kind, index, self.seed, self.seconds, self.fps)
        return Clip(name, to_representation(world, SKELETON.root), SKELETON, self.fps,
                    origin=world[0, SKELETON.root].copy(), source=f"synthetic:{kind}:seed={self.seed}")

    @property
    def skeleton(self) -> Skeleton:
        return SKELETON


__all__ = ["SyntheticDataset", "SKELETON", "synthetic_skeleton", "generate", "euler", "pose",
           "place_on_floor", "KINDS"]
