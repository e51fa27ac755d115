"""Severity levels of the scenarios, the clean scenario, and the blind protocol's training mix.

Each scenario (``gaps``, ``swap``, ``spikes``, ``jitter``, ``mixed``) has five documented
levels, 1 (mild) to 5 (severe), written ``NAME@LEVEL`` wherever a noise model is named
(``create_noise("gaps@3")``, ``--noise swap@5``); level 0 of any scenario is ``clean``
(no corruption at all: what a method does to good data). ``paper`` stays a scenario of its own
at the thesis's exact settings.

Where the numbers come from. Level 1 of each scenario is the model's documented default or
milder (see :mod:`mocapbench.noise.realistic`: the error kinds of Holden 2018 and Gløersen &
Federolf 2016, rates our judgement of a good capture). The higher levels are our calibration
on bandai-namco-1 so that the scale means something: at level 3 the noisy input's MPJPE (the
leaderboard's ``identity`` row, unobserved joints at zero) is at least 10 mm for every
scenario, and levels 4 and 5 are what a failing capture gives (long occlusions, swaps between
limbs, frequent large jumps, centimetre jitter). ``tests/test_severity.py`` pins the level-3
calibration on the shared data; ``mocapbench describe gaps`` prints the table.
"""

from __future__ import annotations

from typing import Any, Dict, List, Sequence, Tuple

import numpy as np

from mocapbench.errors import InputError

from . import NOISE, NoiseModel, NoisySample, register_noise
from .paper import as_generator, check_clip

#: scenario -> the parameters of levels 1..5 (metres, seconds, per second)
SEVERITIES: Dict[str, Tuple[Dict[str, Any], ...]] = {
    "gaps": (
        {"rate": 0.02, "median": 0.1},
        {"rate": 0.05, "median": 0.15},
        {"rate": 0.1, "median": 0.2},
        {"rate": 0.2, "median": 0.3},
        {"rate": 0.4, "median": 0.5},
    ),
    "swap": (
        {"threshold": 0.095, "rate": 0.05, "median": 0.2},
        {"threshold": 0.12, "rate": 0.1, "median": 0.25},
        {"threshold": 0.15, "rate": 0.3, "median": 0.3},
        {"threshold": 0.25, "rate": 0.5, "median": 0.4},
        {"threshold": 0.35, "rate": 1.0, "median": 0.5},
    ),
    "spikes": (
        {"rate": 0.1, "magnitude": 0.05},
        {"rate": 0.5, "magnitude": 0.1},
        {"rate": 2.5, "magnitude": 0.15},
        {"rate": 4.0, "magnitude": 0.2},
        {"rate": 8.0, "magnitude": 0.3},
    ),
    "jitter": (
        {"std": 0.002},
        {"std": 0.005},
        {"std": 0.01},
        {"std": 0.02},
        {"std": 0.04},
    ),
    "mixed": (
        {"jitter_std": 0.002, "gap_rate": 0.02, "swap_rate": 0.02, "spike_rate": 0.05, "spike_magnitude": 0.05},
        {"jitter_std": 0.004, "gap_rate": 0.04, "swap_rate": 0.1, "spike_rate": 0.3, "spike_magnitude": 0.1},
        {"jitter_std": 0.006, "gap_rate": 0.06, "swap_rate": 0.3, "swap_threshold": 0.15, "spike_rate": 1.0,
         "spike_magnitude": 0.15},
        {"jitter_std": 0.01, "gap_rate": 0.12, "gap_median": 0.25, "swap_rate": 0.6, "swap_threshold": 0.25,
         "spike_rate": 2.0, "spike_magnitude": 0.2},
        {"jitter_std": 0.02, "gap_rate": 0.25, "gap_median": 0.4, "swap_rate": 1.0, "swap_threshold": 0.35,
         "spike_rate": 4.0, "spike_magnitude": 0.3},
    ),
}
SCENARIOS: Tuple[str, ...] = tuple(SEVERITIES)
LEVELS: Tuple[int, ...] = (1, 2, 3, 4, 5)


def parse(spec: str) -> Tuple[str, int | None]:
    """``"gaps@3"`` -> ``("gaps", 3)``; a plain name -> ``(name, None)``."""
    name, sep, level = spec.partition("@")
    if not sep:
        return spec, None
    if not level.isascii() or not level.isdigit():
        raise InputError(f"noise {spec!r}: the severity after '@' must be an integer 0-5")
    value = int(level)
    if value == 0:
        return name, 0
    if name not in SEVERITIES:
        raise InputError(f"noise {spec!r}: {name!r} has no severity levels (those that do: {', '.join(SCENARIOS)})")
    if value not in LEVELS:
        raise InputError(f"noise {spec!r}: severity must be 0 (clean) to 5, got {value}")
    return name, value


