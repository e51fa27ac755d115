"""Live mode: the per-frame steppers equal whole-clip denoise; world frames round-trip; LSL
loopback (replay -> stream -> a test inlet) equals offline denoise; faults keep it alive."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from mocapbench import live
from mocapbench.cli import main
from mocapbench.datasets import bvh as bvhfile
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.datasets.representation import to_world
from mocapbench.errors import MocapbenchError, ParameterError
from mocapbench.methods import create_method
from mocapbench.methods._robust import CausalDetector, detect_outliers
from mocapbench.methods.conformance import FPS, toy_clip, toy_sample, toy_skeleton
from mocapbench.noise import corrupt

SK = toy_skeleton()
T = 240


def _inputs():
    """(noisy, mask) pairs: bursts and dropouts, the paper noise, a joint unseen for 40 frames."""
    _, noisy, mask = toy_sample(0, T)
    paper = corrupt(toy_clip(3, T), "paper", 0)
    late = mask.copy()
    late[:40, 3] = False
    return [(noisy, mask), (paper.noisy, paper.mask), (noisy, late)]


def _stepped(method, noisy, mask):
    st = live.StreamDenoiser(method, SK, FPS)
    return np.stack([st.step(noisy[t], mask[t]) for t in range(len(noisy))])


def test_causal_detector_steps_equal_the_whole_clip():
    for noisy, mask in _inputs():
        whole = detect_outliers(noisy, mask, SK, FPS, causal=True)
        det = CausalDetector(SK, FPS)
        stepped = np.stack([det.step(noisy[t], mask[t]) for t in range(len(noisy))])
        assert (~whole & mask).sum() > 10  # the detector does flag entries here
        np.testing.assert_array_equal(stepped, whole)


CLASSICAL = [
    ("kalman-causal", {}),
    ("kalman-causal", {"gate": 0.999, "robust": False}),
    ("kalman-causal", {"model": "ca", "outlier_noise": "drop"}),
    ("butterworth-causal", {}),
    ("butterworth-causal", {"fill": "hold", "reject_outliers": False}),
    ("one-euro", {}),
    ("one-euro", {"fill": "hold"}),
    ("one-euro+kalman-causal", {}),
]


@pytest.mark.parametrize("name,params", CLASSICAL)
def test_classical_stream_equals_denoise(name, params):
    for noisy, mask in _inputs():
        method = create_method(name, **params)
        whole = method.denoise(noisy.copy(), mask.copy(), SK, FPS)
        np.testing.assert_allclose(_stepped(method, noisy, mask), whole, rtol=0, atol=1e-9)


def test_pca_stream_equals_denoise():
    method = create_method("pca").fit([toy_clip(s, name=f"t{s}") for s in range(3)], noise="paper", seed=0)
    for noisy, mask in _inputs():
        np.testing.assert_allclose(_stepped(method, noisy, mask), method.denoise(noisy, mask, SK, FPS),
                                   rtol=0, atol=1e-9)


@pytest.mark.parametrize("params", [{}, {"mask_input": True, "gated": True}])
def test_gru_stream_equals_denoise(params):
    pytest.importorskip("torch")
    method = create_method("gru-1x512", hidden=32, device="cpu", **params).initialise(SK, FPS)
    for noisy, mask in _inputs()[:2]:
        np.testing.assert_allclose(_stepped(method, noisy, mask), method.denoise(noisy, mask, SK, FPS),
                                   rtol=0, atol=1e-5)


def test_reset_starts_a_new_clip():
    noisy, mask = _inputs()[1]
    method = create_method("kalman-causal")
    st = live.StreamDenoiser(method, SK, FPS)
    for t in range(50):
        st.step(noisy[t], mask[t])
    st.reset()
    again = np.stack([st.step(noisy[t], mask[t]) for t in range(T)])
    np.testing.assert_allclose(again, method.denoise(noisy, mask, SK, FPS), rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", ["kalman", "pca-window", "butterworth"])
def test_offline_methods_are_refused(name):
    with pytest.raises(live.NotStreamableError, match="offline.*--lookahead"):
        live.StreamDenoiser(create_method(name), SK, FPS)


def test_cli_refuses_an_offline_method_before_waiting_for_a_stream(capsys):
    _lsl()
    assert main(["stream", "--method", "kalman", "--in", "nowhere", "--out", "x", "--timeout", "30"]) == 2
    err = capsys.readouterr().err
    assert "offline" in err and "--lookahead" in err and len(err.strip().splitlines()) == 1


def test_a_causal_method_takes_no_lookahead():
    with pytest.raises(ParameterError, match="causal"):
        live.StreamDenoiser(create_method("one-euro"), SK, FPS, lookahead=3)


def test_lookahead_runs_n_frames_behind_on_its_window():
    """With the window covering the whole prefix, step t returns denoise(frames 0..t)[t - N],
    and flush the last N frames of denoise of the whole clip."""
    noisy, mask = _inputs()[0]
    noisy, mask, n = noisy[:60], mask[:60], 4
    method = create_method("kalman")
    st = live.StreamDenoiser(method, SK, FPS, lookahead=n, history=100)
    assert st.latency_frames == n
    outs = [st.step(noisy[t], mask[t]) for t in range(60)]
    assert all(o is None for o in outs[:n])
    for t in (n, 20, 59):
        ref = method.denoise(noisy[: t + 1], mask[: t + 1], SK, FPS)[t - n]
        np.testing.assert_allclose(outs[t], ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.stack(st.flush()), method.denoise(noisy, mask, SK, FPS)[-n:], rtol=0, atol=1e-12)


def test_non_finite_entries_count_as_unobserved():
    noisy, mask = _inputs()[0]
    method = create_method("one-euro")
    broken = noisy.copy()
    broken[~mask] = np.nan
    st = live.StreamDenoiser(method, SK, FPS)
    out = np.stack([st.step(broken[t], np.ones(SK.n_joints, bool)) for t in range(T)])
    assert st.invalid == int((~mask).sum())
    np.testing.assert_allclose(out, method.denoise(noisy, mask, SK, FPS), rtol=0, atol=1e-12)


def test_world_frames_round_trip_to_the_representation():
    paper = corrupt(toy_clip(3, T), "paper", 0)
    origin = np.array([1.0, 0.9, -2.0])
    world = live.replay_world(paper.noisy, paper.mask, SK.root, origin)
    assert np.isnan(world[~paper.mask]).all() and np.isfinite(world[0, SK.root]).all()
    codec = live.WorldCodec(SK)
    reps, masks = zip(*(codec.encode(w) for w in world))
    expected_mask = paper.mask.copy()
    expected_mask[0, SK.root] = True
    np.testing.assert_array_equal(np.stack(masks), expected_mask)
    expected = np.where(expected_mask[..., None], paper.noisy, 0.0)
    expected[0, SK.root] = 0.0
    np.testing.assert_allclose(np.stack(reps), expected, rtol=0, atol=1e-12)
    out = paper.clean.copy()
    out[0, SK.root] = 0.0
    decoded = np.stack([codec.decode(o) for o in out])
    np.testing.assert_allclose(decoded, to_world(out, SK.root, origin), rtol=0, atol=1e-12)


def test_processor_counts_faults_and_keeps_going():
    proc = live.LiveProcessor(live.StreamDenoiser(create_method("kalman-causal"), SK, FPS), max_abs=50.0)
    world = toy_clip(1, 20).world()
    samples = [w.ravel() for w in world]
    samples[5] = samples[5][:-3]  # wrong channel count
    samples[7] = samples[7].copy()
    samples[7][3:6] = np.nan  # a lost joint
    samples[9] = samples[9].copy()
    samples[9][6] = 1e9  # an absurd value
    samples[11] = samples[11].copy()
    samples[11][0] = np.inf
    outs = [proc.process(s) for s in samples]
    s = proc.stats
    assert (s.frames_in, s.frames_out, s.malformed, s.missing, s.bad_values) == (20, 20, 1, 1, 2)
    assert all(np.isfinite(o).all() for o in outs)


# -- Lab Streaming Layer, loopback only -------------------------------------------------
def _lsl():
    return pytest.importorskip("pylsl")


class _Collector(threading.Thread):
    """A test inlet on the cleaned stream, collecting (sample, timestamp) pairs."""

    def __init__(self, name: str, want: int, timeout: float = 20.0):
        super().__init__(daemon=True)
        self.inlet, info = live.open_inlet(name, 5.0)
        assert self.inlet is not None, f"stream {name} not found"
        self.inlet.open_stream(timeout=5.0)
        self.want, self.timeout = want, timeout
        self.samples, self.stamps = [], []

    def run(self):
        end = time.monotonic() + self.timeout
        while len(self.samples) < self.want and time.monotonic() < end:
            chunk, stamps = self.inlet.pull_chunk(timeout=0.1)
            self.samples += chunk
            self.stamps += stamps


def _start_stream(processor, in_name, out_name, skeleton, fps, **kwargs):
    inlet, _ = live.open_inlet(in_name, 5.0)
    outlet = _lsl().StreamOutlet(live.stream_info(out_name, skeleton, fps))
    stop = threading.Event()
    log: list = []
    box: dict = {}
    thread = threading.Thread(target=lambda: box.setdefault("stats", live.run_stream(
        processor, inlet, outlet, stop=stop, log=log.append, **kwargs)), daemon=True)
    thread.start()
    return stop, thread, log


def test_loopback_replay_stream_equals_offline_denoise():
    lsl = _lsl()
    paper = corrupt(toy_clip(3, T), "paper", 0)
    origin = np.array([0.5, 0.0, 1.0])
    frames = live.replay_world(paper.noisy, paper.mask, SK.root, origin)
    raw, clean = f"raw-{time.monotonic_ns()}", f"clean-{time.monotonic_ns()}"
    outlet = lsl.StreamOutlet(live.stream_info(raw, SK, FPS))
    info = live.open_inlet(raw, 5.0)[1]
    desc = live.describe(info)
    assert desc.skeleton.names == SK.names and desc.fps == FPS
    np.testing.assert_array_equal(desc.skeleton.parents, SK.parents)
    method = create_method("kalman-causal")
    proc = live.LiveProcessor(live.StreamDenoiser(method, desc.skeleton, desc.fps))
    stop, thread, _ = _start_stream(proc, raw, clean, SK, FPS)
    got = _Collector(clean, T)
    got.start()
    time.sleep(0.3)
    sent = live.replay(outlet, frames, FPS, rate=8.0)
    got.join()
    stop.set()
    thread.join(5)
    assert sent == T and len(got.samples) == T and proc.stats.dropped == 0
    mask = paper.mask.copy()
    mask[0, SK.root] = True
    offline = to_world(method.denoise(paper.noisy, mask, SK, FPS), SK.root, origin)
    np.testing.assert_allclose(np.array(got.samples).reshape(T, -1, 3), offline, rtol=0, atol=1e-5)
    assert np.all(np.diff(got.stamps) > 0)  # the source's timestamps, in order
    assert len(proc.stats.latency) == T and np.all(np.array(proc.stats.latency) >= 0)


def test_loopback_source_stops_restarts_and_sends_bad_samples():
    lsl = _lsl()
    world = toy_clip(2, 120).world()
    raw, clean = f"raw-{time.monotonic_ns()}", f"clean-{time.monotonic_ns()}"
    source_id = f"src-{raw}"
    outlet = lsl.StreamOutlet(live.stream_info(raw, SK, FPS, source_id=source_id))
    proc = live.LiveProcessor(live.StreamDenoiser(create_method("one-euro"), SK, FPS))
    stop, thread, log = _start_stream(proc, raw, clean, SK, FPS, lost_after=0.3)
    time.sleep(0.3)
    bad = world[:60].copy()
    bad[10, 2] = np.nan
    bad[20, 4] = 1e8
    live.replay(outlet, bad, FPS, rate=8.0)
    time.sleep(0.2)
    del outlet  # the source stops
    time.sleep(1.0)
    outlet = lsl.StreamOutlet(live.stream_info(raw, SK, FPS, source_id=source_id))  # and comes back
    deadline = time.monotonic() + 10
    while proc.stats.frames_in < 120 and time.monotonic() < deadline:
        live.replay(outlet, world[60:70], FPS, rate=8.0)
    stop.set()
    thread.join(5)
    s = proc.stats
    assert not thread.is_alive()
    assert s.reconnects == 1 and s.frames_in >= 70 and s.frames_out == s.frames_in
    assert s.missing >= 1 and s.bad_values >= 1
    assert any("lost" in line for line in log) and any("back" in line for line in log)
    assert all(np.isfinite(f).all() for f in proc.frames)


def test_a_stream_without_a_skeleton_is_an_input_error():
    lsl = _lsl()
    name = f"bare-{time.monotonic_ns()}"
    outlet = lsl.StreamOutlet(lsl.StreamInfo(name, "MoCap", 6, 30.0, lsl.cf_double64, name))
    info = live.open_inlet(name, 5.0)[1]
    with pytest.raises(MocapbenchError, match="--skeleton"):
        live.describe(info)
    del outlet


def test_cli_replay_then_stream_records_a_bvh(tmp_path, capsys):
    _lsl()
    capture = tmp_path / "capture.bvh"
    capture.write_text(cmu_style_bvh(120, 120, 0))
    name = f"cli-{time.monotonic_ns()}"
    replay = subprocess.Popen([sys.executable, "-m", "mocapbench.cli", "replay", str(capture), "--noise", "paper",
                               "--stream", name, "--wait", "30", "--rate", "2"], stderr=subprocess.PIPE, text=True)
    try:
        out = tmp_path / "clean.bvh"
        args = ["stream", "--method", "kalman-causal", "--in", name, "--out", name + "-clean", "--record", str(out),
                "--exit-after", "1", "--timeout", "20"]
        assert main(args) == 0
        summary = json.loads(capsys.readouterr().out)
        assert summary["frames_in"] == summary["frames_out"] == 120  # the whole clip: replay waited for it
        assert summary["missing"] > 0 and summary["latency_ms"]["p50"] > 0
        written = bvhfile.load(out)
        source = bvhfile.load(capture)
        assert written.n_frames == 120 and written.names == source.names and written.fps == source.fps
        assert np.isfinite(written.motion).all()
        assert main(args) == 2  # the record exists: never replaced without --force
        assert "already exists" in capsys.readouterr().err
    finally:
        replay.terminate()
        replay.wait(10)


def test_loopback_lookahead_publishes_every_frame_with_its_own_timestamp():
    lsl = _lsl()
    clip = toy_clip(4, 120)
    frames = clip.world()
    raw, clean = f"raw-{time.monotonic_ns()}", f"clean-{time.monotonic_ns()}"
    outlet = lsl.StreamOutlet(live.stream_info(raw, SK, FPS))
    proc = live.LiveProcessor(live.StreamDenoiser(create_method("kalman"), SK, FPS, lookahead=3, history=200))
    _, thread, _ = _start_stream(proc, raw, clean, SK, FPS, max_frames=120)
    got = _Collector(clean, 120)
    got.start()
    time.sleep(0.3)
    stamps: list = []
    live.replay(outlet, frames, FPS, rate=4.0, on_frame=lambda i, t: stamps.append(t))
    thread.join(20)  # after 120 frames in, the last 3 come out with the flush at the end
    got.join()
    assert len(got.samples) == 120
    np.testing.assert_allclose(got.stamps, stamps, rtol=0, atol=1e-6)
    # the last 3 frames' poses (root-relative; the root's path sums every frame's own window) are
    # the whole clip's smoother estimate
    offline = create_method("kalman").denoise(clip.positions, np.ones((120, SK.n_joints), bool), SK, FPS)[-3:]
    received = np.array(got.samples).reshape(120, -1, 3)[-3:]
    relative = received - received[:, SK.root : SK.root + 1]
    body = np.arange(SK.n_joints) != SK.root
    np.testing.assert_allclose(relative[:, body], offline[:, body], rtol=0, atol=1e-5)
