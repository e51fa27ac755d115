"""Fitted methods as data: a serializer that never pickles and never unpickles.

A fitted method is written as one ``.npz`` archive (read back with ``allow_pickle=False``)
holding its description as JSON text under the name ``__fit__`` plus the numeric arrays that
description refers to::

    {"format": "mocapbench-fit", "version": 1,
     "model": {"$method": "butterworth", "params": {...}, "state": {"cutoff_": 4.0, ...}}}

- A method is recorded by its registry name and :meth:`~mocapbench.methods.Method.get_params`;
  it is rebuilt with :func:`mocapbench.methods.create_method` and its fitted state (the
  scikit-learn convention: instance attributes whose names end in ``_``) is set on top. A
  :class:`~mocapbench.methods.Chain` is recorded stage by stage.
- Values: ``None``, booleans, integers, strings and floats are JSON (non-finite floats
  tagged); lists, tuples and dicts keep their type (``{"$tuple": [...]}``, and
  ``{"$dict": [[key, value], ...]}`` for keys that are not strings; a ``str`` subclass is
  kept as its text); numpy arrays and scalars of numeric, boolean or string dtype go to the
  archive (``{"$array": "a3"}``).
- Torch tensors go to the archive as numpy arrays too (dtypes numpy lacks, such as
  ``bfloat16``, as an integer view of the same width), so torch's unpickler is never used.
  A torch module defined in mocapbench is recorded as its class, its constructor arguments
  (read from same-named attributes of the module, or from :data:`MODULE_ARGS`) and its
  ``state_dict``; it is rebuilt by calling that constructor (on torch's ``meta`` device where
  it can, so no weights are initialised only to be overwritten) and loading the state.
- A few classes of plain-attribute objects (:data:`PLAIN_OBJECTS`, e.g. scikit-learn's PCA)
  are recorded as their attribute dict, encoded by the same rules.

Anything else (an object of another type, a fitted attribute not named with a trailing
``_``, a method the registry cannot rebuild) raises :class:`FitStateError` when the model is
written, so an unsupported model fails at once instead of coming back different.

Reading constructs only registered methods, torch modules defined in mocapbench and the
classes of :data:`PLAIN_OBJECTS`, from JSON values and arrays, and checks every array header
against the bytes behind it before allocating, so a planted archive can at worst describe a
registered method with odd parameters. Torch is imported only when a model holds tensors.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import io
import itertools
import json
import math
import sys
import zipfile
from typing import Any, Callable, Dict, Optional, Tuple

import numpy as np

from mocapbench._optional import MissingDependencyError, require
from mocapbench.errors import MocapbenchError
from mocapbench.methods import METHODS, Chain, FunctionMethod, Method, create_method

FORMAT = "mocapbench-fit"
VERSION = 1
_DESCRIPTION = "__fit__"
_EPOCH = (1980, 1, 1, 0, 0, 0)
_ARRAY_KINDS = "biufcSU"  # bool, integers, floats, complex, byte and unicode strings

#: Plain-attribute classes stored as their ``__dict__`` (public import path -> rebuilt with
#: ``cls.__new__`` and the decoded attributes).
PLAIN_OBJECTS: Tuple[str, ...] = ("sklearn.decomposition.PCA",)

#: Constructor arguments of torch modules that do not keep them as same-named attributes.
#: Each maps a module to those arguments (the rest are read from attributes).
MODULE_ARGS: Dict[str, Callable[[Any], Dict[str, Any]]] = {
    "mocapbench.methods._gru_model.GRUDenoiser": lambda m: {"hidden": m.gru.hidden_size,
                                                             "layers": m.gru.num_layers},
    "mocapbench.methods._smoothnet_model.SmoothNet": lambda m: {
        "hidden": m.encoder[0].out_features, "blocks": len(m.blocks),
        **({"res_hidden": m.blocks[0].body[0].out_features, "dropout": m.blocks[0].body[2].p}
           if len(m.blocks) else {})},
}


class FitStateError(MocapbenchError):
    """A fitted model that cannot be stored as data, or a stored one that cannot be read."""


# -- writing ------------------------------------------------------------------------------
def dumps(model) -> bytes:
    """The fitted ``model`` as ``.npz`` bytes; :class:`FitStateError` for anything that is
    not plain data (see the module docstring)."""
    enc = _Encoder()
    description = {"format": FORMAT, "version": VERSION, "model": enc.method(model, "model")}
    text = json.dumps(description, sort_keys=True, allow_nan=False).encode("utf-8")
    arrays = {_DESCRIPTION: np.frombuffer(text, dtype=np.uint8), **enc.arrays}
    buf = io.BytesIO()
    # np.savez's layout (one .npy per array in an uncompressed zip) with fixed timestamps,
    # so that one model always gives the same bytes
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, a in arrays.items():
            with zf.open(zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH), "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, a, allow_pickle=False)
    return buf.getvalue()


def _qualname(cls) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def _torch():
    return sys.modules.get("torch")


class _Encoder:
    def __init__(self):
        self.arrays: Dict[str, np.ndarray] = {}

    def _array(self, a: np.ndarray, where: str) -> str:
        if a.dtype.kind not in _ARRAY_KINDS:
            raise FitStateError(f"cannot store {where}: arrays of dtype {a.dtype} are not plain data "
                                f"(numeric, boolean or string arrays only)")
        key = f"a{len(self.arrays)}"
        self.arrays[key] = a
        return key

    # methods --------------------------------------------------------------------------
    def method(self, m, where: str) -> Dict[str, Any]:
        if not isinstance(m, Method):
            raise FitStateError(f"cannot store {where}: a {_qualname(type(m))} is not a mocapbench method")
        if type(m) is Chain:
            return {"$chain": m.name, "state": self._state(m, where, None),
                    "stages": [self.method(s, f"{where}.stages[{i}]") for i, s in enumerate(m.stages)]}
        name, fresh = _rebuildable(m, where)
        return {"$method": name, "params": self.value(m.get_params(), f"{where} ({name}) parameters"),
                "state": self._state(m, f"{where} ({name})", fresh)}

    def _state(self, m, where: str, fresh) -> Dict[str, Any]:
        attrs = vars(m)
        if fresh is not None:
            own = set(vars(fresh))
            odd = sorted(k for k in attrs if k not in own and not _is_state(k))
            if odd:
                raise FitStateError(
                    f"cannot store {where}: attribute(s) {', '.join(odd)} are neither parameters nor "
                    f"fitted state; name fitted state with a trailing underscore (scikit-learn style)")
        state = {k: v for k, v in attrs.items() if _is_state(k)}
        return {k: self.value(v, f"{where}.{k}") for k, v in sorted(state.items())}

    # values ---------------------------------------------------------------------------
    def value(self, v, where: str):
        t = type(v)
        if v is None or t in (bool, int, str):
            return v
        if t is float:
            return v if math.isfinite(v) else {"$float": repr(v)}
        if isinstance(v, np.ndarray) and t is np.ndarray:
            return {"$array": self._array(v, where)}
        if isinstance(v, np.generic):
            return {"$scalar": self._array(np.asarray(v), where)}
        if t is list:
            return [self.value(x, f"{where}[{i}]") for i, x in enumerate(v)]
        if t is tuple:
            return {"$tuple": [self.value(x, f"{where}[{i}]") for i, x in enumerate(v)]}
        if t is dict:
            if all(type(k) is str and not k.startswith("$") for k in v):
                return {k: self.value(x, f"{where}[{k!r}]") for k, x in v.items()}
            return {"$dict": [[self.value(k, f"{where} key {k!r}"), self.value(x, f"{where}[{k!r}]")]
                              for k, x in v.items()]}
        if isinstance(v, Method):
            return {"$model": self.method(v, where)}
        if isinstance(v, str):  # a str subclass such as torch's version string: its text
            return str(v)
        torch = _torch()
        if torch is not None and isinstance(v, torch.Tensor):
            return self._tensor(v, where)
        if torch is not None and isinstance(v, torch.nn.Module):
            return self._module(v, where)
        plain = _plain_name(v)
        if plain is not None:
            return {"$object": plain, "attrs": self.value(dict(vars(v)), f"{where} ({plain})")}
        raise FitStateError(
            f"cannot store {where}: a {_qualname(t)} is not plain data (the fit serializer knows "
            f"JSON values, tuples, dicts, numpy arrays, torch tensors and modules, methods, and "
            f"{', '.join(PLAIN_OBJECTS)})")

    def _tensor(self, t, where: str) -> Dict[str, Any]:
        torch = _torch()
        if t.layout != torch.strided or t.is_quantized:
            raise FitStateError(f"cannot store {where}: a {t.layout} tensor (dense tensors only)")
        dense = t.detach().cpu().resolve_conj().resolve_neg()
        raw = False
        try:
            a = dense.numpy()
        except TypeError:  # a dtype numpy lacks (bfloat16, float8): keep its bits
            views = {1: torch.uint8, 2: torch.int16, 4: torch.int32, 8: torch.int64}
            if dense.element_size() not in views:
                raise FitStateError(f"cannot store {where}: tensors of dtype {dense.dtype}") from None
            a, raw = dense.view(views[dense.element_size()]).numpy(), True
        return {"$tensor": self._array(a, where), "dtype": str(dense.dtype).replace("torch.", ""),
                "raw": raw, "device": str(t.device), "requires_grad": bool(t.requires_grad)}

    def _module(self, mod, where: str) -> Dict[str, Any]:
        cls = type(mod)
        name = _qualname(cls)
        if not cls.__module__.startswith("mocapbench."):
            raise FitStateError(f"cannot store {where}: torch module {name} is not defined in mocapbench "
                                f"(only mocapbench modules are rebuilt from their constructor arguments)")
        args = _module_args(mod, name, where)
        state = dict(mod.state_dict())
        devices = sorted({str(t.device) for t in state.values() if hasattr(t, "device")}) or ["cpu"]
        return {"$module": f"{cls.__module__}:{cls.__qualname__}",
                "args": self.value(args, f"{where} ({name}) constructor arguments"),
                "state": self.value(state, f"{where} ({name}) state_dict"),
                "training": bool(mod.training), "device": devices[0]}


def _is_state(name: str) -> bool:
    return name.endswith("_") and not name.startswith("__")


def _plain_name(v) -> Optional[str]:
    for name in PLAIN_OBJECTS:
        module = name.rsplit(".", 1)[0]
        if module.split(".", 1)[0] in sys.modules and type(v) is _plain_class(name):
            return name
    return None


def _plain_class(name: str):
    module, _, attr = name.rpartition(".")
    return getattr(importlib.import_module(module), attr)


def _module_args(mod, name: str, where: str) -> Dict[str, Any]:
    try:
        known = MODULE_ARGS.get(name, lambda m: {})(mod)
    except (AttributeError, IndexError, TypeError) as exc:
        raise FitStateError(f"cannot store {where}: the constructor arguments of torch module {name} "
                            f"cannot be read ({exc}); fitstate.MODULE_ARGS is out of date") from None
    args = {}
    for p in list(inspect.signature(type(mod).__init__).parameters.values())[1:]:
        if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            raise FitStateError(f"cannot store {where}: torch module {name} takes *args/**kwargs, "
                                f"so its constructor arguments cannot be recorded")
        if p.name in known:
            args[p.name] = known[p.name]
        elif p.name in vars(mod):
            args[p.name] = vars(mod)[p.name]
        else:
            raise FitStateError(f"cannot store {where}: torch module {name} does not keep its constructor "
                                f"argument {p.name!r} as an attribute (add it to fitstate.MODULE_ARGS)")
    return args


def registry_name(m) -> str:
    """The registered name that rebuilds method ``m`` from its parameters: one whose factory
    is ``m``'s class (or function), preferring the one whose bound defaults differ least
    from ``m``'s parameters. :class:`FitStateError` when none is registered."""
    params = m.get_params()
    hits = []
    for name in METHODS.list():
        f = METHODS.get(name)
        inner, args, keywords = (f.func, f.args, f.keywords) if isinstance(f, functools.partial) else (f, (), {})
        if isinstance(m, FunctionMethod):
            match = inner is FunctionMethod and args[:1] == (m.func,)
        else:
            match = inner is type(m) and not args
        if match:
            hits.append((sum(k not in params or not _same(params[k], v) for k, v in keywords.items()), name))
    if not hits:
        what = m.func.__qualname__ if isinstance(m, FunctionMethod) else type(m).__qualname__
        raise FitStateError(f"cannot store a fitted {what}: no registered method builds it")
    return min(hits)[1]


