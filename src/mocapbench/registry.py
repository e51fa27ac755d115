"""One generic registry for methods, noise models, metrics and data sets.

A registry maps a name to a factory (a class or a function). Names are listed with
shell-style wildcards (``list("gru-*")``). Every registry finds its built-ins the same way:
the first time it is read it imports every public module of its ``builtins`` package
(:func:`import_submodules`; importing a module registers its entries). Outside packages add
entries through a Python entry-point group, loaded lazily at the same moment, so a package
that is not this repo can register a method with no change here.
"""

from __future__ import annotations

import difflib
import fnmatch
import importlib
import pkgutil
import warnings
from importlib import metadata
from typing import Any, Callable, Dict, Generic, Iterable, List, Optional, TypeVar

from mocapbench.errors import MocapbenchError

T = TypeVar("T")


class RegistryError(MocapbenchError, KeyError):
    """An unknown or duplicated name. The message lists what is known."""

    def __str__(self) -> str:  # KeyError quotes its message; we want it plain
        return str(self.args[0]) if self.args else ""


def import_submodules(package: str, exclude: Iterable[str] = ()) -> List[str]:
    """Import every public module of ``package`` (a name not starting with ``_`` and not in
    ``exclude``), in name order; returns the names imported."""
    skip = set(exclude)
    names = sorted(info.name for info in pkgutil.iter_modules(importlib.import_module(package).__path__)
                   if not info.name.startswith("_") and info.name not in skip)
    for name in names:
        importlib.import_module(f"{package}.{name}")
    return names


class Registry(Generic[T]):
    """Entries of one ``kind``. ``builtins``: the package whose public modules (less
    ``exclude``, the ones that hold tooling rather than entries) register the built-in
    entries, imported on first read; ``entry_point_group``: where plugins register."""

    def __init__(self, kind: str, entry_point_group: Optional[str] = None, *, builtins: Optional[str] = None,
                 exclude: Iterable[str] = ()):
        self.kind = kind
        self.entry_point_group = entry_point_group
        self._items: Dict[str, T] = {}
        self._meta: Dict[str, Dict[str, Any]] = {}
        self._plugins_loaded = entry_point_group is None
        self._builtins: List[Callable[[], None]] = []
        if builtins is not None:
            skip = tuple(exclude)
            self.add_builtins(lambda: import_submodules(builtins, skip))

    # -- registration -----------------------------------------------------
    def register(self, name: str, obj: Optional[T] = None, *, overwrite: bool = False, **meta: Any):
        """Register ``obj`` under ``name``; used bare it is a decorator."""

        def add(item: T) -> T:
            if name in self._items and not overwrite and self._items[name] is not item:
                raise RegistryError(f"{self.kind} {name!r} is already registered")
            self._items[name] = item
            self._meta[name] = dict(meta)
            return item

        return add if obj is None else add(obj)

    def add_builtins(self, loader: Callable[[], None]) -> None:
        """A callable that imports more modules holding entries (run once, lazily, before the
        first read); the ``builtins`` package of the constructor is one."""
        self._builtins.append(loader)

    def _load(self) -> None:
        while self._builtins:
            self._builtins.pop(0)()
        if not self._plugins_loaded:
            self._plugins_loaded = True
            for ep in _entry_points(self.entry_point_group):
                try:
                    ep.load()  # importing the module registers its entries
                except Exception as exc:  # a broken plugin must not break the suite
                    warnings.warn(f"could not load {self.kind} plugin {ep.name!r} ({ep.value}): {exc}")

    # -- lookup -----------------------------------------------------------
    def get(self, name: str) -> T:
        self._load()
        try:
            return self._items[name]
        except KeyError:
            hint = self._suggest(name)
            raise RegistryError(
                f"unknown {self.kind} {name!r}{hint} (known: {', '.join(sorted(self._items)) or 'none'})"
            ) from None

    def suggestions(self, name: str, n: int = 3) -> List[str]:
        """Known names that look like ``name``: the spelling-closest ones (difflib) first,
        then those containing it."""
        self._load()
        close = difflib.get_close_matches(name, list(self._items), n=n, cutoff=0.6)
        holding = sorted(fnmatch.filter(self._items, f"*{name}*")) if name else []
        return close + [h for h in holding if h not in close]

    def _suggest(self, name: str) -> str:
        close = self.suggestions(name)
        return f"; did you mean {', '.join(close)}?" if close else ""

    def meta(self, name: str) -> Dict[str, Any]:
        self.get(name)
        return dict(self._meta[name])

    def list(self, patterns: Optional[Iterable[str] | str] = None) -> List[str]:
        """Sorted names matching any of the wildcard patterns (all names when None)."""
        self._load()
        if patterns is None:
            return sorted(self._items)
        if isinstance(patterns, str):
            patterns = [patterns]
        out: List[str] = []
        for pat in patterns:
            hits = fnmatch.filter(self._items, pat)
            out.extend(h for h in sorted(hits) if h not in out)
        return out

    def __contains__(self, name: str) -> bool:
        self._load()
        return name in self._items

    def __iter__(self):
        return iter(self.list())

    def __len__(self) -> int:
        self._load()
        return len(self._items)


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """``"; did you mean X?"`` for the candidate spelled closest to ``name`` (difflib), or ``""``."""
    close = difflib.get_close_matches(name, list(candidates), n=2, cutoff=0.6)
    return f"; did you mean {' or '.join(close)}?" if close else ""


def _entry_points(group: Optional[str]):
    if not group:
        return []
    try:
        return list(metadata.entry_points(group=group))
    except TypeError:  # Python < 3.10 API
        return list(metadata.entry_points().get(group, []))
