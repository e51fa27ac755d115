"""``mocapbench view A.bvh [B.bvh ...] -o view.html``: one self-contained HTML page that
plays the clips' skeletons (side by side, or overlaid with ``--overlay``) in sync by time,
with play/pause, a frame slider, speed 0.25x-4x and an orbiting camera. It opens from disk,
without network. Joints a denoiser treated as missing are drawn red: ``--missing`` gives one
(T, J) boolean ``.npy`` per clip for its body joints, in clip order ('-' for none); without
it, a sidecar ``X.bvh.missing.json`` next to ``X.bvh`` is used when present (its format is
documented in mocapbench/viewer.py). Positions are scaled to metres (``--units``, guessed by default).
"""

from __future__ import annotations

from mocapbench.units import parse_units
from mocapbench.viewer import write_viewer


def run(args) -> int:
    out, clips = write_viewer(args.inputs, args.output, overlay=args.overlay, missing=args.missing,
                              labels=args.labels, units=parse_units(args.units), force=args.force, title=args.title)
    if not args.quiet:
        for c in clips:
            extra = f", {int(c.missing.sum())} missing joint-frames from {c.missing_from}" if c.missing is not None else ""
            print(f"{c.label}: {c.n_frames} frames at {c.fps:g} fps, {c.n_joints} points, units {c.unit}{extra}")
        print(f"{out}: {out.stat().st_size / 1e6:.2f} MB, {'overlaid' if args.overlay else 'side by side'}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("view", help="a self-contained HTML page that plays BVH clips",
                       description=__doc__.split("\n\n", 1)[0].replace("``", "") if __doc__ else None)
    p.add_argument("inputs", nargs="+", metavar="BVH", help="BVH files, one clip each")
    p.add_argument("-o", "--output", required=True, metavar="HTML", help="the page to write")
    p.add_argument("--overlay", action="store_true", help="draw the clips on top of each other (one colour each)")
    p.add_argument("--missing", nargs="+", metavar="NPY",
                   help="per clip, in clip order, a (T, J) boolean .npy of its body joints treated as missing "
                        "('-' for a clip without one)")
    p.add_argument("--labels", nargs="+", metavar="NAME", help="clip names to show (default: file names)")
    p.add_argument("--units", "--scale", default=None,
                   help="the files' units: m, cm, mm, in or metres per file unit (default: guessed per file)")
    p.add_argument("--title", default=None, help="the page's title")
    p.add_argument("--force", action="store_true", help="replace the output if it exists")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(func=run)
