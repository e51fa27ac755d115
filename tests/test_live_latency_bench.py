"""bench/live_latency.py: the concurrent mode runs every method at once from one source and
reports each; the compute mode times the stream loop alone."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "live_latency.py"


def _run(tmp_path, *argv, timeout):
    out = tmp_path / "rows.json"
    proc = subprocess.run([sys.executable, str(BENCH), *argv, "--json", str(out)], capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout, json.loads(out.read_text())


def test_concurrent_mode_serves_every_method_from_one_source(tmp_path):
    pytest.importorskip("pylsl")
    methods = ["kalman-causal", "identity"]
    stdout, rows = _run(tmp_path, "--concurrent", "--seconds", "5", "--fps", "120", "--methods", *methods,
                        timeout=240)
    assert "2 methods at once from one source" in stdout
    assert [r["method"] for r in rows] == methods
    for r in rows:
        assert r["frames"] == 600 and r["concurrent"] == 2 and r["fps"] == 120.0
        assert r["dropped"] == 0 and r["stream_dropped"] == 0  # loopback, well within the buffers
        assert 0 < r["p50_ms"] <= r["p99_ms"] <= r["max_ms"]
        c = r["compute_ms"]
        assert 0 < c["p50"] <= c["p99"] <= c["max"]
        # end to end includes the compute of the frame and two LSL hops
        assert r["p50_ms"] > c["p50"]
        assert f"{r['method']:14s}   120 fps     5 s: latency p50" in stdout


def test_compute_mode_times_the_stream_loop_without_lsl(tmp_path):
    stdout, rows = _run(tmp_path, "--compute", "300", "--fps", "120", "--methods", "identity", "kalman-causal",
                        timeout=120)
    assert [r["method"] for r in rows] == ["identity", "kalman-causal"]
    for r in rows:
        assert r["frames"] == 300
        for key in ("wall_ms", "cpu_ms"):
            assert 0 < r[key]["p50"] <= r[key]["p99"] <= r[key]["max"]
    # the detector and the filter cost more than passing the frame through
    assert rows[1]["cpu_ms"]["p50"] > rows[0]["cpu_ms"]["p50"]
