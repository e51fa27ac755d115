"""Diagnostics for captures without ground truth: hand-worked values of each measure, the
warnings, and what ``denoise`` prints and reports."""

import json

import numpy as np
import pytest

from mocapbench import diagnostics as dg
from mocapbench import diagnostics_report as rp
from mocapbench.cli import main
from mocapbench.testing.bvh_samples import cmu_style_bvh

PARENTS = np.array([-1, 0, 1])
NAMES = ["Hips", "Spine", "Head"]


def _still(t=120):
    """A body standing still: root at 1 m, spine 0.3 m above, head 0.2 m above that."""
    x = np.zeros((t, 3, 3))
    x[:, 0, 1], x[:, 1, 1], x[:, 2, 1] = 1.0, 1.3, 1.5
    return x


def test_bone_spread_hand_worked():
    x = _still(4)
    x[1::2, 2, 1] = 1.7  # head bone alternates 0.2 and 0.4 m: std 0.1 m
    spread = dg.bone_spread(x, PARENTS)
    assert np.isnan(spread[0]) and spread[1] == pytest.approx(0.0) and spread[2] == pytest.approx(0.1)


def test_speeds_accelerations_and_bones_hand_worked():
    """A joint moving 3 mm along x and 4 mm along y per frame at 100 fps: 0.5 m/s, no
    acceleration until it stops, then 0.5 / 0.01 = 50 m/s^2 at the stop."""
    fps = 100.0
    x = _still(6)
    steps = np.array([0, 1, 2, 3, 3, 3])[:, None] * np.array([0.003, 0.004, 0.0])
    x[:, 2] += steps
    np.testing.assert_allclose(dg.speeds(x, fps)[:, 2], [0.5, 0.5, 0.5, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(dg.accelerations(x, fps)[:, 2], [0.0, 0.0, 50.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(dg.bone_lengths(x, PARENTS)[:, 1], 0.3, atol=1e-12)
    np.testing.assert_allclose(dg.bone_lengths(x, PARENTS)[:, 2], np.hypot(0.2 + steps[:, 1], steps[:, 0]),
                               atol=1e-12)


def test_jitter_is_the_band_above_the_cutoff():
    fps, t = 100.0, 200
    time = np.arange(t) / fps
    x = _still(t)
    x[:, 2, 0] += 0.004 * np.sin(2 * np.pi * 10 * time)  # 10 Hz, 4 mm amplitude: RMS 4/sqrt(2) mm
    x[:, 1, 0] += 0.05 * np.sin(2 * np.pi * 1 * time)  # 1 Hz movement: not jitter
    rms = dg.jitter_rms(x, fps, cutoff_hz=6.0)
    # The clip is not a whole number of periods of its line-removed signal, so a little leaks.
    assert rms[2] == pytest.approx(0.004 / np.sqrt(2), rel=0.02)
    assert rms[0] == pytest.approx(0.0, abs=1e-15) and rms[1] < 0.006 * 0.05
    x[:, 0, 2] += np.linspace(0, 3, t)  # walking in a straight line adds no jitter
    assert dg.jitter_rms(x, fps)[0] == pytest.approx(0.0, abs=1e-12)


def test_a_spike_is_counted_and_removing_it_clears_the_count():
    fps = 30.0
    before = _still()
    before[:, 2, 0] = 0.001 * np.sin(np.arange(120) / 5)  # slow sway, so thresholds are finite
    after = before.copy()
    before[50, 2, 0] += 0.3  # one frame 30 cm off
    d = dg.diagnose(before, after, PARENTS, fps, NAMES)
    head = d["per_joint"][2]
    assert head["speed_outliers"] == [3, 0]  # frames 49, 50 and 51 touch a fast step
    assert head["accel_outliers"] == [5, 0]  # frames 48..52 take part in a large second difference
    assert head["change_max_frame"] == 50 and head["change_max_mm"] == pytest.approx(300.0)
    assert d["change"]["max_joint"] == "Head" and d["change"]["frames"][0] == [50, pytest.approx(100.0)]
    assert d["warnings"] == []  # only the glitch moved: clean-looking stretches are untouched
    assert d["clean"]["change_mean_mm"] == pytest.approx(0.0)


def test_unchanged_output_has_zero_change_and_no_warning():
    x = _still()
    d = dg.diagnose(x, x.copy(), PARENTS, 30.0, NAMES)
    assert d["change"]["mean_mm"] == 0.0 and d["root"]["change_max_mm"] == 0.0 and d["warnings"] == []
    assert d["clean"]["fraction"] == 1.0


def test_moving_clean_motion_warns_and_moving_the_root_far_warns():
    x = _still()
    d = dg.diagnose(x, x + [0.01, 0, 0], PARENTS, 30.0, NAMES)  # everything 1 cm sideways
    assert d["clean"]["change_mean_mm"] == pytest.approx(10.0)
    assert d["clean"]["motion_change_mm"] == pytest.approx(10.0)  # a shift is all low frequency
    assert len(d["warnings"]) == 1 and d["warnings"][0].startswith(
        "the method changed the motion of clean-looking stretches (100% of joint-frames) by 10.0 mm on "
        "average below 6 Hz, more than 5 mm")
    d = dg.diagnose(x, x + [0.01, 0, 0], PARENTS, 30.0, NAMES, clean_tol_mm=20.0)
    assert d["warnings"] == []
    d = dg.diagnose(x, x + [0.08, 0, 0], PARENTS, 30.0, NAMES)
    assert any(w.startswith("the method moved the root by up to 80 mm (more than 50 mm)") for w in d["warnings"])


def test_removing_only_jitter_is_not_a_motion_change():
    fps, t = 100.0, 200
    time = np.arange(t) / fps
    clean = _still(t)
    clean[:, :, 2] += 0.5 * time[:, None]  # walking forwards at 0.5 m/s
    noisy = clean.copy()
    noisy[:, 1:, 0] += 0.012 * np.sin(2 * np.pi * 12 * time)[:, None]  # 12 Hz, 12 mm, not the root
    d = dg.diagnose(noisy, clean, PARENTS, fps, NAMES)
    assert d["per_joint"][2]["change_mean_mm"] > 5.0  # it moved the joints by more than the tolerance...
    assert d["per_joint"][2]["motion_change_mm"] < 0.1 * d["per_joint"][2]["change_mean_mm"]
    assert d["warnings"] == []  # ...but only by the jitter it removed
    assert d["totals"]["jitter_mm"][1] == pytest.approx(0.0, abs=1e-9)
    low, high = dg.split_bands(noisy, fps)
    np.testing.assert_allclose(low + high, noisy, atol=1e-12)


def test_clean_looking_excludes_outliers_missing_and_broken_bones():
    x = _still()
    x[60, 1, 1] += 0.05  # a spine glitch: bone lengths off by 5 cm
    missing = np.zeros((120, 3), dtype=bool)
    missing[10, 0] = True
    clean = dg.clean_looking(x, PARENTS, 30.0, missing)
    assert not clean[58:63, 1].any() and clean[:56, 1].all() and clean[65:, 1].all()
    assert not clean[8:13, 0].any() and clean[20:, 0].all()


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="differ"):
        dg.diagnose(_still(10), _still(11), PARENTS, 30.0, NAMES)
    with pytest.raises(ValueError, match=r"\(T, J, 3\)"):
        dg.diagnose(np.zeros((10, 3)), np.zeros((10, 3)), PARENTS, 30.0, NAMES)


def test_markdown_report_lists_every_joint():
    x = _still()
    d = dg.diagnose(x, x + [0.01, 0, 0], PARENTS, 30.0, NAMES)
    text = rp.markdown(d, {"input": "a.bvh", "output": "b.bvh", "method": "m"})
    assert text.startswith("# Denoising report: a.bvh\n")
    assert "## Warnings" in text and "## Per joint" in text
    rows = [line for line in text.splitlines() if line.startswith("| ") and "joint" not in line]
    assert [r.split(" | ")[0][2:] for r in rows] == NAMES
    assert "| Head | 10 | 10 @0 | 10 |" in text


@pytest.fixture()
def capture(tmp_path):
    path = tmp_path / "take.bvh"
    path.write_text(cmu_style_bvh(n_frames=90, fps=60, seed=2))
    return path


def test_denoise_summary_and_reports(capture, tmp_path, capsys):
    out = tmp_path / "take.clean.bvh"
    md = tmp_path / "report.md"
    assert main(["denoise", str(capture), "-m", "savgol", "--units", "cm", "-o", str(out), "--report", str(md)]) == 0
    text = capsys.readouterr().out
    for label in ("changed", "motion", "jitter", "bones", "outliers", "root", "report"):
        assert f"\n  {label:<11} " in text
    report = md.read_text()
    assert "## Per joint" in report and "take.bvh" in report
    html = tmp_path / "report.html"
    assert main(["denoise", str(capture), "-m", "savgol", "--units", "cm", "-o", str(out), "--force",
                 "--report", str(html), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    d = summary["diagnostics"]
    assert summary["report"] == str(html) and len(d["per_joint"]) == summary["joints"]
    page = html.read_text()
    assert page.count("src='data:image/png;base64,") == summary["joints"]
    assert page.startswith("<!doctype html>") and "Per-joint plots" in page
    # An existing report is not replaced without --force, and nothing is written.
    out.unlink()
    assert main(["denoise", str(capture), "-m", "savgol", "--units", "cm", "-o", str(out), "--report", str(md)]) == 2
    assert "report.md already exists; pass --force" in capsys.readouterr().err and not out.exists()


def test_report_format_for_several_inputs(capture, tmp_path, capsys):
    second = tmp_path / "take2.bvh"
    second.write_text(capture.read_text())
    outdir = tmp_path / "clean"
    assert main(["denoise", str(capture), str(second), "-m", "identity", "--units", "cm", "-o", str(outdir),
                 "--report", "md", "-q"]) == 0
    assert (outdir / "take.report.md").exists() and (outdir / "take2.report.md").exists()
    assert main(["denoise", str(capture), "-m", "identity", "-o", str(tmp_path / "x.bvh"), "--report", "r.pdf"]) == 2
    assert "--report r.pdf must end in .html or .md" in capsys.readouterr().err


def test_quiet_still_warns_on_stderr(tmp_path, capsys):
    # A clean capture that a heavy-handed smoother reshapes: one warning line, nothing on stdout.
    src = tmp_path / "walk.bvh"
    src.write_text(cmu_style_bvh(n_frames=120, fps=120, seed=4))
    out = tmp_path / "walk.clean.bvh"
    assert main(["denoise", str(src), "-m", "savgol", "-p", "window=101", "--units", "cm", "-o", str(out),
                 "-q"]) == 0
    got = capsys.readouterr()
    assert got.out == ""
    lines = got.err.strip().splitlines()
    assert lines and all(line.startswith(f"mocapbench denoise: {src}: warning: ") for line in lines)
    assert any("changed the motion of clean-looking stretches" in line for line in lines)


def test_the_change_below_the_cut_off_is_the_low_band_of_the_change():
    """diagnose takes the low band of after - before as the difference of the two captures'
    low bands (the band split is linear); it equals the split of the difference itself."""
    rng = np.random.default_rng(2)
    t, j, fps = 300, 4, 60.0
    before = np.cumsum(rng.normal(0, 0.01, (t, j, 3)), axis=0)
    after = before + 0.02 * np.sin(np.arange(t) / 9.0)[:, None, None] + rng.normal(0, 0.003, (t, j, 3))
    d = dg.diagnose(before, after, [-1, 0, 1, 1], fps)
    want = np.linalg.norm(dg.split_bands(after - before, fps, d["settings"]["cutoff_hz"])[0], axis=-1).mean(axis=0)
    got = [row["motion_change_mm"] / 1000.0 for row in d["per_joint"]]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert 0.003 < min(got) < max(got) < 0.05  # the sine's 2 cm below the cut-off, the noise above it
