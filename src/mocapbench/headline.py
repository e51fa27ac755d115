"""One headline score per method: the mean corruption error (after ImageNet-C).

For a method m and a scenario s with levels l (``gaps@1`` .. ``gaps@5``), the corruption error
is ``CE_s(m) = sum_l E(m, s@l) / sum_l E(ref, s@l)``, where E is the headline metric (by
default ``wmpjpe``, the world-space joint error, so a drifting root counts) averaged over test
clips and seeds, and ``ref`` is a fixed reference method at fixed published settings
(``butterworth`` at 6 Hz by default). ``paper`` counts as one more scenario with its one
level. The headline is ``mCE = 100 % * mean_s CE_s``: 100 is the reference, lower is better.
Clean input (severity 0) is not in the ratio; its error is shown beside it as the harm a
method does to good data.
"""

from __future__ import annotations

from collections import OrderedDict, defaultdict
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from mocapbench.metrics import badness
from mocapbench.noise import base_name
from mocapbench.results import Record

Row = Tuple[str, str, str]  # (protocol, dataset, label)


def condition_means(records: Sequence[Record], metric: str) -> "OrderedDict[Row, Dict[str, float]]":
    """{(protocol, dataset, label): {condition: mean of ``metric`` over seeds and clips}}."""
    acc: Dict[Row, Dict[str, List[float]]] = OrderedDict()
    for r in records:
        if metric not in r.metrics or r.protocol == "cross":
            continue
        key = (r.protocol, r.dataset, r.label)
        acc.setdefault(key, defaultdict(list))[r.noise].append(r.metrics[metric])
    return OrderedDict((k, {c: float(np.mean(v)) for c, v in d.items()}) for k, d in acc.items())


def scenario_of(condition: str) -> Optional[str]:
    """The scenario a condition belongs to in the headline (None for clean input)."""
    name = base_name(condition)
    return None if name == "clean" else name


def corruption_errors(errors: Dict[str, float], reference: Dict[str, float]) -> Dict[str, float]:
    """{scenario: CE} over the conditions both the method and the reference were scored on."""
    num: Dict[str, float] = defaultdict(float)
    den: Dict[str, float] = defaultdict(float)
    for cond, e in errors.items():
        s = scenario_of(cond)
        if s is None or cond not in reference:
            continue
        num[s] += e
        den[s] += reference[cond]
    return {s: num[s] / den[s] for s in num if den[s] > 0}


def headline(records: Sequence[Record], metric: str, reference_label: str,
             causal: Dict[str, bool]) -> List[Dict[str, Any]]:
    """One row per (protocol, dataset, label): ``mce`` (%), ``ce`` per scenario (%), ``clean``
    (the metric on clean input, None when not scored), ``causal``; sorted by protocol, data
    set, causal first, then mCE."""
    means = condition_means(records, metric)
    rows = []
    for (protocol, dataset, label), errors in means.items():
        ref = means.get((protocol, dataset, reference_label)) or means.get(("blind", dataset, reference_label))
        if not ref:
            continue
        ce = corruption_errors(errors, ref)
        if not ce:
            continue
        clean = next((v for c, v in errors.items() if base_name(c) == "clean"), None)
        rows.append({"protocol": protocol, "dataset": dataset, "label": label, "causal": causal.get(label, False),
                     "mce": 100.0 * float(np.mean(list(ce.values()))), "ce": {s: 100.0 * v for s, v in ce.items()},
                     "clean": clean, "errors": errors})
    rows.sort(key=lambda r: (r["protocol"] != "blind", r["dataset"], not r["causal"], r["mce"]))
    return rows


def best(rows: Sequence[Dict[str, Any]], value, metric: Optional[str] = None, rtol: float = 1e-6) -> Optional[str]:
    """The label with the best ``value(row)`` (lower is better, or by ``metric``'s direction);
    None when the best two are equal within ``rtol`` (a tie is no win)."""
    scored = [(badness(metric, value(r)) if metric else value(r), r["label"]) for r in rows if value(r) is not None]
    if not scored:
        return None
    scored.sort()
    if len(scored) > 1 and abs(scored[1][0] - scored[0][0]) <= rtol * max(abs(scored[0][0]), 1e-300):
        return None
    return scored[0][1]


def which_method_when(rows: Sequence[Dict[str, Any]], baseline: Optional[str] = None,
                      reference: Optional[str] = None) -> List[str]:
    """Lines of the generated summary: best causal and offline overall, per scenario, and on clean input."""
    out = []
    pool = [r for r in rows if r["label"] not in (baseline,)]
    for causal, kind in ((True, "causal (live)"), (False, "offline")):
        grp = [r for r in pool if r["causal"] == causal]
        if not grp:
            continue
        overall = best(grp, lambda r: r["mce"])
        parts = [f"**{kind}**: overall **{overall or 'tie'}**"
                 + (f" (mCE {min(r['mce'] for r in grp):.1f} %)" if overall else "")]
        scenarios = sorted({s for r in grp for s in r["ce"]})
        per = []
        for s in scenarios:
            w = best(grp, lambda r, s=s: r["ce"].get(s))
            per.append(f"{s}: {w or 'tie'}")
        if per:
            parts.append("per scenario: " + ", ".join(per))
        clean = best(grp, lambda r: r["clean"])
        if any(r["clean"] is not None for r in grp):
            parts.append(f"on clean input (least harm): {clean or 'tie'}")
        out.append("- " + "; ".join(parts) + ".")
    return out


def cross_noise(records: Sequence[Record], metric: str) -> Dict[Tuple[str, str], Dict[Tuple[str, str], float]]:
    """{(dataset, label): {(fit noise, test condition): mean metric}} of the cross-noise cells."""
    acc: Dict[Tuple[str, str], Dict[Tuple[str, str], List[float]]] = {}
    for r in records:
        if r.protocol != "cross" or metric not in r.metrics:
            continue
        cell = acc.setdefault((r.dataset, r.label), defaultdict(list))
        cell[(r.fit_noise, r.noise)].append(r.metrics[metric])
    return {k: {c: float(np.mean(v)) for c, v in d.items()} for k, d in acc.items()}


__all__ = ["best", "cross_noise", "condition_means", "corruption_errors", "headline", "scenario_of", "which_method_when"]
