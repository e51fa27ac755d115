"""``mocapbench list methods|noise|metrics|datasets [PATTERN ...]``."""

from __future__ import annotations

import importlib
import sys

from mocapbench._optional import EXTRAS, available, install_hint
from mocapbench.describe import one_liner

KINDS = {
    "methods": ("mocapbench.methods", "METHODS"),
    "noise": ("mocapbench.noise", "NOISE"),
    "metrics": ("mocapbench.metrics", "METRICS"),
    "datasets": ("mocapbench.datasets.registry", "DATASETS"),
}


def registry_for(kind: str):
    module, attr = KINDS[kind]
    return getattr(importlib.import_module(module), attr)


def _missing_extra(reg, name: str):
    """The extra a method's class needs (its ``extra`` attribute) when that extra's module is
    not installed, else None."""
    factory = reg.get(name)
    extra = getattr(getattr(factory, "func", factory), "extra", None)
    if extra and not all(available(m) for m, e in EXTRAS.items() if e == extra):
        return extra
    return None


def _tag(meta) -> str:
    """``[causal]``/``[offline]`` for a method, ``[unit]`` for a metric."""
    tag = [("causal" if meta["causal"] else "offline")] if "causal" in meta else []
    tag += [meta["unit"]] if meta.get("unit") else []
    return f"[{', '.join(tag)}]" if tag else ""


def run(args) -> int:
    reg = registry_for(args.kind)
    names = reg.list(args.patterns or None)
    width = max((len(n) for n in names), default=0)
    tags = {n: _tag(reg.meta(n)) for n in names} if args.verbose else {}
    tag_width = max((len(t) for t in tags.values()), default=0)
    for name in names:
        missing = _missing_extra(reg, name) if args.kind == "methods" else None
        if missing:  # listed all the same: the note says what makes it run
            print(f"{name:<{width}}  (needs the '{missing}' extra: {install_hint(missing)})")
            continue
        if not args.verbose:
            print(name)
            continue
        print(f"{name:<{width}}  {tags[name]:<{tag_width}}  {one_liner(args.kind, name)}".rstrip())
    if not names and args.patterns:
        hint = reg.suggestions(args.patterns[0])
        print(f"no {args.kind} match {' '.join(args.patterns)}" + (f"; did you mean {', '.join(hint)}?" if hint else ""),
              file=sys.stderr)
    return 0 if names else 1


def register(sub) -> None:
    p = sub.add_parser("list", help="list registered methods, noise models, metrics or data sets",
                       description="List what is registered; patterns are shell wildcards ('gru-*').")
    p.add_argument("kind", choices=sorted(KINDS))
    p.add_argument("patterns", nargs="*", help="wildcard patterns (default: all)")
    p.add_argument("-v", "--verbose", action="store_true", help="show causal/offline (or the unit) and a one-line description; "
                   "'mocapbench describe NAME' tells more")
    p.set_defaults(func=run)
