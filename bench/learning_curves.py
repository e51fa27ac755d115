"""Learning curves and budget records of trained checkpoints.

For each checkpoint given, one curve of its validation loss (eq. 4 over the validation
clips, m^2 per frame) against training wall time, all in one figure, and one JSON record of
its budget (iterations, wall time, device, threads, data, noise, the command's parameters)::

    python bench/learning_curves.py bench/checkpoints/smoothnet-*.pt \\
        --figure bench/checkpoints/smoothnet_learning_curves.png \\
        --record bench/checkpoints/smoothnet_budget.json [--force]

Both files are written atomically and never replace an existing file without ``--force``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, Dict, List

from mocapbench import io as outio
from mocapbench.errors import MocapbenchError
from mocapbench.methods._checkpoint import resolve_checkpoint
from mocapbench.methods.gru import from_checkpoint


def budget(path: str) -> Dict[str, Any]:
    """A checkpoint's training budget and its learning curve, as plain data."""
    method = from_checkpoint(path, device="cpu")
    meta, info = method.meta_, method.training_info()
    t = meta["training"]
    return {
        "checkpoint": str(path), "name": resolve_checkpoint(path)[0], "method": meta["method"].rsplit(".", 1)[-1],
        "architecture": meta["architecture"], "params": meta["params"],
        "iterations_done": t["iterations_done"], "iterations_asked": t["iterations"], "complete": t["complete"],
        "wall_time_s": t["wall_time_s"], "device": meta["device"], "device_name": meta.get("device_name"),
        "threads": meta.get("threads"), "dataset": meta["data"]["dataset"],
        "split": info["split"], "noise": info["noise"], "torch": t.get("torch"), "note": info["note"],
        "curve": [{"iteration": h["iteration"], "wall_time_s": h.get("wall_time_s"), "val_loss": h["val_loss"]}
                  for h in t["history"] if h.get("val_loss") is not None],
    }


def figure(records: List[Dict[str, Any]]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for rec in records:
        points = [(p["wall_time_s"] / 60, p["val_loss"]) for p in rec["curve"] if p["wall_time_s"] is not None]
        ax.plot(*zip(*points), marker="o", ms=3, label=f"{rec['name']} ({rec['iterations_done']:,} iterations)")
    ax.set_xlabel("training wall time (min, validation included)")
    ax.set_ylabel("validation loss (eq. 4, m² per frame)")
    ax.set_yscale("log")
    devices = sorted({f"{r['device']}, {r['threads']} thread(s)" for r in records})
    ax.set_title(f"Learning curves ({'; '.join(devices)}; noise {', '.join(sorted({r['noise'] for r in records}))})",
                 fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--figure", required=True, help="PNG to write")
    p.add_argument("--record", required=True, help="JSON budget record to write")
    p.add_argument("--force", action="store_true", help="replace existing outputs")
    args = p.parse_args(argv)
    try:
        records = [budget(c) for c in args.checkpoints]
        fig = figure(records)
        outio.write_all({args.record: json.dumps(records, indent=2) + "\n",
                         args.figure: lambda tmp: fig.savefig(tmp, format="png", dpi=120)},
                        overwrite=args.force)
    except MocapbenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
