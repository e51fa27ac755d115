"""Where a leaderboard run's time went, from its results file.

For each method: the tuning or training time of its fits (each fit counted once, by its cache
key, as ``fit_seconds`` records it) and the method's own time while scoring (each cell's
frames over the frames/s measured while it was scored). What neither covers (the noise, the
metrics, the plots, the timing pass, the workers' start) is the run's wall or CPU time less
these. Run on the ``results.jsonl`` of a run from an empty cache (a cell taken from the cache
records the fit of the run that computed it)::

    python bench/leaderboard_time.py /tmp/classical/results.jsonl
"""

from __future__ import annotations

import argparse
from collections import defaultdict

from mocapbench.results import load_results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", help="a leaderboard run's results.jsonl")
    opts = parser.parse_args()
    records = load_results(opts.results).records
    fits: dict = {}
    scoring: dict = defaultdict(float)
    for r in records:
        if r.fit_key is not None and r.fit_seconds is not None:
            fits[r.fit_key] = (r.method, r.fit_seconds)
        if r.frames and r.fps:
            scoring[r.method] += r.frames / r.fps
    tuning: dict = defaultdict(float)
    for method, seconds in fits.values():
        tuning[method] += seconds
    print(f"{len(records)} cells, {len(fits)} fits: tuning {sum(tuning.values()):,.0f} s, "
          f"the methods while scoring {sum(scoring.values()):,.0f} s")
    print(f"{'method':24s} {'tuning s':>9s} {'scoring s':>10s}")
    for method in sorted(set(tuning) | set(scoring), key=lambda m: -(tuning[m] + scoring[m])):
        print(f"{method:24s} {tuning[method]:9.0f} {scoring[method]:10.0f}")


if __name__ == "__main__":
    main()
