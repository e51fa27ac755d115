"""``mocapbench train`` and ``mocapbench sweep``: train learned methods into checkpoints.

``train`` trains one method on a data set's ``train`` split (validating on ``validation``,
never touching ``test``) into one checkpoint, and with ``--resume`` continues a checkpoint
where it stopped; ``--export`` also writes a serving copy (weights and metadata, no
optimizer state: a third of the size), named ``NAME-HASH.pt`` when given a folder. ``sweep`` trains several in turn into ``DIR/NAME-HASH.pt``; HASH is the
hash of configuration + noise + seed + data set + split that the checkpoint also stores, so
a method already trained for the same configuration and data is skipped, and one left
unfinished is resumed.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, List

from mocapbench import io as outio
from mocapbench.datasets.registry import load_dataset
from mocapbench.errors import MocapbenchError
from mocapbench.methods import create_method, list_methods
from mocapbench.units import dataset_options

from ._common import (MAX_ITERATIONS, WHY_ITERATIONS, add_data_option, add_param_option, apply_data_option, count,
                      parse_params, seed_type)


def _method(name: str, params: Dict[str, Any], args):
    params = dict(params)
    if args.iterations is not None:
        params["iterations"] = args.iterations
    if args.device is not None:
        params["device"] = args.device
    if args.quiet:
        params["progress"] = False
    try:
        method = create_method(name, **params)
    except (KeyError, ValueError) as exc:
        raise MocapbenchError(str(exc)) from None
    if not method.trainable:
        raise MocapbenchError(f"method {name!r} is not trained by `mocapbench train` (it learns no model)")
    return method


def _data(args):
    apply_data_option(args)
    try:
        ds = load_dataset(args.dataset, **(dataset_options(args.units, args.dataset) or {}))
    except KeyError as exc:
        raise MocapbenchError(str(exc)) from None
    train, validation = ds.clips("train"), ds.clips("validation")
    if not train:
        raise MocapbenchError(f"data set {args.dataset!r} has no training clips")
    return train, validation


def _summary(name: str, meta: Dict[str, Any], path, status: str) -> Dict[str, Any]:
    t = meta["training"]
    vals = [h["val_loss"] for h in t["history"] if h.get("val_loss") is not None]
    return {"method": name, "status": status, "checkpoint": str(path),
            "iterations": t["iterations_done"], "val_loss": vals[-1] if vals else None,
            "wall_time_s": t["wall_time_s"], "device": meta["device"]}


def _train_one(name, method, train, validation, args, out: Path, resume: bool) -> Dict[str, Any]:
    method.train_model(train, validation, noise=args.noise, seed=args.seed, out=out,
                       resume=resume, dataset=args.dataset)
    return _summary(name, method.meta_, out, "resumed" if resume else "trained")


def run_train(args) -> int:
    method = _method(args.method, parse_params(args.param), args)
    out = Path(args.out)
    if out.exists() and not args.resume:
        raise MocapbenchError(f"{out} exists: pass --resume to continue it, or choose another --out")
    train, validation = _data(args)
    result = _train_one(args.method, method, train, validation, args, out, args.resume and out.exists())
    if args.export:
        result["export"] = str(export(args.method, method, args.export))
    print(json.dumps(result))
    return 0


def export(name: str, method, target) -> Path:
    """Write ``method``'s serving checkpoint to ``target``, or to ``target/NAME-HASH.pt`` when
    ``target`` is a folder (an existing one, or a path ending in a separator); HASH is the
    training configuration's hash, so a retrained model never overwrites another's file."""
    target = str(target)
    path = Path(target)
    if path.is_dir() or target.endswith(("/", "\\")):
        path = path / f"{name}-{method.meta_['config_hash'][:12]}.pt"
    return method.save(path)


def run_sweep(args) -> int:
    from mocapbench.methods._checkpoint import read_meta  # imports torch (the learned extra)

    names: List[str] = []
    for pattern in args.methods:
        hits = list_methods(pattern)
        if not hits:
            raise MocapbenchError(f"no registered method matches {pattern!r}")
        names.extend(h for h in hits if h not in names)
    params = parse_params(args.param)
    methods = [(n, _method(n, params, args)) for n in names]  # bad parameters fail before any training
    train, validation = _data(args)
    out_dir = Path(args.out_dir)
    outio.ensure_dir(out_dir)
    results = []
    for name, method in methods:
        ident = method.identity(train, validation, noise=args.noise, seed=args.seed, dataset=args.dataset)
        path = out_dir / f"{name}-{ident['config_hash'][:12]}.pt"
        meta = read_meta(path) if path.exists() else None
        if meta and meta.get("config_hash") == ident["config_hash"] and meta["training"]["complete"]:
            result = _summary(name, meta, path, "skipped (already trained)")
        else:
            resume = bool(meta and meta.get("resume_hash") == ident["resume_hash"])
            result = _train_one(name, method, train, validation, args, path, resume)
        results.append(result)
        print(json.dumps(result), flush=True)
    # sweep.json is the sweep's own record, rewritten by every run of it
    outio.write_atomic(out_dir / "sweep.json", json.dumps(results, indent=2) + "\n", overwrite=True)
    return 0


def _common_options(p) -> None:
    add_param_option(p)
    p.add_argument("--dataset", required=True, help="registered data set or a folder of BVH files")
    p.add_argument("--units", "--scale", default=None, metavar="U",
                   help="units of a folder's files: m, cm, mm, in or metres per file unit (default: detected)")
    p.add_argument("--iterations", type=count(1, MAX_ITERATIONS, WHY_ITERATIONS), default=None,
                   help="training iterations (default: the method's)")
    p.add_argument("--device", default=None, help="auto (CUDA where present), cpu, cuda, cuda:N")
    p.add_argument("--noise", default=None, help="noise model the training windows are corrupted by "
                   "(default: the method's own: paper for the GRUs, train-mix for SmoothNet)")
    p.add_argument("--seed", type=seed_type(), default=0, help="seed of initial weights, windows and noise")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    add_data_option(p)


def register(sub) -> None:
    p = sub.add_parser("train", help="train a learned method into a checkpoint",
                       description="Train METHOD on the data set's train split (validating on its "
                                   "validation split) and write a checkpoint; --resume continues one.")
    p.add_argument("method", help="a learned method, e.g. gru-1x1024")
    _common_options(p)
    p.add_argument("--out", required=True, help="checkpoint file to write")
    p.add_argument("--resume", action="store_true", help="continue the checkpoint at --out where it stopped")
    p.add_argument("--export", default=None, metavar="PATH",
                   help="also write a serving checkpoint (no optimizer state) to PATH, or to "
                        "PATH/NAME-HASH.pt when PATH is a folder")
    p.set_defaults(func=run_train)

    s = sub.add_parser("sweep", help="train several learned methods in turn, skipping those done",
                       description="Train each METHOD (wildcards allowed: 'gru-*x512') into "
                                   "OUT_DIR/NAME-HASH.pt; a checkpoint already trained for the same "
                                   "configuration and data is skipped, an unfinished one resumed.")
    s.add_argument("methods", nargs="+", metavar="METHOD")
    _common_options(s)
    s.add_argument("--out-dir", required=True, help="folder of the checkpoints and sweep.json")
    s.set_defaults(func=run_sweep)
