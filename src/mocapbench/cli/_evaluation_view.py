"""What ``mocapbench evaluate`` shows a person: progress while it runs, then a table of every
metric with its unit, which way is better, the mean over test clips and a 95 % bootstrap
interval over clips (:func:`mocapbench.tables.bootstrap_ci`)."""

from __future__ import annotations

import sys
from typing import Any, Dict, Iterable, Optional

import numpy as np
from tqdm.auto import tqdm

from mocapbench.evaluation import check_compatible, evaluate, fit_method, get_dataset
from mocapbench.metrics import metric_info
from mocapbench.tables import LEVEL, bootstrap_ci

_BETTER = {"lower": "lower", "higher": "higher", "one": "→ 1", "zero": "→ 0"}


class _Counted:
    """A fitted method whose every ``denoise`` call advances a progress bar."""

    def __init__(self, model, bar):
        self._model, self._bar = model, bar

    @property
    def causal(self) -> bool:
        return bool(self._model.causal)

    def denoise(self, noisy, mask, skeleton, fps):
        out = self._model.denoise(noisy, mask, skeleton, fps)
        self._bar.update(1)
        return out


def run_evaluation(method: str, dataset: str, *, noise: str, seeds: Iterable[int], params: Dict[str, Any],
                   train_dataset: Optional[str] = None, limit: Optional[int] = None,
                   dataset_options: Optional[Dict[str, Any]] = None, progress: Optional[bool] = None,
                   stream=None) -> Dict[str, Any]:
    """:func:`mocapbench.evaluation.evaluate` with a line before the fit and a bar over the
    (seed, clip) denoising calls on ``stream`` (stderr). ``progress``: True always, False
    never, None only when ``stream`` is a terminal. The result is ``evaluate``'s, unchanged."""
    stream = stream or sys.stderr
    seeds = list(seeds)
    test_ds = get_dataset(dataset, dataset_options)
    train_ds = get_dataset(train_dataset, dataset_options) if train_dataset else test_ds
    check_compatible(train_ds, test_ds)  # before a long fit
    show = stream.isatty() if progress is None else progress
    if show:
        print(f"fitting {method} on {train_ds.name} (train/validation splits)...", file=stream, flush=True)
    model = fit_method(method, params or {}, train_ds, noise)
    n_clips = len(test_ds.split("test")[:limit] if limit is not None else test_ds.split("test"))
    with tqdm(total=n_clips * len(seeds), desc=f"{method} on {dataset} test", unit="clip", file=stream,
              disable=not show, leave=False) as bar:
        return evaluate(method, dataset, noise=noise, seeds=seeds, params=params, train_dataset=train_dataset,
                        dataset_options=dataset_options, limit=limit, model=_Counted(model, bar))


def _num(x: float) -> str:
    if x == 0 or not np.isfinite(x):
        return f"{x:g}"
    return f"{x:.4g}" if 1e-3 <= abs(x) < 1e5 else f"{x:.3e}"


def metric_rows(result: Dict[str, Any]):
    """Per metric: (name, unit, better, mean, low, high) with the interval a bootstrap over clips."""
    clips = sorted(result["clips"])
    rows = []
    for name in result["mean"]:
        values = np.array([[result["clips"][c][name] for c in clips]])
        mean, lo, hi = bootstrap_ci(values)
        info = metric_info(name)
        rows.append((name, info.get("unit") or "", info.get("better", "lower"), mean, lo, hi))
    return rows


def format_table(result: Dict[str, Any]) -> str:
    """The text ``evaluate`` prints: a header saying what was run, then one row per metric."""
    n = len(result["clips"])
    seeds = result.get("seeds") or [0]
    fps = result.get("fps")
    head = (f"{result['method']} on {result['dataset']} (test split, {n} clip{'s' * (n != 1)} × "
            f"{len(seeds)} seed{'s' * (len(seeds) != 1)}), noise {result['noise']}, "
            f"{'causal' if result.get('causal') else 'offline'}")
    if result.get("train_dataset") and result["train_dataset"] != result["dataset"]:
        head += f", fitted on {result['train_dataset']}"
    if fps:
        head += f", {fps:,.0f} frames/s"
    table = [("metric", "unit", "better", "mean", f"{LEVEL:.0%} interval")]
    for name, unit, better, mean, lo, hi in metric_rows(result):
        interval = f"[{_num(lo)}, {_num(hi)}]" if n > 1 else "- (one clip)"
        table.append((name, unit, _BETTER.get(better, better), _num(mean), interval))
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]))]
    right = {3}
    lines = [head, ""]
    for k, row in enumerate(table):
        cells = [c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(row, widths))]
        lines.append("  ".join(cells).rstrip())
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    lines += ["", f"Interval: bootstrap over the {n} test clip{'s' * (n != 1)} (each clip's value the mean over "
                  "seeds). --json prints every clip's values."]
    return "\n".join(lines)
