"""Aggregate leaderboard records: means with bootstrap confidence intervals, Markdown tables.

Intervals are a two-level bootstrap over clips and seeds: each resample draws seeds and clips
with replacement, independently, and takes the mean of the per-(seed, clip) values, so both
the choice of clips and the noise draw count as uncertainty.
"""

from __future__ import annotations

from collections import OrderedDict
from functools import lru_cache
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from mocapbench.errors import MocapbenchError
from mocapbench.headline import best, corruption_errors, headline, which_method_when
from mocapbench.metrics import metric_info
from mocapbench.results import Record, Results, label_of

N_BOOT = 2000
LEVEL = 0.95


def _draws(s: int, c: int, n_boot: int, seed: int):
    """The resamples' seed and clip indices, (n_boot, s) and (n_boot, c)."""
    rng = np.random.default_rng(seed)
    return rng.integers(0, s, size=(n_boot, s)), rng.integers(0, c, size=(n_boot, c))


@lru_cache(maxsize=64)
def _draw_counts(s: int, c: int, n_boot: int, seed: int):
    """How often each resample of :func:`_draws` draws each seed and each clip: the same for
    every metric and row of a table, so a leaderboard's thousands of intervals share them."""
    out = []
    for idx, n in zip(_draws(s, c, n_boot, seed), (s, c)):
        flat = (idx + n * np.arange(n_boot)[:, None]).ravel()
        counts = np.bincount(flat, minlength=n_boot * n).reshape(n_boot, n).astype(np.float64)
        counts.flags.writeable = False
        out.append(counts)
    return tuple(out)


def bootstrap_ci(values: np.ndarray, n_boot: int = N_BOOT, level: float = LEVEL, seed: int = 0):
    """(mean, low, high) of the mean of a (seeds, clips) array.

    A resample's mean over its drawn (seed, clip) pairs is ``sum_ij n_i m_j v_ij / (s c)``
    with ``n_i`` and ``m_j`` how often it drew seed i and clip j: two small products instead of
    gathering every pair (the same values to rounding). A table with a NaN takes the gather,
    where a pair not drawn is never read."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 1:
        values = values[None, :]
    s, c = values.shape
    if np.isfinite(values).all():
        seeds, clips = _draw_counts(s, c, n_boot, seed)
        means = np.einsum("bj,bj->b", seeds @ values, clips) / (s * c)
    else:
        si, ci = _draws(s, c, n_boot, seed)
        means = values[si[:, :, None], ci[:, None, :]].mean(axis=(1, 2))
    alpha = (1 - level) / 2
    lo, hi = np.quantile(means, [alpha, 1 - alpha])
    return float(values.mean()), float(lo), float(hi)


def group_records(records: Sequence[Record]):
    """{(protocol, dataset, noise): {row label: [records by seed]}} in first-seen order."""
    groups: "OrderedDict[Tuple[str, str, str], OrderedDict[str, List[Record]]]" = OrderedDict()
    for r in records:
        protocol, dataset, noise, label = r.identity
        groups.setdefault((protocol, dataset, noise), OrderedDict()).setdefault(label, []).append(r)
    return groups


def order_metrics(names: Sequence[str], columns: Optional[Sequence[str]] = None) -> List[str]:
    """``columns`` first (those present), then the rest in their given order."""
    columns = [c for c in (columns or []) if c in names]
    return columns + [n for n in names if n not in columns]


def summarize(records: Sequence[Record], columns: Optional[Sequence[str]] = None) -> List[Dict[str, Any]]:
    """One row per (protocol, dataset, noise, row label): mean and interval of every metric, fps,
    causal. Needs the per-clip detail of a run's records (a summary file has none)."""
    rows = []
    for (protocol, dataset, noise), methods in group_records(records).items():
        for method, recs in methods.items():
            recs = sorted(recs, key=lambda r: r.seed)
            if any(r.clips is None for r in recs):
                raise MocapbenchError(f"{protocol} · {dataset} · {noise} · {method}: the records have no per-clip "
                                      "detail (a baseline or summary file); tables need a run's results.jsonl")
            clips = sorted(recs[0].clips)
            metrics = order_metrics(list(recs[0].metrics), columns)
            stats = {}
            for m in metrics:
                table = np.array([[r.clips[c][m] for c in clips] for r in recs])
                stats[m] = bootstrap_ci(table)
            fps = [r.fps for r in recs if r.fps]
            rows.append({"protocol": protocol, "dataset": dataset, "noise": noise, "method": method,
                         "causal": recs[0].causal, "tuned": recs[0].tuned or {},
                         "seeds": len(recs), "clips": len(clips), "stats": stats,
                         "fps": float(np.median(fps)) if fps else None,
                         "training": recs[0].training, "params": recs[0].params})
    return rows


