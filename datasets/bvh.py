"""BVH files: parse, forward kinematics to world joint positions, write back.

A BVH file is a ``HIERARCHY`` (one ROOT, nested JOINTs and End Sites, each with an OFFSET;
joints also have CHANNELS) and a ``MOTION`` block (``Frames:``, ``Frame Time:``, then one line
of channel values per frame, in the order the channels are declared). Conventions:

* A joint's position channels, where it has them, replace its OFFSET in that frame, for the
  root and for other joints alike (the shared Bandai-Namco data gives every joint 6 channels).
  Position channels apply before rotation channels whatever order they are listed in.
* Rotation channels compose in the order written (see :mod:`mocapbench.datasets.kinematics`).
* Units are the file's own; nothing here rescales.

The MOTION block is parsed in bulk (:mod:`mocapbench.datasets.bvh_numbers`: numpy passes over
the whole block's bytes, exact to the bit), so a long file costs the same per frame as a short
one; a block that reader does not vouch for goes through numpy's ``loadtxt`` and a line by line
search for its defect. Any defect raises
:class:`BVHError` naming the file and line; a file is never half-loaded. Numbers are ASCII
decimals (no ``nan``, ``inf``, ``1_0`` or other scripts' digits); a value (OFFSET or channel)
above :data:`MAX_VALUE` in magnitude is refused with its line, and values above
:data:`HUGE_VALUE` load with one :class:`BVHWarning` naming the first one's line.
"""

from __future__ import annotations

import functools
import math
import re
import threading
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple, Union

import numpy as np

from mocapbench import io as _io
from mocapbench import compiled
from mocapbench.compiled import split
from mocapbench.errors import InputError

from .bvh_numbers import KERNELS, parse_block
from .kinematics import euler_columns, euler_to_matrix, fk_columns, frame_blocks

__all__ = [
    "BVH", "BVHSkeleton", "BVHError", "load", "loads", "load_skeleton", "dumps", "dump_bytes", "save",
    "write_atomic", "POSITION_CHANNELS", "ROTATION_CHANNELS", "BVHWarning", "MAX_VALUE", "HUGE_VALUE",
]

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
_CHANNEL_BY_LOWER = {c.lower(): c for c in POSITION_CHANNELS + ROTATION_CHANNELS}
_VALID_CHANNELS = frozenset(POSITION_CHANNELS + ROTATION_CHANNELS)


class BVHError(InputError):
    """A malformed BVH file; ``path`` and ``line`` (1-based) say where."""


class BVHWarning(UserWarning):
    """A BVH file that loads but holds suspicious values (see :data:`HUGE_VALUE`)."""


