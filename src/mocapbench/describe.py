"""What a registered method, metric, noise model or data set is, from its own code: the
docstring's summary, its parameters (default, type, unit, tuning candidates), causal or
offline, units, references and where it is defined. Behind ``mocapbench describe`` and
``mocapbench list -v``."""

from __future__ import annotations

import functools
import importlib
import inspect
import re
from typing import Any, Dict, List, Optional, Tuple

from mocapbench.noise.severity import LEVELS, SEVERITIES
from mocapbench.registry import RegistryError

#: kind -> (module, registry attribute), in the order names are searched.
KINDS: Dict[str, Tuple[str, str]] = {
    "methods": ("mocapbench.methods", "METHODS"),
    "metrics": ("mocapbench.metrics", "METRICS"),
    "noise": ("mocapbench.noise", "NOISE"),
    "datasets": ("mocapbench.datasets.registry", "DATASETS"),
}
_SINGULAR = {"methods": "method", "metrics": "metric", "noise": "noise model", "datasets": "data set"}
#: Arguments of a plain denoising function that are its call, not its parameters.
_CALL_ARGS = ("noisy", "mask", "skeleton", "fps")
_UNIT_WORDS = ("hz", "metres", "meters", "m", "m/s", "seconds", "s", "frames", "square metres", "degrees", "mm", "cm")
_REF_RE = re.compile(r"\(([^()]*\b(?:19|20)\d\d\b[^()]*)\)")
_AUTHOR_RE = re.compile(r"([A-Z][A-Za-z-]+ (?:et al\.|and [A-Z][A-Za-z-]+)) \(([^()]*\b(?:19|20)\d\d\b[^()]*)\)")
_URL_RE = re.compile(r"https?://[^\s)>`]+")


def registry_for(kind: str):
    module, attr = KINDS[kind]
    return getattr(importlib.import_module(module), attr)


# -- text helpers ---------------------------------------------------------------
def summary(doc: Optional[str]) -> str:
    """The docstring's first paragraph on one line (reST markup ``code`` kept plain)."""
    text = inspect.cleandoc(doc or "")
    first = text.split("\n\n", 1)[0]
    return " ".join(first.replace("``", "").split())


def one_line(doc: Optional[str], width: int = 100) -> str:
    """The first sentence of :func:`summary`, cut to ``width`` characters."""
    text = summary(doc)
    m = re.search(r"(?<=[a-z0-9)\]])\.(\s|$)", text)
    line = text[: m.start() + 1] if m else text
    return line if len(line) <= width else line[: width - 1].rstrip() + "…"


def references(*docs: Optional[str]) -> List[str]:
    """Citations in the docstrings, in order and unique: ``Author et al. (venue year)``,
    parenthesised author-year text (``(Casiez et al., CHI 2012)``) and URLs."""
    out: List[str] = []
    for doc in docs:
        text = " ".join((doc or "").replace("``", "").split())
        hits = [f"{a} ({y})" for a, y in _AUTHOR_RE.findall(text)]
        hits += [h for h in _REF_RE.findall(text) if re.search(r"et al|[A-Z][a-z]+,", h)]
        hits += _URL_RE.findall(text)
        for hit in hits:
            hit = hit.strip()
            if not any(hit in seen or _core(hit) == _core(seen) for seen in out):
                out = [seen for seen in out if seen not in hit]
                out.append(hit)
    return out


def _core(ref: str) -> str:
    return re.sub(r"[^a-z0-9]", "", ref.lower())


def param_unit(doc: Optional[str], name: str) -> Optional[str]:
    """A unit the docstring gives right after ``name`` (``scale`` (metres)), if any."""
    text = " ".join((doc or "").split())
    m = re.search(rf"``{re.escape(name)}``\s*\(([^()]{{1,40}})\)", text)
    if not m:
        return None
    unit = m.group(1).split(";")[0].split(",")[0].strip()
    return unit if unit.lower() in _UNIT_WORDS else None


