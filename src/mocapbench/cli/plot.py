"""``mocapbench plot``: bar charts from a results file, or figures 8 and 9 for one clip."""

from __future__ import annotations

from pathlib import Path

from mocapbench import plots, tables
from mocapbench.errors import MocapbenchError
from mocapbench.evaluation import fit_method, get_dataset
from mocapbench.noise import corrupt
from mocapbench.results import load_results

from ._common import add_data_option, apply_data_option


def run(args) -> int:
    apply_data_option(args)
    out = Path(args.out)
    written = []
    if args.results:
        rows = tables.summarize(load_results(args.results).records)
        groups = {}
        for r in rows:
            groups.setdefault((r["protocol"], r["dataset"], r["noise"]), []).append(r)
        for (protocol, dataset, noise), grp in groups.items():
            name = f"bars_{protocol}_{dataset}_{noise}.png".replace("/", "_").replace("@", "-")
            written.append(plots.plot_bars(grp, out / name,
                                           title=f"{protocol}: {dataset}, noise {noise}: mean and 95% interval"))
    if args.dataset:
        ds = get_dataset(args.dataset)
        names = ds.split("test")
        clip_name = args.clip or names[0]
        if clip_name not in ds.clip_names():
            raise MocapbenchError(f"no clip {clip_name!r} in {args.dataset}")
        clip = ds.clip(clip_name)
        sample = corrupt(clip, args.noise, args.seed)
        preds = {}
        for m in args.methods or []:
            model = fit_method(m, {}, ds, args.noise)
            preds[m] = model.denoise(sample.noisy, sample.mask, clip.skeleton, clip.fps)
        frames = args.frames or [clip.n_frames // 4, clip.n_frames // 2, 3 * clip.n_frames // 4]
        bad = [f for f in frames if not 0 <= f < clip.n_frames]
        if bad:
            raise MocapbenchError(f"frames {bad} outside the clip's 0..{clip.n_frames - 1}")
        written.append(plots.plot_gradient(sample.clean, sample.noisy, preds, clip.fps,
                                           out / f"gradient_{clip.name}.png"))
        written.append(plots.plot_skeletons(sample.clean, sample.noisy, preds, clip.skeleton, frames,
                                            out / f"skeletons_{clip.name}.png", mask=sample.mask))
    if not written:
        raise MocapbenchError("nothing to plot: give RESULTS and/or --dataset")
    for w in written:
        print(w)
    return 0


def register(sub) -> None:
    p = sub.add_parser("plot", help="plot a results file, or one clip's denoising (thesis figs. 8 and 9)",
                       description="With RESULTS: per-metric bar charts with 95% intervals. With --dataset: "
                                   "the per-frame gradient magnitude (fig. 8) and skeletons of chosen frames "
                                   "(fig. 9) of one test clip for original, noisy and each --methods output.")
    p.add_argument("results", nargs="?", help="results.jsonl from `mocapbench leaderboard`")
    p.add_argument("--dataset", help="data set for the clip figures")
    p.add_argument("--clip", help="clip name (default: the first test clip)")
    p.add_argument("--noise", default="paper")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--methods", nargs="+", help="methods to fit and show")
    p.add_argument("--frames", type=int, nargs="+", help="frame indices for the skeleton figure")
    p.add_argument("--out", default="plots", help="output folder (default: %(default)s)")
    add_data_option(p)
    p.set_defaults(func=run)