# --------------------------------------------------------------------------------------
# Data types
# --------------------------------------------------------------------------------------
@dataclass(eq=False)
class BVHSkeleton:
    """The HIERARCHY of a BVH file.

    ``names``: joints in file order (End Sites excluded); ``parents`` (J,) parent index, -1
    for the root; ``offsets`` (J, 3) OFFSET values; ``channels``: one tuple of channel names
    per joint; ``end_sites``: (parent joint index, offset (3,)) in file order. Derived:
    ``rotation_orders`` (per joint, e.g. ``"ZXY"``; ``""`` without rotation channels).
    """

    names: List[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: List[Tuple[str, ...]]
    end_sites: List[Tuple[int, np.ndarray]] = field(default_factory=list)

    def __post_init__(self):
        self.names = list(self.names)
        self.parents = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        self.channels = [tuple(c) for c in self.channels]
        self.end_sites = [(int(p), np.asarray(o, dtype=np.float64).reshape(3)) for p, o in self.end_sites]
        J = len(self.names)
        if self.parents.shape != (J,) or self.offsets.shape != (J, 3) or len(self.channels) != J:
            raise ValueError(f"skeleton of {J} joints needs {J} parents, offsets and channel lists")
        if J == 0 or self.parents[0] != -1 or np.any(self.parents[1:] < 0):
            raise ValueError("a BVH skeleton has exactly one root, the first joint")
        if np.any(self.parents[1:] >= np.arange(1, J)):
            raise ValueError("every joint's parent must come before it (file order)")
        self.rotation_orders = []
        for j, chans in enumerate(self.channels):
            try:
                self.rotation_orders.append(_rotation_order(chans))
            except ValueError as exc:
                raise ValueError(f"joint {self.names[j]!r}: {exc}") from None
        starts = np.cumsum([0] + [len(c) for c in self.channels])
        self.channel_starts = starts[:-1]
        self.n_channels = int(starts[-1])
        self._index_maps()

    def _index_maps(self):
        # Column maps used to gather channel values in one fancy-indexing step per kind; the
        # same for every skeleton with these channel lists (most files of a capture share them).
        self._pos_joint, self._pos_axis, self._pos_col, self._rot_groups = _channel_maps(tuple(self.channels))

    @functools.cached_property
    def _inner_rot_groups(self):
        """:attr:`_rot_groups` without the joints that have no child joint."""
        inner = np.zeros(self.n_joints, dtype=bool)
        inner[self.parents[self.parents >= 0]] = True
        out = []
        for order, js, cols in self._rot_groups:
            keep = inner[js]
            if keep.any():
                out.append((order, js[keep], cols[keep]))
        return out

    @functools.cached_property
    def _no_rotation(self) -> np.ndarray:
        """The joints with no rotation channel (their rotation is the identity)."""
        return np.flatnonzero(np.array([not o for o in self.rotation_orders], dtype=bool))

    @functools.cached_property
    def _fixed_without_leaves(self) -> np.ndarray:
        """The joints whose rotation is the identity when leaves' rotations are skipped."""
        fixed = np.ones(self.n_joints, dtype=bool)
        for _, js, _ in self._inner_rot_groups:
            fixed[js] = False
        return np.flatnonzero(fixed)

    # -- structure -----------------------------------------------------------
    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def root(self) -> int:
        return 0

    def children(self, j: int) -> np.ndarray:
        return np.flatnonzero(self.parents == j)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint {name!r} in this skeleton") from None

    def has_position_channels(self) -> np.ndarray:
        """(J,) bool: which joints carry at least one position channel."""
        out = np.zeros(self.n_joints, dtype=bool)
        out[self._pos_joint] = True
        return out

    @property
    def end_site_names(self) -> List[str]:
        """``<parent>_End`` (``_End2``, ... for a second End Site under the same joint)."""
        seen: Dict[int, int] = {}
        out = []
        for p, _ in self.end_sites:
            seen[p] = seen.get(p, 0) + 1
            out.append(f"{self.names[p]}_End" + (str(seen[p]) if seen[p] > 1 else ""))
        return out

    def same_topology(self, other: "BVHSkeleton") -> bool:
        return self.names == other.names and np.array_equal(self.parents, other.parents)

    def topology_difference(self, other: "BVHSkeleton") -> Optional[str]:
        """None when names and parents agree, else a short description of the first difference."""
        if self.n_joints != other.n_joints:
            return f"{other.n_joints} joints instead of {self.n_joints}"
        for j, (a, b) in enumerate(zip(self.names, other.names)):
            if a != b:
                return f"joint {j} is {b!r} instead of {a!r}"
        for j in range(self.n_joints):
            if self.parents[j] != other.parents[j]:
                return f"joint {self.names[j]!r} has parent {other.names[other.parents[j]]!r} instead of {self.names[self.parents[j]]!r}"
        return None

    def copy(self) -> "BVHSkeleton":
        return BVHSkeleton(list(self.names), self.parents.copy(), self.offsets.copy(),
                           list(self.channels), [(p, o.copy()) for p, o in self.end_sites])


@functools.lru_cache(maxsize=256)
def _channel_maps(channels: Tuple[Tuple[str, ...], ...]):
    """(position joints, axes, columns, rotation groups (order, joints, columns)) of channel
    lists, as read-only arrays (they are shared between skeletons)."""
    pj, pa, pc = [], [], []
    groups: Dict[str, Tuple[List[int], List[List[int]]]] = {}
    start = 0
    for j, chans in enumerate(channels):
        rot_cols = []
        for n, c in enumerate(chans):
            if c in POSITION_CHANNELS:
                pj.append(j)
                pa.append(POSITION_CHANNELS.index(c))
                pc.append(start + n)
            else:
                rot_cols.append(start + n)
        if rot_cols:
            js, cols = groups.setdefault(_rotation_order(chans), ([], []))
            js.append(j)
            cols.append(rot_cols)
        start += len(chans)

    def frozen(a):
        a.setflags(write=False)
        return a

    return (frozen(np.array(pj, dtype=np.int64)), frozen(np.array(pa, dtype=np.int64)),
            frozen(np.array(pc, dtype=np.int64)),
            [(order, frozen(np.array(js)), frozen(np.array(cols))) for order, (js, cols) in groups.items()])


@functools.lru_cache(maxsize=256)
def _rotation_order(chans: Tuple[str, ...]) -> str:
    """The rotation order of a channel list (``"ZXY"``), after checking the list."""
    bad = [c for c in chans if c not in _VALID_CHANNELS]
    if bad:
        raise ValueError(f"unknown channels {bad}")
    pos = [c for c in chans if c in POSITION_CHANNELS]
    rot = "".join(c[0] for c in chans if c in ROTATION_CHANNELS)
    if len(set(pos)) != len(pos) or len(rot) > 3 or any(a == b for a, b in zip(rot, rot[1:])):
        raise ValueError(f"bad channel list {chans}")
    return rot


class BVH:
    """A parsed BVH file: ``skeleton``, ``motion`` (T, C) channel values in file order,
    ``frame_time`` (seconds) and ``path`` (where it came from, or None)."""

    def __init__(self, skeleton: BVHSkeleton, motion, frame_time: float, path=None):
        motion = np.asarray(motion, dtype=np.float64)
        if motion.ndim != 2 or motion.shape[1] != skeleton.n_channels:
            raise ValueError(f"motion must be (T, {skeleton.n_channels}), got {motion.shape}")
        if not (np.isfinite(frame_time) and frame_time > 0):
            raise ValueError(f"frame time must be a positive number of seconds, got {frame_time!r}")
        self.skeleton = skeleton
        self.motion = motion
        self.frame_time = float(frame_time)
        self.path = path

    def __repr__(self) -> str:
        return f"BVH({self.path!r}, {self.n_frames} frames at {self.fps:g} fps, {self.skeleton.n_joints} joints)"

    @property
    def n_frames(self) -> int:
        return self.motion.shape[0]

    @property
    def fps(self) -> float:
        """1 / Frame Time, rounded to the nearest integer when within 0.01% of it (files store
        0.0333333 for 30 fps and 0.008333 for 120 fps)."""
        return nice_fps(self.frame_time)

    @property
    def names(self) -> List[str]:
        return self.skeleton.names

    def copy(self) -> "BVH":
        return BVH(self.skeleton.copy(), self.motion.copy(), self.frame_time, self.path)

    # -- channels to local transforms -------------------------------------------
    def local_translations(self) -> np.ndarray:
        """(T, J, 3): each joint's position channels where it has them (per axis), else its OFFSET."""
        sk = self.skeleton
        out = np.empty((self.n_frames, sk.n_joints, 3))
        out[:] = sk.offsets
        if sk._pos_col.size:
            out[:, sk._pos_joint, sk._pos_axis] = self.motion[:, sk._pos_col]
        return out

    def local_rotations(self) -> np.ndarray:
        """(T, J, 3, 3): each joint's rotation channels composed in file order (identity without)."""
        sk = self.skeleton
        groups = sk._rot_groups
        if len(groups) == 1 and groups[0][1].size == sk.n_joints:  # one order for all (the usual case)
            return euler_to_matrix(self.motion[:, groups[0][2]], groups[0][0])
        out = np.empty((self.n_frames, sk.n_joints, 3, 3))
        out[:] = np.eye(3)
        for order, js, cols in groups:
            out[:, js] = euler_to_matrix(self.motion[:, cols], order)
        return out

    def world_blocks(self, translations: Optional[np.ndarray] = None, leaf_rotations: bool = True,
                     local_out: Optional[np.ndarray] = None):
        """Yield ``(start, stop, W)``: world transforms W (3, 4, J, n) ``[R | p]`` of a block of
        n = stop - start frames, laid out frames-last, straight from the channels (the fast
        path behind :meth:`positions` and :meth:`fk`; see
        :func:`~mocapbench.datasets.kinematics.fk_columns`). ``translations`` (T, J, 3), if
        given, replaces :meth:`local_translations`. Without ``leaf_rotations`` the rotation
        of a joint with no child joint is left as the identity: no position depends on it
        but its End Sites' (what :meth:`positions` without End Sites needs). ``local_out``
        (T, J, 3, 3), if given, receives each block's local rotations (those of
        :meth:`local_rotations`, bit for bit)."""
        mT, translations = self._block_inputs(translations)
        for s0, s1 in frame_blocks(self.n_frames):
            yield s0, s1, self._block(mT, translations, leaf_rotations, local_out, s0, s1)

    def _block_inputs(self, translations):
        """The channels laid out (C, T) (each channel's frames contiguous) and the checked
        ``translations`` that :meth:`_block` reads."""
        J, T = self.skeleton.n_joints, self.n_frames
        if translations is not None:
            translations = np.asarray(translations, dtype=np.float64)
            if translations.shape != (T, J, 3):
                raise ValueError(f"translations must be ({T}, {J}, 3), got {translations.shape}")
        sk = self.skeleton
        sk._no_rotation, sk._inner_rot_groups, sk._fixed_without_leaves  # cached here, before any thread
        return np.ascontiguousarray(self.motion.T), translations

    def _block(self, mT, translations, leaf_rotations, local_out, s0, s1):
        """The world transforms (3, 4, J, s1 - s0) of frames ``s0:s1`` (:meth:`world_blocks`)."""
        sk = self.skeleton
        local = np.empty((3, 4, sk.n_joints, s1 - s0))
        if translations is None:
            local[:, 3] = sk.offsets.T[:, :, None]
            if sk._pos_col.size:
                local[sk._pos_axis, 3, sk._pos_joint] = mT[sk._pos_col, s0:s1]
        else:
            local[:, 3] = translations[s0:s1].transpose(2, 1, 0)
        for order, js, cols in (sk._rot_groups if leaf_rotations else sk._inner_rot_groups):
            euler_columns(np.deg2rad(mT[cols.T, s0:s1]), order, js, local)
        fixed = sk._no_rotation if leaf_rotations else sk._fixed_without_leaves
        if fixed.size:
            local[:, :3, fixed] = np.eye(3)[:, :, None, None]
        if local_out is not None:
            local_out[s0:s1] = local[:, :3].transpose(3, 2, 0, 1)
        return fk_columns(sk.parents, local)

    def _each_block(self, use, translations=None, leaf_rotations: bool = True, local_out=None) -> None:
        """``use(s0, s1, W)`` for the blocks of :meth:`world_blocks`, on threads
        (:func:`mocapbench.compiled.split` over frames, each thread its own blocks; every frame
        is computed by the same operations whatever block it falls in)."""
        mT, translations = self._block_inputs(translations)

        def part(lo, hi):
            for s0, s1 in frame_blocks(hi - lo):
                use(lo + s0, lo + s1, self._block(mT, translations, leaf_rotations, local_out, lo + s0, lo + s1))

        split(part, self.n_frames)

    def fk(self, end_sites: bool = False, translations: Optional[np.ndarray] = None, with_local: bool = False):
        """World positions (T, J[+E], 3) and world rotations (T, J, 3, 3); with
        ``with_local`` the local rotations of :meth:`local_rotations` (T, J, 3, 3) as a third
        item, from the same pass over the channels."""
        J, E = self.skeleton.n_joints, len(self.skeleton.end_sites) if end_sites else 0
        pos = np.empty((self.n_frames, J + E, 3))
        rot = np.empty((self.n_frames, J, 3, 3))
        local = np.empty((self.n_frames, J, 3, 3)) if with_local else None

        def use(s0, s1, W):
            pos[s0:s1, :J] = W[:, 3].transpose(2, 1, 0)
            rot[s0:s1] = W[:, :3].transpose(3, 2, 0, 1)
            if E:
                pos[s0:s1, J:] = self._end_sites_of_block(W)

        self._each_block(use, translations, local_out=local)
        return (pos, rot, local) if with_local else (pos, rot)

    def positions(self, end_sites: bool = False, translations: Optional[np.ndarray] = None) -> np.ndarray:
        """(T, J, 3) world joint positions in file units; with ``end_sites`` the End Sites are
        appended after the joints, in file order (names: :meth:`position_names`).
        ``translations`` (T, J, 3), if given, replaces :meth:`local_translations`."""
        J, E = self.skeleton.n_joints, len(self.skeleton.end_sites) if end_sites else 0
        pos = np.empty((self.n_frames, J + E, 3))

        def use(s0, s1, W):
            pos[s0:s1, :J] = W[:, 3].transpose(2, 1, 0)
            if E:
                pos[s0:s1, J:] = self._end_sites_of_block(W)

        self._each_block(use, translations, leaf_rotations=bool(E))
        return pos

    def position_names(self, end_sites: bool = False) -> List[str]:
        """Names of the rows :meth:`positions` returns."""
        return list(self.skeleton.names) + (self.skeleton.end_site_names if end_sites else [])

    def _end_sites_of_block(self, W: np.ndarray) -> np.ndarray:
        """(n, E, 3) End Site positions from a block's world transforms (3, 4, J, n), in the
        same order of operations as a joint's."""
        par = np.array([q for q, _ in self.skeleton.end_sites])
        off = np.stack([o for _, o in self.skeleton.end_sites])  # (E, 3)
        Wp = W[:, :, par]  # (3, 4, E, n)
        acc = Wp[:, 0] * off[:, 0, None]
        acc += Wp[:, 1] * off[:, 1, None]
        acc += Wp[:, 2] * off[:, 2, None]
        acc += Wp[:, 3]
        return acc.transpose(2, 1, 0)


def nice_fps(frame_time: float) -> float:
    fps = 1.0 / frame_time
    r = round(fps)
    return float(r) if r > 0 and abs(fps - r) <= 1e-4 * r else fps


# --------------------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------------------
_MOTION_RE = re.compile(r"^[ \t]*MOTION[ \t]*\r?$", re.MULTILINE)
_MOTION_BYTES_RE = re.compile(rb"^[ \t]*MOTION[ \t]*\r?$", re.MULTILINE)


def _find_motion(text: Union[str, bytes]):
    """The first MOTION line's match in a file's text or bytes, or None: the regular
    expression starts at the line of the first ``MOTION`` (found at memchr speed), since no
    match can lie before it."""
    word = "MOTION" if isinstance(text, str) else b"MOTION"
    at = text.find(word)
    if at < 0:
        return None
    pattern = _MOTION_RE if isinstance(text, str) else _MOTION_BYTES_RE
    return pattern.search(text, text.rfind("\n" if isinstance(text, str) else b"\n", 0, at) + 1)
# ASCII digits only: ``\d`` would also match other scripts' digits, which float() takes.
_NUMBER_RE = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z")

#: Largest magnitude a value (OFFSET, position or rotation channel) may have: beyond it the
#: squared distances of the metrics overflow float64, so such a file is refused with its line.
MAX_VALUE = 1e150
#: Values above this magnitude (10 km in centimetres, 2,778 turns in degrees) load, with one
#: :class:`BVHWarning` per file naming the first such value's line: they are almost surely corrupt.
HUGE_VALUE = 1e6


def _read_bytes(path) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise BVHError(f"cannot read the file: {exc.strerror or exc}", path=str(path)) from None


def _decode(data: bytes) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:  # joint names in Latin-1 occur in the wild
        return data.decode("latin-1")


def _read_text(path) -> str:
    return _decode(_read_bytes(path))


def _motion_head_end(data: bytes) -> Optional[int]:
    """The byte offset where the MOTION block's values start (after the MOTION line and the
    next two lines that are not blank, ``Frames:`` and ``Frame Time:``), or None where the
    file has no such lines; :func:`_parse_motion_header` checks what they hold."""
    m = _find_motion(data)
    if m is None:
        return None
    pos = data.find(b"\n", m.end()) + 1
    found = 0
    while pos > 0:
        end = data.find(b"\n", pos)
        if end < 0:
            return None
        found += bool(data[pos:end].strip())
        pos = end + 1
        if found == 2:
            return pos
    return None


def _n_lines(text: str) -> int:
    return text.rstrip("\n").count("\n") + 1


def load(path) -> BVH:
    """Parse the BVH file at ``path``; another suffix (``.c3d``, ``.fbx``, ...) is refused."""
    suffix = Path(path).suffix.lower()
    if suffix != ".bvh":
        raise BVHError(f"only BVH is read, not {suffix or 'a file without suffix'}; convert it to .bvh first "
                       "(Blender, MotionBuilder and most capture software export BVH)", path=str(path))
    # The MOTION block's values go to the parser as the file's bytes: only the header is
    # decoded to text (a block of numbers is ASCII; decoding it only to encode it again is
    # a measurable part of the load, bench/test_bench_bvh.py).
    return _from_bytes(_read_bytes(path), str(path))


def _from_bytes(data: bytes, path: str) -> BVH:
    """A file's bytes parsed: the header decoded, the MOTION block's numbers read as bytes."""
    head_end = _motion_head_end(data)
    if head_end is not None:
        bvh = _loads(_decode(data[:head_end]), path, rest=data[head_end:])
        if bvh is not None:
            return bvh
    return _loads(_decode(data), path)


def load_skeleton(path) -> BVHSkeleton:
    """Parse only the HIERARCHY of a file (reads up to the MOTION line)."""
    lines = []
    try:
        with open(path, "rb") as fh:
            for raw in fh:
                lines.append(raw)
                if raw.strip() == b"MOTION":
                    break
    except OSError as exc:
        raise BVHError(f"cannot read the file: {exc.strerror or exc}", path=str(path)) from None
    data = b"".join(lines)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    m = _find_motion(text)
    if m is None:
        raise BVHError("no MOTION section", path=str(path), line=_n_lines(text))
    return _hierarchy(text[: m.start()], str(path))


def loads(text: Union[str, bytes], path: str = "<string>") -> BVH:
    """Parse BVH ``text``: a string, or a file's bytes (as :func:`dump_bytes` gives them; only
    the header is decoded). ``path`` is only used in error messages and kept on the result."""
    if isinstance(text, (bytes, bytearray)):
        return _from_bytes(bytes(text), path)
    return _loads(text, path)


def _loads(text: str, path: str, rest: Optional[bytes] = None) -> Optional[BVH]:
    """:func:`loads`; with ``rest``, ``text`` is the file up to its MOTION block and ``rest``
    the block's bytes (None if ``text`` does not end where the header does)."""
    m = _find_motion(text)
    if m is None:
        if not text.strip():
            raise BVHError("empty file; a BVH file starts with HIERARCHY", path=path, line=1)
        raise BVHError("no MOTION section", path=path, line=_n_lines(text))
    skeleton = _hierarchy(text[: m.start()], path)
    motion_line = text.count("\n", 0, m.start()) + 1
    n_frames, frame_time, pos, block_line = _parse_motion_header(text, m.end(), motion_line, path)
    if rest is not None and pos != len(text):
        return None
    block = text[pos:] if rest is None else rest
    motion, peak = _parse_motion_block(block, block_line, skeleton.n_channels, n_frames, path)
    if motion.size and peak > HUGE_VALUE:
        _huge_motion(motion, _as_text(block), block_line, skeleton, path)
    return BVH(skeleton, motion, frame_time, path=path)


def _number(tok: str, what: str, path: str, line: int) -> float:
    # float() also takes "nan", "inf", "1_0" and non-ASCII digits; a BVH number is none of those.
    if not _NUMBER_RE.match(tok):
        raise BVHError(f"{what}: {tok!r} is not a number", path=path, line=line)
    value = float(tok)
    if not abs(value) <= MAX_VALUE:
        raise BVHError(f"{what}: {tok!r} is {_too_large(value)}", path=path, line=line)
    return value


def _too_large(value: float) -> str:
    return "not a finite number" if not math.isfinite(value) else f"larger than {MAX_VALUE:g} in magnitude"


class _Block:
    """An open ``{ ... }``: a joint (index >= 0) or an End Site (joint = parent index)."""

    __slots__ = ("kind", "joint", "name", "line", "offset", "channels")

    def __init__(self, kind, joint, name, line):
        self.kind, self.joint, self.name, self.line = kind, joint, name, line
        self.offset = None
        self.channels = None

    @property
    def label(self) -> str:
        return f"End Site of {self.name!r}" if self.kind == "End Site" else f"joint {self.name!r}"


#: HIERARCHY texts parsed lately and their skeletons: a session's files mostly share a few
#: skeletons (the shared data has 5 among 174 files), so each is parsed once.
_HIERARCHIES: "OrderedDict[str, BVHSkeleton]" = OrderedDict()
_HIERARCHIES_KEPT = 32
_HIERARCHIES_LOCK = threading.Lock()


def _hierarchy(header: str, path: str) -> BVHSkeleton:
    """The skeleton of a HIERARCHY text: a copy of the one parsed before from the same text,
    else :func:`_parse_hierarchy` (a text that warns or fails is never kept, so its
    warning or error comes every time, naming its own file)."""
    with _HIERARCHIES_LOCK:  # loads may run in threads
        hit = _HIERARCHIES.get(header)
        if hit is not None:
            _HIERARCHIES.move_to_end(header)
            return hit.copy()
    skeleton, warned = _parse_hierarchy(header, path)
    if not warned:
        with _HIERARCHIES_LOCK:
            _HIERARCHIES[header] = skeleton.copy()
            while len(_HIERARCHIES) > _HIERARCHIES_KEPT:
                _HIERARCHIES.popitem(last=False)
    return skeleton


def _parse_hierarchy(header: str, path: str) -> Tuple[BVHSkeleton, bool]:
    """The skeleton, and whether it warned (see :data:`HUGE_VALUE`). One pass over the lines. A keyword's arguments (a name, OFFSET's three numbers,
    CHANNELS' count and names) sit on its own line; braces may share lines with anything."""
    names: List[str] = []
    parents: List[int] = []
    offsets: List[Tuple[float, float, float]] = []
    channels: List[Tuple[str, ...]] = []
    end_sites: List[Tuple[int, Tuple[float, float, float]]] = []
    stack: List[_Block] = []
    pending = None  # (kind, name, line) of a ROOT / JOINT / End Site waiting for its '{'
    started = closed = False
    huge, huge_count = None, 0  # (line, what, value) of the first OFFSET above HUGE_VALUE
    lines = header.split("\n")
    n = 0

    def err(message, line=None):
        return BVHError(message, path=path, line=n if line is None else line)

    for n, line in enumerate(lines, start=1):
        if "{" in line or "}" in line:
            toks = line.replace("{", " { ").replace("}", " } ").split()
        else:
            toks = line.split()
        i, k = 0, len(toks)
        while i < k:
            tok = toks[i]
            if not started:
                if tok != "HIERARCHY":
                    raise err(f"a BVH file starts with HIERARCHY, found {tok!r}")
                started = True
                i += 1
                continue
            if closed:
                if tok == "ROOT":
                    raise err("more than one ROOT: this reader takes one skeleton per file")
                if tok == "}":
                    raise err("unbalanced '}': the ROOT block is already closed")
                raise err(f"unexpected {tok!r} after the ROOT block; expected MOTION")
            if pending is not None and tok != "{":
                raise err(f"expected '{{' after {pending[0]} {pending[1]!r}, found {tok!r}")
            top = stack[-1] if stack else None
            if tok == "{":
                if pending is None:
                    raise err("unexpected '{'")
                kind, name, pline = pending
                pending = None
                if kind == "End Site":
                    stack.append(_Block(kind, top.joint, name, pline))
                else:
                    stack.append(_Block(kind, len(names), name, pline))
                    names.append(name)
                    parents.append(top.joint if top is not None else -1)
                    offsets.append((0.0, 0.0, 0.0))
                i += 1
            elif tok == "}":
                if top is None:
                    raise err("unbalanced '}'")
                if top.offset is None:
                    raise err(f"{top.label} has no OFFSET")
                if top.kind != "End Site" and top.channels is None:
                    raise err(f"joint {top.name!r} has no CHANNELS")
                stack.pop()
                if top.kind == "End Site":
                    end_sites.append((top.joint, top.offset))
                closed = not stack
                i += 1
            elif tok in ("ROOT", "JOINT"):
                if tok == "ROOT" and names:
                    raise err(f"a second ROOT inside joint {top.name!r} (missing '}}'?)" if top else "more than one ROOT")
                if tok == "JOINT" and (top is None or top.kind == "End Site"):
                    raise err("JOINT outside a joint block" if top is None else "JOINT inside an End Site")
                if tok == "ROOT" and top is not None:
                    raise err("ROOT inside a joint block")
                if top is not None and top.channels is None:
                    raise err(f"joint {top.name!r}: expected OFFSET and CHANNELS before child joints")
                j = i + 1
                while j < k and toks[j] not in ("{", "}"):
                    j += 1
                if j == i + 1:
                    raise err(f"{tok} needs a name")
                pending = (tok.lower() if tok == "JOINT" else tok, " ".join(toks[i + 1:j]), n)
                i = j
            elif tok == "End":
                if top is None or top.kind == "End Site":
                    raise err("End Site outside a joint block")
                if top.channels is None:
                    raise err(f"joint {top.name!r}: expected OFFSET and CHANNELS before an End Site")
                j = i + 1
                while j < k and toks[j] not in ("{", "}"):
                    j += 1
                rest = " ".join(toks[i + 1:j])
                if rest.lower() != "site":
                    raise err(f"expected 'End Site', found {('End ' + rest).strip()!r}")
                pending = ("End Site", top.name, n)
                i = j
            elif tok == "OFFSET":
                if top is None or top.offset is not None:
                    raise err("unexpected OFFSET" if top is None else f"{top.label}: a second OFFSET")
                what = f"{top.label}: OFFSET"
                vals = toks[i + 1:i + 4]
                if len(vals) < 3 or any(v in ("{", "}") for v in vals):
                    raise err(f"{what} needs 3 numbers on its line")
                top.offset = tuple(_number(v, what, path, n) for v in vals)
                if max(abs(v) for v in top.offset) > HUGE_VALUE:
                    huge_count += 1
                    if huge is None:
                        huge = (n, what, max(top.offset, key=abs))
                if top.kind != "End Site":
                    offsets[top.joint] = top.offset
                i += 4
            elif tok == "CHANNELS":
                if top is None or top.kind == "End Site" or top.offset is None or top.channels is not None:
                    raise err("unexpected CHANNELS (a joint has OFFSET, then CHANNELS, once)")
                if i + 1 >= k or not toks[i + 1].isdigit():
                    count = toks[i + 1] if i + 1 < k else ""
                    raise err(f"joint {top.name!r}: CHANNELS count {count!r} is not a whole number")
                count = int(toks[i + 1])
                listed = toks[i + 2:i + 2 + count]
                if len(listed) < count or any(v in ("{", "}") for v in listed):
                    listed = [v for v in listed if v not in ("{", "}")]
                    raise err(f"joint {top.name!r}: CHANNELS says {count} but lists {len(listed)} on its line")
                top.channels = _channels(listed, top.name, path, n)
                channels.append(top.channels)
                i += 2 + count
            else:
                where = f" in {top.label} (opened at line {top.line})" if top else ""
                raise err(f"unexpected {tok!r}{where}; expected JOINT, End Site, OFFSET, CHANNELS or '}}'")
    last = _n_lines(header) if header.strip() else 1
    if not started:
        raise err("a BVH file starts with HIERARCHY", 1)
    if pending is not None:
        raise err(f"{pending[0]} {pending[1]!r} has no '{{ ... }}' block", pending[2])
    if stack:
        b = stack[-1] if stack[-1].kind != "End Site" else stack[-2]
        outer = stack[0]
        raise err(f"joint {outer.name!r} (opened at line {outer.line}) is never closed: missing '}}'"
                  + (f" (innermost open: {b.name!r})" if b is not outer else ""), last)
    if not names:
        raise err("no ROOT in HIERARCHY", last)
    if huge is not None:
        _warn_huge(path, huge[0], f"{huge[1]}: {huge[2]:g}", huge_count)
    skeleton = BVHSkeleton(names, np.array(parents), np.array(offsets).reshape(-1, 3), channels, end_sites)
    return skeleton, huge is not None


_CHANNEL_LISTS: Dict[Tuple[str, ...], Tuple[str, ...]] = {}  # channel lists seen (most files use one or two)


def _channels(listed, joint, path, line) -> Tuple[str, ...]:
    key = tuple(listed)
    hit = _CHANNEL_LISTS.get(key)
    if hit is not None:
        return hit
    chans = []
    for c in listed:
        canonical = _CHANNEL_BY_LOWER.get(c.lower())
        if canonical is None:
            raise BVHError(f"joint {joint!r}: unknown channel {c!r} (known: "
                           f"{', '.join(POSITION_CHANNELS + ROTATION_CHANNELS)})", path=path, line=line)
        if canonical in chans and canonical in POSITION_CHANNELS:
            raise BVHError(f"joint {joint!r}: channel {canonical} listed twice", path=path, line=line)
        chans.append(canonical)
    rot = [c for c in chans if c in ROTATION_CHANNELS]
    if len(rot) > 3:
        raise BVHError(f"joint {joint!r}: more than 3 rotation channels", path=path, line=line)
    if any(a == b for a, b in zip(rot, rot[1:])):
        raise BVHError(f"joint {joint!r}: the same rotation axis twice in a row", path=path, line=line)
    if len(_CHANNEL_LISTS) < 256:
        _CHANNEL_LISTS[key] = tuple(chans)
    return tuple(chans)


def _next_line(text: str, pos: int):
    """(line text, position after it) of the line starting at ``pos``."""
    end = text.find("\n", pos)
    if end < 0:
        return text[pos:], len(text)
    return text[pos:end], end + 1


def _parse_motion_header(text: str, pos: int, motion_line: int, path: str):
    # ``pos`` sits at the end of the MOTION line.
    _, pos = _next_line(text, pos)
    line_no = motion_line + 1
    values = []
    for key, pattern in (("Frames", r"Frames\s*:\s*(\S*)\s*\Z"), ("Frame Time", r"Frame\s+Time\s*:\s*(\S*)\s*\Z")):
        if pos >= len(text):  # no line left: name the last one, not one past the end
            raise BVHError(f"the file ends where '{key}: ...' should follow", path=path, line=line_no - 1)
        line, pos2 = _next_line(text, pos)
        while not line.strip() and pos2 < len(text):  # blank lines between are harmless
            pos, line_no = pos2, line_no + 1
            line, pos2 = _next_line(text, pos)
        m = re.match(pattern, line.strip())
        if m is None:
            raise BVHError(f"expected '{key}: ...' here, found {line.strip()[:40]!r}", path=path, line=line_no)
        values.append((m.group(1), line_no))
        pos, line_no = pos2, line_no + 1
    (frames_tok, fl), (time_tok, tl) = values
    if not frames_tok.isdigit():
        raise BVHError(f"Frames: {frames_tok!r} is not a whole number", path=path, line=fl)
    if not _NUMBER_RE.match(time_tok) or not float(time_tok) > 0 or not np.isfinite(float(time_tok)):
        raise BVHError(f"Frame Time: {time_tok!r} is not a positive number of seconds", path=path, line=tl)
    if pos >= len(text) and not text.endswith("\n"):
        line_no -= 1  # the file ends on the Frame Time line: an empty block starts there
    return int(frames_tok), float(time_tok), pos, line_no


def _as_text(block: Union[str, bytes]) -> str:
    return block if isinstance(block, str) else _decode(block)


def _parse_motion_block(block: Union[str, bytes], first_line: int, n_channels: int, n_frames: int,
                        path: str) -> Tuple[np.ndarray, float]:
    """(n_frames, n_channels) values of the block (its text or its bytes) and their largest
    magnitude (0 when there are none); every line must hold exactly n_channels numbers."""
    if n_channels == 0 or not block or block.isspace():  # not block.strip(), without a copy
        if n_frames == 0 or n_channels == 0:
            return np.zeros((n_frames, n_channels)), 0.0
        _diagnose_motion(_as_text(block), first_line, n_channels, n_frames, path)
    if isinstance(block, bytes):
        data: Optional[bytes] = block  # bytes other than a number's fail the parse: the slow path
    else:
        try:
            data = block.encode("ascii")
        except UnicodeEncodeError:
            data = None  # not plain numbers: the slow path below names the line
    if data is not None:
        motion = parse_block(data, n_frames, n_channels)
        peak = _peak(motion) if motion is not None else np.nan
        if peak <= MAX_VALUE:
            return motion, peak
    try:
        # The exact slow path (numpy's loadtxt, then a line by line search for the defect),
        # for blocks the vectorised reader does not vouch for.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            block = _as_text(block)
            motion = np.loadtxt(block.split("\n"), dtype=np.float64, comments=None, ndmin=2)
    except ValueError:
        motion = None
    if motion is None or motion.shape != (n_frames, n_channels) or not np.abs(motion).max(initial=0.0) <= MAX_VALUE:
        _diagnose_motion(_as_text(block), first_line, n_channels, n_frames, path)
        raise BVHError("malformed MOTION block", path=path, line=first_line)  # pragma: no cover
    return motion, _peak(motion)


def _peak(motion: np.ndarray) -> float:
    """The largest magnitude in ``motion`` (NaN if it holds one), without an array of |values|."""
    if not motion.size:
        return 0.0
    hi, lo = float(motion.max()), float(motion.min())
    return math.nan if math.isnan(hi) else max(hi, -lo, 0.0)


def _diagnose_motion(block: str, first_line: int, n_channels: int, n_frames: int, path: str) -> None:
    """Find the first defect of a MOTION block and raise it with its line (the slow path,
    run only once the bulk parse has failed)."""
    frames = 0
    lines = block.split("\n")
    last_data_line = first_line - 1
    for n, line in enumerate(lines, start=first_line):
        toks = line.split()
        if not toks:
            continue
        if frames == n_frames:
            raise BVHError(f"Frames: {n_frames} but the MOTION block has more lines of values", path=path, line=n)
        for col, tok in enumerate(toks, start=1):
            if not _NUMBER_RE.match(tok):
                raise BVHError(f"value {col} of frame {frames + 1}: {tok!r} is not a number", path=path, line=n)
            if not abs(float(tok)) <= MAX_VALUE:
                raise BVHError(f"value {col} of frame {frames + 1}: {tok!r} is {_too_large(float(tok))}",
                               path=path, line=n)
        if len(toks) != n_channels:
            truncated = n == first_line + len(lines) - 1 or all(not rest.strip() for rest in lines[n - first_line + 1:])
            what = "truncated MOTION block: " if truncated and len(toks) < n_channels else ""
            raise BVHError(f"{what}frame {frames + 1} has {len(toks)} values, the skeleton has {n_channels} channels",
                           path=path, line=n)
        frames += 1
        last_data_line = n
    if frames < n_frames:
        # the line after the last one of values, unless the file ends on that one
        raise BVHError(f"truncated MOTION block: Frames: {n_frames} but only {frames} lines of values",
                       path=path, line=min(last_data_line + 1, first_line + len(lines) - 1))


def _warn_huge(path: str, line: int, what: str, count: int) -> None:
    more = f" ({count} such values in the file)" if count > 1 else ""
    warnings.warn(BVHWarning(f"{path}:{line}: {what} exceeds {HUGE_VALUE:g} in magnitude{more}; "
                             "the file is probably corrupt"), stacklevel=3)


def _huge_motion(motion: np.ndarray, block: str, first_line: int, skeleton: BVHSkeleton, path: str) -> None:
    """Warn about MOTION values above HUGE_VALUE, naming the first one's line and channel
    (the slow path: only for files that hold such values)."""
    big = np.abs(motion) > HUGE_VALUE
    row, col = divmod(int(np.flatnonzero(big)[0]), motion.shape[1])
    joint = int(np.searchsorted(skeleton.channel_starts, col, side="right")) - 1
    channel = skeleton.channels[joint][col - int(skeleton.channel_starts[joint])]
    seen = -1
    for n, line in enumerate(block.split("\n"), start=first_line):
        if line.strip():
            seen += 1
            if seen == row:
                break
    what = f"value {col + 1} of frame {row + 1} ({skeleton.names[joint]} {channel}): {motion[row, col]:g}"
    _warn_huge(path, n, what, int(big.sum()))


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------
def _fmt(x: float, digits: int) -> str:
    return f"{x:.{digits}g}"


def dumps(bvh: BVH, digits: int = 10) -> str:
    """BVH text for ``bvh``: tab-indented HIERARCHY, values with ``digits`` significant digits
    (10 keeps every value a 6-digit file holds exactly), as ``'%.{digits}g'`` writes them."""
    return _dump_head(bvh, digits) + _motion_text(bvh.motion, digits).decode("ascii")


def dump_bytes(bvh: BVH, digits: int = 10) -> bytes:
    """:func:`dumps`' text as the file's bytes (UTF-8), without a string of the whole file."""
    return _dump_head(bvh, digits).encode("utf-8") + _motion_text(bvh.motion, digits)


def _dump_head(bvh: BVH, digits: int) -> str:
    """The HIERARCHY and the MOTION block's two header lines."""
    sk = bvh.skeleton
    children: Dict[int, List[int]] = {j: [] for j in range(sk.n_joints)}
    for j in range(1, sk.n_joints):
        children[int(sk.parents[j])].append(j)
    sites: Dict[int, List[np.ndarray]] = {}
    for p, o in sk.end_sites:
        sites.setdefault(p, []).append(o)
    off = lambda o: " ".join(_fmt(float(v), digits) for v in o)  # noqa: E731
    out = ["HIERARCHY"]

    # Depth first with an explicit stack (a 10,000-joint chain is as fine as a body): an int
    # opens joint j, a str is a finished piece of text (a joint's End Sites and its '}').
    stack: List[Union[int, str]] = [0]
    depth = {0: 0}
    order: List[int] = []  # joints as written: must be 0, 1, 2, ... (the motion columns' order)
    while stack:
        item = stack.pop()
        if isinstance(item, str):
            out.append(item)
            continue
        j = item
        if j != len(order):
            raise ValueError(f"joint {sk.names[j]!r} is not in depth-first file order (BVH writes each joint's "
                             "children right after it); reorder the skeleton and its motion columns first")
        order.append(j)
        ind = "\t" * depth[j]
        out.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {sk.names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET {off(sk.offsets[j])}")
        out.append(f"{ind}\tCHANNELS {len(sk.channels[j])}" + "".join(" " + c for c in sk.channels[j]))
        tail = "\n".join([f"{ind}\tEnd Site\n{ind}\t{{\n{ind}\t\tOFFSET {off(o)}\n{ind}\t}}"
                          for o in sites.get(j, [])] + [f"{ind}}}"])
        stack.append(tail)
        for c in reversed(children[j]):
            depth[c] = depth[j] + 1
            stack.append(c)
    out += ["MOTION", f"Frames: {bvh.n_frames}", f"Frame Time: {_fmt(bvh.frame_time, digits)}"]
    return "\n".join(out) + "\n"


def _motion_text(motion: np.ndarray, digits: int) -> bytes:
    """The MOTION lines: a space between values, a line break after each frame. Where the
    compiled kernels load (:func:`mocapbench.datasets._kernels.format_block_compiled`, the same
    text; ``bench/test_bench_bvh.py::test_save`` times both), they write it."""
    T, C = motion.shape
    if T == 0:
        return b""
    if C == 0:
        return b"\n" * T
    kernels = compiled.load(KERNELS) if T * C >= compiled.MIN_WORK else compiled.loaded(KERNELS)
    text = kernels.format_block_compiled(motion, digits) if kernels is not None else None
    if text is not None:
        return text
    # One C-level formatting call for the whole block. A column that holds one value in every
    # frame (a joint's position channels that only repeat its OFFSET, in most exports) is
    # formatted once, into the line's template: the same text, half the calls on such files.
    fmt = f"%.{digits}g"
    constant = (motion.view(np.uint64) == motion[0].view(np.uint64)).all(axis=0)  # bit for bit: 0 vs -0
    row = " ".join((fmt % v).replace("%", "%%") if c else fmt for v, c in zip(motion[0].tolist(), constant)) + "\n"
    return ((row * T) % tuple(motion[:, ~constant].ravel().tolist())).encode("ascii")


def write_atomic(path, data: Union[str, bytes], overwrite: bool = False) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename,
    so ``path`` is either untouched or complete (:func:`mocapbench.io.write_atomic`).
    Refuses to replace an existing file unless ``overwrite``, and a folder that does not
    exist; raises :class:`MocapbenchError` (an :class:`mocapbench.io.OutputError`) on failure."""
    return _io.write_atomic(path, data, overwrite=overwrite, make_parents=False)


def save(bvh: BVH, path, overwrite: bool = False, digits: int = 10) -> Path:
    """Write ``bvh`` to ``path`` (atomically; see :func:`write_atomic`)."""
    return write_atomic(path, dump_bytes(bvh, digits), overwrite=overwrite)
