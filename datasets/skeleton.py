"""The benchmark's skeleton and clip types.

A ``Clip`` holds joint positions in the benchmark's representation (thesis, section 3.3):
metres, Y up, every joint relative to the root joint of the same frame, and the root's own
row holding its displacement from the previous frame (zero on the first frame). ``origin``
is the root's world position on the first frame, so the representation inverts exactly
(:func:`mocapbench.datasets.representation.to_world`).
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from typing import Optional, Sequence, Tuple

import numpy as np

from .representation import to_world


@dataclass(frozen=True, eq=False)
class Skeleton:
    """Joint names, parent indices (-1 for the root) and canonical offsets in metres."""

    names: Tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    root: int = 0

    def __post_init__(self):
        parents = np.asarray(self.parents, dtype=np.int64)
        offsets = np.asarray(self.offsets, dtype=np.float64)
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", offsets)
        n = len(self.names)
        if parents.shape != (n,) or offsets.shape != (n, 3):
            raise ValueError(f"skeleton of {n} joints needs parents ({n},) and offsets ({n}, 3)")
        roots = np.flatnonzero(parents < 0)
        if roots.tolist() != [self.root]:
            raise ValueError(f"skeleton must have exactly one root at index {self.root}, has {roots.tolist()}")
        if np.any(parents[parents >= 0] >= np.arange(n)[parents >= 0]):
            raise ValueError("every joint's parent must come before it (file order)")

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def bones(self) -> np.ndarray:
        """Child joint indices of every bone (every joint but the root)."""
        return np.flatnonzero(self.parents >= 0)

    @property
    def bone_lengths(self) -> np.ndarray:
        """(J,) canonical length of the bone ending at each joint (0 for the root)."""
        return np.linalg.norm(self.offsets, axis=1) * (self.parents >= 0)

    def children(self, j: int) -> np.ndarray:
        return np.flatnonzero(self.parents == j)

    def fingerprint(self) -> str:
        """A short hash of names and topology: what a checkpoint must match."""
        text = ";".join(f"{n}:{p}" for n, p in zip(self.names, self.parents.tolist()))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def same_topology(self, other: "Skeleton") -> bool:
        return self.names == other.names and np.array_equal(self.parents, other.parents)

    def mirror_permutation(self) -> Tuple[np.ndarray, Tuple[str, ...]]:
        """Index map swapping left and right joints by name, and the names left unpaired.

        Recognised spellings: ``_L``/``_R``, ``.L``/``.R``, ``Left``/``Right``, ``left``/``right``,
        ``L``/``R`` prefixes before a capital (``LHipJoint``), ``l_``/``r_`` prefixes. A joint
        with a side in its name but no counterpart maps to itself and is reported.
        """
        index = {n: i for i, n in enumerate(self.names)}
        perm = np.arange(self.n_joints)
        unpaired = []
        for i, name in enumerate(self.names):
            other = _mirror_name(name)
            if other is None:
                continue
            if other in index:
                perm[i] = index[other]
            else:
                unpaired.append(name)
        return perm, tuple(unpaired)


_SIDE_PATTERNS = [
    (re.compile(r"(?<=[_.\-\s])L$"), "R"), (re.compile(r"(?<=[_.\-\s])R$"), "L"),
    (re.compile(r"(?<=[_.\-\s])l$"), "r"), (re.compile(r"(?<=[_.\-\s])r$"), "l"),
    (re.compile(r"Left"), "Right"), (re.compile(r"Right"), "Left"),
    (re.compile(r"left"), "right"), (re.compile(r"right"), "left"),
    (re.compile(r"LEFT"), "RIGHT"), (re.compile(r"RIGHT"), "LEFT"),
    (re.compile(r"^L(?=[A-Z_])"), "R"), (re.compile(r"^R(?=[A-Z_])"), "L"),
    (re.compile(r"^l_"), "r_"), (re.compile(r"^r_"), "l_"),
]


def _mirror_name(name: str) -> Optional[str]:
    for pattern, repl in _SIDE_PATTERNS:
        if pattern.search(name):
            return pattern.sub(repl, name, count=1)
    return None


@dataclass(eq=False)
class Clip:
    """One clip in the benchmark representation (see the module docstring)."""

    name: str
    positions: np.ndarray
    skeleton: Skeleton
    fps: float
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    source: Optional[str] = None

    def __post_init__(self):
        self.positions = np.asarray(self.positions, dtype=np.float64)
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        t, j, c = self.positions.shape
        if j != self.skeleton.n_joints or c != 3:
            raise ValueError(
                f"clip {self.name!r}: positions {self.positions.shape} do not fit a skeleton of "
                f"{self.skeleton.n_joints} joints"
            )

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    def world(self) -> np.ndarray:
        return to_world(self.positions, self.skeleton.root, self.origin)


def stack_clips(clips: Sequence[Clip]) -> np.ndarray:
    """All frames of all clips, (sum T, J, 3)."""
    return np.concatenate([c.positions for c in clips], axis=0)
