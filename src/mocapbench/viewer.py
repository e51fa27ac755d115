"""A self-contained HTML page that plays BVH clips: ``mocapbench view``.

The page (one file, no network: its renderer is a small perspective projection onto a
``<canvas>`` 2D context, inline with its data) plays the clips' skeletons side by side or
overlaid, in sync by time (clips of different lengths or frame rates: each shows the frame
at the shared time; a shorter clip holds its last frame). Joints a denoiser treated as
missing can be drawn red.

What is drawn of a clip: its *body* (the reference joint of
:func:`mocapbench.datasets.bvh_dataset.reference_joint` and every joint below it, in file
order; a static carrier such as ``joint_Root`` above ``Hips`` is left out) and the End Sites
under it, at their world positions from the file's own forward kinematics
(``BVH.positions(end_sites=True)``, carrier transforms included), scaled to metres. Bones
come from the parents.

Missing joints, per clip, from either source (an ``.npy`` given on the command line wins):

* an ``.npy`` (T, J) boolean array, True = treated as missing, one row per frame of the clip
  and one column per body joint in file order (the clip's joints as
  :func:`mocapbench.datasets.bvh_dataset.clip_from_bvh` makes them);
* a JSON sidecar ``OUT.bvh.missing.json`` next to ``OUT.bvh`` (what ``mocapbench denoise``
  writes), read when present::

      {"joint_names": ["Hips", "Spine", ...],
       "missing": [[frame, joint_index], ...]}

  ``frame`` is a 0-based frame of the BVH file, ``joint_index`` indexes ``joint_names``, and
  the names are the BVH's joint names (or End Site names ``<parent>_End``); other keys are
  ignored. A name of the file that is not drawn (a carrier above the body) is ignored; a
  name the file does not have is an error.

Embedded data (``<script type="application/json" id="mocap-data">``, format version 1):
``{"version", "overlay", "floorY" (metres), "clips": [...]}``, each clip
``{"label", "source", "fps", "nFrames", "nJoints", "names", "parents", "origin",
"dtype", "positions", "missing", "nMissing"}``: ``positions`` is base64 of little-endian
``dtype`` ("i2" or "i4") integers, (T, N, 3) frame-major, in millimetres relative to
``origin`` (3 integers, mm), so decoding is within 0.5 mm of the file; ``missing`` is base64
of the (T, N) mask packed 8 per byte, least significant bit first (``null`` without one).
A 5,000-frame clip of 26 points takes about 1 MB. :func:`extract_data`,
:func:`decode_positions` and :func:`decode_missing` read it back.
"""

from __future__ import annotations

import base64
import html as html_lib
import json
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from mocapbench import io as outio
from mocapbench.arrays import load_npy
from mocapbench.datasets import bvh as bvhfile
from mocapbench.datasets.bvh_dataset import body_joints, canonical_offsets, detect_scale, units_to_scale
from mocapbench.errors import InputError, MocapbenchError

__all__ = [
    "ViewerClip", "MISSING_SUFFIX", "FORMAT_VERSION", "sidecar_path", "load_clip", "read_missing_npy",
    "read_missing_sidecar", "encode_clip", "decode_positions", "decode_missing", "build_html",
    "extract_data", "write_viewer",
]

#: Suffix of the missing-joint sidecar: ``OUT.bvh`` -> ``OUT.bvh.missing.json``.
MISSING_SUFFIX = ".missing.json"
FORMAT_VERSION = 1
_TEMPLATE = "viewer_template.html"
_DATA_RE = re.compile(r'<script type="application/json" id="mocap-data">(.*?)</script>', re.S)


@dataclass(eq=False)
class ViewerClip:
    """One clip as the page shows it: ``positions`` (T, N, 3) world metres of the drawn
    points ``names`` (body joints first, then End Sites), ``parents`` (N,) into them (-1 for
    the body root), ``n_body`` body joints, ``missing`` (T, N) bool or None."""

    label: str
    source: str
    fps: float
    names: List[str]
    parents: np.ndarray
    positions: np.ndarray
    n_body: int
    scale: float
    unit: str
    missing: Optional[np.ndarray] = None
    missing_from: Optional[str] = None

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_joints(self) -> int:
        return int(self.positions.shape[1])


def sidecar_path(bvh_path) -> Path:
    """Where the missing-joint sidecar of ``bvh_path`` lives (``X.bvh.missing.json``)."""
    return Path(str(bvh_path) + MISSING_SUFFIX)


