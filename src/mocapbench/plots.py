"""Figures: per-metric bars with intervals, the thesis's figure 8 (per-frame gradient
magnitude over a clip) and figure 9 (skeletons of chosen frames side by side).

matplotlib with the Agg backend, so plots render on a machine with no screen.
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional, Sequence

import numpy as np

from mocapbench.datasets.representation import relative_positions
from mocapbench.io import write_atomic
from mocapbench.metrics import metric_info
from mocapbench.tables import metric_header


def _plt():
    import matplotlib  # loaded on the first plot only: slow to import, and the CLI starts without it

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt  # as above

    return plt


def _save(fig, path: Path) -> Path:
    # The temp file keeps the .png suffix, so matplotlib picks the format from it.
    return write_atomic(Path(path), lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png"),
                        overwrite=True)


def log_axis_start(means: np.ndarray, lows: np.ndarray, spread: float = 50.0) -> Optional[float]:
    """Where a log axis should start for bars of ``means`` (with interval lows ``lows``), or
    None when a linear axis serves: when the positive means span more than ``spread`` times, the
    axis starts a little below the smallest positive value shown (never at a value of 1e-30
    that a near-exact method reaches), so the good methods are not squashed to zero."""
    means = np.asarray(means, dtype=float)
    positive = means[np.isfinite(means) & (means > 0)]
    if positive.size < 2 or positive.max() / positive.min() <= spread:
        return None
    lows = np.asarray(lows, dtype=float)
    shown = np.concatenate([positive, lows[np.isfinite(lows) & (lows > 0)]])
    # Values below a millionth of the largest are drawn at the axis's start rather than stretching it.
    floor = positive.max() * 1e-6
    return float(max(shown.min(), floor) / 2.0)


def plot_bars(rows: Sequence[dict], path: Path, title: str = "") -> Path:
    """One panel per metric: each method's mean with its 95% interval."""
    plt = _plt()
    rows = list(rows)
    metrics = list(rows[0]["stats"])
    ncol = min(4, len(metrics))
    nrow = int(np.ceil(len(metrics) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 0.32 * len(rows) * nrow + 1.5 * nrow), squeeze=False)
    names = [r["method"] for r in rows]
    y = np.arange(len(rows))
    colors = ["tab:blue" if r["causal"] else "tab:orange" for r in rows]
    for ax, m in zip(axes.flat, metrics):
        mean = np.array([r["stats"][m][0] for r in rows])
        lo = np.array([r["stats"][m][1] for r in rows])
        hi = np.array([r["stats"][m][2] for r in rows])
        ax.barh(y, mean, xerr=[mean - lo, hi - mean], color=colors, capsize=2)
        ax.set_yticks(y, names, fontsize=7)
        ax.invert_yaxis()
        ax.set_xlabel(metric_header(m))
        if metric_info(m).get("better") == "one":
            ax.axvline(1.0, color="k", lw=0.8, ls="--")
        else:
            left = log_axis_start(mean, lo)
            if left is not None:  # one row far above the rest (the noisy input, say): a log axis
                ax.set_xscale("log")
                ax.set_xlim(left=left)
        ax.grid(axis="x", alpha=0.3)
    for ax in list(axes.flat)[len(metrics):]:
        ax.axis("off")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in ("tab:blue", "tab:orange")]
    fig.legend(handles, ["causal (live)", "offline"], loc="upper right", fontsize=8)
    fig.suptitle(title or "metrics with 95% bootstrap intervals")
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out


def plot_robustness(heads: Sequence[dict], scenarios: Sequence[str], levels: Sequence[int], metric: str,
                    unit: str, path: Path, title: str = "") -> Path:
    """Error against severity (0 = clean input), one panel per scenario, one line per method
    (solid: causal, dashed: offline); a log axis starting near the data. A value of 0 (a
    method that returns clean input untouched) has no place on a log axis: it is drawn on the
    panel's bottom edge as a downward triangle, so its line neither vanishes nor plunges."""
    plt = _plt()
    scenarios = list(scenarios)
    ncol = min(3, len(scenarios))
    nrow = int(np.ceil(len(scenarios) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.4 * nrow), squeeze=False)
    cmap = plt.get_cmap("tab20")
    xs = np.array([0] + list(levels))
    any_zero = False
    for ax, sc in zip(axes.flat, scenarios):
        conds = ["clean"] + [f"{sc}@{lv}" for lv in levels]
        lines = [(i, h, np.array([h["errors"].get(c, np.nan) for c in conds], dtype=float))
                 for i, h in enumerate(heads)]
        lines = [(i, h, ys) for i, h, ys in lines if not np.all(np.isnan(ys))]
        positive = np.concatenate([ys[np.isfinite(ys) & (ys > 0)] for _, _, ys in lines] or [np.zeros(0)])
        floor = positive.min() / 1.5 if positive.size else None
        for i, h, ys in lines:
            style = dict(color=cmap(i % 20), ls="-" if h["causal"] else "--")
            zero = np.isfinite(ys) & (ys <= 0)
            shown = np.where(zero, floor, ys) if floor is not None else ys
            ax.plot(xs, shown, marker="o", ms=3, lw=1.2, label=h["label"], **style)
            if floor is not None and zero.any():
                any_zero = True
                ax.plot(xs[zero], shown[zero], ls="none", marker="v", ms=6, color=style["color"])
        if floor is not None:
            ax.set_yscale("log")
            ax.set_ylim(bottom=floor / 1.2)
        ax.set_title(sc)
        ax.set_xticks(xs)
        ax.set_xlabel("severity (0: clean input)")
        ax.set_ylabel(f"{metric} ({unit})")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(scenarios):]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7)
    fig.suptitle(title or f"robustness: {metric} against severity")
    if any_zero:
        fig.text(0.5, 0.005, "\u25bc on a panel's bottom edge: 0 (the input returned untouched), below any log axis",
                 ha="center", va="bottom", fontsize=8)
    fig.tight_layout(rect=(0, 0.03 if any_zero else 0, 1, 1))
    out = _save(fig, path)
    plt.close(fig)
    return out


