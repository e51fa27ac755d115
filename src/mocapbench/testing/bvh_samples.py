"""Synthetic BVH files for tests and examples (no real data needed).

:func:`cmu_style_bvh` writes a file laid out like the CMU motion-capture database's BVH
release: ROOT ``Hips`` with 6 channels (``Xposition Yposition Zposition Zrotation Yrotation
Xrotation``), every other joint 3 rotation channels (``Zrotation Yrotation Xrotation``), 31
joints with CMU names, zero-length helper bones (``LHipJoint``, ``LeftFingerBase``, ...) and
7 End Sites. Offsets are in centimetres for a body about 1.7 m tall, Y up, facing +Z; the
motion is a smooth, deterministic walk-like sway along +Z.
"""

from __future__ import annotations

from typing import List, Tuple

import numpy as np

# (name, parent name, offset in cm). CMU's proportions, rescaled to a ~1.7 m body.
CMU_JOINTS: List[Tuple[str, str, Tuple[float, float, float]]] = [
    ("Hips", "", (0.0, 0.0, 0.0)),
    ("LHipJoint", "Hips", (0.0, 0.0, 0.0)),
    ("LeftUpLeg", "LHipJoint", (11.18, -12.17, 4.22)),
    ("LeftLeg", "LeftUpLeg", (5.53, -43.96, 0.0)),
    ("LeftFoot", "LeftLeg", (5.37, -42.67, 0.0)),
    ("LeftToeBase", "LeftFoot", (1.33, -3.65, 14.48)),
    ("RHipJoint", "Hips", (0.0, 0.0, 0.0)),
    ("RightUpLeg", "RHipJoint", (-10.87, -12.17, 4.22)),
    ("RightLeg", "RightUpLeg", (-5.52, -43.92, 0.0)),
    ("RightFoot", "RightLeg", (-5.25, -42.38, 0.0)),
    ("RightToeBase", "RightFoot", (-1.55, -4.27, 14.40)),
    ("LowerBack", "Hips", (0.0, 0.0, 0.0)),
    ("Spine", "LowerBack", (0.13, 13.87, -0.95)),
    ("Spine1", "Spine", (0.07, 13.93, -0.40)),
    ("Neck", "Spine1", (0.0, 0.0, 0.0)),
    ("Neck1", "Neck", (0.05, 10.58, 1.01)),
    ("Head", "Neck1", (0.23, 10.53, -0.68)),
    ("LeftShoulder", "Spine1", (0.0, 0.0, 0.0)),
    ("LeftArm", "LeftShoulder", (23.91, 6.10, -1.17)),
    ("LeftForeArm", "LeftArm", (32.84, 0.0, 0.0)),
    ("LeftHand", "LeftForeArm", (22.65, 0.0, 0.0)),
    ("LeftFingerBase", "LeftHand", (0.0, 0.0, 0.0)),
    ("LeftHandIndex1", "LeftFingerBase", (4.46, 0.0, 0.0)),
    ("LThumb", "LeftHand", (0.0, 0.0, 0.0)),
    ("RightShoulder", "Spine1", (0.0, 0.0, 0.0)),
    ("RightArm", "RightShoulder", (-23.61, 5.13, -2.20)),
    ("RightForeArm", "RightArm", (-33.93, 0.0, 0.0)),
    ("RightHand", "RightForeArm", (-22.71, 0.0, 0.0)),
    ("RightFingerBase", "RightHand", (0.0, 0.0, 0.0)),
    ("RightHandIndex1", "RightFingerBase", (-4.93, 0.0, 0.0)),
    ("RThumb", "RightHand", (0.0, 0.0, 0.0)),
]

CMU_END_SITES = {
    "LeftToeBase": (0.0, 0.0, 7.51),
    "RightToeBase": (0.0, 0.0, 7.53),
    "Head": (0.09, 10.97, -0.32),
    "LeftHandIndex1": (3.60, 0.0, 0.0),
    "LThumb": (3.65, 0.0, 3.65),
    "RightHandIndex1": (-3.60, 0.0, 0.0),
    "RThumb": (-3.49, 0.0, 3.49),
}

