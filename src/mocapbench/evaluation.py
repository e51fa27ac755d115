"""Fit a method on a training split, corrupt a test split, denoise, score: the one pipeline
behind ``evaluate``, ``score`` and the leaderboard; and :func:`prepare_method`, a method made
ready to denoise a user's capture (fitted on a data set, loaded from a checkpoint, or its
defaults)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from mocapbench.datasets.registry import load_dataset
from mocapbench.errors import InputError, MocapbenchError
from mocapbench.hints import skeleton_difference
from mocapbench.methods import create_method
from mocapbench.methods.base import Chain
from mocapbench.metrics import score
from mocapbench.noise import corrupt
from mocapbench.tuning import Budget, tune


# -- data sets ------------------------------------------------------------------
def _freeze(options: Optional[Dict[str, Any]]) -> Tuple[Tuple[str, Any], ...]:
    return tuple(sorted((options or {}).items()))


@lru_cache(maxsize=8)
def _dataset_cached(name: str, frozen_options):
    return load_dataset(name, **dict(frozen_options))


def get_dataset(name: str, options: Optional[Dict[str, Any]] = None):
    """A data set by name or directory, loaded once per process."""
    return _dataset_cached(name, _freeze(options))


def check_compatible(train_ds, test_ds) -> None:
    a, b = train_ds.skeleton, test_ds.skeleton
    if not a.same_topology(b):
        what = skeleton_difference(a, b, f"training data {train_ds.name!r}", f"test data {test_ds.name!r}")
        raise MocapbenchError(f"skeletons do not match: {what}; cross-data-set evaluation needs one skeleton")


# -- metrics --------------------------------------------------------------------
def score_arrays(clean: np.ndarray, pred: np.ndarray, skeleton) -> Dict[str, float]:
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
    m = create_method(method, **(params or {}))
    return tune(m, train_ds.clips("train", limit=limit), train_ds.clips("validation", limit=limit),
                noise=noise, seed=seed, metric=metric, budget=budget or Budget())


def _stages(method) -> list:
    return list(method.stages) if isinstance(method, Chain) else [method]


def fitted_values(method) -> Dict[str, Any]:
    """The values the tuner chose, per stage (``stage.param`` in a chain): what the summary reports."""
    out: Dict[str, Any] = {}
    stages = _stages(method)
    names = getattr(method, "name", "").split("+") if len(stages) > 1 else [""]
    records = (getattr(method, "tuning_", None) or {}).get("stages", [])
    for stage_name, record in zip(names, records):
        for key, value in (record.get("chosen") or {}).items():
            out[f"{stage_name}.{key}" if stage_name else key] = value
    return out


def body_topology_error(capture_skeleton, data_skeleton, data_name: str) -> Optional[str]:
    """Why a capture's body cannot be served by a method fitted on data set ``data_name``
    (its skeleton ``data_skeleton``), or None when the topologies match."""
    if capture_skeleton.same_topology(data_skeleton):
        return None
    what = skeleton_difference(data_skeleton, capture_skeleton, "the data set", "the capture")
    return (f"the capture's skeleton does not match data set {data_name!r}'s ({what}); a method fitted on "
            f"a data set serves its skeleton only")


def prepare_method(name: str, params: Optional[Dict[str, Any]] = None, *, dataset: Optional[str] = None,
                   checkpoint: Optional[str] = None, noise: str = "train-mix", seed: int = 0,
                   skeleton=None, dataset_options: Optional[Dict[str, Any]] = None):
    """The method ``name`` (``a+b`` chains too) with ``params``, ready to denoise, and a
    description of how it was fitted (a dict with ``how`` and ``text``).

    With ``dataset`` (a registered name or a folder of BVH files) it is fitted and tuned
    (:func:`mocapbench.tuning.tune`) on that data set's train and validation splits (``noise``
    and ``seed`` are what the tuner corrupts its validation clips with: by default the blind
    protocol's training mix, since a capture's noise is not known; ``dataset_options`` go to the data set, e.g. the ``units`` of a
    folder); ``skeleton`` (the capture's), if given, must match the data set's.
    With ``checkpoint`` it goes to the method's ``checkpoint`` parameter and the stages that
    take it load it. Otherwise a method that learns nothing runs with its documented
    defaults, and one with ``needs_fit`` is an error.
    """
    params = dict(params or {})
    if checkpoint is not None:
        params["checkpoint"] = str(checkpoint)
    method = create_method(name, **params)
    if dataset is not None:
        ds = get_dataset(dataset, dataset_options)
        if skeleton is not None:
            err = body_topology_error(skeleton, ds.skeleton, dataset)
            if err:
                raise InputError(err)
        train, validation = ds.clips("train"), ds.clips("validation")
        if not train:
            raise MocapbenchError(f"data set {dataset!r} has no training clips")
        tune(method, train, validation, noise=noise, seed=seed)
        info = {"how": "dataset", "dataset": dataset, "train_clips": len(train),
                "validation_clips": len(validation), "noise": str(noise), "seed": int(seed),
                "text": f"fitted on {dataset} ({len(train)} train, {len(validation)} validation clips, "
                        f"noise {noise}, seed {seed})"}
        info["skeleton"] = ds.skeleton
    elif checkpoint is not None:
        for stage in _stages(method):
            if "checkpoint" in stage.get_params():
                stage.fit([], [], noise=noise, seed=seed)  # a checkpointed stage loads in fit
            elif stage.needs_fit:
                raise MocapbenchError(f"{type(stage).__name__} in {name!r} learns from data and takes no "
                                      f"checkpoint: give --dataset D")
        info = {"how": "checkpoint", "checkpoint": str(checkpoint), "text": f"loaded from {checkpoint}"}
    elif method.needs_fit:
        raise MocapbenchError(f"method {name!r} learns from data: give --dataset D (fitted on its train and "
                              f"validation splits) or --checkpoint CKPT")
    else:
        info = {"how": "defaults", "text": "not fitted: the method's documented defaults (give --dataset D "
                                           "to tune it on a data set's validation clips)"}
    return method, info


@dataclass(frozen=True)
class CellScore:
    """One model scored on test clips under one (noise, seed): per-clip metrics and the time
    denoising took."""

    clips: Dict[str, Dict[str, float]]  #: {clip: {metric: value}}
    frames: int
    seconds: float  #: spent in ``denoise`` only

    @property
    def fps(self) -> float:
        """Denoising throughput (frames/s); infinite when no measurable time passed."""
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


def run_cell(model, test_clips: Sequence, noise: str, seed: int, samples: Optional[Sequence] = None) -> CellScore:
    """Corrupt every test clip with (noise, seed), denoise, score. ``samples``: the clips'
    :func:`~mocapbench.noise.corrupt` under (noise, seed), one per clip, where the caller
    keeps them for several models; each model then denoises copies, so one that wrote into
    its input could not change what the next one is given."""
    per_clip: Dict[str, Dict[str, float]] = {}
    frames, seconds = 0, 0.0
    for i, clip in enumerate(test_clips):
        if samples is None:
            sample = corrupt(clip, noise, seed)
            noisy, mask = sample.noisy, sample.mask
        else:
            sample = samples[i]
            noisy, mask = sample.noisy.copy(), sample.mask.copy()
        start = time.perf_counter()
        pred = model.denoise(noisy, mask, clip.skeleton, clip.fps)
        seconds += time.perf_counter() - start
        frames += clip.n_frames
        per_clip[clip.name] = score_arrays(sample.clean, pred, clip.skeleton)
    return CellScore(clips=per_clip, frames=frames, seconds=seconds)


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
        c.name: {m: float(np.mean([r.clips[c.name][m] for r in runs])) for m in runs[0].clips[c.name]}
        for c in clips
    }
    frames = sum(r.frames for r in runs)
    seconds = sum(r.seconds for r in runs)
    return {
        "method": method, "params": params or {}, "dataset": dataset,
        "train_dataset": train_dataset or dataset, "noise": noise, "seeds": seeds,
        "causal": bool(model.causal), "fps": frames / seconds if seconds else None,
        "mean": mean_over_clips(per_clip), "clips": per_clip,
    }
