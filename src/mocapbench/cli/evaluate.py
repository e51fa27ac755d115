"""``mocapbench evaluate``: fit one method, score it on a test split, print a table of every
metric with its unit and a 95 % interval over clips (``--json``: the JSON of ``score``)."""

from __future__ import annotations

from mocapbench.errors import MocapbenchError
from mocapbench.units import dataset_options

from ._common import (MAX_SEEDS, WHY_SEEDS, add_data_option, add_param_option, apply_data_option, count, parse_params,
                      print_json)
from ._evaluation_view import format_table, run_evaluation


def run(args) -> int:
    apply_data_option(args)
    params = parse_params(args.param)
    method = args.method
    if args.checkpoint:
        # A method that can load trained weights takes them as its `checkpoint` parameter
        # and skips training in fit; the checkpoint names the method when --method is left out.
        from mocapbench.methods._checkpoint import resolve_checkpoint  # imports torch (the learned extra)

        method, params = resolve_checkpoint(args.checkpoint, method, params)
    elif not method:
        raise MocapbenchError("evaluate needs --method NAME, or --checkpoint CKPT (which names its own)")
    options = dataset_options(args.units, args.dataset, args.train_dataset)
    result = run_evaluation(
        method, args.dataset, noise=args.noise, seeds=range(args.seeds),
        params=params, train_dataset=args.train_dataset,
        limit=args.limit, dataset_options=options, progress=False if args.no_progress else None,
    )
    if args.json:
        print_json(result if args.verbose else {"mean": result["mean"], "clips": result["clips"]})
    else:
        print(format_table(result))
    return 0


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="fit a method and score it on a data set's test split",
                       description="Fit METHOD on the training split (of --train-dataset where given), "
                                   "corrupt the test split with --noise for each seed, denoise, and print "
                                   "a table: each metric's unit, mean over test clips and 95% bootstrap "
                                   "interval over clips; --json prints the JSON of `mocapbench score`.")
    p.add_argument("--method", default=None, help="registered method, or a chain such as kalman+ik "
                   "(default with --checkpoint: the method the checkpoint was trained as)")
    add_param_option(p)
    p.add_argument("--dataset", required=True)
    p.add_argument("--train-dataset", default=None, help="fit on this data set instead (same skeleton)")
    p.add_argument("--noise", default="paper")
    p.add_argument("--seeds", type=count(1, MAX_SEEDS, WHY_SEEDS), default=1, help="number of noise seeds (0..K-1)")
    p.add_argument("--limit", type=count(1), default=None, help="only the first N test clips")
    p.add_argument("--checkpoint", default=None, help="a trained model to use instead of fitting")
    p.add_argument("--units", "--scale", default=None, metavar="U",
                   help="units of a folder data set's files: m, cm, mm, in or metres per file unit "
                        "(default: detected, with a warning); checked against a person's size")
    p.add_argument("--json", action="store_true", help="print JSON (the mean and every clip) instead of the table")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (it shows on a terminal only)")
    p.add_argument("-v", "--verbose", action="store_true", help="with --json: also print method, params, fps")
    add_data_option(p)
    p.set_defaults(func=run)
