"""Checkpoints of learned methods: data, never code.

A checkpoint is one ``torch.save`` file holding only tensors and plain values::

    {"format": "mocapbench-checkpoint", "version": 1,
     "meta": "<JSON text: configuration, normalisation source, skeleton, training record>",
     "model": state_dict, "optimizer": state_dict or {},
     "state": {name: tensor} or {}}   # training state besides the optimizer's (optional)

It is read back with ``torch.load(weights_only=True)``, whose unpickler accepts tensors and
builtin containers only, so a file carrying any other pickled object (which could run code
when unpickled) is refused with a :class:`MocapbenchError` instead of loaded. Metadata is
JSON text rather than nested Python objects for the same reason, and so that it can be read
without torch. Writes go to a temporary file first and are renamed into place, so an
interruption never leaves a half-written checkpoint behind.

Imports torch (the ``learned`` extra) when imported: only the methods' fit/denoise paths and
the commands that read a checkpoint import this module.

:func:`resolve_checkpoint` is what the commands use to serve a checkpoint: it names the
registered method a checkpoint was trained as (so ``--method`` may be left out) and checks
the parameters a user set explicitly against the checkpoint's architecture.
"""

from __future__ import annotations

import inspect
import json
import pickle
import pickletools
import zipfile
import zlib
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from mocapbench import io as outio
from mocapbench._optional import require
from mocapbench.errors import MocapbenchError, ParameterError

from .base import METHODS

torch = require("torch", extra="learned", purpose="the learned methods' checkpoints")

FORMAT = "mocapbench-checkpoint"
VERSION = 1


def save_checkpoint(path, meta: Dict[str, Any], model: Dict[str, torch.Tensor],
                    optimizer: Optional[Dict[str, Any]] = None,
                    state: Optional[Dict[str, torch.Tensor]] = None) -> Path:
    """Write a checkpoint; ``optimizer`` and ``state`` (tensors a resumed run needs, such as
    a stateful run's carried hidden state) are left out of a model saved for serving."""
    path = Path(path)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "meta": json.dumps(meta, sort_keys=True),
        "model": {k: v.detach().cpu() for k, v in model.items()},
        "optimizer": _to_cpu(optimizer or {}),
    }
    if state:
        payload["state"] = _to_cpu(state)

    def write(tmp: Path) -> None:
        try:
            torch.save(payload, tmp)
        except RuntimeError as exc:  # torch's own writer reports a full disk and the like so
            raise outio.OutputError(f"cannot write {path}: {_first_line(exc)}", path) from None

    return outio.write_atomic(path, write, overwrite=True)


def load_checkpoint(path) -> Dict[str, Any]:
    """The payload with ``meta`` parsed; MocapbenchError for anything that is not ours."""
    path = Path(path)
    if not path.is_file():
        raise MocapbenchError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        # torch's message for this advises loading with weights_only=False, which would run
        # whatever the file holds: it is never shown. Our own scan of the pickle (which
        # executes nothing) tells a forbidden object from a file that is not a checkpoint.
        names = _pickled_globals(path)
        if names is None:
            raise MocapbenchError(f"{path}: not a readable checkpoint (not a PyTorch file, or damaged)") from None
        foreign = sorted({n for n in names if not n.startswith("torch.") and n != "collections.OrderedDict"})
        raise MocapbenchError(
            f"{path}: refused to load: the file holds pickled code or objects other than tensors and plain "
            f"data, which could run code when loaded ({', '.join(foreign) or 'objects torch does not allow'}); "
            "only mocapbench checkpoints are accepted"
        ) from None
    except Exception as exc:  # a truncated or foreign file: torch raises RuntimeError and others
        raise MocapbenchError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {_first_line(exc)})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise MocapbenchError(f"{path}: not a mocapbench checkpoint (no {FORMAT!r} header)")
    if payload.get("version") != VERSION:
        raise MocapbenchError(f"{path}: checkpoint version {payload.get('version')!r}, this mocapbench reads {VERSION}")
    try:
        payload["meta"] = json.loads(payload["meta"])
    except (KeyError, TypeError, ValueError) as exc:
        raise MocapbenchError(f"{path}: checkpoint metadata is unreadable ({exc})") from None
    if not isinstance(payload.get("model"), dict):
        raise MocapbenchError(f"{path}: checkpoint holds no model weights")
    payload.setdefault("state", {})
    return payload


def read_meta(path) -> Optional[Dict[str, Any]]:
    """The metadata of a checkpoint, or None when the file is missing or not ours."""
    try:
        return load_checkpoint(path)["meta"]
    except MocapbenchError:
        return None


#: The largest pickle inside a checkpoint that :func:`_pickled_globals` scans (a checkpoint's
#: pickle holds only the structure; tensor data lives in separate members).
MAX_PICKLE_BYTES = 64 << 20
_NAME_OPS = {"SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8", "UNICODE", "SHORT_BINSTRING", "BINSTRING", "STRING"}


