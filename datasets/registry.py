"""Data sets behind a registry, each with a deterministic train/validation/test split by clip.

The split rule (documented, stable across machines): clip names are ordered by the CRC-32
of their UTF-8 bytes (ties by name); the first 70% are ``train``, the next 10%
``validation``, the rest ``test``, rounding so that every split has at least one clip when
there are three or more. Test clips are never used for training or tuning.
"""

from __future__ import annotations

import os
import zlib
from typing import Dict, List, Optional, Sequence

from mocapbench.registry import Registry

from .skeleton import Clip

#: Built-ins: every public module of mocapbench.datasets but the ones this module needs itself.
DATASETS: Registry = Registry("data set", entry_point_group="mocapbench.datasets", builtins="mocapbench.datasets",
                              exclude=("registry", "skeleton", "representation"))

SPLITS = ("train", "validation", "test")
FRACTIONS = (0.7, 0.1, 0.2)


def split_names(names: Sequence[str], fractions=FRACTIONS) -> Dict[str, List[str]]:
    order = sorted(set(names), key=lambda n: (zlib.crc32(n.encode("utf-8")), n))
    n = len(order)
    n_train = int(round(fractions[0] * n))
    n_val = int(round(fractions[1] * n))
    if n >= 3:
        n_val = max(n_val, 1)
        n_train = max(1, min(n_train, n - n_val - 1))
    else:  # too few clips to hold any out: everything trains and tests on itself is worse;
        n_train, n_val = max(n - 1, 0), 0  # keep the last one for test
    out = {
        "train": order[:n_train],
        "validation": order[n_train : n_train + n_val],
        "test": order[n_train + n_val :],
    }
    return {k: sorted(v) for k, v in out.items()}


class Dataset:
    """A named collection of clips sharing one skeleton.

    Subclasses implement :meth:`clip_names` and :meth:`load_clip`; loading is lazy and cached.
    """

    name = "dataset"

    def __init__(self):
        self._cache: Dict[str, Clip] = {}

    def clip_names(self) -> List[str]:
        raise NotImplementedError

    def load_clip(self, name: str) -> Clip:
        raise NotImplementedError

    def split(self, which: Optional[str] = None):
        parts = split_names(self.clip_names())
        return parts if which is None else parts[_check_split(which)]

    def clip(self, name: str) -> Clip:
        if name not in self._cache:
            self._cache[name] = self.load_clip(name)
        return self._cache[name]

    def clips(self, split: Optional[str] = None, limit: Optional[int] = None) -> List[Clip]:
        names = self.clip_names() if split is None else self.split(split)
        if limit is not None:
            names = names[:limit]
        return [self.clip(n) for n in names]

    @property
    def skeleton(self):
        return self.clip(self.clip_names()[0]).skeleton

    def describe(self) -> Dict[str, object]:
        parts = self.split()
        return {"name": self.name, **{k: len(v) for k, v in parts.items()}}


def _check_split(which: str) -> str:
    if which not in SPLITS:
        raise ValueError(f"unknown split {which!r}; use one of {SPLITS}")
    return which


def register_dataset(name: str):
    def wrap(factory):
        DATASETS.register(name, factory)
        return factory

    return wrap


def load_dataset(name: str, **options) -> Dataset:
    """A data set by registered name, or a directory of BVH files given as a path."""
    if name not in DATASETS and os.path.isdir(name):
        return DATASETS.get("bvh-dir")(path=name, **options)
    return DATASETS.get(name)(**options)
