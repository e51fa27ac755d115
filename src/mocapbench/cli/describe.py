"""``mocapbench describe NAME``: what a method, metric, noise model or data set is and takes."""

from __future__ import annotations

from mocapbench import describe as d

from ._common import print_json


def run(args) -> int:
    kinds = [args.kind] if args.kind else d.find(args.name)
    if args.kind and args.name not in d.registry_for(args.kind) and "+" not in args.name:
        d.registry_for(args.kind).get(args.name)  # raises, with "did you mean"
    if not kinds:
        raise d.unknown(args.name)
    names = args.name.split("+") if "+" in args.name else [args.name]
    pages = [d.describe(kind, n) for kind in kinds for n in names]
    if args.json:
        print_json(pages[0] if len(pages) == 1 else pages)
        return 0
    if len(names) > 1:
        print(f"{args.name}: a chain; each stage refines the previous one's output "
              f"(-p STAGE.KEY=VALUE sets one stage)\n")
    print("\n\n".join(d.format_text(p, full=args.full) for p in pages))
    return 0


def register(sub) -> None:
    p = sub.add_parser("describe", help="what a method, metric, noise model or data set does and takes",
                       description="Print the summary, parameters (defaults, types, units, tuning), "
                                   "causal/offline, references and source of NAME (a chain a+b "
                                   "describes each stage).")
    p.add_argument("name", metavar="NAME", help="a registered name ('mocapbench list methods')")
    p.add_argument("--kind", choices=["methods", "metrics", "noise", "datasets"],
                   help="where to look when a name is in several registries")
    p.add_argument("--full", action="store_true", help="also print the whole docstring (what it is good and bad at)")
    p.add_argument("--json", action="store_true", help="print the description as JSON")
    p.set_defaults(func=run)