def _pickled_globals(path) -> Optional[List[str]]:
    """The ``module.name`` of every global the checkpoint's pickle refers to, read with
    :mod:`pickletools` (nothing is executed); None when the file is no PyTorch zip archive
    or its pickle does not parse."""
    try:
        with zipfile.ZipFile(path) as zf:
            member = next((i for i in zf.infolist() if i.filename.endswith("/data.pkl")), None)
            if member is None or member.file_size > MAX_PICKLE_BYTES:
                return None
            data = zf.read(member)
        names: List[str] = []
        strings: List[str] = []
        for op, arg, _ in pickletools.genops(data):
            if op.name in _NAME_OPS:
                strings = (strings + [str(arg)])[-2:]
            elif op.name == "GLOBAL":
                names.append(str(arg).replace(" ", "."))
            elif op.name == "STACK_GLOBAL" and len(strings) == 2:
                names.append(".".join(strings))
        return names
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError, RuntimeError, zlib.error):
        return None


def _first_line(exc: BaseException) -> str:
    """The first line of an exception's message, never a line advising weights_only=False."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip() and "weights_only" not in line]
    return lines[0] if lines else type(exc).__name__


def _to_cpu(obj):
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: _to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_to_cpu(v) for v in obj)
    return obj


# -- serving a checkpoint by name ----------------------------------------------------
def learned_classes() -> Dict[str, List[Tuple[str, Any]]]:
    """Class path ("module.Class") -> [(registered name, factory)] of every registered
    method whose class trains a model."""
    out: Dict[str, List[Tuple[str, Any]]] = {}
    for name in METHODS.list():
        factory = METHODS.get(name)
        cls = getattr(factory, "func", factory)
        if isinstance(cls, type) and getattr(cls, "trainable", False):
            out.setdefault(f"{cls.__module__}.{cls.__qualname__}", []).append((name, factory))
    return out


def _registered_defaults(factory) -> Dict[str, Any]:
    bound = dict(getattr(factory, "keywords", {}) or {})
    cls = getattr(factory, "func", factory)
    sig = inspect.signature(cls.__init__)
    defaults = {p.name: p.default for p in sig.parameters.values() if p.default is not p.empty}
    return {**defaults, **bound}


def checkpoint_class(path, meta: Dict[str, Any]):
    """The registered class a checkpoint's ``method`` record names (never imported from the
    file: only classes already registered are candidates)."""
    record = meta.get("method")
    hits = learned_classes().get(record)
    if not hits:
        raise MocapbenchError(f"{path}: trained as {record!r}, which no registered method serves")
    factory = hits[0][1]
    return getattr(factory, "func", factory)


def resolve_checkpoint(path, method: Optional[str] = None,
                       params: Optional[Dict[str, Any]] = None) -> Tuple[str, Dict[str, Any]]:
    """(method name, parameters) that serve checkpoint ``path``.

    Without ``method``, the registered name of the checkpoint's class whose bound parameters
    agree with the checkpoint's architecture, then with its other recorded parameters (the
    first of that class when none agrees wholly: the architecture comes from the checkpoint
    on loading either way). With
    ``method`` (a chain too), a stage of the checkpoint's class must be in it, and each
    architecture parameter set explicitly in ``params`` (``key`` or ``STAGE.key``) must
    agree with the checkpoint: a ParameterError names every one that does not."""
    meta = load_checkpoint(path)["meta"]
    params = dict(params or {})
    arch = {k: v for k, v in meta.get("architecture", {}).items() if k != "n_joints"}
    candidates = learned_classes().get(meta.get("method"), [])
    if not candidates:
        raise MocapbenchError(f"{path}: trained as {meta.get('method')!r}, which no registered method serves")
    names = [n for n, _ in candidates]
    if method is None:
        recorded = meta.get("params", {})

        def agreement(item) -> Tuple[int, int]:
            # the architecture first; then the other parameters a name binds (a training
            # loss, say), so that variants of one network resolve to their own names
            defaults = _registered_defaults(item[1])
            bound = getattr(item[1], "keywords", {}) or {}
            return (sum(defaults.get(k) == v for k, v in arch.items()),
                    sum(recorded.get(k) == v for k, v in bound.items() if k not in arch))

        method = max(candidates, key=agreement)[0]  # max keeps the first of equals
        stages = [method]
    else:
        stages = [s for s in method.split("+") if s in names]
        if not stages:
            cls = meta.get("method", "?").rsplit(".", 1)[-1]
            raise ParameterError(f"{path} holds a {cls} model, and {method!r} has no stage that serves "
                                 f"one (such as {names[0]}); leave --method out to use the checkpoint's own")
    chained = "+" in method
    clash = []
    for key, value in arch.items():
        for given in [key] + ([f"{s}.{key}" for s in stages] if chained else []):
            if given in params and params[given] != value:
                clash.append(f"{given}={params[given]!r} (the checkpoint has {value!r})")
    if clash:
        raise ParameterError(f"{path}: its network disagrees with the parameter"
                             f"{'s' if len(clash) > 1 else ''} {', '.join(clash)}; drop "
                             f"{'them' if len(clash) > 1 else 'it'}: a checkpoint's architecture is its own")
    params["checkpoint"] = str(path)
    return method, params