def _fmt(x: float) -> str:
    if x == 0 or not np.isfinite(x):
        return f"{x:g}"
    return f"{x:.3g}" if 1e-3 <= abs(x) < 1e4 else f"{x:.2e}"


def _fmt_fps(x: Optional[float]) -> str:
    if x is None or not np.isfinite(x):
        return "-"
    return f"{x:,.0f}" if x >= 10 else f"{x:.2g}"


def _best(rows, metric) -> Optional[str]:
    """The best row by ``metric``'s direction; none when the best two tie within rounding."""
    keyed = [dict(r, label=r["method"]) for r in rows if metric in r["stats"]]
    return best(keyed, lambda r: r["stats"][metric][0], metric)


def metric_header(name: str) -> str:
    info = metric_info(name)
    arrow = {"lower": "↓", "higher": "↑", "one": "→1", "zero": "→0"}.get(info.get("better", "lower"), "")
    unit = info.get("unit")
    return f"{name} {arrow}" + (f" ({unit})" if unit else "")


def make_table(rows: Sequence[Dict[str, Any]], baseline: Optional[str] = None) -> str:
    """A Markdown table for one (dataset, noise) group: baseline first, then causal (live)
    methods, then offline ones; best mean per column in bold; cells are mean ± half-width of
    the 95% interval."""
    rows = list(rows)
    metrics = list(rows[0]["stats"]) if rows else []
    winners = {m: _best(rows, m) for m in metrics}
    head = ["method", "kind"] + [metric_header(m) for m in metrics] + ["frames/s ↑"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * 2 + ["---:"] * (len(metrics) + 1)) + "|"]
    ordered = sorted(rows, key=lambda r: (r["method"] != baseline, not r["causal"]))
    section = None
    for r in ordered:
        if r["method"] != baseline and r["causal"] != section:
            section = r["causal"]
            title = "*causal (live): no future frames*" if section else "*offline: the whole clip*"
            lines.append("| " + " | ".join([title] + [""] * (len(head) - 1)) + " |")
        label = f"{r['method']} (noisy input)" if r["method"] == baseline else r["method"]
        if r.get("training") and r["training"].get("note"):
            label += " ¹"
        cells = [label, "causal" if r["causal"] else "offline"]
        for m in metrics:
            mean, lo, hi = r["stats"][m]
            text = f"{_fmt(mean)} ± {_fmt((hi - lo) / 2)}"
            cells.append(f"**{text}**" if winners[m] == r["method"] else text)
        cells.append(_fmt_fps(r["fps"]))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def metric_legend(metrics: Sequence[str]) -> List[str]:
    """One line per metric: name, unit, direction and definition (from the registry)."""
    out = []
    for m in metrics:
        info = metric_info(m)
        out.append(f"- `{m}` ({info.get('unit') or 'no unit'}, {info.get('better')} is better): {info.get('doc')}")
    return out


def _pct(x: Optional[float]) -> str:
    return "-" if x is None else f"{x:.1f}"