def _same(a, b) -> bool:
    try:
        return bool(a == b)
    except (TypeError, ValueError):  # arrays and other values without one truth value
        return a is b


def _rebuildable(m, where: str):
    name = registry_name(m)
    try:
        fresh = create_method(name, **m.get_params())
    except MocapbenchError as exc:
        raise FitStateError(f"cannot store {where}: {name!r} cannot be rebuilt from its parameters ({exc})") from None
    same = type(fresh) is type(m)
    if same and isinstance(m, FunctionMethod):
        same = fresh.func is m.func and fresh.causal == m.causal
    if not same:
        raise FitStateError(f"cannot store {where}: {name!r} rebuilt from its parameters is a "
                            f"{type(fresh).__qualname__}, not a {type(m).__qualname__}")
    return name, fresh


# -- reading ------------------------------------------------------------------------------
def loads(data: bytes, source: str = "fit") -> Any:
    """The method written by :func:`dumps`; :class:`FitStateError` naming ``source`` when the
    bytes are not such an archive (also when it holds pickled objects: they are never loaded)."""
    try:
        arrays = _read_arrays(data, source)
        if _DESCRIPTION not in arrays:
            raise FitStateError(f"{source}: not a mocapbench fit (no {_DESCRIPTION} member)")
        description = json.loads(arrays.pop(_DESCRIPTION).tobytes().decode("utf-8"))
        if not isinstance(description, dict) or description.get("format") != FORMAT:
            raise FitStateError(f"{source}: not a mocapbench fit (no {FORMAT!r} header)")
        if description.get("version") != VERSION:
            raise FitStateError(f"{source}: fit format version {description.get('version')!r}; "
                                f"this mocapbench reads {VERSION}")
        return _Decoder(arrays, source).method(description["model"])
    except (FitStateError, MissingDependencyError):  # no torch here: the entry may be sound
        raise
    except MocapbenchError as exc:
        raise FitStateError(f"{source}: cannot rebuild the stored method ({exc})") from None
    except (ValueError, KeyError, TypeError, AttributeError, IndexError, OSError, EOFError, ImportError,
            zipfile.BadZipFile, UnicodeDecodeError, RuntimeError) as exc:
        raise FitStateError(f"{source}: not a readable fit ({type(exc).__name__}: {exc})") from None


