"""The ``denoise --report`` file and the summary lines of a :func:`mocapbench.diagnostics.diagnose`
result: Markdown (tables), or HTML (the same tables plus, per joint, its x/y/z before and
after over time as an embedded PNG, in the manner of Pose2Sim's filtering plots)."""

from __future__ import annotations

import base64
import html
import io
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from mocapbench.diagnostics import most_changed


def _f(x: Optional[float], digits: int = 3) -> str:
    """A millimetre figure; below a micrometre is 0 (rounding noise of rigid bones)."""
    if x is None:
        return "-"
    return "0" if abs(x) < 1e-3 else f"{x:.{digits}g}"


def _pair(p: Sequence, digits: int = 3) -> str:
    return f"{_f(p[0], digits)} → {_f(p[1], digits)}"


def summary_lines(d: Dict[str, Any]) -> List[str]:
    """Indented lines for the denoise summary (``label  text``)."""
    c, t, r = d["change"], d["totals"], d["root"]
    top = ", ".join(f"{j['joint']} {j['change_mean_mm']:.3g}" for j in most_changed(d))
    cut = f"{d['settings']['cutoff_hz']:g} Hz"
    lines = [
        f"  changed     {c['mean_mm']:.3g} mm mean, {c['max_mm']:.3g} mm max ({c['max_joint']}, frame "
        f"{c['max_frame']}); most moved (mm mean): {top}",
        f"  motion      below {cut} (the movement, not jitter) changed {c['motion_mean_mm']:.3g} mm mean; "
        f"{_f(d['clean']['motion_change_mm'])} mm on the clean-looking {d['clean']['fraction']:.0%} of joint-frames",
        f"  jitter      above {cut}: {_pair(t['jitter_mm'])} mm RMS (mean over joints)",
        f"  bones       length spread {_pair(t['bone_spread_mm'])} mm (std over frames, mean over bones)",
        f"  outliers    velocity {t['speed_outliers'][0]} → {t['speed_outliers'][1]}, acceleration "
        f"{t['accel_outliers'][0]} → {t['accel_outliers'][1]} joint-frames (the input's thresholds)",
        f"  root        moved {r['change_mean_mm']:.3g} mm mean, {r['change_max_mm']:.3g} mm max; path "
        f"{r['path_m'][0]:.3g} → {r['path_m'][1]:.3g} m",
    ]
    return lines


def _table(d: Dict[str, Any]) -> List[List[str]]:
    head = ["joint", "moved mean (mm)", "moved max (mm) @frame", f"motion <{d['settings']['cutoff_hz']:g} Hz (mm)",
            "bone spread (mm)", "velocity outliers",
            "accel. outliers", f"jitter >{d['settings']['cutoff_hz']:g} Hz (mm)"]
    rows = [head]
    for j in d["per_joint"]:
        rows.append([j["joint"], f"{j['change_mean_mm']:.3g}", f"{j['change_max_mm']:.3g} @{j['change_max_frame']}",
                     f"{j['motion_change_mm']:.3g}", _pair(j["bone_spread_mm"]), f"{j['speed_outliers'][0]} → {j['speed_outliers'][1]}",
                     f"{j['accel_outliers'][0]} → {j['accel_outliers'][1]}", _pair(j["jitter_mm"])])
    return rows


def _intro(d: Dict[str, Any], meta: Dict[str, Any]) -> List[str]:
    lines = [f"Input {meta.get('input', '?')}, output {meta.get('output', '?')}, method {meta.get('method', '?')}; "
             f"{d['frames']} frames at {d['fps']:g} fps, {d['joints']} joints.",
             "Without ground truth this compares the output with the input: how much the method moved each "
             "joint, and how the signs of noise (bone-length spread, velocity and acceleration outliers, "
             "jitter) changed. Arrows read input → output."]
    return lines


