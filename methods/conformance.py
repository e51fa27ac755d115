"""A conformance check that any method, ours or a user's, can be run through.

In the spirit of scikit-learn's ``parametrize_with_checks``: an outside package tests its
own method with::

    from mocapbench.methods.conformance import parametrize_with_checks

    @parametrize_with_checks(["my-method"])
    def test_my_method(method, check):
        check(method)

With no list, ``parametrize_with_checks()`` runs over every registered method. A method class
may override ``conformance_params()`` (a classmethod returning parameter overrides) so that the
checks run a small, fast configuration of it (a tiny network, say). Methods are fitted and
tuned as the leaderboard does it (:func:`mocapbench.tuning.tune`, on a small budget). A check
that does not apply (causality for an offline method) is reported as skipped with its reason.
"""

from __future__ import annotations

import functools
from typing import Callable, Iterable, List, Optional, Tuple

import numpy as np

from mocapbench.datasets.kinematics import axis_rotation, forward_kinematics
from mocapbench.datasets.representation import to_representation
from mocapbench.datasets.skeleton import Clip, Skeleton
from mocapbench.tuning import Budget, tunable, tune

from .base import METHODS, Method, create_method, list_methods

FPS = 30.0


def toy_skeleton() -> Skeleton:
    names = ("Hips", "Spine", "Head", "Arm_L", "Hand_L", "Arm_R", "Hand_R", "Leg_L", "Leg_R")
    parents = np.array([-1, 0, 1, 1, 3, 1, 5, 0, 0])
    offsets = np.array(
        [[0, 0, 0], [0, 0.3, 0], [0, 0.25, 0], [0.2, 0, 0], [0.25, 0, 0],
         [-0.2, 0, 0], [-0.25, 0, 0], [0.1, -0.45, 0], [-0.1, -0.45, 0]], dtype=float)
    return Skeleton(names, parents, offsets, root=0)


def toy_clip(seed: int, n_frames: int = 120, name: str = "toy") -> Clip:
    """A smooth, deterministic clip: a root that walks and bones that swing about Z and X."""
    skel = toy_skeleton()
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / FPS
    freq = rng.uniform(0.5, 1.5, size=(skel.n_joints, 2))
    phase = rng.uniform(0, 2 * np.pi, size=(skel.n_joints, 2))
    amp = rng.uniform(0.1, 0.6, size=(skel.n_joints, 2))
    az = amp[:, 0] * np.sin(2 * np.pi * freq[:, 0] * t[:, None] + phase[:, 0])  # (T, J)
    ax = amp[:, 1] * np.sin(2 * np.pi * freq[:, 1] * t[:, None] + phase[:, 1])
    local = axis_rotation("Z", az, degrees=False) @ axis_rotation("X", ax, degrees=False)  # (T, J, 3, 3)
    root_path = np.stack([0.8 * t, 0.9 + 0.02 * np.sin(4 * t), 0.1 * np.sin(t)], -1)
    offsets = np.broadcast_to(skel.offsets, (n_frames, skel.n_joints, 3)).copy()
    offsets[:, skel.root] = root_path
    world = forward_kinematics(skel.parents, local, offsets)
    return Clip(name, to_representation(world, skel.root), skel, FPS, origin=world[0, skel.root])


