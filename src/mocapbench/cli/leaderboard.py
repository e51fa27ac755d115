"""``mocapbench leaderboard``: run, cache, tabulate and plot; ``mocapbench check``: the gate."""

from __future__ import annotations

import shlex
from dataclasses import replace
from pathlib import Path

from mocapbench import gate, leaderboard, tables
from mocapbench import io as outio
from mocapbench.config import cache_dir
from mocapbench.datasets.registry import DATASETS
from mocapbench.errors import MocapbenchError
from mocapbench.executors import make_executor
from mocapbench.headline import headline
from mocapbench.leaderboard import Config
from mocapbench.leaderboard_plots import make_plots
from mocapbench.results import Results, label_of, load_results, write_results
from mocapbench.units import dataset_options

from ._common import MAX_SEEDS, MAX_WORKERS, WHY_SEEDS, WHY_WORKERS, add_data_option, apply_data_option, count

QUICK = Path(__file__).resolve().parent.parent / "quick.toml"


def _config(args):
    cfg = Config.from_toml(args.config or QUICK) if (args.config or args.quick) else Config()
    for field in ("datasets", "noise", "methods", "exclude"):
        value = getattr(args, field)
        if value:
            setattr(cfg, field, value)
    if args.seeds is not None:
        cfg.seeds = args.seeds
    if args.units is not None:
        # Every folder data set of the run reads its files in that unit (checked on each).
        folders = [d for d in cfg.datasets + ([cfg.train_dataset] if cfg.train_dataset else [])
                   if d not in DATASETS]
        options = dataset_options(args.units, *folders) if folders else dataset_options(args.units, *cfg.datasets)
        for d in folders:
            cfg.dataset_options[d] = {**cfg.dataset_options.get(d, {}), **options}
    if args.limit is not None:
        cfg.limit = args.limit
    for item in args.checkpoint or []:
        method, sep, path = item.partition("=")
        if not sep or not method or not path:
            raise MocapbenchError(f"--checkpoint takes METHOD=CKPT, got {item!r}")
        cfg.params.setdefault(method, {})["checkpoint"] = path
        if method not in cfg.methods:
            cfg.methods.append(method)
    return cfg


DEFAULT_OUT = "mocapbench-results"


def fresh_folder(base: Path) -> Path:
    """``base``, or the first ``base-N`` (N = 2, 3, ...) that holds no results yet."""
    candidate, n = base, 1
    while (candidate / "results.jsonl").exists() or (candidate / "leaderboard.md").exists():
        n += 1
        candidate = base.with_name(f"{base.name}-{n}")
    return candidate


def _write_text(path: Path, text: str, force: bool) -> None:
    outio.write_atomic(path, text, overwrite=force)


def run_leaderboard(args) -> int:
    apply_data_option(args)
    cfg = _config(args)
    out = Path(args.out) if args.out else fresh_folder(Path(DEFAULT_OUT))
    results_path = out / "results.jsonl"
    md_path = Path(args.markdown) if args.markdown else out / "leaderboard.md"
    # Every output is checked before any work, so a run never fails after an hour on a file.
    for path in ([] if args.render else [results_path]) + [md_path]:
        if path.exists() and not args.force:
            raise MocapbenchError(f"{path} exists; pass --force to replace it (the cache is kept either way), "
                                  "or choose another --out")
    cache = Path(args.cache) if args.cache else cache_dir() / "leaderboard"
    with outio.folder_lock(out):
        if args.render:
            # The table and figures of an earlier run, drawn again by this version's code; the
            # results keep the command that made them.
            results = load_results(args.render)
            results_path = Path(args.render)
        else:
            results = leaderboard.run(cfg, str(cache), executor=args.executor, workers=args.workers,
                                      scheduler=args.scheduler, progress=not args.no_progress)
            results = replace(results, header=replace(results.header, command="mocapbench " + shlex.join(args.argv)))
            write_results(results_path, results, overwrite=True)
        plots = {}
        if not args.no_plots:
            # Figures are drawn on this machine (they are written to ``out``): by local workers
            # for the process executor, here otherwise.
            kind = "process" if args.executor == "process" else "serial"
            with make_executor(kind, workers=args.workers) as ex:
                plots = make_plots(results, cfg, str(cache), out / "plots", relative_to=md_path.parent,
                                   executor=ex, progress=not args.no_progress)
        _write_text(md_path, tables.markdown(results, command=results.header.command, plots=plots), force=True)
    print(headline_summary(results))
    if args.render:
        done = f"{len(results.records)} cells of {results_path} (0 computed); wrote {md_path}"
    else:
        run = results.header.run
        done = (f"{run['cells']} cells ({run['cells_run']} computed, {run['cells'] - run['cells_run']} from cache); "
                f"wrote {results_path}, {md_path}")
    print(done + (f" and {sum(len(v) for v in plots.values())} plots in {out / 'plots'}" if plots else ""))
    return 0


