"""The shared noise generator: a registry of noise models behind one call.

A noise model is called as ``model(clean, skeleton, fps, rng)`` on a clip in the benchmark
representation and returns a :class:`NoisySample`: the (possibly augmented) clean motion,
the noisy motion, and the mask of what is really observed. Augmentations that move the body
(rotation, mirroring) apply to clean and noisy alike, so ``sample.clean`` is the target.
"""

from __future__ import annotations

import inspect
import zlib
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from mocapbench.registry import Registry

NOISE: Registry = Registry("noise model", entry_point_group="mocapbench.noise", builtins="mocapbench.noise")


@dataclass
class NoisySample:
    clean: np.ndarray  # (T, J, 3)
    noisy: np.ndarray  # (T, J, 3)
    mask: np.ndarray  # (T, J) bool, True = observed


class NoiseModel:
    """Base class; parameters only in ``__init__`` (metres and seconds, never frames)."""

    def __call__(self, clean: np.ndarray, skeleton, fps: float, rng: np.random.Generator) -> NoisySample:
        raise NotImplementedError

    def get_params(self):
        sig = inspect.signature(type(self).__init__)
        return {p: getattr(self, p) for p in sig.parameters if p != "self"}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.get_params().items())})"


def register_noise(name: str):
    def wrap(cls):
        NOISE.register(name, cls, doc=(cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else "")
        return cls

    return wrap


def create_noise(name_or_model: Any, **params) -> NoiseModel:
    """A model instance from a registered name, a ``name@level`` severity spec
    (:mod:`mocapbench.noise.severity`), or a model (returned as it is)."""
    if isinstance(name_or_model, NoiseModel):
        return name_or_model
    if isinstance(name_or_model, str) and "@" in name_or_model:
        from .severity import create  # a built-in module of this package, which imports this one

        return create(name_or_model, **params)
    return NOISE.get(name_or_model)(**params)


def base_name(spec: str) -> str:
    """The registered model behind a spec: ``gaps@3`` -> ``gaps``, ``x@0`` -> ``clean``."""
    name, _, level = spec.partition("@")
    return "clean" if level.strip() == "0" else name


def sample_rng(seed: int, clip_name: str) -> np.random.Generator:
    """The generator for one (seed, clip): stable across machines and Python runs."""
    return np.random.default_rng([int(seed), zlib.crc32(clip_name.encode("utf-8"))])


def corrupt(clip, noise: Any = "paper", seed: int = 0, **params) -> NoisySample:
    """Corrupt one ``Clip`` with a named noise model, reproducibly by (seed, clip name)."""
    model = create_noise(noise, **params)
    return model(clip.positions, clip.skeleton, clip.fps, sample_rng(seed, clip.name))


__all__ = ["NOISE", "NoiseModel", "NoisySample", "base_name", "register_noise", "create_noise", "corrupt", "sample_rng"]
