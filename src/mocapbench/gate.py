"""The regression gate: compare a run's results with a committed baseline.

Values compared are each (protocol, data set, condition, row, metric)'s mean over seeds. A metric is
worse when it moved the wrong way by more than ``rtol`` (relative) plus ``atol``; with
``two_sided`` any move beyond the tolerance fails, so a changed metric definition or a
silently changed method turns the gate red even when the number improved.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Dict, List

import numpy as np

from mocapbench.metrics import METRICS, badness
from mocapbench.results import Identity as Key
from mocapbench.results import Results


def means(results: Results) -> Dict[Key, Dict[str, float]]:
    """Each (protocol, data set, condition, row)'s mean of every metric over seeds."""
    acc: Dict[Key, Dict[str, List[float]]] = defaultdict(lambda: defaultdict(list))
    for r in results.records:
        for m, v in r.metrics.items():
            acc[r.identity][m].append(v)
    return {k: {m: float(np.mean(v)) for m, v in d.items()} for k, d in acc.items()}


def compare(results: Results, baseline: Results, rtol: float = 0.05, atol: float = 1e-12, two_sided: bool = False):
    new, old = means(results), means(baseline)
    rows, failed = [], False
    for key in sorted(set(old) | set(new)):
        if key not in new:
            rows.append((*key, "*", None, None, "missing method"))
            failed = True
            continue
        if key not in old:
            rows.append((*key, "*", None, None, "new"))
            continue
        for metric in sorted(set(old[key]) | set(new[key])):
            if metric not in new[key]:
                rows.append((*key, metric, old[key][metric], None, "missing metric"))
                failed = True
                continue
            if metric not in old[key]:
                rows.append((*key, metric, None, new[key][metric], "new"))
                continue
            a, b = old[key][metric], new[key][metric]
            status = _judge(metric, a, b, rtol, atol)
            if status == "worse" or (two_sided and status == "better"):
                failed = True
            rows.append((*key, metric, a, b, status))
    return rows, failed


def _judge(metric: str, a: float, b: float, rtol: float, atol: float) -> str:
    """'worse', 'better' or 'same' for a move from a to b (the metric's direction from the
    registry; a metric no longer registered counts as lower-is-better)."""
    tol = rtol * abs(a) + atol
    if abs(b - a) <= tol:
        return "same"
    if metric in METRICS:
        a, b = badness(metric, a), badness(metric, b)
    return "worse" if b > a else "better"


def format_rows(rows, only_moved: bool = True) -> str:
    shown = [r for r in rows if not only_moved or r[-1] != "same"]
    if not shown:
        return "no metric moved beyond the tolerance"
    head = ("protocol", "dataset", "noise", "method", "metric", "baseline", "now", "change", "status")
    lines = [" | ".join(head)]
    for protocol, dataset, noise, method, metric, a, b, status in shown:
        change = f"{(b - a) / abs(a):+.2%}" if a not in (None, 0) and b is not None else "-"
        fmt = lambda x: "-" if x is None else f"{x:.6g}"  # noqa: E731
        lines.append(" | ".join([protocol, dataset, noise, method, metric, fmt(a), fmt(b), change, status]))
    return "\n".join(lines)


def baseline_of(results: Results) -> Results:
    """What a baseline keeps: the records' identities and mean metrics, no per-clip detail
    (:meth:`mocapbench.results.Results.summary`)."""
    return results.summary()
