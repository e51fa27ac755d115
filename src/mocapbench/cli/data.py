"""``mocapbench data list`` and ``mocapbench data fetch NAME``."""

from __future__ import annotations

from pathlib import Path

from mocapbench import datafetch
from mocapbench.config import cache_dir, data_dir


def _dest(args) -> Path:
    if args.dest:
        return Path(args.dest).expanduser()
    return data_dir() or cache_dir() / "data"


def run_list(args) -> int:
    catalog = datafetch.load_catalog(args.catalog)
    dest = _dest(args)
    print(f"data folder: {dest}")
    for name, e in sorted(catalog.items()):
        s = datafetch.status(name, dest, catalog, verify=args.verify)
        state = ("present" if s["present"] == s["files"] else
                 f"{s['present']}/{s['files']} files" + (f", {s['partial']} partial" if s["partial"] else "")
                 + (f", {s['bad']} damaged" if s["bad"] else ""))
        size = sum(f["size"] for f in e["files"]) / 1e6
        print(f"{name:20s} {state:24s} {size:8.1f} MB  {e['licence']}  {e['title']}")
    return 0


def run_fetch(args) -> int:
    catalog = datafetch.load_catalog(args.catalog)
    dest = _dest(args)
    datafetch.fetch(args.name, dest, catalog, base_url=args.base_url, progress=not args.no_progress)
    print(f"use it with: MOCAPBENCH_DATA={dest} (or --data-dir {dest})")
    return 0


def register(sub) -> None:
    p = sub.add_parser("data", help="list and fetch known public data sets",
                       description="Known public data sets: list what is known and present, or fetch one "
                                   "(verified against checksums kept in the repo, resumable).")
    dsub = p.add_subparsers(dest="data_command", metavar="ACTION")
    dsub.required = True
    for name, helptext, func in (("list", "what is known and what is present", run_list),
                                 ("fetch", "download a data set into the data folder", run_fetch)):
        q = dsub.add_parser(name, help=helptext, description=helptext)
        if name == "fetch":
            q.add_argument("name", help="data set name (see `mocapbench data list`)")
            q.add_argument("--base-url", help="fetch from this mirror instead of the catalog's address")
            q.add_argument("--no-progress", action="store_true")
        else:
            q.add_argument("--verify", action="store_true", help="check every present file's checksum")
        q.add_argument("--dest", help="data folder (default: $MOCAPBENCH_DATA, else the cache's data/)")
        q.add_argument("--catalog", help="a catalog JSON other than the built-in one")
        q.set_defaults(func=func)
