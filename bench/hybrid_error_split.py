"""Where a hybrid's error lies, next to another method's on the same entries.

The hybrids pass every joint the shared outlier detector trusts through and rebuild the rest,
so their squared error (mse, thesis eq. 4) splits into what passed through, what was rebuilt
and the root's displacement row. This script scores a hybrid checkpoint and a comparison
method (default: pca-window with the values the committed leaderboard's tuner chose) on the
test clips under one noise and prints that split for both, on the hybrid's own partition:

    MOCAPBENCH_DATA=/path/to/data python bench/hybrid_error_split.py \\
        --checkpoint bench/checkpoints/hybrid-32f747799847.pt --noise paper --seeds 0

The comparison method is fitted (not tuned) on the data set's train split with the given
parameters; ``--param k=v`` replaces them. ``--fill-only`` adds the hybrid with its
network's output layer at zero, i.e. its fill alone (what the untrained network returns):
the difference is what the training added.
"""

from __future__ import annotations

import argparse
import copy
import json
from typing import Dict

import numpy as np

from mocapbench.evaluation import get_dataset, prepare_method
from mocapbench.methods import create_method
from mocapbench.methods._checkpoint import resolve_checkpoint
from mocapbench.noise import corrupt

#: what the committed leaderboard's tuner chose for pca-window (bench/results/summary.jsonl)
PCA_WINDOW = {"n_components": 96, "scale": 0.03, "ridge": 0.001, "keep_threshold": 0.02, "root_threshold": 0.02}
PARTS = ("passed through", "rebuilt", "root row", "total")


def split(pred: np.ndarray, clean: np.ndarray, trusted: np.ndarray, root: int) -> np.ndarray:
    """(passed through, rebuilt, root row, total): each a sum over its entries of the squared
    error, averaged over frames, so the first three add up to the clip's mse."""
    err = ((pred - clean) ** 2).sum(-1)  # (T, J)
    body = np.ones(err.shape[1], dtype=bool)
    body[root] = False
    t = err.shape[0]
    return np.array([(err * trusted)[:, body].sum(), (err * ~trusted)[:, body].sum(), err[:, root].sum(),
                     err.sum()]) / t


def fill_only(method):
    """A copy of a fitted hybrid whose network's output layer is zero: it returns its fill."""
    import torch  # the learned extra, as the hybrid itself needs

    out = copy.deepcopy(method)
    with torch.no_grad():
        out.net_.head.weight.zero_()
        out.net_.head.bias.zero_()
    return out


def main(argv=None) -> Dict[str, Dict[str, float]]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True, help="a hybrid checkpoint")
    ap.add_argument("--dataset", default="bandai-namco-1")
    ap.add_argument("--noise", default="paper")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--compare", default="pca-window", help="the method to compare with")
    ap.add_argument("--param", action="append", default=[], help="k=v for the comparison method (JSON values)")
    ap.add_argument("--limit", type=int, default=None, help="the first N test clips only")
    ap.add_argument("--fill-only", action="store_true", help="also score the hybrid's fill alone")
    args = ap.parse_args(argv)

    ds = get_dataset(args.dataset)
    name, _ = resolve_checkpoint(args.checkpoint)  # the method the checkpoint was trained as
    hybrid, _ = prepare_method(name, checkpoint=args.checkpoint)
    params = dict(PCA_WINDOW) if args.compare == "pca-window" else {}
    for item in args.param:
        key, value = item.split("=", 1)
        params[key] = json.loads(value)
    other = create_method(args.compare, **params).fit(ds.clips("train"), ds.clips("validation"))
    test = ds.clips("test", limit=args.limit)
    models = {name: hybrid}
    if args.fill_only:
        models[f"{name} fill only"] = fill_only(hybrid)
    models[args.compare] = other
    sums = {label: np.zeros(4) for label in models}
    share = 0.0
    for seed in args.seeds:
        for clip in test:
            s = corrupt(clip, args.noise, seed)
            trusted = hybrid.trusted(s.noisy, s.mask, clip.skeleton, clip.fps)
            share += trusted.mean()
            for label, model in models.items():
                pred = model.denoise(s.noisy, s.mask, clip.skeleton, clip.fps)
                sums[label] += split(pred, s.clean, trusted, clip.skeleton.root)
    n = len(test) * len(args.seeds)
    out = {label: dict(zip(PARTS, (v / n).tolist())) for label, v in sums.items()}
    print(f"{args.dataset} test split, {len(test)} clips x seeds {args.seeds}, noise {args.noise}; "
          f"the hybrid trusts {share / n:.1%} of the joint-frames (mse parts, mean over clips):")
    print(f"{'method':>22} " + " ".join(f"{p:>15}" for p in PARTS))
    for label, parts in out.items():
        print(f"{label:>22} " + " ".join(f"{v:15.5f}" for v in parts.values()))
    return out


if __name__ == "__main__":
    main()
