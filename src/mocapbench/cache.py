"""A content-addressed cache for fitted models and scored cells.

A key is the SHA-256 of everything a result depends on (method, parameters, data, noise,
seed) plus a fingerprint of the source code that computes it: the files of every mocapbench
module the method, metrics, noise models and loader use (:func:`module_closure`, read from the
sources, imports inside functions and kernel modules named by string included), so a changed
method, metric, noise model or loader invalidates exactly what it touches.

Layout under the cache root: ``KIND/KEY.json`` for JSON records (scored cells, fit
timings) and ``KIND/KEY.fit`` for fitted models. Every entry carries the SHA-256 of its
payload and is checked on every read:

- a JSON record is ``{"sha256": HEX, "value": VALUE}``, the digest taken over VALUE as
  compact JSON with sorted keys;
- a fit is one header line ``mocapbench-cache 1 sha256=HEX bytes=N`` followed by the N
  bytes of a :mod:`mocapbench.fitstate` archive: data only (a ``.npz`` read with
  ``allow_pickle=False``), never a pickle, so a planted entry cannot run code.

An entry that fails the check (truncated, edited, unreadable, in an older format, or a
record missing the fields its kind needs) gives one :class:`CacheWarning` naming its path,
is removed, and counts as a miss, so it is computed again. Writes are atomic
(:func:`mocapbench.io.write_atomic`), so an interrupted run never leaves a half-written entry.
"""

from __future__ import annotations

import ast
import hashlib
import inspect
import json
import os
import re
import sys
import warnings
from functools import lru_cache
from pathlib import Path
from typing import Any, Dict, Iterable, Optional, Tuple

from mocapbench import fitstate
from mocapbench.errors import MocapbenchError
from mocapbench.io import write_atomic


def stable_hash(obj: Any) -> str:
    text = json.dumps(obj, sort_keys=True, default=repr, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:24]


def _file_digest(path: str) -> str:
    try:
        with open(path, "rb") as fh:
            return hashlib.sha256(fh.read()).hexdigest()[:16]
    except OSError:
        return "missing"


def source_fingerprint(modules: Iterable[str]) -> str:
    """Digest of the named modules' source files, found without importing them."""
    parts = []
    for name in sorted(set(modules)):
        parts.append((name, _file_digest(module_file(name) or "")))
    return stable_hash(parts)


def _locate(name: str) -> Tuple[Optional[str], Optional[list]]:
    """(source file, package path) of module ``name``, (None, None) where there is no such
    module. A module not imported yet is found through its package's path and stays
    unimported (it may import torch or numba)."""
    mod = sys.modules.get(name)
    if mod is not None:
        return getattr(mod, "__file__", None), list(getattr(mod, "__path__", None) or []) or None
    parent = name.rpartition(".")[0]
    locations = _locate(parent)[1] if parent else None
    if parent and not locations:
        return None, None  # the parent is a module, not a package: ``name`` is an attribute
    spec = None
    for finder in sys.meta_path:  # as the import system searches (an editable install's finder too)
        find = getattr(finder, "find_spec", None)
        spec = find(name, locations) if find is not None else None
        if spec is not None:
            break
    if spec is None:
        return None, None
    return (spec.origin if spec.has_location else None), list(spec.submodule_search_locations or []) or None


def module_file(name: str) -> Optional[str]:
    """The source file of module ``name`` (found without importing it), or None."""
    return _locate(name)[0]


def _within(name: str, root: str) -> bool:
    return name == root or name.startswith(root + ".")


def source_references(name: str, path: str, root: str = "mocapbench") -> set:
    """Names under ``root`` that the source at ``path`` (module ``name``) refers to: every import,
    inside functions too (the optional torch and numba modules are imported there), and every
    string constant that is a dotted name under ``root`` (a kernel module loaded by name).
    ``from a import b`` gives ``a.b`` where that is a module, else ``a``; a constant that names no
    module drops out when :func:`module_file` finds no file for it. A file is parsed once per
    process while its size and modification time stay the same (a leaderboard's plan asks for
    the same modules once per method)."""
    try:
        st = os.stat(path)
    except OSError:
        return set()
    return set(_references(name, path, root, st.st_size, st.st_mtime_ns))