def level_params(name: str, level: int) -> Dict[str, Any]:
    """The parameters of ``name`` at ``level`` (1..5)."""
    return dict(SEVERITIES[name][level - 1])


def conditions(scenarios: Sequence[str] = SCENARIOS, levels: Sequence[int] = LEVELS) -> List[str]:
    """Every ``scenario@level`` spec, scenario-major."""
    return [f"{s}@{lv}" for s in scenarios for lv in levels]


@register_noise("clean")
class Clean(NoiseModel):
    """No corruption: every joint observed, exactly (severity 0 of every scenario).

    Scoring a method on it measures the harm it does to good data.
    """

    def __call__(self, clean, skeleton, fps, rng) -> NoisySample:
        x = check_clip(clean, skeleton, ndim=3)
        return NoisySample(x, x.copy(), np.ones(x.shape[:2], dtype=bool))

    def batch(self, clean, skeleton, fps, rng) -> NoisySample:
        x = check_clip(clean, skeleton, ndim=4)
        return NoisySample(x, x.copy(), np.ones(x.shape[:3], dtype=bool))


@register_noise("train-mix")
class TrainingMix(NoiseModel):
    """The blind protocol's training noise: every scenario and severity, drawn per clip.

    Each clip (each window in :meth:`batch`) draws a scenario uniformly from ``scenarios`` and,
    for a scenario with levels, a level uniformly from ``levels``; ``paper`` (when listed) is
    drawn as one more scenario at the thesis's settings. A method tuned or trained on it never
    learns which scenario it is scored on.
    """

    def __init__(self, scenarios: Sequence[str] = SCENARIOS + ("paper",), levels: Sequence[int] = LEVELS):
        self.scenarios = tuple(scenarios)
        self.levels = tuple(levels)

    def _choices(self) -> List[str]:
        if not self.scenarios or not self.levels:
            raise InputError("train-mix: scenarios and levels must not be empty")
        bad = [lv for lv in self.levels if lv not in LEVELS]
        if bad:
            raise InputError(f"train-mix: levels must be in 1..5, got {bad}")
        out = []
        for s in self.scenarios:
            out.extend([f"{s}@{lv}" for lv in self.levels] if s in SEVERITIES else [s])
        return out

    def _draw(self, rng, n: int) -> Tuple[List[str], np.ndarray]:
        choices = self._choices()
        scenario = rng.integers(0, len(self.scenarios), size=n)
        # Uniform over scenarios first, then over that scenario's levels.
        out = np.empty(n, dtype=np.int64)
        for i, s in enumerate(scenario):
            name = self.scenarios[int(s)]
            if name in SEVERITIES:
                level = self.levels[int(rng.integers(0, len(self.levels)))]
                out[i] = choices.index(f"{name}@{level}")
            else:
                out[i] = choices.index(name)
        return choices, out

    def __call__(self, clean, skeleton, fps, rng) -> NoisySample:
        rng = as_generator(rng)
        choices, pick = self._draw(rng, 1)
        return create(choices[int(pick[0])])(clean, skeleton, fps, rng)

    def batch(self, clean, skeleton, fps, rng) -> NoisySample:
        rng = as_generator(rng)
        x = check_clip(clean, skeleton, ndim=4)
        choices, pick = self._draw(rng, x.shape[0])
        clean_out, noisy, mask = x.copy(), np.empty_like(x), np.empty(x.shape[:3], dtype=bool)
        for c in np.unique(pick):  # one vectorised call per drawn condition
            rows = np.flatnonzero(pick == c)
            model = create(choices[int(c)])
            s = model.batch(x[rows], skeleton, fps, rng)
            clean_out[rows], noisy[rows], mask[rows] = s.clean, s.noisy, s.mask
        return NoisySample(clean_out, noisy, mask)


def create(spec: str, **params) -> NoiseModel:
    """A model from a plain name or a ``name@level`` spec (extra ``params`` override the level's)."""
    name, level = parse(spec)
    if level == 0:
        return Clean()
    factory = NOISE.get(name)
    if level is None:
        return factory(**params)
    return factory(**{**level_params(name, level), **params})


__all__ = ["SEVERITIES", "SCENARIOS", "LEVELS", "Clean", "TrainingMix", "conditions", "create", "level_params", "parse"]
