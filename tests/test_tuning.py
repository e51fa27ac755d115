"""The one tuner: coordinate search under one budget, chains stage by stage, no oracle."""

from __future__ import annotations

import numpy as np
import pytest

from mocapbench.errors import ParameterError
from mocapbench.methods import Method, create_method
from mocapbench.methods.conformance import FPS, toy_clip
from mocapbench.metrics import mse
from mocapbench.noise import corrupt
from mocapbench.tuning import Budget, tunable, tune, validation_samples


class Scaled(Method):
    """A toy method whose best ``gain`` is known: output = gain * observed input."""

    search_space = {"gain": (0.0, 0.5, 1.0, 2.0), "bias": (0.0, 0.1)}
    param_defaults = {"gain": 2.0, "bias": 0.1}

    def __init__(self, gain=None, bias=None, fixed=3):
        self.gain, self.bias, self.fixed = gain, bias, fixed

    def fit(self, train, validation=(), *, noise="paper", seed=0):
        self.fits_ = getattr(self, "fits_", 0) + 1
        return self

    def denoise(self, noisy, mask, skeleton, fps):
        x = np.where(mask[..., None], noisy, 0.0)
        return self.resolved("gain") * x + self.resolved("bias")


TRAIN = [toy_clip(0, name="t0")]
VAL = [toy_clip(10, name="v0"), toy_clip(11, name="v1")]


def test_coordinate_search_finds_the_best_candidate_and_records_it():
    m = tune(Scaled(), TRAIN, VAL, noise="jitter", seed=0, budget=Budget(rounds=3, candidates=100))
    assert m.fits_ == 1  # fitted once, every candidate scored on that fit
    # Brute force over the whole grid with the registry's mse, each clip counting once.
    samples = [corrupt(c, "jitter", 0) for c in VAL]
    grid = {(g, b): np.mean([mse(s.clean, g * np.where(s.mask[..., None], s.noisy, 0.0) + b) for s in samples])
            for g in Scaled.search_space["gain"] for b in Scaled.search_space["bias"]}
    assert (m.gain, m.bias) == min(grid, key=grid.get) == (1.0, 0.0)
    record = m.tuning_["stages"][0]
    assert record["tuned"] and record["chosen"] == {"gain": 1.0, "bias": 0.0}
    assert record["best"] == pytest.approx(grid[(1.0, 0.0)], rel=1e-12)
    assert m.tuning_["noise"] == "jitter" and m.tuning_["metric"] == "mse"


def test_the_budget_caps_candidates_and_frames():
    m = tune(Scaled(), TRAIN, VAL, noise="jitter", budget=Budget(rounds=5, candidates=3))
    assert m.tuning_["stages"][0]["candidates"] == 3
    samples = validation_samples(VAL, "jitter", 0, Budget(max_frames=1))
    assert [s.name for s in samples] == ["v0"]  # whole clips until the cap is reached
    with pytest.raises(ParameterError):
        Budget(rounds=0)


def test_given_values_are_kept_and_not_searched():
    m = tune(Scaled(gain=0.5), TRAIN, VAL, noise="jitter")
    assert m.gain == 0.5
    assert all(set(p) == {"bias"} for p, _ in m.tuning_["stages"][0]["scores"])
    assert tunable(Scaled(gain=0.5, bias=0.0)) == {}


def test_no_validation_clips_means_defaults_stated_once():
    with pytest.warns(UserWarning, match="no validation clips") if _first_warning() else _nothing():
        m = tune(Scaled(), TRAIN, [], noise="jitter")
    assert (m.gain, m.bias) == (2.0, 0.1)
    assert m.tuning_["stages"][0]["note"] == "no validation clips: defaults"


def test_a_search_space_naming_no_parameter_is_refused():
    class Broken(Scaled):
        search_space = {"gian": (1.0,)}

    with pytest.raises(ParameterError, match="gian"):
        tunable(Broken())


def test_an_unknown_metric_fails_before_any_work():
    with pytest.raises(Exception, match="unknown metric"):
        tune(Scaled(), TRAIN, VAL, metric="nope")


def test_the_metric_direction_comes_from_the_registry():
    """Tuning by a "closest to one" metric picks the gain whose peak speed matches the truth."""
    m = tune(Scaled(bias=0.0), TRAIN, VAL, noise="clean", metric="peak_speed")
    assert m.gain == 1.0  # on clean input, gain 1 reproduces the truth: peak speed ratio exactly 1


def test_chains_are_tuned_stage_by_stage_on_the_earlier_output():
    chain = create_method("linear-fill+butterworth")
    tuned = tune(chain, TRAIN, VAL, noise="gaps@3", seed=0)
    stages = tuned.tuning_["stages"]
    assert stages[0]["note"] == "nothing to tune" and stages[1]["tuned"]
    # The second stage's scores are those of butterworth on linear-fill's output, fully observed.
    samples = [corrupt(c, "gaps@3", 0) for c in VAL]
    fill = create_method("linear-fill")
    cut = stages[1]["chosen"]["cutoff"]
    expected = np.mean([mse(s.clean, create_method("butterworth", cutoff=cut).denoise(
        fill.denoise(s.noisy, s.mask, c.skeleton, FPS), np.ones_like(s.mask), c.skeleton, FPS))
        for s, c in zip(samples, VAL)])
    assert stages[1]["best"] == pytest.approx(expected, rel=1e-12)
    assert tuned.stages[1].cutoff == cut



def _first_warning():
    import mocapbench.tuning as t

    return not t._warned_no_validation


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False
