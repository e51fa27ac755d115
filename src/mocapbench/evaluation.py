"""Fit a method on a training split, corrupt a test split, denoise, score: the one pipeline
behind ``evaluate``, ``score`` and the leaderboard."""

from __future__ import annotations

import time
from functools import lru_cache
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from mocapbench.errors import MocapbenchError
from mocapbench.tuning import Budget, tune


# -- data sets ------------------------------------------------------------------
def _freeze(options: Optional[Dict[str, Any]]) -> Tuple[Tuple[str, Any], ...]:
    return tuple(sorted((options or {}).items()))


@lru_cache(maxsize=8)
def _dataset_cached(name: str, frozen_options):
    from mocapbench.datasets.registry import load_dataset

    return load_dataset(name, **dict(frozen_options))


def get_dataset(name: str, options: Optional[Dict[str, Any]] = None):
    """A data set by name or directory, loaded once per process."""
    return _dataset_cached(name, _freeze(options))


def check_compatible(train_ds, test_ds) -> None:
    from mocapbench.hints import skeleton_difference

    a, b = train_ds.skeleton, test_ds.skeleton
    if not a.same_topology(b):
        what = skeleton_difference(a, b, f"training data {train_ds.name!r}", f"test data {test_ds.name!r}")
        raise MocapbenchError(f"skeletons do not match: {what}; cross-data-set evaluation needs one skeleton")


# -- metrics --------------------------------------------------------------------
def score_arrays(clean: np.ndarray, pred: np.ndarray, skeleton) -> Dict[str, float]:
    from mocapbench.metrics import score

    pred = np.asarray(pred, dtype=np.float64)
    if pred.shape != clean.shape:
        raise MocapbenchError(f"prediction has shape {pred.shape}, expected {clean.shape}")
    if not np.all(np.isfinite(pred)):
        raise MocapbenchError("prediction has NaN or inf values")
    return {k: float(v) for k, v in score(clean, pred, skeleton).items()}


def mean_over_clips(per_clip: Dict[str, Dict[str, float]]) -> Dict[str, float]:
    """Mean of each metric over clips, each clip counting once."""
    if not per_clip:
        return {}
    names = list(next(iter(per_clip.values())))
    return {m: float(np.mean([c[m] for c in per_clip.values()])) for m in names}


# -- methods --------------------------------------------------------------------
def fit_method(method: str, params: Dict[str, Any], train_ds, noise: Any, seed: int = 0,
               limit: Optional[int] = None, metric: str = "mse", budget: Optional[Budget] = None):
    """A method fitted on the training split and tuned (:func:`mocapbench.tuning.tune`) on the
    validation split corrupted with ``noise`` (the first ``limit`` clips of each where given)."""
    from mocapbench.methods import create_method

    m = create_method(method, **(params or {}))
    return tune(m, train_ds.clips("train", limit=limit), train_ds.clips("validation", limit=limit),
                noise=noise, seed=seed, metric=metric, budget=budget or Budget())


def run_cell(model, test_clips: Sequence, noise: str, seed: int) -> Dict[str, Any]:
    """Corrupt every test clip with (noise, seed), denoise, score. Returns per-clip metrics and
    the denoising throughput."""
    from mocapbench.noise import corrupt

    per_clip: Dict[str, Dict[str, float]] = {}
    frames, seconds = 0, 0.0
    for clip in test_clips:
        sample = corrupt(clip, noise, seed)
        start = time.perf_counter()
        pred = model.denoise(sample.noisy, sample.mask, clip.skeleton, clip.fps)
        seconds += time.perf_counter() - start
        frames += clip.n_frames
        per_clip[clip.name] = score_arrays(sample.clean, pred, clip.skeleton)
    return {"clips": per_clip, "frames": frames, "seconds": seconds,
            "fps": frames / seconds if seconds > 0 else float("inf")}


def evaluate(method: str, dataset: str, noise: str = "paper", seeds: Iterable[int] = (0,),
             params: Optional[Dict[str, Any]] = None, train_dataset: Optional[str] = None,
             dataset_options: Optional[Dict[str, Any]] = None, limit: Optional[int] = None,
             model=None) -> Dict[str, Any]:
    """Score ``method`` on the test split of ``dataset``; the JSON of ``mocapbench score``:
    ``{"mean": {...}, "clips": {clip: {...}}}`` where each clip's metrics are averaged over seeds
    and the mean is over clips, each counting once."""
    test_ds = get_dataset(dataset, dataset_options)
    train_ds = get_dataset(train_dataset, dataset_options) if train_dataset else test_ds
    check_compatible(train_ds, test_ds)
    if model is None:
        model = fit_method(method, params or {}, train_ds, noise)
    clips = test_ds.clips("test", limit=limit)
    seeds = list(seeds)
    runs = [run_cell(model, clips, noise, s) for s in seeds]
    per_clip = {
        c.name: {m: float(np.mean([r["clips"][c.name][m] for r in runs])) for m in runs[0]["clips"][c.name]}
        for c in clips
    }
    frames = sum(r["frames"] for r in runs)
    seconds = sum(r["seconds"] for r in runs)
    return {
        "method": method, "params": params or {}, "dataset": dataset,
        "train_dataset": train_dataset or dataset, "noise": noise, "seeds": seeds,
        "causal": bool(model.causal), "fps": frames / seconds if seconds else None,
        "mean": mean_over_clips(per_clip), "clips": per_clip,
    }