def plot_cross_noise(table: Dict[tuple, float], fit_noises: Sequence[str], tests: Sequence[str], metric: str,
                     unit: str, path: Path, title: str = "") -> Path:
    """A heat map: rows the fit (tuning) noise, columns the test condition, cells the metric
    (log colour scale), each cell labelled with its value."""
    from matplotlib.colors import LogNorm  # matplotlib loads lazily: slow to import, plots only

    plt = _plt()
    grid = np.array([[table.get((f, t), np.nan) for t in tests] for f in fit_noises], dtype=float)
    fig, ax = plt.subplots(figsize=(1.1 * len(tests) + 2.5, 0.55 * len(fit_noises) + 1.6))
    finite = grid[np.isfinite(grid) & (grid > 0)]
    norm = LogNorm(vmin=finite.min(), vmax=finite.max()) if finite.size and finite.max() > finite.min() else None
    im = ax.imshow(grid, cmap="viridis_r", norm=norm, aspect="auto")
    for i in range(grid.shape[0]):
        for j in range(grid.shape[1]):
            if np.isfinite(grid[i, j]):
                ax.text(j, i, f"{grid[i, j]:.3g}", ha="center", va="center", fontsize=7, color="w")
    ax.set_xticks(range(len(tests)), tests, rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(len(fit_noises)), fit_noises, fontsize=8)
    ax.set_xlabel("test condition")
    ax.set_ylabel("tuned on")
    fig.colorbar(im, ax=ax, label=f"{metric} ({unit})")
    ax.set_title(title or f"cross-noise {metric}")
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out


def gradient_series(x: np.ndarray) -> np.ndarray:
    """Thesis eq. 6's per-frame magnitude: sum over coordinates of |x_t - x_{t-1}|."""
    return np.abs(np.diff(x.reshape(x.shape[0], -1), axis=0)).sum(axis=1)


def plot_gradient(clean, noisy, preds: Dict[str, np.ndarray], fps: float, path: Path, title: str = "") -> Path:
    """Figure 8: per-frame gradient magnitude of original, noisy and each method's output."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 4))
    t = np.arange(1, clean.shape[0]) / fps
    ax.plot(t, gradient_series(noisy), color="0.7", lw=0.8, label="noisy")
    for name, p in preds.items():
        ax.plot(t, gradient_series(p), lw=1.0, label=name)
    ax.plot(t, gradient_series(clean), color="k", lw=1.6, label="original")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("sum of |Δ coordinate| per frame (m)")
    ax.set_yscale("log")
    ax.set_title(title or "per-frame gradient magnitude (thesis fig. 8)")
    ax.legend(fontsize=8, ncol=2)
    ax.grid(alpha=0.3)
    out = _save(fig, path)
    plt.close(fig)
    return out


def _view_axes(pose: np.ndarray) -> np.ndarray:
    """A front-on view: the body's widest horizontal direction against the vertical (Y)."""
    xz = pose[:, [0, 2]] - pose[:, [0, 2]].mean(axis=0)
    _, _, vt = np.linalg.svd(xz, full_matrices=False)
    wide = np.array([vt[0, 0], 0.0, vt[0, 1]])
    return np.stack([wide, np.array([0.0, 1.0, 0.0])])


def plot_skeletons(clean, noisy, preds: Dict[str, np.ndarray], skeleton, frames: Sequence[int], path: Path,
                   mask: Optional[np.ndarray] = None, title: str = "") -> Path:
    """Figure 9: the chosen frames (rows) for original, noisy and each method (columns); the
    root sits at the origin; joints the noise left unobserved are marked with red crosses."""
    plt = _plt()
    root = skeleton.root
    panels = [("original", clean), ("noisy", noisy)] + list(preds.items())
    fig, axes = plt.subplots(len(frames), len(panels), figsize=(2.2 * len(panels), 2.6 * len(frames)), squeeze=False)
    # One view for every frame: the clip's mean pose decides which way is front-on.
    axes_2d = _view_axes(relative_positions(clean, root).mean(axis=0))
    for row, f in enumerate(frames):
        ref = relative_positions(clean[f], root) @ axes_2d.T
        pad = 0.15 * (np.ptp(ref, axis=0).max() + 1e-9)
        lo, hi = ref.min(axis=0) - pad, ref.max(axis=0) + pad
        for col, (name, arr) in enumerate(panels):
            ax = axes[row, col]
            xy = relative_positions(arr[f], root) @ axes_2d.T
            seen = np.ones(skeleton.n_joints, bool) if (mask is None or name != "noisy") else mask[f]
            for j in skeleton.bones:
                p = skeleton.parents[j]
                if seen[j] and seen[p]:
                    ax.plot(xy[[p, j], 0], xy[[p, j], 1], color="k" if name == "original" else "tab:blue", lw=1.5)
            ax.scatter(xy[seen, 0], xy[seen, 1], s=6, color="k")
            if not seen.all():
                ax.scatter(ref[~seen, 0], ref[~seen, 1], s=25, marker="x", color="red")
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(name, fontsize=9)
            if col == 0:
                ax.set_ylabel(f"frame {f}", fontsize=9)
    fig.suptitle(title or "skeletons of chosen frames (thesis fig. 9); red x: unobserved joint")
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out