@lru_cache(maxsize=1024)
def _references(name: str, path: str, root: str, size: int, mtime_ns: int) -> frozenset:
    try:
        with open(path, "rb") as fh:
            tree = ast.parse(fh.read(), filename=path)
    except (OSError, SyntaxError, ValueError):
        return frozenset()
    package = name if os.path.basename(path).startswith("__init__.") else name.rpartition(".")[0]
    dotted = re.compile(re.escape(root) + r"(?:\.[A-Za-z_]\w*)+\Z")  # a submodule, not the bare name
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module or ""
            # ``from pkg import mod`` runs pkg's __init__ too, but what computes is mod: pkg
            # counts only where a name imported from it is not a module of its own.
            subs = [f"{base}.{alias.name}" for alias in node.names if alias.name != "*"]
            modules = [n for n in subs if module_file(n) is not None]
            out.update(modules)
            if len(modules) < len(node.names):
                out.add(base)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and dotted.match(node.value):
            out.add(node.value)
    return frozenset(n for n in out if _within(n, root))


def module_closure(names: Iterable[str], root: str = "mocapbench") -> list:
    """The named modules and every module under ``root`` they use, transitively: those their
    sources import or name (:func:`source_references`). Read from the sources alone, so the
    answer does not depend on what this process has imported, and nothing is imported: a
    module that imports torch inside a function is fingerprinted without torch."""
    seen, todo = set(), list(names)
    while todo:
        name = todo.pop()
        if name in seen or not _within(name, root):
            continue
        path = module_file(name)
        if path is None:
            continue
        seen.add(name)
        todo.extend(source_references(name, path, root))
    return sorted(seen)


def method_modules(method) -> list:
    """The modules whose code decides what ``method`` computes: the module of each stage
    (one, or several in a chain) and the mocapbench modules those use."""
    stages = getattr(method, "stages", [method])
    roots = {"mocapbench.methods.base"}
    for stage in stages:
        target = getattr(stage, "func", None) or type(stage)
        mod = inspect.getmodule(target)
        if mod is not None:
            roots.add(mod.__name__)
    return module_closure(roots)


_MAGIC = b"mocapbench-cache"
_VERSION = 1
_HEADER_MAX = 256
#: Fields a JSON record of a kind must have to be used (the leaderboard's scored cells).
REQUIRED: Dict[str, Tuple[str, ...]] = {"cells": ("method", "dataset", "noise", "seed", "metrics")}

_warned: set = set()  # (path, content digest, reason) already reported by this process


class CacheWarning(UserWarning):
    """A cache entry failed its check and is computed again."""


class CacheError(MocapbenchError):
    """A cache entry asked for is missing or damaged."""


def _digest(data) -> str:
    return hashlib.sha256(data).hexdigest()


def _canonical(value: Any) -> bytes:
    return json.dumps(value, sort_keys=True, separators=(",", ":")).encode("utf-8")


class _Damaged(Exception):
    """Why an entry is unusable (internal: turned into a warning and a miss)."""


