"""``mocapbench corrupt`` and ``mocapbench score``: the benchmark as files, so tools outside
Python (a proprietary cleaner, say) can be scored on exactly the same noisy data."""

from __future__ import annotations

import json
import math
import os
import zipfile
import zlib
from pathlib import Path
from typing import Dict

import numpy as np
from numpy.lib import format as npformat

from mocapbench import io as outio
from mocapbench.errors import InputError, MocapbenchError

from ._common import add_data_option, apply_data_option, count, print_json, seed_type

NPZ_FIELDS = ("clean", "noisy", "mask", "parents", "root", "fps", "joint_names", "offsets", "origin")


def write_npz_atomic(path: Path, overwrite: bool = False, **arrays) -> None:
    """``np.savez`` through :func:`mocapbench.io.write_atomic` (complete or absent)."""
    outio.write_atomic(path, lambda tmp: np.savez(tmp, **arrays), overwrite=overwrite)


def run_corrupt(args) -> int:
    from mocapbench.evaluation import get_dataset
    from mocapbench.noise import corrupt

    apply_data_option(args)
    out = Path(args.out)
    ds = get_dataset(args.dataset)
    clips = ds.clips(args.split, limit=args.limit)
    meta_path = out / "benchmark.json"
    if not args.force:  # every output checked before any work
        for target in [out / f"{clip.name}.npz" for clip in clips] + [meta_path]:
            if target.exists():
                raise MocapbenchError(f"{target} exists; pass --force to overwrite")
    outio.ensure_dir(out)
    written = 0
    for clip in clips:
        s = corrupt(clip, args.noise, args.seed)
        sk = clip.skeleton
        write_npz_atomic(
            out / f"{clip.name}.npz", overwrite=args.force,
            clean=s.clean, noisy=s.noisy, mask=s.mask, parents=sk.parents, root=np.int64(sk.root),
            fps=np.float64(clip.fps), joint_names=np.array(sk.names), offsets=sk.offsets, origin=clip.origin,
        )
        written += 1
    meta = {"dataset": args.dataset, "split": args.split, "noise": args.noise, "seed": args.seed,
            "clips": [c.name for c in clips]}
    outio.write_atomic(meta_path, json.dumps(meta, indent=2) + "\n", overwrite=args.force)
    print(f"wrote {written} clips ({args.dataset} {args.split}, noise {args.noise}, seed {args.seed}) to {out}")
    return 0


# -- reading: sizes checked against the file before anything is allocated ----------------
#: The largest array ``score`` reads (a float64 (T, J, 3) clip of 1 M frames x 100 joints is
#: 2.4 GB); a header claiming more is refused before any memory is taken.
MAX_ARRAY_BYTES = 4 << 30
#: numpy dtype kinds each benchmark array may have ("f" float, "iu" integer, "b" bool, "U" text).
FIELD_KINDS = {"clean": "f", "noisy": "f", "offsets": "f", "origin": "f", "fps": "fiu", "mask": "b",
               "parents": "iu", "root": "iu", "joint_names": "U"}
PREDICTION_KINDS = "f"
_KIND_NAMES = {"f": "real floating", "i": "integer", "u": "integer", "b": "boolean", "U": "text"}
_ZIP_MAGIC = b"PK\x03\x04"
_READ_CHUNK = 1 << 20
_STREAM_ERRORS = (OSError, EOFError, ValueError, zipfile.BadZipFile, zlib.error)