def headline_summary(results: Results) -> str:
    """The blind headline as plain text: mCE per method, causal and offline ranked apart."""
    cfg = results.header.config or {}
    ref = cfg.get("reference") or {}
    if not ref.get("method"):
        return ""
    causal = {r.label: r.causal for r in results.records}
    rows = [h for h in headline(results.records, cfg.get("headline_metric", "wmpjpe"),
                                label_of(ref["method"], ref.get("params")), causal) if h["protocol"] == "blind"]
    if not rows:
        return ""
    lines = [f"blind protocol, mCE % of {label_of(ref['method'], ref.get('params'))} "
             f"(by {cfg.get('headline_metric', 'wmpjpe')}; lower is better):"]
    for dataset in dict.fromkeys(r["dataset"] for r in rows):
        for causal_kind in (True, False):
            grp = sorted([r for r in rows if r["dataset"] == dataset and r["causal"] == causal_kind],
                         key=lambda r: r["mce"])
            if grp:
                lines.append(f"  {dataset}, {'causal' if causal_kind else 'offline'}: "
                             + ", ".join(f"{r['label']} {r['mce']:.1f}" for r in grp))
    return "\n".join(lines)


def run_check(args) -> int:
    results = load_results(args.results)
    baseline_path = Path(args.baseline)
    if args.update:
        write_results(baseline_path, gate.baseline_of(results), overwrite=True)
        print(f"baseline {baseline_path} updated from {args.results}")
        return 0
    if not baseline_path.exists():
        raise MocapbenchError(f"no baseline {baseline_path}; write one from these results with "
                              f"'mocapbench check {args.results} --baseline {baseline_path} --update'")
    rows, failed = gate.compare(results, load_results(baseline_path), rtol=args.rtol, atol=args.atol,
                                two_sided=args.two_sided)
    print(gate.format_rows(rows, only_moved=not args.all))
    print("FAIL: metrics moved beyond tolerance or went missing" if failed else "OK: no regression")
    return 1 if failed else 0


def register(sub) -> None:
    p = sub.add_parser("leaderboard", help="run methods over data sets, noise and seeds; write results, table, plots",
                       description="Fit each method once per training split and noise, score every "
                                   "(protocol, method, data set, condition, seed) on the test split, and write results.jsonl "
                                   "(JSON Lines, one record per line), a Markdown table and PNG plots. Work is cached.")
    p.add_argument("--config", help="TOML file (see bench/leaderboard.toml)")
    p.add_argument("--quick", action="store_true", help="the embedded quick run: synthetic data, classical methods")
    p.add_argument("--methods", nargs="+", help="method names or wildcards (override the config)")
    p.add_argument("--exclude", nargs="+", help="method names or wildcards to leave out")
    p.add_argument("--datasets", nargs="+", help="data sets (override the config)")
    p.add_argument("--noise", nargs="+", help="noise models (override the config)")
    p.add_argument("--seeds", type=count(1, MAX_SEEDS, WHY_SEEDS), help="number of noise seeds")
    p.add_argument("--limit", type=count(1), help="test clips per data set")
    p.add_argument("--units", "--scale", default=None, metavar="U",
                   help="units of the folder data sets' files: m, cm, mm, in or metres per file unit "
                        "(default: detected, with a warning); checked against a person's size")
    p.add_argument("--checkpoint", action="append", metavar="METHOD=CKPT",
                   help="use a trained model for METHOD instead of fitting it (repeatable)")
    p.add_argument("--out", help=f"output folder (default: {DEFAULT_OUT}, or {DEFAULT_OUT}-2, -3, ... "
                                 "when that one holds results: a rerun never fails on old output)")
    p.add_argument("--markdown", help="also write the table to this file (e.g. leaderboard.md)")
    p.add_argument("--cache", help="cache folder (default: $MOCAPBENCH_CACHE or ~/.cache/mocapbench)")
    p.add_argument("--executor", default="process", choices=["process", "dask", "serial"])
    p.add_argument("--workers", type=count(1, MAX_WORKERS, WHY_WORKERS), help="parallel workers (default: CPU count)")
    p.add_argument("--scheduler", help="Dask scheduler address (default: a local cluster on loopback)")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--force", action="store_true", help="replace existing results and table")
    p.add_argument("--render", metavar="RESULTS",
                   help="compute nothing: write the table and plots of this earlier run's results.jsonl "
                        "(with the same --config, the cache for figures 8 and 9) by this version's code")
    add_data_option(p)
    p.set_defaults(func=run_leaderboard)

    c = sub.add_parser("check", help="regression gate: fail when metrics got worse than a baseline",
                       description="Exit 1 when any method's metric is worse than BASELINE beyond the "
                                   "tolerance, or a method or metric went missing; print what moved.")
    c.add_argument("results", help="results.jsonl of a run")
    c.add_argument("--baseline", required=True, help="baseline results (written by --update)")
    c.add_argument("--rtol", type=float, default=0.05, help="relative tolerance (default %(default)s)")
    c.add_argument("--atol", type=float, default=1e-12, help="absolute tolerance (default %(default)s)")
    c.add_argument("--two-sided", action="store_true", help="fail on any move beyond tolerance, better or worse")
    c.add_argument("--all", action="store_true", help="print unchanged metrics too")
    c.add_argument("--update", action="store_true", help="rewrite the baseline from RESULTS")
    c.set_defaults(func=run_check)
