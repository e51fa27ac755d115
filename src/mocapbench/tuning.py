"""The one tuner: hyperparameter search outside the methods, under one budget for all.

A method declares ``search_space`` (candidate values of its own ``__init__`` parameters) and
``param_defaults``; a parameter left at ``None`` is tuned, a value given is kept. The tuner
(as scikit-learn's ``model_selection`` does for estimators) fits the method once on the clean
training clips, corrupts the validation clips once per (noise, seed), and runs a coordinate
search: from the defaults, each tuned parameter in turn takes its best candidate with the
others held, until a round changes nothing or the budget is spent. Every candidate is scored
with a registry metric (``mse`` by default), each validation clip counting once, as in the
leaderboard. The chosen values are set on the method (so ``get_params()`` shows them) and the
search is recorded in ``method.tuning_``.

Chains are tuned stage by stage: each later stage on the earlier stages' output.
Without validation clips nothing is searched: the defaults are used, and the record says so.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from mocapbench.errors import ParameterError
from mocapbench.methods.base import Chain, Method
from mocapbench.metrics import badness, metric_info, score
from mocapbench.noise import corrupt


@dataclass(frozen=True)
class Budget:
    """The same search budget for every method."""

    #: full passes over the tuned parameters
    rounds: int = 2
    #: candidate settings scored at most (per chain stage)
    candidates: int = 48
    #: validation frames scored at most: whole clips, in split order, until this many
    max_frames: int = 20000

    def __post_init__(self):
        for name in ("rounds", "candidates", "max_frames"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ParameterError(f"tuning budget {name} must be a positive integer, got {value!r}")


@dataclass
class Sample:
    """One validation clip as the tuner scores it (the clip's noise drawn once)."""

    name: str
    clean: np.ndarray
    noisy: np.ndarray
    mask: np.ndarray
    skeleton: Any
    fps: float


_warned_no_validation = False


def tunable(method: Method) -> Dict[str, List[Any]]:
    """The parameters the tuner searches for ``method``: those of its ``search_space`` left at None."""
    params = method.get_params()
    out = {}
    for name, values in type(method).search_space.items():
        if name not in params:
            raise ParameterError(f"{type(method).__name__}.search_space names {name!r}, which is not a parameter")
        if params[name] is None:
            values = list(values)
            if not values:
                raise ParameterError(f"{type(method).__name__}.search_space[{name!r}] is empty")
            out[name] = values
    return out


def validation_samples(validation: Sequence, noise: Any, seed: int, budget: Budget) -> List[Sample]:
    """The validation clips corrupted once with (noise, seed), up to the budget's frame cap."""
    out: List[Sample] = []
    frames = 0
    for clip in validation:
        if frames >= budget.max_frames:
            break
        s = corrupt(clip, noise, seed)
        out.append(Sample(clip.name, s.clean, s.noisy, s.mask, clip.skeleton, clip.fps))
        frames += clip.n_frames
    return out


def tune(method: Method, train: Sequence, validation: Sequence = (), *, noise: Any = "paper", seed: int = 0,
         metric: str = "mse", budget: Budget = Budget()) -> Method:
    """Fit ``method`` on ``train`` (learning only) and choose its tuned parameters on
    ``validation`` corrupted with ``noise``; returns the method, ready to denoise."""
    metric_info(metric)  # an unknown metric fails before any work
    train, validation = list(train), list(validation)
    method.fit(train, validation, noise=noise, seed=seed)
    stages = method.stages if isinstance(method, Chain) else [method]
    records = []
    samples: Optional[List[Sample]] = None
    for i, stage in enumerate(stages):
        space = tunable(stage)
        if not space:
            records.append({"tuned": False, "note": "nothing to tune", "chosen": {}})
        elif not validation:
            _no_validation_note()
            defaults = {k: type(stage).param_defaults.get(k) for k in space}
            stage.set_params(**defaults)
            records.append({"tuned": False, "note": "no validation clips: defaults", "chosen": defaults})
        else:
            if samples is None:
                samples = validation_samples(validation, noise, seed, budget)
            records.append(_search(stage, space, samples, metric, budget))
        if i + 1 < len(stages) and validation:
            if samples is None:
                samples = validation_samples(validation, noise, seed, budget)
            # The next stage is tuned on this stage's output, seen as fully observed.
            samples = [Sample(s.name, s.clean, stage.denoise(s.noisy, s.mask, s.skeleton, s.fps),
                              np.ones_like(s.mask, dtype=bool), s.skeleton, s.fps) for s in samples]
    info = {"metric": metric, "noise": noise if isinstance(noise, str) else repr(noise), "seed": int(seed),
            "budget": asdict(budget), "frames": int(sum(s.clean.shape[0] for s in (samples or []))),
            "stages": records}
    method.tuning_ = info
    return method


def _no_validation_note() -> None:
    global _warned_no_validation
    if not _warned_no_validation:
        _warned_no_validation = True
        warnings.warn("no validation clips: tuned parameters take their defaults (param_defaults)")


def _search(method: Method, space: Dict[str, List[Any]], samples: List[Sample], metric: str,
            budget: Budget) -> Dict[str, Any]:
    """Coordinate search over ``space``; sets the winner on ``method`` and returns the record."""
    estimators = [method.candidate_estimator(s.noisy, s.mask, s.skeleton, s.fps) for s in samples]
    seen: Dict[Tuple, float] = {}  # candidate -> loss (lower is better)
    raw: Dict[Tuple, float] = {}  # candidate -> the metric's value
    order: List[Tuple[Dict[str, Any], float]] = []

    def key_of(params):
        return tuple(_hashable(params[k]) for k in space)

    def evaluate(params: Dict[str, Any]) -> Optional[float]:
        k = key_of(params)
        if k in seen:
            return seen[k]
        if len(seen) >= budget.candidates:
            return None
        values = [score(s.clean, est(dict(params)), s.skeleton, names=[metric])[metric]
                  for s, est in zip(samples, estimators)]
        loss = badness(metric, float(np.mean(values)))
        seen[k], raw[k] = loss, float(np.mean(values))
        order.append((dict(params), raw[k]))
        return loss

    defaults = type(method).param_defaults
    current = {k: (defaults[k] if k in defaults else v[0]) for k, v in space.items()}
    best = evaluate(current)
    for _ in range(budget.rounds):
        changed = False
        for name, values in space.items():
            for v in values:
                trial = {**current, name: v}
                loss = evaluate(trial)
                if loss is not None and loss < best:  # ties keep the earlier setting
                    best, current, changed = loss, trial, True
        if not changed:
            break
    method.set_params(**current)
    return {"tuned": True, "chosen": dict(current), "best": raw[key_of(current)],
            "candidates": len(seen), "scores": [[p, s] for p, s in order]}


def _hashable(value):
    if isinstance(value, (list, tuple)):
        return tuple(_hashable(v) for v in value)
    return value


__all__ = ["Budget", "Sample", "tunable", "tune", "validation_samples"]