# -- introspection --------------------------------------------------------------
def _target(factory) -> Tuple[Any, Dict[str, Any]]:
    """(the class or function behind a registry entry, keywords bound by the registration)."""
    bound: Dict[str, Any] = {}
    while isinstance(factory, functools.partial):
        bound = {**factory.keywords, **bound}
        if getattr(factory.func, "__name__", "") == "FunctionMethod" and factory.args:
            return factory.args[0], bound  # a plain function registered as a method
        factory = factory.func
    return factory, bound


def _plain(value: Any) -> Any:
    """A default as JSON can hold it (tuples as lists; anything exotic as its repr)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    return repr(value)


def _type_name(annotation, default) -> str:
    if annotation is not inspect.Parameter.empty:
        return annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    if default is inspect.Parameter.empty or default is None:
        return ""
    return type(default).__name__


def parameters(target, bound: Dict[str, Any], doc: str = "") -> List[Dict[str, Any]]:
    """One dict per parameter: name, default (the registration's binding wins), type, unit,
    and ``search``/``untuned`` from ``search_space``/``param_defaults`` when the class has them."""
    func = target.__init__ if inspect.isclass(target) else target
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return []
    space = getattr(target, "search_space", None) or {}
    untuned = getattr(target, "param_defaults", None) or {}
    out = []
    for p in sig.parameters.values():
        if p.name == "self" or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            continue
        if not inspect.isclass(target) and p.name in _CALL_ARGS:
            continue
        default = bound.get(p.name, p.default)
        row: Dict[str, Any] = {"name": p.name,
                               "default": None if default is inspect.Parameter.empty else _plain(default),
                               "required": default is inspect.Parameter.empty,
                               "type": _type_name(p.annotation, default)}
        unit = param_unit(doc, p.name)
        if unit:
            row["unit"] = unit
        if p.name in space:
            row["search"] = _plain(list(space[p.name]))
        if p.name in untuned:
            row["untuned"] = _plain(untuned[p.name])
        out.append(row)
    return out


def _source(target) -> str:
    module = getattr(target, "__module__", "?")
    return f"{module}.{getattr(target, '__qualname__', getattr(target, '__name__', '?'))}"


def describe(kind: str, name: str) -> Dict[str, Any]:
    """Everything :func:`format_text` prints about one registered ``name`` of ``kind``."""
    reg = registry_for(kind)
    factory = reg.get(name)
    meta = reg.meta(name)
    target, bound = _target(factory)
    doc = inspect.getdoc(target) or ""
    module_doc = inspect.getdoc(inspect.getmodule(target)) or ""
    info: Dict[str, Any] = {"kind": _SINGULAR[kind], "name": name, "summary": summary(meta.get("doc") or doc)
                            if kind == "metrics" else summary(doc), "source": _source(target)}
    if kind == "metrics":
        info.update(better=meta.get("better"), unit=meta.get("unit"), needs=list(meta.get("needs", ())))
        info["summary"] = summary(doc) or meta.get("doc", "")
        info["parameters"] = [p for p in parameters(target, {}, doc) if p["name"] not in ("y_true", "y_pred")
                              and p["name"] not in info["needs"]]
    else:
        info["parameters"] = parameters(target, bound, doc + "\n" + module_doc)
    if kind == "methods":
        info["causal"] = bool(meta.get("causal"))
        info["needs_fit"] = bool(getattr(target, "needs_fit", False))
        info["trainable"] = bool(getattr(target, "trainable", False))
        info["units"] = "positions in metres (benchmark representation)"
    elif kind == "noise":
        info["units"] = "metres and seconds (never frames)"
        if name in SEVERITIES:
            info["severities"] = {str(level): params for level, params in zip(LEVELS, SEVERITIES[name])}
    elif kind == "datasets":
        info["units"] = "clips in metres, Y up"
    # A module holds several entries, so its citations are an entry's only where it defers to it.
    defers = "see the module docstring" in summary(doc)
    if defers:
        info["summary"] = summary(module_doc)
    info["references"] = references(doc, module_doc if defers else "")
    info["doc"] = doc
    return info


def find(name: str) -> List[str]:
    """The kinds that have a ``name`` (a chain ``a+b`` is a method when every stage is)."""
    if "+" in name:
        reg = registry_for("methods")
        return ["methods"] if all(stage in reg for stage in name.split("+")) else []
    return [kind for kind in KINDS if name in registry_for(kind)]


def unknown(name: str) -> RegistryError:
    """The error for a name no registry has, with the closest names of every kind."""
    hints = []
    for kind in KINDS:
        for close in registry_for(kind).suggestions(name.split("+")[-1] if "+" in name else name):
            hints.append(f"{close} ({_SINGULAR[kind]})")
    hint = f"; did you mean {', '.join(hints[:4])}?" if hints else ""
    return RegistryError(f"unknown name {name!r}{hint} (see 'mocapbench list methods|metrics|noise|datasets')")


def one_liner(kind: str, name: str) -> str:
    """The description ``list -v`` prints beside a name."""
    reg = registry_for(kind)
    meta = reg.meta(name)
    if meta.get("doc"):
        return one_line(meta["doc"])
    target, _ = _target(reg.get(name))
    doc = inspect.getdoc(target) or ""
    if "see the module docstring" in summary(doc):
        doc = inspect.getdoc(inspect.getmodule(target)) or doc
    return one_line(doc)


# -- text -----------------------------------------------------------------------
def _value(v: Any) -> str:
    return "None" if v is None else repr(v)


def format_text(info: Dict[str, Any], full: bool = False) -> str:
    """The human-readable page of :func:`describe`; ``full`` adds the whole docstring."""
    head = f"{info['name']}  ({info['kind']}"
    if "causal" in info:
        head += ", causal: uses no future frames" if info["causal"] else ", offline: uses the whole clip"
    head += ")"
    lines = [head, "", info["summary"] or "(no description)", ""]
    if info["kind"] == "metric":
        arrow = {"lower": "lower is better", "higher": "higher is better", "one": "closest to 1 is best",
                 "zero": "closest to 0 is best"}
        lines.append(f"unit: {info['unit'] or '-'}; {arrow.get(info['better'], info['better'])}")
        if info["needs"]:
            lines.append(f"needs from the skeleton: {', '.join(info['needs'])}")
    if info.get("units"):
        lines.append(f"units: {info['units']}")
    if info["kind"] == "method":
        extra = [w for w, on in (("fits on training clips", info["needs_fit"]),
                                 ("trains a model", info["trainable"])) if on]
        if extra:
            lines.append("learning: " + ", ".join(extra))
    params = info["parameters"]
    if params:
        lines += ["", "parameters:"]
        width = max(len(p["name"]) for p in params)
        for p in params:
            text = f"  {p['name']:<{width}}  " + ("(required)" if p["required"] else f"= {_value(p['default'])}")
            kind = ", ".join(x for x in (p["type"], p.get("unit")) if x)
            if kind:
                text += f"  [{kind}]"
            if "search" in p:
                text += f"  tuned over {p['search']}"
            if "untuned" in p:
                text += f", else {_value(p['untuned'])}"
            lines.append(text)
    if info.get("severities"):
        lines += ["", f"severities (use as {info['name']}@LEVEL; {info['name']}@0 is clean input):"]
        for level, p in info["severities"].items():
            lines.append(f"  {level}: " + ", ".join(f"{k}={v}" for k, v in p.items()))
    if info["references"]:
        lines += ["", "references:"] + [f"  - {r}" for r in info["references"]]
    if full and info.get("doc"):
        lines += ["", "documentation:", ""] + ["  " + line if line else "" for line in info["doc"].splitlines()]
    lines += ["", f"source: {info['source']}"]
    if info["kind"] == "method":
        lines.append(f"use: mocapbench denoise IN.bvh -m {info['name']} -p KEY=VALUE -o OUT.bvh")
    return "\n".join(lines)