def markdown(d: Dict[str, Any], meta: Dict[str, Any]) -> str:
    """The report as Markdown."""
    title = f"Denoising report: {meta.get('input', '')}"
    out = [f"# {title}", ""] + _intro(d, meta) + [""]
    if d["warnings"]:
        out += ["## Warnings", ""] + [f"- {w}" for w in d["warnings"]] + [""]
    out += ["## Summary", "", "```"] + [line.strip() for line in summary_lines(d)] + ["```", ""]
    frames = ", ".join(f"{f} ({mm:.3g} mm)" for f, mm in d["change"]["frames"])
    out += [f"Frames changed most (mean over joints): {frames}.", "", "## Per joint", ""]
    rows = _table(d)
    out.append("| " + " | ".join(rows[0]) + " |")
    out.append("|" + "|".join(["---"] + ["---:"] * (len(rows[0]) - 1)) + "|")
    out += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    out += ["", "Per-joint plots are in the HTML report (`--report REPORT.html`).", ""]
    return "\n".join(out)


def joint_plots_png(before: np.ndarray, after: np.ndarray, fps: float, names: Sequence[str],
                    order: Optional[Sequence[int]] = None) -> List[bytes]:
    """One PNG per joint (in ``order``, default all): its x, y and z (metres) over time, input
    in grey, output in blue. One figure is drawn once and its lines updated per joint."""
    import matplotlib  # lazy: slow to import, and only a report with plots needs it

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    order = list(range(before.shape[1])) if order is None else list(order)
    t = np.arange(len(before)) / fps
    fig, axes = plt.subplots(3, 1, figsize=(7, 3.6), sharex=True, dpi=72)
    lines = []
    for k, (ax, axis) in enumerate(zip(axes, "xyz")):
        lines.append((ax.plot(t, before[:, 0, k], color="0.6", lw=1.0, label="input")[0],
                      ax.plot(t, after[:, 0, k], color="tab:blue", lw=1.0, label="output")[0]))
        ax.set_ylabel(f"{axis} (m)")
        ax.margins(x=0)
    axes[0].legend(loc="upper right", fontsize=8, frameon=False, ncol=2)
    axes[-1].set_xlabel("time (s)")
    title = axes[0].set_title(" ")
    fig.tight_layout()
    out = []
    try:
        for i in order:
            for k, (ax, (lb, la)) in enumerate(zip(axes, lines)):
                lb.set_ydata(before[:, i, k])
                la.set_ydata(after[:, i, k])
                ax.relim()
                ax.autoscale_view()
            title.set_text(names[i])
            buf = io.BytesIO()
            fig.savefig(buf, format="png")
            out.append(buf.getvalue())
    finally:
        plt.close(fig)
    return out


_CSS = ("body{font-family:system-ui,sans-serif;margin:2em;max-width:70em}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}td:first-child,th:first-child"
        "{text-align:left}.warn{background:#fff3cd;padding:.5em 1em;border-left:4px solid #e0a800}"
        "pre{background:#f6f6f6;padding:.5em}img{display:block;margin:.5em 0}")


def html_report(d: Dict[str, Any], meta: Dict[str, Any], before: np.ndarray, after: np.ndarray,
                names: Sequence[str]) -> str:
    """The report as one self-contained HTML page (plots embedded as base64 PNG)."""
    e = html.escape
    title = f"Denoising report: {meta.get('input', '')}"
    out = [f"<!doctype html><html><head><meta charset='utf-8'><title>{e(title)}</title>"
           f"<style>{_CSS}</style></head><body><h1>{e(title)}</h1>"]
    out += [f"<p>{e(p)}</p>" for p in _intro(d, meta)]
    for w in d["warnings"]:
        out.append(f"<p class='warn'>warning: {e(w)}</p>")
    out.append("<h2>Summary</h2><pre>" + e("\n".join(line.strip() for line in summary_lines(d))) + "</pre>")
    rows = _table(d)
    out.append("<h2>Per joint</h2><table><tr>" + "".join(f"<th>{e(c)}</th>" for c in rows[0]) + "</tr>")
    out += ["<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in rows[1:]]
    out.append("</table><h2>Per-joint plots</h2><p>Input in grey, output in blue; joints in the order the "
               "method moved them most.</p>")
    order = [names.index(j["joint"]) for j in sorted(d["per_joint"], key=lambda r: -r["change_mean_mm"])]
    for i, png in zip(order, joint_plots_png(before, after, d["fps"], names, order)):
        data = base64.b64encode(png).decode("ascii")
        out.append(f"<img alt='{e(names[i])}: input and output' src='data:image/png;base64,{data}'>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"
