"""The leaderboard's figures: the robustness figure (error against severity), bars per
(data set, condition) of the blind protocol, and figures 8 and 9 on one test clip."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Dict, List

import numpy as np

from mocapbench import plots, tables
from mocapbench.cache import Cache
from mocapbench.evaluation import get_dataset
from mocapbench.executors import SerialExecutor
from mocapbench.headline import cross_noise, headline
from mocapbench.leaderboard import Config
from mocapbench.metrics import metric_info
from mocapbench.noise import corrupt
from mocapbench.results import Results


def _safe(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text)


def _draw(job: Dict[str, Any]) -> str:
    """One figure of :func:`make_plots`: ``job["plot"]`` of :mod:`mocapbench.plots` called with
    ``job["args"]``; its path. A module-level function, so worker processes can run it."""
    return str(getattr(plots, job["plot"])(*job["args"], **job.get("kwargs", {})))


def make_plots(results: Results, cfg: Config, cache_root: str, out_dir: Path, relative_to: Path,
               executor=None, progress: bool = False) -> Dict[str, List[str]]:
    """Write the plots; return {"dataset/noise": [paths relative to the Markdown file]}.

    What each figure shows is worked out here; the figures themselves are drawn by
    ``executor`` (:func:`mocapbench.executors.make_executor`'s, each figure a job: local
    worker processes draw them side by side), in this process where none is given."""
    out_dir = Path(out_dir)
    rows = tables.summarize(results.records, columns=cfg.columns)
    jobs: List[Dict[str, Any]] = []

    def draw(key: str, plot: str, *args, **kwargs) -> None:
        jobs.append({"key": key, "plot": plot, "args": args, "kwargs": kwargs})

    causal = {r["method"]: r["causal"] for r in rows}
    heads = [h for h in headline(results.records, cfg.headline_metric, cfg.reference_label(), causal)
             if h["protocol"] == "blind"]
    if cfg.scenarios:
        for dataset in dict.fromkeys(h["dataset"] for h in heads):
            grp = [h for h in heads if h["dataset"] == dataset]
            draw(f"robustness/{dataset}", "plot_robustness", grp, cfg.scenarios, cfg.levels, cfg.headline_metric,
                 metric_info(cfg.headline_metric).get("unit", ""), out_dir / f"robustness_{_safe(dataset)}.png",
                 title=f"{dataset}: {cfg.headline_metric} against severity (blind protocol)")

    for (dataset, label), table in cross_noise(results.records, cfg.headline_metric).items():
        fit_noises = [cfg.training_noise] + cfg.oracle_conditions()
        draw(f"cross/{dataset}", "plot_cross_noise", table, fit_noises, cfg.oracle_conditions(),
             cfg.headline_metric, metric_info(cfg.headline_metric).get("unit", ""),
             out_dir / f"cross_{_safe(dataset)}_{_safe(label)}.png",
             title=f"{label} on {dataset}: tuned on one noise, scored on another")

    groups: Dict[tuple, list] = {}
    for r in rows:
        if r["protocol"] == "blind":
            groups.setdefault((r["dataset"], r["noise"]), []).append(r)
    for (dataset, noise), grp in groups.items():
        draw(f"{dataset}/{noise}", "plot_bars", grp, out_dir / f"bars_{_safe(dataset)}_{_safe(noise)}.png",
             title=f"{dataset}, noise {noise}: mean and 95% interval")

    # Figures 8 and 9 on the first test clip of the first group, seed 0.
    dataset, noise = next(iter(groups))
    grp = groups[(dataset, noise)]
    first = next(iter(grp[0]["stats"]))
    chosen = list(cfg.plot_methods) or [r["method"] for r in sorted(
        (r for r in grp if r["method"] != cfg.baseline), key=lambda r: r["stats"][first][0])[:3]]
    fit_of = {r.label: r.fit_key for r in results.records
              if r.dataset == dataset and r.noise == noise and r.protocol == "blind"}
    cache = Cache(cache_root)
    clip = get_dataset(dataset, cfg.dataset_options.get(dataset, {})).clips("test", limit=1)[0]
    sample = corrupt(clip, noise, 0)
    preds = {}
    for m in chosen:
        key = fit_of.get(m)
        if key and cache.has_object("fits", key):
            model = cache.get_object("fits", key)
            preds[m] = model.denoise(sample.noisy, sample.mask, clip.skeleton, clip.fps)
    tag = f"{_safe(dataset)}_{_safe(noise)}_{_safe(clip.name)}"
    draw(f"{dataset}/{noise}", "plot_gradient", sample.clean, sample.noisy, preds, clip.fps,
         out_dir / f"gradient_{tag}.png",
         title=f"per-frame gradient magnitude, {clip.name} ({dataset}, noise {noise}, seed 0)")
    frames = sorted({int(np.clip(round(f * (clip.n_frames - 1)), 0, clip.n_frames - 1)) for f in cfg.plot_frames})
    draw(f"{dataset}/{noise}", "plot_skeletons", sample.clean, sample.noisy, preds, clip.skeleton, frames,
         out_dir / f"skeletons_{tag}.png", mask=sample.mask,
         title=f"{clip.name}: original, noisy and denoised frames ({noise} noise)")

    executor = executor or SerialExecutor()
    paths = executor.map_progress(_draw, jobs, desc="plot", progress=progress)
    made: Dict[str, List[str]] = {}
    for job, path in zip(jobs, paths):
        made.setdefault(job["key"], []).append(os.path.relpath(path, relative_to))
    return made
