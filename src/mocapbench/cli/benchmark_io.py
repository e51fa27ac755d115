"""``mocapbench corrupt`` and ``mocapbench score``: the benchmark as files, so tools outside
Python (a proprietary cleaner, say) can be scored on exactly the same noisy data."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Dict

import numpy as np

from mocapbench import evaluation
from mocapbench import io as outio
from mocapbench.arrays import load_npy, read_npz_arrays
from mocapbench.datasets.skeleton import Skeleton
from mocapbench.errors import InputError, MocapbenchError
from mocapbench.noise import corrupt
from mocapbench.units import dataset_options

from ._common import add_data_option, apply_data_option, count, print_json, seed_type

NPZ_FIELDS = ("clean", "noisy", "mask", "parents", "root", "fps", "joint_names", "offsets", "origin")


def write_npz_atomic(path: Path, overwrite: bool = False, **arrays) -> None:
    """``np.savez`` through :func:`mocapbench.io.write_atomic` (complete or absent)."""
    outio.write_atomic(path, lambda tmp: np.savez(tmp, **arrays), overwrite=overwrite)


def run_corrupt(args) -> int:
    apply_data_option(args)
    out = Path(args.out)
    ds = evaluation.get_dataset(args.dataset, dataset_options(args.units, args.dataset))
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


#: numpy dtype kinds each benchmark array may have ("f" float, "iu" integer, "b" bool, "U" text;
#: see :mod:`mocapbench.arrays`).
FIELD_KINDS = {"clean": "f", "noisy": "f", "offsets": "f", "origin": "f", "fps": "fiu", "mask": "b",
               "parents": "iu", "root": "iu", "joint_names": "U"}
#: Predictions: real floating arrays only (bool, complex or integer ones are refused).
PREDICTION_KINDS = "f"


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
    path = Path(path)
    data = read_npz_arrays(path, FIELD_KINDS)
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
        pred = load_npy(pred_path, PREDICTION_KINDS)
        try:
            scores = evaluation.score_arrays(data["clean"], pred, skeleton)
        except MocapbenchError as exc:
            raise InputError(str(exc), path=pred_path) from None
        for metric, value in scores.items():
            if not math.isfinite(value):
                raise InputError(f"metric {metric} of clip {f.stem!r} is {value}, which JSON cannot carry; "
                                 "nothing printed", path=pred_path)
        per_clip[f.stem] = scores
    return {"mean": evaluation.mean_over_clips(per_clip), "clips": per_clip}


def run_score(args) -> int:
    print_json(score_dir(Path(args.dir), Path(args.pred)))
    return 0


def register(sub) -> None:
    p = sub.add_parser("corrupt", help="write a data set's noisy test clips as .npz files",
                       description="Corrupt a split with a noise model and write one .npz per clip "
                                   f"({', '.join(NPZ_FIELDS)}), in the benchmark representation.")
    p.add_argument("--dataset", required=True, help="registered data set name or a folder of BVH files")
    p.add_argument("--units", "--scale", default=None, metavar="U",
                   help="units of a folder's files: m, cm, mm, in or metres per file unit (default: detected)")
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