ROOT_CHANNELS = "Xposition Yposition Zposition Zrotation Yrotation Xrotation"
JOINT_CHANNELS = "Zrotation Yrotation Xrotation"
#: Standing height of the root above the floor, in cm.
HIPS_HEIGHT = 103.0


def _children(name: str) -> List[str]:
    return [n for n, p, _ in CMU_JOINTS if p == name]


def _hierarchy() -> str:
    lines = ["HIERARCHY"]
    offsets = {n: o for n, _, o in CMU_JOINTS}

    def write(name: str, depth: int):
        ind = "\t" * depth
        lines.append(f"{ind}{'ROOT' if depth == 0 else 'JOINT'} {name}")
        lines.append(ind + "{")
        lines.append(f"{ind}\tOFFSET " + " ".join(f"{v:.5f}" for v in offsets[name]))
        chans = ROOT_CHANNELS if depth == 0 else JOINT_CHANNELS
        lines.append(f"{ind}\tCHANNELS {len(chans.split())} {chans}")
        for child in _children(name):
            write(child, depth + 1)
        if name in CMU_END_SITES:
            lines.extend([f"{ind}\tEnd Site", f"{ind}\t{{",
                          f"{ind}\t\tOFFSET " + " ".join(f"{v:.5f}" for v in CMU_END_SITES[name]),
                          f"{ind}\t}}"])
        lines.append(ind + "}")

    write("Hips", 0)
    return "\n".join(lines) + "\n"


def cmu_motion(n_frames: int = 240, fps: float = 120, seed: int = 0) -> np.ndarray:
    """(n_frames, 96) channel values of the sample: a smooth sway built from a few sines
    per channel (amplitudes, frequencies and phases drawn from ``seed``)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / float(fps)
    J = len(CMU_JOINTS)
    gait = 2 * np.pi * 0.9  # about one stride a second
    # Rotations: (T, J, 3) in the channel order Z, Y, X; a base pose plus two harmonics.
    amp = rng.uniform(2.0, 12.0, size=(J, 3, 2))
    phase = rng.uniform(0, 2 * np.pi, size=(J, 3, 2))
    base = rng.uniform(-5.0, 5.0, size=(J, 3))
    harmonic = np.array([1.0, 2.0])
    rot = base + np.einsum("jch,tjch->tjc", amp,
                           np.sin(gait * t[:, None, None, None] * harmonic + phase))
    names = [n for n, _, _ in CMU_JOINTS]
    for leg in ("LeftLeg", "RightLeg"):  # knees bend one way only
        j = names.index(leg)
        rot[:, j, 2] = 25.0 + 20.0 * np.sin(gait * t + (0.0 if leg[0] == "L" else np.pi))
    for arm, side in (("LeftArm", 1.0), ("RightArm", -1.0)):  # arms down from the T-pose
        rot[:, names.index(arm), 0] += -side * 65.0
    root = np.stack([
        3.0 * np.sin(gait * t / 2 + rng.uniform(0, 2 * np.pi)),          # sway left/right
        HIPS_HEIGHT - 4.0 + 1.5 * np.sin(2 * gait * t),                   # bob
        110.0 * t + 2.0 * np.sin(2 * gait * t),                           # walk along +Z
    ], axis=-1)
    rot[:, 0] = np.stack([2.0 * np.sin(gait * t), 8.0 * np.sin(gait * t / 2), 3.0 * np.sin(2 * gait * t)], -1)
    return np.concatenate([root, rot.reshape(n_frames, 3 * J)], axis=1)


def cmu_style_bvh(n_frames: int = 240, fps: float = 120, seed: int = 0) -> str:
    """The text of a CMU-style BVH file (see the module docstring); deterministic in its
    arguments. ``Frame Time`` is ``1/fps`` to 6 decimals (0.008333 at 120 fps)."""
    if n_frames < 0 or not fps > 0:
        raise ValueError("need n_frames >= 0 and fps > 0")
    motion = cmu_motion(n_frames, fps, seed)
    head = _hierarchy() + f"MOTION\nFrames: {n_frames}\nFrame Time: {1.0 / fps:.6f}\n"
    if n_frames == 0:
        return head
    row = " ".join(["%.6f"] * motion.shape[1]) + "\n"
    return head + (row * n_frames) % tuple(motion.ravel().tolist())