def toy_sample(seed: int = 0, n_frames: int = 120) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(clean, noisy, mask): bursts of noise on a few joints, 10% of entries zeroed."""
    clip = toy_clip(seed + 1000, n_frames)
    rng = np.random.default_rng(seed)
    clean = clip.positions
    noisy = clean + rng.normal(0, 0.005, clean.shape)
    j = rng.integers(1, clean.shape[1])
    noisy[20:35, j] += rng.normal(0, 0.1, (15, 3))
    mask = rng.random(clean.shape[:2]) > 0.1
    noisy[~mask] = 0.0
    return clean, noisy, mask


def _make(method: Method | str | Callable[[], Method]) -> Method:
    if isinstance(method, Method):
        return method
    if isinstance(method, str):
        factory = METHODS.get(method) if "+" not in method else None
        cls = getattr(factory, "func", factory)
        return create_method(method, **(cls.conformance_params() if factory is not None else {}))
    return method()


#: a small search, so every tuned parameter is exercised quickly
TOY_BUDGET = Budget(rounds=1, candidates=6, max_frames=120)


def _fitted(method) -> Method:
    """Fitted and tuned as the leaderboard does it, on toy clips."""
    m = _make(method)
    train = [toy_clip(s, name=f"train{s}") for s in range(3)]
    val = [toy_clip(10 + s, name=f"val{s}") for s in range(1)]
    return tune(m, train, val, noise="paper", seed=0, budget=TOY_BUDGET)


class NotApplicable(Exception):
    """Raised by a check that does not apply to a method; reported as skipped, with the reason."""


def _run(m: Method, noisy, mask) -> np.ndarray:
    return np.asarray(m.denoise(noisy.copy(), mask.copy(), toy_skeleton(), FPS))


# -- the checks ---------------------------------------------------------------
def check_fit_returns_self(method):
    m = _make(method)
    train = [toy_clip(s, name=f"train{s}") for s in range(3)]
    assert m.fit(train, [toy_clip(10)], noise="paper", seed=0) is m, "fit must return self"


def check_search_space(method):
    """The declared search space and defaults name real parameters, with usable values."""
    m = _make(method)
    stages = getattr(m, "stages", [m])
    for stage in stages:
        params = stage.get_params()
        cls = type(stage)
        bad = sorted(set(cls.search_space) - set(params))
        assert not bad, f"search_space names {bad}, which are not parameters of {cls.__name__}"
        bad = sorted(set(cls.param_defaults) - set(params))
        assert not bad, f"param_defaults names {bad}, which are not parameters of {cls.__name__}"
        empty = sorted(k for k, v in cls.search_space.items() if not list(v))
        assert not empty, f"search_space of {cls.__name__} has no candidates for {empty}"
        tunable(stage)  # raises ParameterError on an inconsistency


def check_params_roundtrip(method):
    m = _make(method)
    params = m.get_params()
    assert isinstance(params, dict)
    m.set_params(**params)
    assert m.get_params().keys() == params.keys()


def check_shape_and_finite(method):
    m = _fitted(method)
    _, noisy, mask = toy_sample(0)
    out = _run(m, noisy, mask)
    assert out.shape == noisy.shape, f"output shape {out.shape}, expected {noisy.shape}"
    assert np.all(np.isfinite(out)), "output has NaN or inf"


def check_input_not_modified(method):
    m = _fitted(method)
    _, noisy, mask = toy_sample(1)
    before, mask_before = noisy.copy(), mask.copy()
    m.denoise(noisy, mask, toy_skeleton(), FPS)
    assert np.array_equal(noisy, before) and np.array_equal(mask, mask_before), "denoise changed its input"


def check_mask_honoured(method):
    """Values at unobserved joints carry no information: changing them changes nothing."""
    m = _fitted(method)
    _, noisy, mask = toy_sample(2)
    a = _run(m, noisy, mask)
    other = noisy.copy()
    other[~mask] = np.random.default_rng(5).normal(0, 1.0, (int((~mask).sum()), 3))
    b = _run(m, other, mask)
    np.testing.assert_allclose(b, a, atol=1e-9, err_msg="output depends on values the mask marks unobserved")


def check_deterministic(method):
    _, noisy, mask = toy_sample(3)
    a = _run(_fitted(method), noisy, mask)
    b = _run(_fitted(method), noisy, mask)
    np.testing.assert_array_equal(a, b, err_msg="same seed and data gave different output")


def check_causal(method):
    """For a method that says it is causal: changing future frames never changes the past."""
    m = _fitted(method)
    if not m.causal:
        raise NotApplicable("offline method: no causality promise to check")
    _, noisy, mask = toy_sample(4)
    a = _run(m, noisy, mask)
    cut = noisy.shape[0] // 2
    future = noisy.copy()
    future[cut:] += np.random.default_rng(9).normal(0, 0.3, future[cut:].shape)
    fmask = mask.copy()
    fmask[cut:] = ~fmask[cut:]
    b = _run(m, future, fmask)
    np.testing.assert_allclose(b[:cut], a[:cut], atol=1e-9, err_msg="a causal method's past output changed with its future input")


CHECKS: List[Callable] = [
    check_search_space,
    check_fit_returns_self,
    check_params_roundtrip,
    check_shape_and_finite,
    check_input_not_modified,
    check_mask_honoured,
    check_deterministic,
    check_causal,
]


def check_method(method) -> List[str]:
    """Run every check; raises AssertionError naming the first that fails. Returns the names
    of the checks that did not apply."""
    skipped = []
    for check in CHECKS:
        try:
            check(method)
        except NotApplicable:
            skipped.append(check.__name__)
        except AssertionError as exc:
            raise AssertionError(f"{check.__name__}: {exc}") from exc
    return skipped


def _as_pytest(check: Callable) -> Callable:
    """``check`` with "does not apply" reported as a pytest skip with its reason."""
    import pytest  # a test-time dependency: the checks themselves run without it

    @functools.wraps(check)
    def run(method):
        try:
            check(method)
        except NotApplicable as exc:
            pytest.skip(f"{check.__name__}: {exc}")

    return run


def parametrize_with_checks(methods: Optional[Iterable[str | Method]] = None):
    """A ``pytest.mark.parametrize`` over (method, check) pairs; by default over every method
    in the registry (built-ins and plugins), so a new method gets every check unlisted."""
    import pytest  # a test-time dependency: the checks themselves run without it

    methods = list_methods() if methods is None else list(methods)
    cases, ids = [], []
    for m in methods:
        for check in CHECKS:
            cases.append((m, _as_pytest(check)))
            ids.append(f"{m if isinstance(m, str) else type(m).__name__}-{check.__name__}")
    return pytest.mark.parametrize("method, check", cases, ids=ids)