def _read_arrays(data, source: str) -> Dict[str, np.ndarray]:
    """The arrays of an uncompressed ``.npz``, read with ``allow_pickle=False``, each header
    checked against the bytes its member really holds before anything is allocated."""
    arrays = {}
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        for info in zf.infolist():
            name = info.filename
            if not name.endswith(".npy") or info.compress_type != zipfile.ZIP_STORED:
                raise FitStateError(f"{source}: unexpected archive member {name!r} (stored .npy files only)")
            with zf.open(info) as fh:
                version = np.lib.format.read_magic(fh)
                read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                               else np.lib.format.read_array_header_2_0)
                shape, _, dtype = read_header(fh)
                if dtype.hasobject:
                    raise FitStateError(f"{source}: {name} holds Python objects, which are never loaded")
                if math.prod(shape) * dtype.itemsize > info.file_size:
                    raise FitStateError(f"{source}: {name} claims {shape} {dtype}, more than its "
                                        f"{info.file_size} bytes")
            with zf.open(info) as fh:
                arrays[name[:-4]] = np.lib.format.read_array(fh, allow_pickle=False)
    return arrays


class _Decoder:
    def __init__(self, arrays: Dict[str, np.ndarray], source: str):
        self.arrays, self.source = arrays, source

    def method(self, rec):
        if not isinstance(rec, dict):
            raise FitStateError(f"{self.source}: a method record must be an object, got {type(rec).__name__}")
        if "$chain" in rec:
            m = Chain([self.method(s) for s in rec["stages"]], name=str(rec["$chain"]))
        else:
            name = rec["$method"]
            if not isinstance(name, str):
                raise FitStateError(f"{self.source}: a method name must be a string")
            params = self.value(rec["params"])
            if not isinstance(params, dict):
                raise FitStateError(f"{self.source}: the parameters of {name!r} must be an object")
            m = create_method(name, **params)
        state = rec["state"]
        if not isinstance(state, dict):
            raise FitStateError(f"{self.source}: the fitted state must be an object")
        for key, value in state.items():
            if not _is_state(key):
                raise FitStateError(f"{self.source}: {key!r} is not a fitted-state name (trailing _)")
            setattr(m, key, self.value(value))
        return m

    def _array(self, key) -> np.ndarray:
        if not isinstance(key, str) or key not in self.arrays:
            raise FitStateError(f"{self.source}: the archive has no array {key!r}")
        return self.arrays[key]

    def value(self, v):
        if v is None or type(v) in (bool, int, float, str):
            return v
        if type(v) is list:
            return [self.value(x) for x in v]
        if type(v) is not dict:
            raise FitStateError(f"{self.source}: unexpected JSON value of type {type(v).__name__}")
        tags = [k for k in v if k.startswith("$")]
        if not tags:
            return {k: self.value(x) for k, x in v.items()}
        tag = tags[0]
        if tag == "$float":
            if v[tag] not in ("nan", "inf", "-inf"):
                raise FitStateError(f"{self.source}: bad float {v[tag]!r}")
            return float(v[tag])
        if tag == "$tuple":
            return tuple(self.value(x) for x in v[tag])
        if tag == "$dict":
            return {_hashable(self.value(k)): self.value(x) for k, x in v[tag]}
        if tag == "$array":
            return self._array(v[tag])
        if tag == "$scalar":
            a = self._array(v[tag])
            if a.ndim != 0:
                raise FitStateError(f"{self.source}: a scalar must be a 0-d array")
            return a[()]
        if tag == "$model":
            return self.method(v[tag])
        if tag == "$tensor":
            return self._tensor(v)
        if tag == "$module":
            return self._module(v)
        if tag == "$object":
            return self._object(v)
        raise FitStateError(f"{self.source}: unknown tag {tag!r}")

    def _tensor(self, rec):
        torch = require("torch", purpose="loading a fitted learned method")
        a = self._array(rec["$tensor"])
        dtype = getattr(torch, str(rec["dtype"]), None)
        if not isinstance(dtype, torch.dtype):
            raise FitStateError(f"{self.source}: unknown tensor dtype {rec['dtype']!r}")
        t = torch.from_numpy(a if a.flags.writeable else a.copy())
        t = t.view(dtype) if rec.get("raw") else t
        if t.dtype != dtype:
            raise FitStateError(f"{self.source}: tensor holds {t.dtype}, recorded as {dtype}")
        t = _place(t, rec.get("device"))
        return t.requires_grad_(bool(rec.get("requires_grad")))

    def _module(self, rec):
        torch = require("torch", purpose="loading a fitted learned method")
        module, _, qual = str(rec["$module"]).partition(":")
        if not module.startswith("mocapbench.") or not qual:
            raise FitStateError(f"{self.source}: refusing torch module {rec['$module']!r} "
                                f"(only modules defined in mocapbench are rebuilt)")
        cls = importlib.import_module(module)
        for part in qual.split("."):
            cls = getattr(cls, part)
        if not (inspect.isclass(cls) and issubclass(cls, torch.nn.Module)):
            raise FitStateError(f"{self.source}: {rec['$module']!r} is not a torch module")
        args = self.value(rec["args"])
        state = self.value(rec["state"])
        if not isinstance(args, dict) or not isinstance(state, dict):
            raise FitStateError(f"{self.source}: a torch module needs argument and state objects")
        mod = _built_on_meta(torch, cls, args, state)
        if mod is None:  # a constructor that needs real tensors: build, then copy the weights in
            with torch.random.fork_rng(devices=[]):  # the throwaway initial weights touch no global RNG
                mod = cls(**args)
            own = mod.state_dict()
            bad = sorted(k for k, t in state.items() if k in own and getattr(t, "dtype", None) != own[k].dtype)
            if bad:
                raise FitStateError(f"{self.source}: {qual} state {bad[0]} has another dtype than the rebuilt module")
            mod.load_state_dict(state, strict=True)
        mod.train(bool(rec.get("training")))
        return _place(mod, rec.get("device"))

    def _object(self, rec):
        name = rec["$object"]
        if name not in PLAIN_OBJECTS:
            raise FitStateError(f"{self.source}: refusing object of class {name!r} "
                                f"(known: {', '.join(PLAIN_OBJECTS)})")
        attrs = self.value(rec["attrs"])
        if not isinstance(attrs, dict) or not all(isinstance(k, str) for k in attrs):
            raise FitStateError(f"{self.source}: the attributes of a {name} must be an object")
        cls = _plain_class(name)
        obj = cls.__new__(cls)
        obj.__dict__.update(attrs)
        return obj


def _built_on_meta(torch, cls, args, state):
    """The module built without initialising weights (on the ``meta`` device) and given the
    stored tensors themselves; None when its constructor cannot run there or a tensor the
    state does not hold is left without data."""
    try:
        with torch.device("meta"):
            mod = cls(**args)
        mod.load_state_dict(state, strict=True, assign=True)
    except (RuntimeError, NotImplementedError, TypeError, ValueError):
        return None
    tensors = itertools.chain(mod.parameters(), mod.buffers())
    return None if any(t.is_meta for t in tensors) else mod


def _hashable(key):
    if isinstance(key, (list, dict, np.ndarray)):
        raise FitStateError("a dict key must be a scalar, string or tuple")
    return key


def _place(obj, device: Optional[str]):
    """``obj`` moved to the device it was saved from when that device is present here."""
    if not device or device == "cpu":
        return obj
    try:
        return obj.to(device)
    except (RuntimeError, AssertionError, ValueError):  # no such device on this machine
        return obj