# --------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------
def _drawn_rows(sk) -> Tuple[np.ndarray, np.ndarray]:
    """(rows of ``positions(end_sites=True)`` that are drawn, their parents re-indexed)."""
    body = body_joints(sk)
    inside = set(body.tolist())
    sites = [sk.n_joints + k for k, (p, _) in enumerate(sk.end_sites) if p in inside]
    rows = np.concatenate([body, np.array(sites, dtype=np.int64)]).astype(np.int64)
    remap = {int(j): i for i, j in enumerate(body)}
    parents = [-1] + [remap[int(sk.parents[j])] for j in body[1:]]
    parents += [remap[int(sk.end_sites[r - sk.n_joints][0])] for r in sites]
    return rows, np.array(parents, dtype=np.int64)


def _scale_for(b, units) -> Tuple[float, str]:
    scale = units_to_scale(units)
    if scale is not None:
        return scale, str(units)
    if b.n_frames == 0:
        raise InputError("no frames to show", path=str(b.path))
    scale, unit = detect_scale(b.skeleton, canonical_offsets([b]), name=str(b.path))
    return scale, f"{unit} (guessed)"


def read_missing_npy(path, n_frames: int, body_names: Sequence[str], clip: str = "") -> np.ndarray:
    """(T, J) bool from an ``.npy`` holding a (T, J) boolean (or 0/1) array for the body
    joints ``body_names``; any other shape or content is an :class:`InputError`."""
    path = str(path)
    try:  # sizes and dtype checked before anything is allocated
        arr = load_npy(path, kinds="biuf")
    except InputError as exc:
        raise InputError(f"cannot read the missing-joint mask: {exc.message}", path=path) from None
    want = (n_frames, len(body_names))
    if arr.shape != want:
        raise InputError(
            f"missing-joint mask has shape {arr.shape}, but {clip or 'its clip'} needs {want}: one row per "
            f"frame ({n_frames}) and one column per body joint ({len(body_names)}: "
            f"{', '.join(body_names[:3])}{', ...' if len(body_names) > 3 else ''}), True = treated as missing",
            path=path)
    if arr.dtype != bool:
        if not (np.issubdtype(arr.dtype, np.number) and np.isin(arr, (0, 1)).all()):
            raise InputError(f"missing-joint mask must be boolean (or 0/1), got dtype {arr.dtype}", path=path)
        arr = arr.astype(bool)
    return arr


def read_missing_sidecar(path, n_frames: int, names: Sequence[str], ignored: Sequence[str] = ()) -> np.ndarray:
    """(T, N) bool over the drawn points ``names`` from a sidecar (format in the module
    docstring). Names in ``ignored`` (in the file, not drawn) are skipped."""
    path = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot read the missing-joint sidecar: {exc.strerror or exc}", path=path) from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON: {exc.msg}", path=path, line=exc.lineno) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("joint_names"), list) \
            or not isinstance(doc.get("missing"), list):
        raise InputError('expected {"joint_names": [...], "missing": [[frame, joint_index], ...]}', path=path)
    jnames = doc["joint_names"]
    if not all(isinstance(n, str) for n in jnames):
        raise InputError("joint_names must be a list of strings", path=path)
    index = {n: i for i, n in enumerate(names)}
    skip = set(ignored)
    unknown = [n for n in jnames if n not in index and n not in skip]
    if unknown:
        raise InputError(f"joint {unknown[0]!r} of joint_names is not in the BVH file", path=path)
    column = np.array([index.get(n, -1) for n in jnames], dtype=np.int64)
    pairs = doc["missing"]
    if not all(isinstance(p, list) and len(p) == 2 and all(isinstance(v, int) and not isinstance(v, bool) for v in p)
               for p in pairs):
        raise InputError("missing must be a list of [frame, joint_index] pairs of integers", path=path)
    mask = np.zeros((n_frames, len(names)), dtype=bool)
    if not pairs:
        return mask
    fr, ji = np.array(pairs, dtype=np.int64).T
    bad = np.flatnonzero((fr < 0) | (fr >= n_frames))
    if bad.size:
        raise InputError(f"missing entry {int(bad[0])}: frame {int(fr[bad[0]])} is outside the clip's "
                         f"{n_frames} frames", path=path)
    bad = np.flatnonzero((ji < 0) | (ji >= len(jnames)))
    if bad.size:
        raise InputError(f"missing entry {int(bad[0])}: joint_index {int(ji[bad[0]])} is outside joint_names "
                         f"({len(jnames)} names)", path=path)
    col = column[ji]
    keep = col >= 0
    mask[fr[keep], col[keep]] = True
    return mask