def headline_table(rows: Sequence[Dict[str, Any]], scenarios: Sequence[str], reference: str,
                   baseline: Optional[str], unit: str) -> str:
    """The mCE table of one (protocol, data set): causal and offline ranked separately."""
    head = ["rank", "method", "mCE % ↓"] + [f"{s} %" for s in scenarios] + [f"clean ({unit}) ↓"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---:", "---"] + ["---:"] * (len(head) - 2)) + "|"]
    def line(rank, r, win):
        name = r["label"] + (" (noisy input)" if r["label"] == baseline else "") + \
            (" (reference)" if r["label"] == reference else "")
        mce = f"{r['mce']:.1f}"
        cells = [rank, name, f"**{mce}**" if r["label"] == win else mce]
        cells += [_pct(r["ce"].get(s)) for s in scenarios]
        cells.append("-" if r["clean"] is None else _fmt(r["clean"]))
        return "| " + " | ".join(cells) + " |"

    # The noisy input comes first and is not ranked: it is what the methods must beat.
    lines += [line("-", r, None) for r in rows if r["label"] == baseline]
    for causal, title in ((True, "*causal (live): no future frames*"), (False, "*offline: the whole clip*")):
        grp = [r for r in rows if r["causal"] == causal and r["label"] != baseline]
        if not grp:
            continue
        lines.append("| " + " | ".join([""] + [title] + [""] * (len(head) - 2)) + " |")
        win = best(grp, lambda r: r["mce"])
        lines += [line(str(i), r, win) for i, r in enumerate(sorted(grp, key=lambda r: r["mce"]), start=1)]
    return "\n".join(lines)


def severity_table(rows: Sequence[Dict[str, Any]], scenario: str, levels: Sequence[int]) -> str:
    """The headline metric of every row at each level of one scenario (level 0: clean)."""
    conds = ["clean"] + [f"{scenario}@{lv}" for lv in levels]
    head = ["method", "kind", "0 (clean)"] + [str(lv) for lv in levels]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---", "---"] + ["---:"] * (len(head) - 2)) + "|"]
    for r in sorted(rows, key=lambda r: (not r["causal"], r["ce"].get(scenario, np.inf))):
        cells = [r["label"], "causal" if r["causal"] else "offline"]
        cells += ["-" if c not in r["errors"] else _fmt(r["errors"][c]) for c in conds]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown(results: Results, command: Optional[str] = None, plots: Optional[Dict[str, List[str]]] = None) -> str:
    """The leaderboard page: the blind headline, which method when, per-scenario and
    per-severity tables, the oracle headline and what knowing the noise is worth, then the
    full tables of every condition, and figures."""
    header = results.header
    cfg = header.config or {}
    baseline = cfg.get("baseline")
    metric = cfg.get("headline_metric", "wmpjpe")
    ref = cfg.get("reference") or {}
    reference = label_of(ref.get("method"), ref.get("params")) if ref.get("method") else None
    rows = summarize(results.records, columns=cfg.get("columns"))
    timed = (header.timing or {}).get("rows") or {}
    for r in rows:  # the timing pass's figure, where there is one, replaces the one taken while scoring
        fps = timed.get(r["dataset"], {}).get(r["method"])
        if fps is not None:
            r["fps"] = fps
    causal = {r["method"]: r["causal"] for r in rows}
    heads = headline(results.records, metric, reference, causal) if reference else []
    unit = metric_info(metric).get("unit", "")
    plots = plots or {}
    out = ["# mocapbench leaderboard", ""]
    if command:
        out += [f"Regenerate with: `{command}`", ""]
    m, v = header.machine or {}, header.versions or {}
    out += [
        f"Generated {header.created or '?'} on {m.get('platform', '?')} ({m.get('cpus', '?')} CPUs, "
        f"Python {m.get('python', '?')}); " + ", ".join(f"{k} {val}" for k, val in v.items()) + ".",
        "",
    ]
    blind = [h for h in heads if h["protocol"] == "blind"]
    scenarios = sorted({s for h in heads for s in h["ce"]}, key=lambda s: (s != "paper", s))
    if blind:
        budget = cfg.get("budget", {})
        out += ["## Headline: the blind protocol", "",
                f"Every method is tuned (or trained) once on `{cfg.get('training_noise')}` and scored on every "
                f"test condition; the tuner gives each the same budget ({budget.get('candidates')} candidates, "
                f"{budget.get('rounds')} rounds, {budget.get('max_frames')} validation frames, by "
                f"`{cfg.get('tune_metric')}`). **mCE** is the mean over scenarios of the summed `{metric}` over "
                f"severities 1-5, divided by the same sum for the reference `{reference}` (100 %); lower is "
                "better (see `mocapbench.headline`). Each scenario's column is its corruption error; "
                f"`clean` is `{metric}` on uncorrupted input: the harm a method does to good data.", ""]
        for dataset in dict.fromkeys(h["dataset"] for h in blind):
            grp = [h for h in blind if h["dataset"] == dataset]
            out += [f"### {dataset}", "", headline_table(grp, scenarios, reference, baseline, unit), "",
                    "**Which method when** (generated from the table above; a tie is named as such):", ""]
            out += which_method_when(grp, baseline, reference) + [""]
            for p in plots.get(f"robustness/{dataset}", []):
                out += [f"![{p}]({p})", ""]
            levels = cfg.get("levels") or []
            for scenario in [s for s in scenarios if s != "paper"]:
                if any(f"{scenario}@{lv}" in h["errors"] for h in grp for lv in levels):
                    out += [f"#### {scenario}: `{metric}` ({unit}) by severity", "",
                            severity_table(grp, scenario, levels), ""]
    oracle = [h for h in heads if h["protocol"] == "oracle"]
    if oracle:
        out += ["## The oracle protocol: tuned on the test noise", "",
                "Each classical method is tuned again on validation clips corrupted exactly as the test "
                "clips are (learned methods keep their one training). mCE as above, over the oracle's "
                "conditions; **gain** is the blind mCE minus the oracle mCE on the same conditions: what "
                "knowing the noise is worth.", ""]
        for dataset in dict.fromkeys(h["dataset"] for h in oracle):
            grp = [h for h in oracle if h["dataset"] == dataset]
            blind_same = {}
            for h in grp:
                b = next((x for x in blind if x["dataset"] == dataset and x["label"] == h["label"]), None)
                if b is not None:
                    ref_errors = next((x["errors"] for x in blind if x["dataset"] == dataset and x["label"] == reference), {})
                    sub = {c: e for c, e in b["errors"].items() if c in h["errors"]}
                    ce = corruption_errors(sub, ref_errors)
                    blind_same[h["label"]] = 100.0 * float(np.mean(list(ce.values()))) if ce else None
            osc = sorted({s for h in grp for s in h["ce"]}, key=lambda s: (s != "paper", s))
            head = ["method", "kind", "oracle mCE % ↓", "blind mCE % (same conditions)", "gain"] + [f"{s} %" for s in osc]
            lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---", "---"] + ["---:"] * (len(head) - 2)) + "|"]
            for h in sorted(grp, key=lambda r: (not r["causal"], r["mce"])):
                b = blind_same.get(h["label"])
                cells = [h["label"], "causal" if h["causal"] else "offline", f"{h['mce']:.1f}", _pct(b),
                         "-" if b is None else f"{b - h['mce']:+.1f}"] + [_pct(h["ce"].get(s)) for s in osc]
                lines.append("| " + " | ".join(cells) + " |")
            out += [f"### {dataset}", "", "\n".join(lines), ""]
    cross = [p for key, paths in plots.items() if key.startswith("cross/") for p in paths]
    if cross:
        out += ["## Cross-noise: tuned for one noise, scored on another", "",
                f"Rows: the noise a method was tuned on (`{cfg.get('training_noise')}` is the blind protocol's); "
                f"columns: the test condition; cells: `{metric}` ({unit}). The diagonal is the oracle.", ""]
        out += [x for p in cross for x in (f"![{p}]({p})", "")]
    out += ["## Every condition", "",
            "Each cell is the mean over test clips and noise seeds with the half-width of a 95% bootstrap "
            "interval (clips and seeds resampled). The best mean per column is in bold; values equal within "
            "rounding are a tie and not bolded. `causal` methods use no future frames and could run live. "
            + (f"frames/s: each row's denoising throughput on this machine, {header.timing['how']}."
               if timed else "frames/s: the median denoising throughput measured while scoring, with other "
               "workers sharing the cores (no timing pass in this run).")
            + " See the README's benchmark section for the dedicated speed measurements.", "", "Metrics:", ""]
    names = list(rows[0]["stats"]) if rows else []
    out += metric_legend(names) + [""]
    groups: "OrderedDict[Tuple[str, str, str], List[dict]]" = OrderedDict()
    for r in rows:
        if r["protocol"] != "cross":  # the cross-noise cells have their figure
            groups.setdefault((r["protocol"], r["dataset"], r["noise"]), []).append(r)
    for (protocol, dataset, noise), grp in groups.items():
        n = grp[0]
        out += [f"### {protocol} · {dataset} · noise `{noise}` ({n['clips']} test clips × {n['seeds']} seeds)", "",
                make_table(grp, baseline), ""]
        for p in plots.get(f"{dataset}/{noise}", []) if protocol == "blind" else []:
            out += [f"![{p}]({p})", ""]
    notes = [r for r in rows if r.get("training") and r["training"].get("note")]
    if notes:
        out += ["¹ Trained on less than the paper's budget:", ""]
        seen = set()
        for r in notes:
            if r["method"] in seen:
                continue
            seen.add(r["method"])
            out.append(f"- {r['method']}: {r['training']['note']}")
        out.append("")
    return "\n".join(out)
