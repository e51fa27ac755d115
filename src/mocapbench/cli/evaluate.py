"""``mocapbench evaluate``: fit one method, score it on a test split, print JSON."""

from __future__ import annotations

from mocapbench.errors import MocapbenchError

from ._common import (MAX_SEEDS, WHY_SEEDS, add_data_option, add_param_option, apply_data_option, count, parse_params,
                      print_json)


def run(args) -> int:
    from mocapbench.evaluation import evaluate

    apply_data_option(args)
    params = parse_params(args.param)
    method = args.method
    if args.checkpoint:
        # A method that can load trained weights takes them as its `checkpoint` parameter
        # and skips training in fit; the checkpoint names the method when --method is left out.
        from mocapbench.methods._checkpoint import resolve_checkpoint

        method, params = resolve_checkpoint(args.checkpoint, method, params)
    elif not method:
        raise MocapbenchError("evaluate needs --method NAME, or --checkpoint CKPT (which names its own)")
    result = evaluate(
        method, args.dataset, noise=args.noise, seeds=range(args.seeds),
        params=params, train_dataset=args.train_dataset,
        limit=args.limit,
    )
    print_json(result if args.verbose else {"mean": result["mean"], "clips": result["clips"]})
    return 0


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="fit a method and score it on a data set's test split",
                       description="Fit METHOD on the training split (of --train-dataset where given), "
                                   "corrupt the test split with --noise for each seed, denoise, and print "
                                   "the JSON of `mocapbench score`.")
    p.add_argument("--method", default=None, help="registered method, or a chain such as kalman+ik "
                   "(default with --checkpoint: the method the checkpoint was trained as)")
    add_param_option(p)
    p.add_argument("--dataset", required=True)
    p.add_argument("--train-dataset", default=None, help="fit on this data set instead (same skeleton)")
    p.add_argument("--noise", default="paper")
    p.add_argument("--seeds", type=count(1, MAX_SEEDS, WHY_SEEDS), default=1, help="number of noise seeds (0..K-1)")
    p.add_argument("--limit", type=count(1), default=None, help="only the first N test clips")
    p.add_argument("--checkpoint", default=None, help="a trained model to use instead of fitting")
    p.add_argument("-v", "--verbose", action="store_true", help="also print method, params, fps")
    add_data_option(p)
    p.set_defaults(func=run)