def load_clip(path, units=None, missing=None, label: Optional[str] = None) -> ViewerClip:
    """Read a BVH file for the page. ``units``: None (guess), a unit name or metres per file
    unit; ``missing``: an ``.npy`` path (else the sidecar is used when present)."""
    path = Path(path)
    b = bvhfile.load(path)  # a BVHError names the file and line
    if b.n_frames == 0:
        raise InputError("the file has no frames to show", path=str(path))
    scale, unit = _scale_for(b, units)
    sk = b.skeleton
    rows, parents = _drawn_rows(sk)
    all_names = b.position_names(end_sites=True)
    names = [all_names[r] for r in rows]
    n_body = int(np.sum(rows < sk.n_joints))
    if not (np.isfinite(b.fps) and b.fps > 0):
        raise InputError(f"the frame rate {b.fps} is not a positive finite number", path=str(path))
    with np.errstate(over="ignore", invalid="ignore"):  # huge channels: reported below, by frame and joint
        positions = b.positions(end_sites=True)[:, rows] * scale
    _check_drawable(positions, names, path)
    clip = ViewerClip(label or path.stem, path.name, b.fps, names, parents, positions, n_body, scale, unit)
    if missing is not None:
        body_mask = read_missing_npy(missing, b.n_frames, names[:n_body], clip=str(path))
        mask = np.zeros((b.n_frames, len(names)), dtype=bool)
        mask[:, :n_body] = body_mask
        clip.missing, clip.missing_from = mask, str(missing)
    elif sidecar_path(path).is_file():
        ignored = [n for n in all_names if n not in set(names)]
        clip.missing = read_missing_sidecar(sidecar_path(path), b.n_frames, names, ignored)
        clip.missing_from = str(sidecar_path(path))
    return clip


#: The farthest a drawn point may be from the world origin, metres: no capture volume is
#: near it, and it keeps every coordinate an exact 32-bit count of millimetres.
MAX_DRAWABLE_M = 1.0e6


def _check_drawable(positions: np.ndarray, names: Sequence[str], path) -> None:
    """Refuse non-finite or absurdly far positions (a corrupt channel), naming the first."""
    bad = ~np.isfinite(positions) | (np.abs(np.nan_to_num(positions, nan=0.0)) > MAX_DRAWABLE_M)
    if not bad.any():
        return
    t, j, axis = (int(v) for v in np.argwhere(bad)[0])
    value = positions[t, j, axis]
    what = ("is not finite (NaN or infinite)" if not np.isfinite(value) else
            f"is {abs(value):.3g} m from the origin, beyond the {MAX_DRAWABLE_M / 1000:,.0f} km the viewer draws")
    n_frames = int(bad.any(axis=(1, 2)).sum())
    raise InputError(f"frame {t}, {names[j]} {'xyz'[axis]}: the position {what}; {n_frames} frame(s) affected: "
                     "a corrupt channel value?", path=str(path))


# --------------------------------------------------------------------------------------
# Encoding
# --------------------------------------------------------------------------------------
def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def encode_clip(clip: ViewerClip) -> Dict:
    """The page's JSON entry of one clip (format in the module docstring)."""
    mm = np.rint(clip.positions * 1000.0)
    lo, hi = mm.reshape(-1, 3).min(axis=0), mm.reshape(-1, 3).max(axis=0)
    origin = np.rint((lo + hi) / 2)
    rel = mm - origin
    # Int16 keeps +-32 m around the clip's centre; a longer journey takes Int32.
    dtype = "<i2" if np.abs(rel).max() <= 32767 else "<i4"
    entry = {
        "label": clip.label,
        "source": clip.source,
        "fps": clip.fps,
        "nFrames": clip.n_frames,
        "nJoints": clip.n_joints,
        "nBody": clip.n_body,
        "names": list(clip.names),
        "parents": [int(p) for p in clip.parents],
        "units": clip.unit,
        "origin": [int(v) for v in origin],
        "dtype": dtype[1:],
        "positions": _b64(rel.astype(dtype).tobytes()),
        "missing": None,
        "nMissing": 0,
    }
    if clip.missing is not None:
        entry["missing"] = _b64(np.packbits(clip.missing.reshape(-1), bitorder="little").tobytes())
        entry["nMissing"] = int(clip.missing.sum())
    return entry