def _read_npy_stream(fh, size: int, kinds: str, path, what: str) -> np.ndarray:
    """One ``.npy`` array from an open binary stream of ``size`` bytes: magic, header, a
    plain dtype of one of ``kinds``, and a data size that the stream really holds, all
    checked before the data is read."""
    if size == 0:
        raise InputError(f"{what} is an empty file (0 bytes), not a .npy array", path=path)
    start = fh.read(len(_ZIP_MAGIC))
    if start == _ZIP_MAGIC:
        raise InputError(f"{what} is a zip archive (an .npz?), not a .npy array", path=path)
    try:
        fh.seek(0)
        version = npformat.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = npformat.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, fortran, dtype = npformat.read_array_header_2_0(fh)
        else:
            raise ValueError(f"unsupported .npy format version {version[0]}.{version[1]}")
        offset = fh.tell()
    except Exception as exc:  # noqa: BLE001 - numpy parses the header with ast and tokenize: any of their errors
        raise InputError(f"{what} is not a readable .npy array ({type(exc).__name__}: "
                         f"{' '.join(str(exc).split())[:200]})", path=path) from None
    if dtype.fields is not None or dtype.subdtype is not None or dtype.hasobject:
        raise InputError(f"{what} has the structured dtype {dtype}; a plain numeric array is needed", path=path)
    if dtype.kind not in kinds or dtype.itemsize == 0:
        wanted = " or ".join(sorted({_KIND_NAMES[k] for k in kinds}))
        raise InputError(f"{what} has dtype {dtype} ({dtype.kind!r}); {wanted} values are needed", path=path)
    if any(int(n) < 0 for n in shape):
        raise InputError(f"{what} claims the negative shape {shape}", path=path)
    nbytes = math.prod(int(n) for n in shape) * dtype.itemsize
    if nbytes > MAX_ARRAY_BYTES:
        raise InputError(f"{what} claims shape {shape} of {dtype} = {nbytes:,} bytes, above the "
                         f"{MAX_ARRAY_BYTES:,}-byte limit of one array; refused before reading", path=path)
    if nbytes != size - offset:
        raise InputError(f"{what} claims shape {shape} of {dtype} = {nbytes:,} bytes of data, but "
                         f"{max(size - offset, 0):,} follow its header (truncated or damaged)", path=path)
    # The size is now known to be backed by the file: read straight into the array.
    out = np.empty(shape, dtype=dtype, order="F" if fortran else "C")
    view = memoryview(out.reshape(-1, order="A").view(np.uint8))
    got = 0
    try:
        while got < nbytes:
            n = fh.readinto(view[got:got + _READ_CHUNK])  # bounded: a zip stream slows on huge reads
            if not n:
                break
            got += n
    except _STREAM_ERRORS as exc:
        raise InputError(f"{what} cannot be read ({exc})", path=path) from None
    if got != nbytes:
        raise InputError(f"{what} ends after {got:,} of {nbytes:,} data bytes (truncated)", path=path)
    return out


