"""End-to-end latency of live mode over LSL loopback: replay -> stream -> a third inlet.

    python bench/live_latency.py [--fps 120 240] [--seconds 20] [--methods kalman-causal one-euro gru-1x512 gru-1x1024]
                                 [--json OUT.json]

For every frame rate and method: this process publishes a looping capture (the CMU-style
sample of :mod:`mocapbench.testing.bvh_samples`, 31 joints, written at that rate, with the
``paper`` noise) and receives the cleaned stream on a third inlet; a child process (``--serve``)
runs the stream loop of ``mocapbench stream`` (:func:`mocapbench.live.run_stream`) on it.
Latency per frame = arrival at the third inlet minus the time the frame was due at the source
(its timestamp); p50, p99 and max over the run after a one-second warm-up, and the dropped
frames: sent but never received, plus those the stream counted. The child also reports its
compute time per frame (sample received -> cleaned frame ready).

GRUs run untrained weights of the named size (``GRUMethod.initialise``): latency is compute,
which trained weights do not change, and no checkpoint here is trained at these frame rates
and on this skeleton. Results depend on the machine and its load; say which when quoting them.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from mocapbench import live
from mocapbench.cli.replay import load_frames
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.methods import create_method


def _method(name: str, skeleton, fps: float):
    if name.startswith("gru"):
        return create_method(name, device="cpu").initialise(skeleton, fps)
    return create_method(name)


def serve(args) -> int:
    """The child: clean stream ``--in`` into ``--out`` until the source has been silent 3 s."""
    lsl = live.pylsl()
    inlet, info = live.open_inlet(args.inp, 20.0)
    desc = live.describe(info)
    proc = live.LiveProcessor(live.StreamDenoiser(_method(args.serve, desc.skeleton, desc.fps), desc.skeleton,
                                                  desc.fps))
    outlet = lsl.StreamOutlet(live.stream_info(args.out, desc.skeleton, desc.fps))
    stop = threading.Event()

    def watchdog():
        seen, since = -1, time.monotonic()
        while not stop.wait(0.2):
            if proc.stats.frames_in != seen:
                seen, since = proc.stats.frames_in, time.monotonic()
            elif seen > 0 and time.monotonic() - since > 3.0:
                stop.set()

    threading.Thread(target=watchdog, daemon=True).start()
    print("ready", flush=True)
    stats = live.run_stream(proc, inlet, outlet, stop=stop, log=lambda s: None)
    print(json.dumps({"compute_ms": stats.summary()["compute_ms"], "dropped": stats.dropped}), flush=True)
    return 0


def measure(method: str, fps: float, seconds: float, path: str) -> dict:
    lsl = live.pylsl()
    capture, frames = load_frames(path, noise="paper", seed=0)
    n = int(round(seconds * fps))
    reps = -(-n // len(frames))
    frames = np.concatenate([frames] * reps)[:n]
    tag = f"{method}-{int(fps)}-{time.monotonic_ns()}"
    outlet = lsl.StreamOutlet(live.stream_info("lat-raw-" + tag, capture.skeleton, fps))
    child = subprocess.Popen([sys.executable, __file__, "--serve", method, "--in", "lat-raw-" + tag,
                              "--out", "lat-clean-" + tag], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                             text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        inlet, _ = live.open_inlet("lat-clean-" + tag, 20.0)
        inlet.open_stream(timeout=10.0)
        arrivals: dict = {}

        def collect():
            end = time.monotonic() + seconds + 10
            while len(arrivals) < n and time.monotonic() < end:
                sample, ts = inlet.pull_sample(timeout=0.5)
                if sample is not None:
                    arrivals[ts] = lsl.local_clock()

        receiver = threading.Thread(target=collect, daemon=True)
        receiver.start()
        time.sleep(1.0)
        due: list = []
        live.replay(outlet, frames, fps, on_frame=lambda i, t: due.append(t))
        receiver.join()
        report = json.loads(child.stdout.readline())
    finally:
        child.wait(20)
    skip = int(fps)  # the first second is warm-up
    lat = np.array([arrivals[t] - t for t in due[skip:] if t in arrivals]) * 1e3
    lost = sum(t not in arrivals for t in due)
    return {"method": method, "fps": fps, "seconds": seconds, "frames": n, "p50_ms": float(np.percentile(lat, 50)),
            "p99_ms": float(np.percentile(lat, 99)), "max_ms": float(lat.max()), "dropped": lost,
            "stream_dropped": report["dropped"], "compute_ms": report["compute_ms"]}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fps", type=float, nargs="+", default=[120.0, 240.0])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--methods", nargs="+", default=["kalman-causal", "one-euro", "gru-1x512", "gru-1x1024"])
    p.add_argument("--json", default=None, help="also write the results here")
    p.add_argument("--serve", default=None, help=argparse.SUPPRESS)
    p.add_argument("--in", dest="inp", default=None, help=argparse.SUPPRESS)
    p.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.serve:
        return serve(args)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for fps in args.fps:
            path = Path(tmp) / f"capture{int(fps)}.bvh"
            path.write_text(cmu_style_bvh(480, fps, 0))
            for method in args.methods:
                row = measure(method, fps, args.seconds, str(path))
                rows.append(row)
                c = row["compute_ms"]
                print(f"{method:14s} {fps:5.0f} fps {args.seconds:5.0f} s: latency p50 {row['p50_ms']:6.2f} "
                      f"p99 {row['p99_ms']:6.2f} max {row['max_ms']:7.2f} ms, dropped {row['dropped']} "
                      f"(stream {row['stream_dropped']}); compute p50 {c['p50']:.3f} p99 {c['p99']:.3f} ms",
                      flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
