"""``mocapbench stream --method M --in NAME --out NAME-clean [--record OUT.bvh]``: denoise a
live Lab Streaming Layer stream of joint positions frame by frame.

The input stream (``mocapbench replay``, or a capture system's LSL bridge sending world
joint positions in metres) is resolved by name; its skeleton comes from its description or
from ``--skeleton FILE.bvh``. Every frame is cleaned as it arrives (a causal method's
``stream`` stepper; an offline one only with ``--lookahead N``, N frames behind) and
published on ``--out`` with the source's timestamp. A one-line status (frames in/out,
dropped, malformed, latency p50/p99) updates on stderr.

Faults never stop it: a silent source is reported lost and picked up again when it comes
back (a new segment: the filter restarts); a sample of the wrong length, NaN or values beyond
``--max-abs`` metres marks joints missing and is counted; a gap in the timestamps counts its
frames as dropped. Ctrl-C (or ``--frames N``, or ``--exit-after S`` seconds of a silent
source) stops it cleanly; with ``--record`` the cleaned
motion is then written as a BVH through the same IK writer as ``mocapbench denoise``,
atomically, never over an existing file without ``--force``. The summary (JSON on stdout)
has the counts and the latency figures.
"""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path

from mocapbench import denoise as dn
from mocapbench import live
from mocapbench.errors import MocapbenchError
from mocapbench.methods import is_causal

from ._common import add_data_option, add_param_option, apply_data_option, parse_params, print_json


def run(args) -> int:
    apply_data_option(args)
    lsl = live.pylsl()
    if not args.lookahead and not is_causal(args.method):
        raise MocapbenchError(f"{args.method} is offline (it reads later frames): it cannot stream as it is; give "
                              f"--lookahead N to run it N frames behind the capture")
    if args.lookahead < 0:
        raise MocapbenchError(f"--lookahead must be a non-negative number of frames, got {args.lookahead}")
    if args.record and Path(args.record).exists() and not args.force:
        raise MocapbenchError(f"{args.record} already exists; pass --force to replace it")
    if args.record and Path(args.record).suffix.lower() != ".bvh":
        raise MocapbenchError(f"--record {args.record} must end in .bvh")
    inlet, info = live.open_inlet(args.inp, args.timeout)
    if inlet is None:
        raise MocapbenchError(f"no LSL stream named {args.inp!r} found within {args.timeout:g} s")
    if args.skeleton:
        capture = dn.load_capture(args.skeleton)
        desc = live.StreamDescription(capture.skeleton, float(info.nominal_srate()) or capture.fps, capture.scale,
                                      live.hierarchy_text(args.skeleton), info.name())
        if 3 * capture.skeleton.n_joints != info.channel_count():
            raise MocapbenchError(f"--skeleton {args.skeleton} has {capture.skeleton.n_joints} body joints, stream "
                                  f"{args.inp!r} {info.channel_count()} channels (3 per joint expected)")
    else:
        desc = live.describe(info)
    params = parse_params(args.param)
    method, fit = dn.prepare_method(args.method, params, dataset=args.dataset, checkpoint=args.checkpoint,
                                    skeleton=desc.skeleton)
    denoiser = live.StreamDenoiser(method, desc.skeleton, desc.fps, lookahead=args.lookahead)
    processor = live.LiveProcessor(denoiser, max_abs=args.max_abs)
    outlet = lsl.StreamOutlet(live.stream_info(args.out, desc.skeleton, desc.fps, scale=desc.scale,
                                               hierarchy=desc.hierarchy))
    print(f"stream: {args.method} ({fit['text']}) on {args.inp!r} -> {args.out!r}, {desc.skeleton.n_joints} joints "
          f"at {desc.fps:g} fps" + (f", {args.lookahead} frames of look-ahead" if args.lookahead else ""),
          file=sys.stderr)
    tty = sys.stderr.isatty()

    def status(line: str) -> None:
        if tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)

    stop = threading.Event()
    try:
        live.run_stream(processor, inlet, outlet, stop=stop, lost_after=args.lost_after, status=status,
                        max_frames=args.frames, exit_after=args.exit_after)
    except KeyboardInterrupt:
        stop.set()
    if tty:
        print(file=sys.stderr)
    summary = processor.stats.summary()
    summary["lookahead_frames"] = args.lookahead
    summary["invalid_entries"] = denoiser.invalid
    if args.record:
        summary["record"] = live.record_bvh(desc, processor.frames, args.record, force=args.force)
    lat = summary["latency_ms"]
    print(f"stream: {summary['frames_in']} frames in, {summary['frames_out']} out, {summary['dropped']} dropped, "
          f"{summary['malformed']} malformed; latency p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms, "
          f"max {lat['max']:.2f} ms" + (f" (+ {args.lookahead} frame periods of look-ahead)" if args.lookahead else ""),
          file=sys.stderr)
    print_json(summary)
    return 0


def register(sub) -> None:
    p = sub.add_parser("stream", help="denoise a live LSL stream of joint positions frame by frame",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--method", "-m", required=True, help="a causal method (or an offline one with --lookahead)")
    add_param_option(p)
    p.add_argument("--checkpoint", default=None, metavar="CKPT", help="a trained checkpoint (learned methods)")
    p.add_argument("--dataset", "-d", default=None, metavar="D", help="fit the method on this data set first")
    add_data_option(p)
    p.add_argument("--in", dest="inp", required=True, metavar="NAME", help="the input stream's name")
    p.add_argument("--out", required=True, metavar="NAME", help="the cleaned stream's name")
    p.add_argument("--skeleton", default=None, metavar="FILE.bvh", help="the skeleton, if the stream lacks one")
    p.add_argument("--record", default=None, metavar="OUT.bvh", help="write the cleaned motion as BVH at the end")
    p.add_argument("--force", action="store_true", help="replace an existing --record file")
    p.add_argument("--lookahead", type=int, default=0, metavar="N",
                   help="run an offline method N frames behind the capture (latency: N frame periods)")
    p.add_argument("--frames", type=int, default=None, metavar="N", help="stop after N input frames")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S", help="wait this long for the input stream")
    p.add_argument("--lost-after", type=float, default=1.0, metavar="S",
                   help="a source silent this long is reported lost (default: 1 s)")
    p.add_argument("--exit-after", type=float, default=None, metavar="S",
                   help="stop when the source has been silent S seconds (default: wait for it to come back)")
    p.add_argument("--max-abs", type=float, default=100.0, metavar="M",
                   help="a coordinate beyond this many metres is no measurement (default: 100)")
    p.set_defaults(func=run)