def load_npy(path, kinds: str = PREDICTION_KINDS) -> np.ndarray:
    """A ``.npy`` array, checked before allocation (see :func:`_read_npy_stream`)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            return _read_npy_stream(fh, os.fstat(fh.fileno()).st_size, kinds, path, "the file")
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}", path=path) from None


def read_npz_arrays(path, fields=FIELD_KINDS) -> Dict[str, np.ndarray]:
    """The arrays named in ``fields`` ({name: dtype kinds}) of an ``.npz``; others are skipped."""
    path = Path(path)
    data: Dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                name = info.filename[:-4] if info.filename.endswith(".npy") else None
                if name not in fields:
                    continue
                with zf.open(info) as fh:
                    data[name] = _read_npy_stream(fh, info.file_size, fields[name], path, f"array {name!r}")
    except InputError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, RuntimeError,
            *_STREAM_ERRORS) as exc:
        raise InputError(f"not a readable .npz ({type(exc).__name__}: {exc})", path=path) from None
    return data


def _check_benchmark(data: Dict[str, np.ndarray], path: Path) -> None:
    """The arrays of one benchmark clip agree with each other."""
    def bad(message: str):
        raise InputError(message, path=path)

    names, clean = data["joint_names"], data["clean"]
    if names.ndim != 1 or names.size == 0:
        bad(f"joint_names must be a non-empty 1-D array, has shape {names.shape}")
    J = names.size
    if clean.ndim != 3 or clean.shape[1:] != (J, 3):
        bad(f"clean has shape {clean.shape}; (T, {J}, 3) is needed for the {J} joint_names")
    if data["parents"].shape != (J,):
        bad(f"parents has shape {data['parents'].shape}; ({J},) is needed for the {J} joint_names")
    if data["root"].size != 1:
        bad(f"root must be one integer, has shape {data['root'].shape}")
    if "offsets" in data and data["offsets"].shape != (J, 3):
        bad(f"offsets has shape {data['offsets'].shape}; ({J}, 3) is needed")
    if "noisy" in data and data["noisy"].shape != clean.shape:
        bad(f"noisy has shape {data['noisy'].shape}, clean {clean.shape}")
    if "mask" in data and data["mask"].shape != clean.shape[:2]:
        bad(f"mask has shape {data['mask'].shape}; {clean.shape[:2]} is needed")
    finite = np.isfinite(clean)
    if not finite.all():
        t, j, _ = np.argwhere(~finite)[0]
        bad(f"clean holds {int((~finite).sum())} NaN or infinite values (the first at frame {t}, joint {j}); "
            "the reference must be finite")


def load_npz(path: Path):
    from mocapbench.datasets.skeleton import Skeleton

    path = Path(path)
    data = read_npz_arrays(path)
    missing = [k for k in ("clean", "parents", "root", "joint_names") if k not in data]
    if missing:
        raise InputError(f"missing arrays {missing}", path=path)
    _check_benchmark(data, path)
    names = [str(n) for n in data["joint_names"]]
    offsets = data.get("offsets", np.zeros((len(names), 3)))
    try:
        skeleton = Skeleton(names, data["parents"], offsets, root=int(data["root"].reshape(-1)[0]))
    except ValueError as exc:
        raise InputError(f"inconsistent skeleton arrays: {exc}", path=path) from None
    return data, skeleton


def score_dir(bench_dir: Path, pred_dir: Path):
    from mocapbench.evaluation import mean_over_clips, score_arrays

    if not bench_dir.is_dir():
        raise MocapbenchError(f"{bench_dir}: no such benchmark folder")
    files = sorted(p for p in bench_dir.glob("*.npz"))
    if not files:
        raise MocapbenchError(f"no .npz clips in {bench_dir}")
    per_clip = {}
    for f in files:
        data, skeleton = load_npz(f)
        pred_path = pred_dir / f"{f.stem}.npy"
        if not pred_path.is_file():
            raise MocapbenchError(f"no prediction for clip {f.stem!r}: expected {pred_path}")
        pred = load_npy(pred_path)
        try:
            scores = score_arrays(data["clean"], pred, skeleton)
        except MocapbenchError as exc:
            raise InputError(str(exc), path=pred_path) from None
        for metric, value in scores.items():
            if not math.isfinite(value):
                raise InputError(f"metric {metric} of clip {f.stem!r} is {value}, which JSON cannot carry; "
                                 "nothing printed", path=pred_path)
        per_clip[f.stem] = scores
    return {"mean": mean_over_clips(per_clip), "clips": per_clip}


def run_score(args) -> int:
    print_json(score_dir(Path(args.dir), Path(args.pred)))
    return 0


def register(sub) -> None:
    p = sub.add_parser("corrupt", help="write a data set's noisy test clips as .npz files",
                       description="Corrupt a split with a noise model and write one .npz per clip "
                                   f"({', '.join(NPZ_FIELDS)}), in the benchmark representation.")
    p.add_argument("--dataset", required=True, help="registered data set name or a folder of BVH files")
    p.add_argument("--noise", default="paper", help="noise model (see `mocapbench list noise`)")
    p.add_argument("--seed", type=seed_type(), default=0)
    p.add_argument("--split", default="test", choices=["train", "validation", "test"])
    p.add_argument("--limit", type=count(1), default=None, help="only the first N clips")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    add_data_option(p)
    p.set_defaults(func=run_corrupt)

    s = sub.add_parser("score", help="score predictions against a corrupted benchmark folder",
                       description="Score PREDDIR/<clip>.npy (T, J, 3) against DIR/<clip>.npz with every "
                                   "metric; prints JSON {mean, clips}.")
    s.add_argument("dir", help="folder written by `mocapbench corrupt`")
    s.add_argument("--pred", required=True, help="folder of <clip>.npy predictions")
    s.set_defaults(func=run_score)