def decode_positions(entry: Dict) -> np.ndarray:
    """(T, N, 3) metres from a clip entry of the page's data."""
    raw = np.frombuffer(base64.b64decode(entry["positions"]), dtype="<" + entry["dtype"])
    mm = raw.reshape(entry["nFrames"], entry["nJoints"], 3).astype(np.float64) + np.asarray(entry["origin"])
    return mm / 1000.0


def decode_missing(entry: Dict) -> Optional[np.ndarray]:
    """(T, N) bool from a clip entry, or None when it has no mask."""
    if entry.get("missing") is None:
        return None
    n = entry["nFrames"] * entry["nJoints"]
    bits = np.unpackbits(np.frombuffer(base64.b64decode(entry["missing"]), dtype=np.uint8), bitorder="little")
    return bits[:n].astype(bool).reshape(entry["nFrames"], entry["nJoints"])


def _floor_height(clips: Sequence[ViewerClip]) -> float:
    # The median over frames of the lowest point: robust to a few noisy frames and to jumps.
    return float(min(np.median(c.positions[:, :, 1].min(axis=1)) for c in clips))


def _script_json(obj) -> str:
    # Inside <script> only "</script" and "<!--" would end or disturb it; escaping <, > and &
    # keeps any clip name harmless.
    text = json.dumps(obj, ensure_ascii=True, separators=(",", ":"), allow_nan=False)
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def build_html(clips: Sequence[ViewerClip], overlay: bool = False, title: Optional[str] = None) -> str:
    """The page's HTML for ``clips`` (side by side, or overlaid with ``overlay``)."""
    if not clips:
        raise MocapbenchError("no clips to show")
    data = {
        "version": FORMAT_VERSION,
        "overlay": bool(overlay),
        "floorY": _floor_height(clips),
        "clips": [encode_clip(c) for c in clips],
    }
    title = title or ("mocapbench view: " + ", ".join(c.label for c in clips))
    template = resources.files("mocapbench").joinpath(_TEMPLATE).read_text(encoding="utf-8")
    values = {"TITLE": html_lib.escape(title), "DATA": _script_json(data)}
    # One pass, so nothing substituted is scanned again.
    return re.sub(r"\{\{(TITLE|DATA)\}\}", lambda m: values[m.group(1)], template)


def extract_data(page: str) -> Dict:
    """The embedded data of a page made by :func:`build_html`."""
    m = _DATA_RE.search(page)
    if m is None:
        raise MocapbenchError("no mocapbench viewer data in this page")
    return json.loads(m.group(1))


def _labels(paths: Sequence[Path], labels: Optional[Sequence[str]]) -> List[str]:
    if labels is not None:
        if len(labels) != len(paths):
            raise MocapbenchError(f"--labels gives {len(labels)} names for {len(paths)} clips; give one per clip")
        return list(labels)
    out: List[str] = []
    for p in paths:
        name, k = p.stem, 2
        while name in out:  # the same file name from two folders
            name, k = f"{p.stem} ({k})", k + 1
        out.append(name)
    return out


def write_viewer(paths: Sequence, output, overlay: bool = False, missing: Optional[Sequence] = None,
                 labels: Optional[Sequence[str]] = None, units=None, force: bool = False,
                 title: Optional[str] = None) -> Tuple[Path, List[ViewerClip]]:
    """Build the page for the BVH files ``paths`` and write it to ``output`` (through a
    temporary file and a rename; an existing file only with ``force``). ``missing``: one
    ``.npy`` path per clip, in clip order, ``None`` or ``"-"`` for a clip without one."""
    paths = [Path(p) for p in paths]
    output = Path(output)
    if not paths:
        raise MocapbenchError("give at least one BVH file")
    if output.exists() and not force:
        raise MocapbenchError(f"{output} already exists; pass --force to replace it")
    if missing is not None and len(missing) != len(paths):
        raise MocapbenchError(f"--missing gives {len(missing)} masks for {len(paths)} clips; give one per clip "
                              "in clip order ('-' for a clip without one)")
    names = _labels(paths, labels)
    masks = [None if m in (None, "-") else m for m in (missing or [None] * len(paths))]
    clips = [load_clip(p, units=units, missing=m, label=n) for p, m, n in zip(paths, masks, names)]
    page = build_html(clips, overlay=overlay, title=title)
    outio.write_atomic(output, page, overwrite=force)
    return output, clips
