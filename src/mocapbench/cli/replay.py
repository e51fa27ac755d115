"""``mocapbench replay CAPTURE.bvh --stream NAME [--noise N --seed S] [--rate R] [--loop]``:
publish a capture as a live Lab Streaming Layer stream of world joint positions.

The body joints' world positions (metres) go out at the file's frame rate times ``--rate``,
each frame stamped with the time it is due. With ``--noise`` the clip is first corrupted by
a registered noise model (reproducibly by ``--seed`` and the file's name); unobserved joints
are sent as NaN. The stream's description carries the channel labels, units, skeleton, frame
rate and the file's BVH hierarchy (:func:`mocapbench.live.stream_info`), so ``mocapbench
stream`` needs nothing else. ``--wait S`` holds the first frame until a receiver connects
(so it gets the whole clip). Ctrl-C stops it.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from mocapbench import denoise as dn
from mocapbench import live
from mocapbench.datasets.representation import to_representation
from mocapbench.datasets.skeleton import Clip
from mocapbench.errors import MocapbenchError
from mocapbench.noise import corrupt

from ._common import seed_type


def load_frames(path, *, noise=None, seed: int = 0, units=None):
    """(capture, world frames (T, J, 3) metres, NaN where unobserved) of a BVH file,
    corrupted by ``noise`` when given."""
    capture = dn.load_capture(path, units=units)
    world = capture.world * capture.scale
    if not noise:
        return capture, world
    clip = Clip(Path(path).stem, to_representation(world, 0), capture.skeleton, capture.fps, origin=world[0, 0])
    sample = corrupt(clip, noise, seed)
    return capture, live.replay_world(sample.noisy, sample.mask, 0, world[0, 0])


#: seconds between a receiver connecting and the first frame (see ``--wait``)
SETTLE_S = 0.5


def run(args) -> int:
    if not args.rate > 0:
        raise MocapbenchError(f"--rate must be positive, got {args.rate}")
    lsl = live.pylsl()
    capture, frames = load_frames(args.capture, noise=args.noise, seed=args.seed, units=args.units)
    info = live.stream_info(args.stream, capture.skeleton, capture.fps, scale=capture.scale,
                            hierarchy=live.hierarchy_text(args.capture))
    outlet = lsl.StreamOutlet(info)
    what = f"with noise {args.noise} (seed {args.seed})" if args.noise else "as recorded"
    print(f"replay: {args.capture} {what} as stream {args.stream!r}: {capture.skeleton.n_joints} joints, "
          f"{len(frames)} frames at {capture.fps * args.rate:g} fps{' (looping)' if args.loop else ''}",
          file=sys.stderr)
    if args.wait:
        print(f"replay: waiting up to {args.wait:g} s for a receiver", file=sys.stderr)
        if outlet.wait_for_consumers(args.wait):
            # A consumer is counted when it connects, a moment before its data feed is
            # subscribed: give it that moment, so the first frame is not lost.
            time.sleep(SETTLE_S)
    try:
        pushed = live.replay(outlet, frames, capture.fps, rate=args.rate, loop=args.loop)
        live.linger(outlet)  # the last frames reach the receivers before the outlet closes
    except KeyboardInterrupt:
        print("replay: stopped", file=sys.stderr)
        return 0
    print(f"replay: {pushed} frames sent", file=sys.stderr)
    return 0


def register(sub) -> None:
    p = sub.add_parser("replay", help="publish a BVH capture as a live LSL stream of joint positions",
                       description=__doc__, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    p.add_argument("capture", metavar="CAPTURE.bvh", help="the capture to publish")
    p.add_argument("--stream", required=True, metavar="NAME", help="the LSL stream's name")
    p.add_argument("--noise", default=None, help="corrupt the clip with this noise model first (e.g. paper)")
    p.add_argument("--seed", type=seed_type(), default=0, help="seed of the noise (default: 0)")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor on the file's frame rate (default: 1)")
    p.add_argument("--loop", action="store_true", help="repeat the clip until stopped")
    p.add_argument("--wait", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a receiver before the first frame (default: send at once)")
    p.add_argument("--units", default=None, help="the file's units (m, cm, mm, in; default: detected)")
    p.set_defaults(func=run)
