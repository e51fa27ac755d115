"""How far two leaderboard runs of the same configuration differ, row by row.

For each row label: the cells the two runs share, how many metric values are the same to the
bit, the largest relative change among values of magnitude at least ``--floor`` (a value near
zero, such as a lag of a thousandth of a frame, moves relatively a lot on rounding alone), the
largest absolute change of any value (and the metric of each), and whether the tuner chose
the same settings in every cell ("-" where a file does not say: a summary keeps no tuning).
Run on the ``results.jsonl`` of a run before a change and one after it::

    python bench/results_change.py before/results.jsonl after/results.jsonl
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict

from mocapbench.results import load_results


def _key(r):
    # The blind and oracle rows have one fit per condition; a cross row's fit noise tells its cells apart.
    return (r.protocol, r.dataset, r.noise, r.label, r.seed, r.fit_noise if r.protocol == "cross" else None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("before", help="results.jsonl of the first run")
    parser.add_argument("after", help="results.jsonl of the second run")
    parser.add_argument("--floor", type=float, default=1e-3, help="smallest magnitude a relative change is taken of")
    opts = parser.parse_args()
    before = {_key(r): r for r in load_results(opts.before).records}
    rows = defaultdict(lambda: {"cells": 0, "values": 0, "equal": 0, "rel": 0.0, "rel_of": "", "abs": 0.0,
                                "abs_of": "", "tuned": True, "known": True})
    missing = 0
    for r in load_results(opts.after).records:
        old = before.get(_key(r))
        if old is None:
            missing += 1
            continue
        row = rows[r.label]
        row["cells"] += 1
        if old.tuned is None or r.tuned is None:
            row["known"] = False
        else:
            row["tuned"] &= old.tuned == r.tuned
        for name, value in r.metrics.items():
            was = old.metrics.get(name)
            if was is None:
                continue
            row["values"] += 1
            if was == value or (math.isnan(was) and math.isnan(value)):
                row["equal"] += 1
                continue
            change = abs(value - was)
            if change > row["abs"]:
                row["abs"], row["abs_of"] = change, name
            if abs(was) >= opts.floor and change / abs(was) > row["rel"]:
                row["rel"], row["rel_of"] = change / abs(was), name
    print(f"{sum(r['cells'] for r in rows.values())} cells in both runs ({missing} of the second only); "
          f"relative changes of values of magnitude {opts.floor:g} or more")
    print(f"{'row':26s} {'cells':>6s} {'equal bits':>11s} {'largest rel.':>26s} {'largest abs.':>26s}  tuned alike")
    for label, row in sorted(rows.items(), key=lambda kv: -kv[1]["rel"]):
        tuned = "yes" if row["tuned"] and row["known"] else ("NO" if not row["tuned"] else "-")
        print(f"{label:26s} {row['cells']:6d} {row['equal'] / max(row['values'], 1):10.1%} "
              f"{row['rel']:13.2e} {row['rel_of']:>12s} {row['abs']:13.2e} {row['abs_of']:>12s}  {tuned}")


if __name__ == "__main__":
    main()
