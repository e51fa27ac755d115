"""End-to-end latency of live mode over LSL loopback: replay -> stream -> a third inlet.

    python bench/live_latency.py [--fps 120 240] [--seconds 20] [--methods kalman-causal one-euro gru-1x512 gru-1x1024]
                                 [--concurrent] [--json OUT.json]
    python bench/live_latency.py --compute FRAMES [--fps ...] [--methods ...]

For every frame rate: this process publishes a looping capture (the CMU-style sample of
:mod:`mocapbench.testing.bvh_samples`, 31 joints, written at that rate, with the ``paper``
noise); for every method a child process (``--serve``) runs the stream loop of ``mocapbench
stream`` (:func:`mocapbench.live.run_stream`) on it, and another (``--receive``) receives the
cleaned stream on a third inlet (a process of its own, so that receiving never delays the
source). Without ``--concurrent`` the methods run one after another, each on a source of its
own; with it they all run at once from one source (one stream child and one receiver per
method), so one run of ``--seconds 600`` covers the 10-minute no-drop goal of every listed
method (under the load of all of them together: on a machine with fewer cores than
methods, they compete for the CPU).

Latency per frame = arrival at the third inlet minus the time the frame was due at the source
(its timestamp); p50, p99 and max over the run after a one-second warm-up, and the dropped
frames: sent but never received, plus those the stream counted. The child also reports its
compute time per frame (sample received -> cleaned frame ready). ``--compute FRAMES`` times
that stream loop alone, with no LSL (each method in a process of its own): wall and CPU
time per frame.

Methods with an ``initialise`` (the GRUs, ``smoothnet-causal-*``) run untrained weights of
the named size: latency is compute, which trained weights do not change, and no checkpoint
here is trained at these frame rates and on this skeleton. Results depend on the machine and
its load; say which when quoting them.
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
from typing import List, Sequence

import numpy as np

from mocapbench import live
from mocapbench.cli.replay import load_frames
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.methods import create_method


def _method(name: str, skeleton, fps: float):
    method = create_method(name)
    if hasattr(method, "initialise"):  # a learned family: untrained weights of the named size
        return create_method(name, device="cpu").initialise(skeleton, fps)
    if method.needs_fit:
        raise SystemExit(f"{name} needs a fit: this bench times methods that run untrained or untuned")
    return method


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


def receive(args) -> int:
    """The third inlet (a child of its own, so that receiving never delays the source): every
    sample of ``--in`` as (source timestamp, arrival on the LSL clock), until ``--frames``
    came, the stream has been silent ``--quiet`` seconds after its first sample, or
    ``--deadline`` seconds passed; written to ``--record`` (.npy, shape (N, 2))."""
    lsl = live.pylsl()
    inlet, _ = live.open_inlet(args.inp, 20.0)
    print("ready", flush=True)
    rows = np.empty((args.frames, 2))
    got, last = 0, None
    end = time.monotonic() + args.deadline
    while got < args.frames and time.monotonic() < end:
        sample, ts = inlet.pull_sample(timeout=0.5)
        if sample is None:
            if last is not None and time.monotonic() - last > args.quiet:
                break
            continue
        rows[got] = ts, lsl.local_clock()
        got += 1
        last = time.monotonic()
    np.save(args.record, rows[:got])
    print("done", flush=True)
    return 0


def compute(method: str, fps: float, n_frames: int, path: str) -> dict:
    """The per-frame compute of the stream loop without LSL: ``n_frames`` samples of the
    capture (as flat lists, as an inlet gives them) through :meth:`LiveProcessor.process`, in
    this process. Wall time per frame, and the thread's CPU time, which a loaded machine's
    preemptions do not inflate; p50, p99, max in ms."""
    capture, frames = load_frames(path, noise="paper", seed=0)
    reps = -(-n_frames // len(frames))
    samples = [row.ravel().tolist() for row in np.concatenate([frames] * reps)[:n_frames]]
    proc = live.LiveProcessor(live.StreamDenoiser(_method(method, capture.skeleton, fps), capture.skeleton, fps))
    proc.warm_up()
    wall, cpu = np.empty(n_frames), np.empty(n_frames)
    for i, sample in enumerate(samples):
        w0, c0 = time.perf_counter(), time.thread_time()
        proc.process(sample)
        cpu[i], wall[i] = time.thread_time() - c0, time.perf_counter() - w0

    def ms(v):
        return {"p50": float(np.percentile(v, 50) * 1e3), "p99": float(np.percentile(v, 99) * 1e3),
                "max": float(v.max() * 1e3)}

    return {"method": method, "fps": fps, "frames": n_frames, "wall_ms": ms(wall), "cpu_ms": ms(cpu)}


def _compute_alone(method: str, fps: float, n_frames: int, path: str, tmp: Path) -> dict:
    """:func:`compute` in a child process of its own: a method timed after another in one
    process inherits its state (torch's worker threads, which a SmoothNet's pass woke, then
    slowed a GRU's steps several times over here)."""
    out = tmp / f"compute-{method}-{int(fps)}.json"
    subprocess.run([sys.executable, __file__, "--compute-one", method, "--capture", path, "--fps", str(fps),
                    "--compute", str(n_frames), "--json", str(out)], check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    return json.loads(out.read_text())


def _child(*argv: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, *argv], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True)


def _ready(child: subprocess.Popen, what: str) -> None:
    line = child.stdout.readline().strip()
    if line != "ready":
        child.kill()
        raise SystemExit(f"{what} did not start (said {line!r}); run it alone with --serve to see why")


def _report(child: subprocess.Popen, method: str) -> dict:
    line = child.stdout.readline().strip()
    if not line:
        raise SystemExit(f"the stream child of {method} stopped without a report; run it alone with --serve")
    return json.loads(line)


def measure(methods: Sequence[str], fps: float, seconds: float, path: str, tmp: Path) -> List[dict]:
    """One replay source at ``fps`` for ``seconds``, and for every method at once one stream
    child cleaning it and one receiver child (the module docstring); a row per method."""
    lsl = live.pylsl()
    capture, frames = load_frames(path, noise="paper", seed=0)
    n = int(round(seconds * fps))
    reps = -(-n // len(frames))
    frames = np.concatenate([frames] * reps)[:n]
    tag = f"{int(fps)}-{time.monotonic_ns()}"
    raw = "lat-raw-" + tag
    outlet = lsl.StreamOutlet(live.stream_info(raw, capture.skeleton, fps))
    servers, receivers = {}, {}
    try:
        for m in methods:
            servers[m] = _child("--serve", m, "--in", raw, "--out", f"lat-clean-{m}-{tag}")
        for m in methods:
            _ready(servers[m], f"the stream child of {m}")
        for m in methods:
            receivers[m] = _child("--receive", "--in", f"lat-clean-{m}-{tag}", "--frames", str(n),
                                  "--deadline", str(seconds + 60.0), "--record", str(tmp / f"{m}-{tag}.npy"))
        for m in methods:
            _ready(receivers[m], f"the receiver of {m}")
        time.sleep(1.0)  # the receivers' and the children's subscriptions settle
        due: list = []
        live.replay(outlet, frames, fps, on_frame=lambda i, t: due.append(t))
        reports = {m: _report(servers[m], m) for m in methods}
        for m in methods:
            receivers[m].wait(seconds + 90.0)
    finally:
        for child in list(servers.values()) + list(receivers.values()):
            try:
                child.wait(20)
            except subprocess.TimeoutExpired:
                child.kill()
    due = np.array(due)
    skip = due[int(fps)] if len(due) > int(fps) else -np.inf  # the first second is warm-up
    rows = []
    for m in methods:
        got = np.load(tmp / f"{m}-{tag}.npy")
        arrival = dict(zip(got[:, 0].tolist(), got[:, 1].tolist()))
        lat = np.array([arrival[t] - t for t in due.tolist() if t >= skip and t in arrival]) * 1e3
        lost = sum(t not in arrival for t in due.tolist())
        if not len(lat):
            raise SystemExit(f"{m}: no cleaned frame arrived")
        rows.append({"method": m, "fps": fps, "seconds": seconds, "frames": n, "concurrent": len(methods),
                     "p50_ms": float(np.percentile(lat, 50)), "p99_ms": float(np.percentile(lat, 99)),
                     "max_ms": float(lat.max()), "dropped": lost, "stream_dropped": reports[m]["dropped"],
                     "compute_ms": reports[m]["compute_ms"]})
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fps", type=float, nargs="+", default=[120.0, 240.0])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--methods", nargs="+", default=["kalman-causal", "one-euro", "gru-1x512", "gru-1x1024"])
    p.add_argument("--concurrent", action="store_true",
                   help="run every method at once from one replay source (one stream child and one receiver each)")
    p.add_argument("--compute", type=int, default=0, metavar="FRAMES",
                   help="instead: time FRAMES frames of each method's stream loop, no LSL (a process each)")
    p.add_argument("--json", default=None, help="also write the results here")
    p.add_argument("--serve", default=None, help=argparse.SUPPRESS)
    p.add_argument("--receive", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--in", dest="inp", default=None, help=argparse.SUPPRESS)
    p.add_argument("--out", default=None, help=argparse.SUPPRESS)
    p.add_argument("--frames", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--deadline", type=float, default=60.0, help=argparse.SUPPRESS)
    p.add_argument("--quiet", type=float, default=5.0, help=argparse.SUPPRESS)
    p.add_argument("--record", default=None, help=argparse.SUPPRESS)
    p.add_argument("--compute-one", default=None, help=argparse.SUPPRESS)
    p.add_argument("--capture", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.serve:
        return serve(args)
    if args.compute_one:
        row = compute(args.compute_one, args.fps[0], args.compute, args.capture)
        Path(args.json).write_text(json.dumps(row) + "\n")
        return 0
    if args.receive:
        return receive(args)
    if not args.compute and not args.seconds > 1:
        p.error("--seconds must exceed the one-second warm-up")
    groups = [args.methods] if args.concurrent else [[m] for m in args.methods]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for fps in args.fps:
            path = Path(tmp) / f"capture{int(fps)}.bvh"
            path.write_text(cmu_style_bvh(480, fps, 0))
            if args.compute:
                for method in args.methods:
                    row = _compute_alone(method, fps, args.compute, str(path), Path(tmp))
                    rows.append(row)
                    w, c = row["wall_ms"], row["cpu_ms"]
                    print(f"{method:14s} {fps:5.0f} fps {args.compute} frames: compute p50 {w['p50']:.3f} "
                          f"p99 {w['p99']:.3f} max {w['max']:.3f} ms (CPU time p50 {c['p50']:.3f} "
                          f"p99 {c['p99']:.3f} ms)", flush=True)
                continue
            if args.concurrent:
                print(f"{len(args.methods)} methods at once from one source, {fps:g} fps, {args.seconds:g} s:",
                      flush=True)
            for group in groups:
                for row in measure(group, fps, args.seconds, str(path), Path(tmp)):
                    rows.append(row)
                    c = row["compute_ms"]
                    print(f"{row['method']:14s} {fps:5.0f} fps {args.seconds:5.0f} s: latency p50 {row['p50_ms']:6.2f} "
                          f"p99 {row['p99_ms']:6.2f} max {row['max_ms']:7.2f} ms, dropped {row['dropped']} "
                          f"(stream {row['stream_dropped']}); compute p50 {c['p50']:.3f} p99 {c['p99']:.3f} ms",
                          flush=True)
    if args.json:
        out = Path(args.json)
        part = out.with_name(out.name + ".part")
        part.write_text(json.dumps(rows, indent=1) + "\n")
        part.replace(out)  # atomic: a reader never sees half a file
    return 0


if __name__ == "__main__":
    sys.exit(main())