class Cache:
    def __init__(self, root: os.PathLike | str):
        self.root = Path(root)

    def _path(self, kind: str, key: str, ext: str) -> Path:
        return self.root / kind / f"{key}.{ext}"

    def _write(self, path: Path, data) -> None:
        write_atomic(path, data, overwrite=True)

    def _discard(self, path: Path, reason: str, content: bytes = b"") -> None:
        """Warn once about a damaged entry (once per path and content) and remove it, so
        that it is recomputed."""
        seen = (str(path), _digest(content), reason)
        if seen not in _warned:
            _warned.add(seen)
            warnings.warn(f"{path}: damaged cache entry ({reason}); it is computed again",
                          CacheWarning, stacklevel=3)
        try:
            path.unlink()
        except OSError:  # a read-only cache: the entry stays a miss for this process
            pass

    def _read(self, path) -> Optional[bytes]:
        """An entry's bytes, or None when it is missing or unreadable (then discarded with a warning)."""
        try:
            return path.read_bytes()
        except FileNotFoundError:
            return None
        except OSError as exc:
            self._discard(path, f"unreadable: {exc.strerror or exc}")
            return None

    # JSON records (scored cells, fit timings)
    def get_json(self, kind: str, key: str) -> Optional[Any]:
        """The record, or None when it is missing or fails its check."""
        path = self._path(kind, key, "json")
        text = self._read(path)
        if text is None:
            return None
        try:
            return self._verify_json(kind, text)
        except _Damaged as exc:
            self._discard(path, str(exc), text)
            return None

    @staticmethod
    def _verify_json(kind: str, text: bytes) -> Any:
        try:
            entry = json.loads(text)
        except (ValueError, UnicodeDecodeError, RecursionError):
            raise _Damaged("not JSON: truncated or edited") from None
        if not isinstance(entry, dict) or set(entry) != {"sha256", "value"}:
            raise _Damaged("no content hash: written by an older mocapbench, or by hand")
        value = entry["value"]
        if entry["sha256"] != _digest(_canonical(value)):
            raise _Damaged("content does not match its SHA-256: edited or corrupted")
        need = REQUIRED.get(kind, ())
        missing = [f for f in need if not isinstance(value, dict) or f not in value]
        if missing:
            raise _Damaged(f"missing field(s) {', '.join(missing)}")
        return value

    def put_json(self, kind: str, key: str, value: Any) -> None:
        body = json.dumps(value, indent=1)
        digest = _digest(_canonical(json.loads(body)))  # the digest of what a reader will parse
        self._write(self._path(kind, key, "json"), f'{{"sha256": "{digest}", "value": {body}}}\n')

    # Fitted models, stored as data (mocapbench.fitstate), never pickled.
    def has_object(self, kind: str, key: str) -> bool:
        """True when a fitted model is stored under ``key`` and passes its check (a damaged
        one is reported, removed and counts as absent)."""
        return self._read_object(kind, key) is not None

    def get_object(self, kind: str, key: str) -> Any:
        """The fitted model; :class:`CacheError` when it is missing or damaged (a damaged
        one is reported and removed, so the next run fits it again)."""
        path = self._path(kind, key, "fit")
        payload = self._read_object(kind, key)
        if payload is None:
            raise CacheError(f"{path}: no usable cached fit; run again to fit it")
        try:
            return fitstate.loads(payload, source=str(path))
        except fitstate.FitStateError as exc:
            self._discard(path, str(exc), payload)
            raise CacheError(f"{path}: damaged cached fit, removed; run again to fit it") from None

    def _read_object(self, kind: str, key: str) -> Optional[memoryview]:
        path = self._path(kind, key, "fit")
        data = self._read(path)
        if data is None:
            return None
        try:
            return self._verify_object(data)
        except _Damaged as exc:
            self._discard(path, str(exc), data)
            return None

    @staticmethod
    def _verify_object(data: bytes) -> memoryview:
        end = data.find(b"\n", 0, _HEADER_MAX + 1)
        header, payload = data[:max(end, 0)], memoryview(data)[end + 1:]
        if end < 0:
            raise _Damaged("no mocapbench-cache header: truncated, or not written by mocapbench")
        fields = header.split(b" ")
        if len(fields) != 4 or fields[0] != _MAGIC:
            raise _Damaged("no mocapbench-cache header: not written by mocapbench")
        if fields[1] != str(_VERSION).encode():
            raise _Damaged(f"cache format {fields[1].decode('ascii', 'replace')!r}, this mocapbench writes {_VERSION}")
        try:
            digest = fields[2].decode("ascii").removeprefix("sha256=")
            size = int(fields[3].decode("ascii").removeprefix("bytes="))
        except (UnicodeDecodeError, ValueError):
            raise _Damaged("unreadable header") from None
        if len(payload) != size:
            raise _Damaged(f"{len(payload)} of {size} bytes: " + ("truncated" if len(payload) < size else "extended"))
        if _digest(payload) != digest:
            raise _Damaged("content does not match its SHA-256: edited or corrupted")
        return payload

    def put_object(self, kind: str, key: str, value: Any) -> None:
        """Store a fitted model; :class:`mocapbench.fitstate.FitStateError` when it holds
        something that is not plain data."""
        payload = fitstate.dumps(value)
        header = b"%s %d sha256=%s bytes=%d\n" % (_MAGIC, _VERSION, _digest(payload).encode(), len(payload))

        def write(path: Path) -> None:
            with open(path, "wb") as fh:
                fh.write(header)
                fh.write(payload)

        self._write(self._path(kind, key, "fit"), write)
        legacy = self._path(kind, key, "pkl")  # a pickle of an older mocapbench: never read, now replaced
        if legacy.exists():
            try:
                legacy.unlink()
            except OSError:
                pass
