"""BVH files as benchmark clips (thesis, section 3.3), and the data sets built on them.

From a BVH file to a :class:`~mocapbench.datasets.Clip`:

1. The *reference joint* is the moving body root (:func:`reference_joint`). Joints above it
   (a static ``joint_Root`` carrying ``Hips``, say) are not body joints and are dropped from
   the clip, but their transforms are applied: in some shared clips ``joint_Root`` travels
   1.2-2.7 m and the body's world motion is ``Hips`` through it.
2. Bone lengths are fixed: every joint below the reference gets its *canonical offset*
   (:func:`canonical_offsets`, one set per skeleton) in place of its OFFSET or per-frame
   position channels, so that clips of different people and frames line up. The reference
   joint and its ancestors keep their real per-frame translations.
3. Forward kinematics with the file's rotations, scaling to metres (``scale`` = metres per
   file unit; auto-detected from the body's size when not given), Y up as BVH has it, and
   :func:`~mocapbench.datasets.representation.to_representation`.

Writing a denoised clip back: every clip made here carries ``clip.bvh`` (the parsed file),
``clip.joint_index`` (clip joint ``i`` is BVH joint ``joint_index[i]``), ``clip.scale``
(metres per file unit) and ``clip.bvh_offsets`` (the canonical offsets in file units,
(J_bvh, 3)), enough to map positions back onto the file's skeleton.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Tuple, Union

import numpy as np

from mocapbench import config
from mocapbench.errors import InputError, MocapbenchError

from . import bvh as bvhfile
from .registry import Dataset, register_dataset
from .representation import to_representation
from .skeleton import Clip, Skeleton

__all__ = [
    "reference_joint", "body_joints", "body_skeleton", "canonical_offsets", "clip_from_bvh", "units_to_scale",
    "detect_scale", "BVHDirDataset", "BandaiNamco1", "UNITS",
]

#: Metres per file unit of the unit names ``units=`` accepts.
UNITS: Dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
_UNIT_WORDS = {"m": "metres", "cm": "centimetres", "mm": "millimetres", "in": "inches"}
#: Typical "body size" (longest path through the skeleton, e.g. hand to opposite foot, in
#: metres) used to guess the unit when none is given.
TYPICAL_BODY_SIZE = 1.7


def _skeleton_of(obj) -> bvhfile.BVHSkeleton:
    return obj.skeleton if isinstance(obj, bvhfile.BVH) else obj


def reference_joint(bvh_skeleton) -> int:
    """Index of the moving body root: the BVH ROOT, unless it has a single child (a static
    carrier node such as ``joint_Root`` above ``Hips``); then the first joint down that chain
    with two or more children (the pelvis). A skeleton that never branches keeps its ROOT."""
    sk = _skeleton_of(bvh_skeleton)
    j = 0
    while True:
        kids = sk.children(j)
        if len(kids) != 1:
            return j if len(kids) > 1 else 0
        j = int(kids[0])


def body_joints(bvh_skeleton, ref: Optional[int] = None) -> np.ndarray:
    """BVH indices of the reference joint and everything below it, in file order."""
    sk = _skeleton_of(bvh_skeleton)
    ref = reference_joint(sk) if ref is None else ref
    inside = np.zeros(sk.n_joints, dtype=bool)
    inside[ref] = True
    for j in range(ref + 1, sk.n_joints):  # parents come first, so one pass suffices
        inside[j] = inside[sk.parents[j]]
    return np.flatnonzero(inside)


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per column of ``values`` (n, 3), the median of the multiset where row i appears
    ``weights[i]`` times; equal to ``np.median`` of that expanded array."""
    out = np.empty(values.shape[1])
    total = int(weights.sum())
    for c in range(values.shape[1]):
        order = np.argsort(values[:, c], kind="stable")
        v = values[order, c]
        cw = np.cumsum(weights[order])
        lo = v[np.searchsorted(cw, (total - 1) // 2, side="right")]
        hi = v[np.searchsorted(cw, total // 2, side="right")]
        out[c] = (lo + hi) / 2
    return out


def canonical_offsets(bvhs: Iterable) -> np.ndarray:
    """(J, 3): per joint, the median over all frames of the given clips of its local
    translation (position channels where it has them, else OFFSET). ``bvhs`` holds
    :class:`~mocapbench.datasets.bvh.BVH` objects or paths (read one at a time); all must
    share one topology. A joint without position channels contributes its OFFSET once,
    weighted by the clip's frame count, so memory stays small on big collections."""
    first: Optional[bvhfile.BVHSkeleton] = None
    first_name = ""
    vals: List[List[np.ndarray]] = []
    wts: List[List[np.ndarray]] = []
    for item in bvhs:
        b = item if isinstance(item, bvhfile.BVH) else bvhfile.load(item)
        sk = b.skeleton
        if first is None:
            first, first_name = sk, str(b.path)
            vals = [[] for _ in range(sk.n_joints)]
            wts = [[] for _ in range(sk.n_joints)]
        else:
            diff = first.topology_difference(sk)
            if diff:
                raise InputError(f"skeleton differs from {first_name}'s: {diff}", path=str(b.path))
        if b.n_frames == 0:
            continue
        moving = sk.has_position_channels()
        trans = b.local_translations() if moving.any() else None
        for j in range(sk.n_joints):
            if moving[j]:
                vals[j].append(trans[:, j])
                wts[j].append(np.ones(b.n_frames, dtype=np.int64))
            else:
                vals[j].append(sk.offsets[j][None])
                wts[j].append(np.array([b.n_frames], dtype=np.int64))
    if first is None:
        raise ValueError("canonical_offsets needs at least one clip")
    out = first.offsets.copy()
    for j in range(first.n_joints):
        if vals[j]:
            out[j] = _weighted_median(np.concatenate(vals[j]), np.concatenate(wts[j]))
    return out


def units_to_scale(units) -> Optional[float]:
    """``None`` (auto), a unit name (``"m"``, ``"cm"``, ``"mm"``, ``"in"``) or metres per unit."""
    if units is None:
        return None
    if isinstance(units, str):
        key = units.strip().lower()
        key = {"inch": "in", "inches": "in", "metre": "m", "meter": "m", "metres": "m", "meters": "m",
               "centimetres": "cm", "centimeters": "cm", "millimetres": "mm", "millimeters": "mm"}.get(key, key)
        if key not in UNITS:
            raise MocapbenchError(f"unknown units {units!r}: use one of {', '.join(UNITS)} or metres per file unit")
        return UNITS[key]
    try:
        scale = float(units)
    except (TypeError, ValueError):
        raise MocapbenchError(f"units must be a unit name or a number, got {units!r}") from None
    if not (math.isfinite(scale) and scale > 0):
        raise MocapbenchError(f"units (metres per file unit) must be a positive number, got {units!r}")
    return scale


def _body_size(sk: bvhfile.BVHSkeleton, offsets: np.ndarray, ref: int) -> float:
    """Longest path through the body's bones (End Sites included), in file units: about the
    height, or hand to opposite foot, whatever the pose the file was authored in."""
    body = body_joints(sk, ref)
    inside = np.zeros(sk.n_joints, dtype=bool)
    inside[body] = True
    down = np.zeros(sk.n_joints)  # longest path down from each joint
    best = 0.0
    tips: Dict[int, List[float]] = {j: [] for j in body}
    for p, o in sk.end_sites:
        if inside[p]:
            tips[p].append(float(np.linalg.norm(o)))
    for j in body[::-1]:
        branches = sorted(tips[j], reverse=True)[:2]
        down[j] = branches[0] if branches else 0.0
        best = max(best, sum(branches))
        if j != ref:
            p = int(sk.parents[j])
            tips[p].append(down[j] + float(np.linalg.norm(offsets[j])))
    return best


def detect_scale(bvh_skeleton, offsets: Optional[np.ndarray] = None, name: str = "") -> Tuple[float, str]:
    """(metres per unit, unit name): the unit among m / cm / mm / in that makes the body's
    size closest (in ratio) to a typical person's."""
    sk = _skeleton_of(bvh_skeleton)
    offsets = sk.offsets if offsets is None else offsets
    size = _body_size(sk, offsets, reference_joint(sk))
    if not size > 0:
        raise MocapbenchError(f"{name or 'clip'}: cannot guess the units of a skeleton with no bone length; pass units=")
    unit = min(UNITS, key=lambda u: abs(math.log(size * UNITS[u] / TYPICAL_BODY_SIZE)))
    return UNITS[unit], unit


def _warn_scale(name: str, sk, offsets) -> float:
    scale, unit = detect_scale(sk, offsets, name)
    size = _body_size(sk, offsets, reference_joint(sk))
    warnings.warn(
        f"{name}: no units given; assuming {_UNIT_WORDS[unit]} ({scale:g} m per file unit) from a "
        f"body size of {size:.4g} file units ({size * scale:.2f} m); pass units= (--units on the command line) to choose",
        stacklevel=3,
    )
    return scale


def body_skeleton(sk: bvhfile.BVHSkeleton, offsets: np.ndarray, scale: float) -> Skeleton:
    """The benchmark skeleton of a BVH hierarchy's body: the reference joint and below,
    re-indexed in file order (root 0), bones the ``offsets`` (J, 3, file units) times
    ``scale`` (metres per unit), the root's zero (its place is the trajectory)."""
    body = body_joints(sk, reference_joint(sk))
    remap = {int(j): i for i, j in enumerate(body)}
    parents = np.array([-1] + [remap[int(sk.parents[j])] for j in body[1:]], dtype=np.int64)
    bones = np.asarray(offsets, dtype=np.float64)[body] * float(scale)
    bones[0] = 0.0  # the root's place is the trajectory, not an offset (as in the representation)
    return Skeleton(tuple(sk.names[j] for j in body), parents, bones, root=0)


def clip_from_bvh(bvh: bvhfile.BVH, offsets: Optional[np.ndarray] = None, scale: Optional[float] = None,
                  name: Optional[str] = None) -> Clip:
    """A benchmark clip from a parsed BVH file (see the module docstring).

    ``offsets`` (J, 3) in file units for every BVH joint (default: this clip's own
    :func:`canonical_offsets`); ``scale`` metres per file unit (None: guessed, with a
    warning). The clip's skeleton holds the body joints only (the reference joint and
    below, re-indexed in file order, root 0) with the canonical offsets in metres (zero for
    the root, whose place is its trajectory; its canonical translation stays in
    ``clip.bvh_offsets``).
    """
    sk = bvh.skeleton
    name = name if name is not None else (Path(bvh.path).stem if bvh.path else "clip")
    offsets = canonical_offsets([bvh]) if offsets is None else np.asarray(offsets, dtype=np.float64)
    if offsets.shape != (sk.n_joints, 3):
        raise ValueError(f"offsets must be ({sk.n_joints}, 3) for {name}, got {offsets.shape}")
    if scale is None:
        scale = _warn_scale(name, sk, offsets)
    scale = float(scale)
    ref = reference_joint(sk)
    body = body_joints(sk, ref)

    # Fixed bones below the reference; real (moving) translations at and above it.
    trans = bvh.local_translations()
    below = body[1:]
    trans[:, below] = offsets[below]
    world = bvh.positions(translations=trans)[:, body] * scale

    skeleton = body_skeleton(sk, offsets, scale)
    clip = Clip(name, to_representation(world, 0), skeleton, bvh.fps, origin=world[0, 0] if len(world) else np.zeros(3),
                source=str(bvh.path) if bvh.path is not None else None)
    clip.bvh = bvh
    clip.joint_index = body
    clip.scale = scale
    clip.bvh_offsets = offsets
    return clip


# --------------------------------------------------------------------------------------
# Data sets
# --------------------------------------------------------------------------------------
@register_dataset("bvh-dir")
class BVHDirDataset(Dataset):
    """Every ``*.bvh`` file under ``path`` (recursively) as one clip, named by its path
    relative to ``path`` without the suffix. All files must share one skeleton topology.
    Canonical offsets come from the training split's clips; ``units`` is ``None`` (guess
    once for the whole set, with a warning), ``"m"``, ``"cm"``, ``"mm"``, ``"in"`` or metres
    per file unit."""

    name = "bvh-dir"

    def __init__(self, path, units: Union[None, str, float] = None):
        super().__init__()
        self.path = Path(path).expanduser()
        self.units = units
        self._scale = units_to_scale(units)
        if not self.path.is_dir():
            raise MocapbenchError(f"{self.name}: {self.path} is not a directory")
        files = sorted(p for p in self.path.rglob("*") if p.suffix.lower() == ".bvh" and p.is_file())
        if not files:
            raise MocapbenchError(f"{self.name}: no .bvh files under {self.path}")
        self._files: Dict[str, Path] = {p.relative_to(self.path).with_suffix("").as_posix(): p for p in files}
        self._offsets: Optional[np.ndarray] = None
        self._bvh_skeleton: Optional[bvhfile.BVHSkeleton] = None

    def clip_names(self) -> List[str]:
        return sorted(self._files)

    def file(self, name: str) -> Path:
        try:
            return self._files[name]
        except KeyError:
            raise MocapbenchError(f"{self.name}: no clip {name!r} under {self.path}") from None

    def _prepare(self) -> None:
        if self._offsets is not None:
            return
        names = self.clip_names()
        first_name = names[0]
        first = bvhfile.load_skeleton(self._files[first_name])
        for n in names[1:]:
            diff = first.topology_difference(bvhfile.load_skeleton(self._files[n]))
            if diff:
                raise InputError(f"skeleton differs from {self._files[first_name].name}'s ({diff}); "
                                 f"a data set holds one skeleton", path=str(self._files[n]))
        train = self.split("train") or names
        offsets = canonical_offsets(self._files[n] for n in train)
        if self._scale is None:
            self._scale = _warn_scale(f"{self.name} {self.path}", first, offsets)
        self._bvh_skeleton = first
        self._offsets = offsets

    @property
    def canonical_offsets(self) -> np.ndarray:
        """(J_bvh, 3) canonical offsets in file units (from the training split)."""
        self._prepare()
        return self._offsets

    @property
    def scale(self) -> float:
        """Metres per file unit."""
        self._prepare()
        return self._scale

    @property
    def bvh_skeleton(self) -> bvhfile.BVHSkeleton:
        self._prepare()
        return self._bvh_skeleton

    def load_bvh(self, name: str) -> bvhfile.BVH:
        return bvhfile.load(self.file(name))

    def load_clip(self, name: str) -> Clip:
        self._prepare()
        return clip_from_bvh(self.load_bvh(name), offsets=self._offsets, scale=self._scale, name=name)

    def describe(self):
        return {**super().describe(), "path": str(self.path)}


@register_dataset("bandai-namco-1")
class BandaiNamco1(BVHDirDataset):
    """Bandai-Namco-Research-Motiondataset-1 (174 clips, 30 fps, centimetres) under
    ``<data_dir>/bandai-namco-1/data``; ``data_dir`` defaults to ``$MOCAPBENCH_DATA``."""

    name = "bandai-namco-1"

    def __init__(self, data_dir=None):
        root = config.data_dir(data_dir)
        if root is None:
            raise MocapbenchError(
                f"{self.name}: the data folder is not configured; set {config.DATA_ENV} or pass --data-dir")
        folder = Path(root) / "bandai-namco-1" / "data"
        if not folder.is_dir():
            raise MocapbenchError(
                f"{self.name}: {folder} does not exist; set {config.DATA_ENV} or pass --data-dir "
                "to the folder that holds bandai-namco-1/")
        self.data_dir = root
        super().__init__(folder, units="cm")
