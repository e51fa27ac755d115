"""``mocapbench denoise``: noisy BVH in, cleaned BVH out (mocapbench.denoise and its CLI)."""

import json
import os

import numpy as np
import pytest

from mocapbench.methods import create_method

from mocapbench import denoise as dn
from mocapbench import io as outio
from mocapbench.cli import build_parser, main
from mocapbench.datasets import bvh
from mocapbench.datasets.bvh_dataset import body_joints
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.errors import InputError, MocapbenchError
from mocapbench.testing.noisy_bvh import make_noisy, with_position_channels
from mocapbench.viewer import extract_data, load_clip, sidecar_path, write_viewer

SHARED_CLIP = "walk_normal_001"  # 195 frames at 30 fps
TRAVELLING_ROOT_CLIP = "walk_normal_002"  # joint_Root moves (README of the shared data)


def rel_error_mm(world, clean_world, scale, where=None):
    """Mean root-relative joint distance (mm) over non-root body joints."""
    d = np.linalg.norm((world - world[:, :1]) - (clean_world - clean_world[:, :1]), axis=-1)[:, 1:]
    if where is not None:
        d = d[where[:, 1:]]
    return float(d.mean() * scale * 1000)


def bone_lengths(b):
    body = body_joints(b.skeleton)
    pos = b.positions()
    return np.linalg.norm(pos[:, body[1:]] - pos[:, b.skeleton.parents[body[1:]]], axis=-1)


def same_layout(a, b):
    sa, sb = a.skeleton, b.skeleton
    assert sa.names == sb.names and np.array_equal(sa.parents, sb.parents)
    assert sa.channels == sb.channels
    assert [p for p, _ in sa.end_sites] == [p for p, _ in sb.end_sites]
    for (_, oa), (_, ob) in zip(sa.end_sites, sb.end_sites):
        np.testing.assert_array_equal(oa, ob)
    assert a.frame_time == b.frame_time and a.n_frames == b.n_frames


class Case:
    """A clean file, its noisy version (saved to disk) and the noise behind it."""

    def __init__(self, folder, clean, seed=0):
        self.clean = clean
        self.noise = make_noisy(clean, seed=seed)
        self.folder = folder
        self.clean_path = folder / "clean.bvh"
        self.noisy_path = folder / "noisy.bvh"
        bvh.save(clean, self.clean_path)
        bvh.save(self.noise.bvh, self.noisy_path)
        self.body = body_joints(clean.skeleton)
        self.clean_world = clean.positions()[:, self.body]
        self.scale = self.noise.scale

    def noisy_error_mm(self):
        """Root-relative error of the noisy file against the clean one, over the entries it
        really observes (zeroed joints and frames with a zeroed root left out)."""
        world = bvh.load(self.noisy_path).positions()[:, self.body]
        seen = ~self.noise.zeroed & ~self.noise.zeroed[:, :1]
        return rel_error_mm(world, self.clean_world, self.scale, seen)


@pytest.fixture(scope="module")
def cmu6(tmp_path_factory):
    """A CMU-style body with 6 channels per joint: the noise goes in exactly."""
    clean = with_position_channels(bvh.loads(cmu_style_bvh(n_frames=120, fps=120, seed=3), path="cmu.bvh"))
    return Case(tmp_path_factory.mktemp("cmu6"), clean)


@pytest.fixture(scope="module")
def cmu3(tmp_path_factory):
    """The CMU-style file itself (3 rotation channels per joint): the noise goes in by IK."""
    clean = bvh.loads(cmu_style_bvh(n_frames=120, fps=120, seed=3), path="cmu.bvh")
    return Case(tmp_path_factory.mktemp("cmu3"), clean)


@pytest.fixture(scope="module")
def shared(bandai_files, tmp_path_factory):
    f = next(p for p in bandai_files if p.stem.endswith(SHARED_CLIP))
    return Case(tmp_path_factory.mktemp("shared"), bvh.load(f))


def run_file(case, out, method="linear-fill+ik", **options):
    m, fit = dn.prepare_method(method)
    opts = {"missing_zero": True, **options}
    return dn.denoise_file(case.noisy_path, out, m, method, fit=fit, **opts)


# -- the round trip ------------------------------------------------------------------------------
def check_round_trip(case, out, summary, method, recon_mean_mm, recon_max_mm, gain):
    """The output loads with the input's layout and bone lengths, reproduces the method's
    positions within the stated tolerance and is closer to the clean clip than the noisy file."""
    cleaned = bvh.load(out)
    noisy = bvh.load(case.noisy_path)
    same_layout(cleaned, noisy)
    # Bone lengths are the file's OFFSETs, in every frame.
    lengths = bone_lengths(cleaned)
    want = np.linalg.norm(noisy.skeleton.offsets[case.body[1:]], axis=1)
    np.testing.assert_allclose(lengths, np.broadcast_to(want, lengths.shape), atol=1e-6 * want.max())
    # Position channels of non-root body joints hold their OFFSETs.
    sk = cleaned.skeleton
    for j in case.body[1:]:
        for n, c in enumerate(sk.channels[j]):
            if c in bvh.POSITION_CHANNELS:
                col = cleaned.motion[:, sk.channel_starts[j] + n]
                assert np.all(col == pytest.approx(sk.offsets[j, bvh.POSITION_CHANNELS.index(c)], abs=1e-9))
    # The file against the method's own denoised positions (recomputed independently).
    capture = dn.load_capture(case.noisy_path)
    m, _ = dn.prepare_method(method)
    result = dn.denoise_capture(capture, m, missing_zero=True)
    got = cleaned.positions()[:, case.body]
    d = np.linalg.norm(got - result.positions, axis=-1) * case.scale * 1000
    assert summary["reconstruction_mm"]["mean"] == pytest.approx(d.mean(), rel=1e-6, abs=1e-9)
    assert summary["reconstruction_mm"]["max"] == pytest.approx(d.max(), rel=1e-6, abs=1e-9)
    assert d.mean() < recon_mean_mm and d.max() < recon_max_mm
    # Closer to the clean clip than the noisy file.
    cleaned_err = rel_error_mm(got, case.clean_world, case.scale)
    noisy_err = case.noisy_error_mm()
    assert cleaned_err < gain * noisy_err, (cleaned_err, noisy_err)
    return d, cleaned_err, noisy_err


def test_round_trip_six_channel_file(cmu6, tmp_path):
    out = tmp_path / "cleaned.bvh"
    s = run_file(cmu6, out)
    d, cleaned_err, noisy_err = check_round_trip(cmu6, out, s, "linear-fill+ik", 1e-4, 1e-3, 0.5)
    # measured: 3e-7 mm mean, 8e-7 mm max; 17.8 mm against the noisy file's 55.0 mm
    assert s["frames"] == 120 and s["fps"] == 120 and s["joints"] == 31


def test_round_trip_three_channel_file(cmu3, tmp_path):
    out = tmp_path / "cleaned.bvh"
    s = run_file(cmu3, out)
    check_round_trip(cmu3, out, s, "linear-fill+ik", 1e-4, 1e-3, 0.5)
    # measured: 2e-7 mm mean, 7e-7 mm max; 13.8 mm against 36.8 mm


@pytest.mark.parametrize("method, recon_mean, recon_max, gain", [
    ("linear-fill+ik", 1e-4, 1e-3, 0.6),  # measured 3e-7 mm mean, 1.3e-6 mm max; 29.1 mm vs 53.1 mm
    ("kalman", 20.0, 400.0, 0.7),  # 12.9 mm mean, 228 mm max (its output breaks bones); 32.7 mm
    ("butterworth", 20.0, 400.0, 0.6),  # 12.2 mm, 244 mm; 26.4 mm
])
def test_round_trip_on_the_shared_clip(shared, tmp_path, method, recon_mean, recon_max, gain):
    out = tmp_path / "cleaned.bvh"
    s = run_file(shared, out, method=method)
    check_round_trip(shared, out, s, method, recon_mean, recon_max, gain)
    assert s["units"] == "cm (detected)" and s["frames"] == shared.clean.n_frames and s["joints"] == 21
    zeroed = shared.noise.zeroed
    assert s["missing"]["zero"] == {"joint_frames": int(zeroed.sum()), "frames": int(zeroed.any(axis=1).sum())}
    assert s["missing"]["zero"]["joint_frames"] == 410
    # joint_Root, above the body, keeps its channels.
    np.testing.assert_array_equal(bvh.load(out).motion[:, :6], shared.clean.motion[:, :6])


def test_travelling_carrier_keeps_its_channels_and_the_trajectory_goes_through_it(bandai_files, tmp_path):
    f = next(p for p in bandai_files if p.stem.endswith(TRAVELLING_ROOT_CLIP))
    case = Case(tmp_path, bvh.load(f))
    assert np.ptp(case.clean.motion[:, 2]) > 50  # joint_Root travels (cm)
    out = tmp_path / "cleaned.bvh"
    m, fit = dn.prepare_method("linear-fill+ik")
    capture = dn.load_capture(case.noisy_path)
    result = dn.denoise_capture(capture, m, missing_zero=True)
    dn.denoise_file(case.noisy_path, out, m, "linear-fill+ik", fit=fit, missing_zero=True)
    cleaned = bvh.load(out)
    np.testing.assert_array_equal(cleaned.motion[:, :6], case.clean.motion[:, :6])
    np.testing.assert_allclose(cleaned.positions()[:, case.body[0]], result.positions[:, 0], atol=1e-6)


# -- positions onto the skeleton -----------------------------------------------------------------
@pytest.mark.parametrize("six", [False, True])
def test_a_clean_file_written_from_its_own_positions_comes_back_unchanged(six):
    clean = bvh.loads(cmu_style_bvh(n_frames=60, fps=120, seed=5), path="c.bvh")
    if six:
        clean = with_position_channels(clean)
    capture = dn.load_capture(clean)
    out, info = dn.positions_to_bvh(clean, capture.world, capture.skeleton, capture.offsets, capture.scale)
    # Started at the solution, the IK stays there: every channel, twist included, is the input's.
    np.testing.assert_allclose(out.motion, clean.motion, atol=1e-6)
    np.testing.assert_allclose(info["ik_positions"], capture.world, atol=1e-9)


def test_euler_angles_stay_near_the_inputs_branch():
    # The input's angles run past 180 degrees; the output keeps them there instead of wrapping.
    clean = bvh.loads(cmu_style_bvh(n_frames=30, fps=120, seed=5), path="c.bvh")
    shifted = clean.copy()
    shifted.motion[:, 3:] += 360.0
    capture = dn.load_capture(shifted)
    out, _ = dn.positions_to_bvh(shifted, capture.world, capture.skeleton, capture.offsets, capture.scale)
    np.testing.assert_allclose(out.motion, shifted.motion, atol=1e-6)


def test_trajectory_carried_by_an_ancestor_when_the_reference_has_no_position_channels():
    text = """HIERARCHY
ROOT Carrier
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Hips
  {
    OFFSET 0 90 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Spine
    {
      OFFSET 0 20 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 10 0
      }
    }
    JOINT Leg
    {
      OFFSET 10 -40 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 -40 0
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 0 0 30 0 0  10 0 0  5 0 0  0 0 0
1 0 0 30 0 0  12 0 0  5 0 0  0 0 0
2 0 0 30 0 0  14 0 0  5 0 0  0 0 0
"""
    b = bvh.loads(text)
    capture = dn.load_capture(b, units="cm")
    target = capture.world + np.array([0.0, 5.0, 3.0])  # the whole body moves 5 up and 3 forward
    out, info = dn.positions_to_bvh(b, target, capture.skeleton, capture.offsets, capture.scale)
    np.testing.assert_allclose(out.positions()[:, 1:], target, atol=1e-6)
    np.testing.assert_allclose(out.motion[:, 3:], b.motion[:, 3:], atol=1e-6)  # rotations unchanged
    assert any("carried by 'Carrier'" in n for n in info["notes"])


# -- missing data ---------------------------------------------------------------------------------
def test_missing_zero_counts_match_the_planted_zeros(cmu6, tmp_path):
    s = run_file(cmu6, tmp_path / "a.bvh", detect=False)
    zeroed = cmu6.noise.zeroed
    assert s["missing"]["zero"] == {"joint_frames": int(zeroed.sum()), "frames": int(zeroed.any(axis=1).sum())}
    assert s["missing"]["zero"]["joint_frames"] == 372  # 10% of 120 x 31, per 30-frame block
    assert s["missing"]["detected"]["joint_frames"] == 0 and s["missing"]["total"] == s["missing"]["zero"]
    # The sidecar lists exactly them, and the viewer reads it.
    doc = json.loads(sidecar_path(tmp_path / "a.bvh").read_text())
    assert doc["joint_names"] == [cmu6.clean.skeleton.names[j] for j in cmu6.body]
    assert sorted(map(tuple, doc["missing"])) == sorted(zip(*map(np.ndarray.tolist, np.nonzero(zeroed))))
    clip = load_clip(tmp_path / "a.bvh")
    np.testing.assert_array_equal(clip.missing[:, :clip.n_body], zeroed)
    assert not clip.missing[:, clip.n_body:].any()  # End Sites are never missing


def test_without_missing_zero_nothing_is_taken_for_lost_but_a_note_says_so(cmu6, tmp_path):
    s = run_file(cmu6, tmp_path / "a.bvh", missing_zero=False, detect=False)
    assert s["missing"]["zero"] == {"joint_frames": 0, "frames": 0}
    assert any("372 joint-frames sit at the world origin" in n for n in s["notes"])


def test_a_joint_at_the_origin_in_every_frame_is_a_convention_not_a_lost_marker():
    clean = bvh.loads(cmu_style_bvh(n_frames=20, fps=120, seed=5), path="c.bvh")
    clean.motion[:, :3] = 0.0  # the root held at the origin
    capture = dn.load_capture(clean, units="cm")
    masks = dn.missing_masks(capture, missing_zero=True, detect=False)
    assert not masks["zero"].any()
    assert any("every frame" in n for n in masks["notes"])


def test_detector_marks_the_noise_not_the_motion(cmu6, tmp_path):
    s = run_file(cmu6, tmp_path / "a.bvh", missing_zero=True, detect=True)
    capture = dn.load_capture(cmu6.noisy_path)
    masks = dn.missing_masks(capture, missing_zero=True, detect=True)
    det = masks["detected"]
    assert s["missing"]["detected"]["joint_frames"] == int(det.sum()) > 50
    assert not (det & masks["zero"]).any()  # the zeros were already out
    # Detected entries are really corrupted: their root-relative positions are far from the clean ones.
    noisy, clean = capture.world, cmu6.clean_world
    off = np.linalg.norm((noisy - noisy[:, :1]) - (clean - clean[:, :1]), axis=-1) * cmu6.scale
    assert np.mean(off[:, 1:][det[:, 1:]] > 0.02) > 0.9
    # Clean data sets nothing off.
    clean_capture = dn.load_capture(cmu6.clean_path)
    assert not dn.missing_masks(clean_capture, detect=True)["detected"].any()


def test_a_missing_root_is_interpolated_for_the_other_joints():
    world = np.zeros((3, 2, 3))
    world[:, 0] = [[0, 1, 0], [9, 9, 9], [2, 1, 0]]  # the root's middle frame is lost
    world[:, 1] = [[0, 2, 0], [1, 2, 0], [2, 2, 0]]
    missing = np.array([[False, False], [True, False], [False, False]])
    rep, mask = dn.observed_representation(world, missing)
    np.testing.assert_allclose(rep[1, 1], [0, 1, 0])  # relative to the interpolated root (1, 1, 0)
    np.testing.assert_allclose(rep[2, 0], [1, 0, 0])  # displacement from (1, 1, 0)
    assert rep[1, 0].tolist() == [0, 0, 0] and mask.tolist() == [[True, True], [False, True], [True, True]]
    with pytest.raises(InputError, match="every frame"):
        dn.observed_representation(world, np.ones((3, 2), dtype=bool))


# -- the CLI: outputs, protection, atomic writes ------------------------------------------------
def test_denoise_is_a_registered_subcommand():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert "denoise" in sub.choices


def test_cli_summary_json_and_positions(cmu6, tmp_path, capsys):
    out, pos = tmp_path / "c.bvh", tmp_path / "c.npy"
    assert main(["denoise", str(cmu6.noisy_path), "--method", "linear-fill+ik", "-o", str(out), "--missing-zero",
                 "--positions", str(pos), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    for key in ("input", "output", "method", "params", "fit", "frames", "fps", "joints", "missing",
                "reconstruction_mm", "wall_time_s"):
        assert key in s
    assert s["method"] == "linear-fill+ik" and "not fitted" in s["fit"]
    # the wall time, stage by stage, in the order the stages ran; they are parts of the whole
    assert list(s["seconds"]) == ["read", "missing", "method", "rotations", "text", "write"]
    assert all(v >= 0 for v in s["seconds"].values()) and sum(s["seconds"].values()) <= s["wall_time_s"]
    assert s["seconds"]["method"] > 0
    assert s["missing"]["zero"]["joint_frames"] == 372 and s["positions"] == str(pos)
    arr = np.load(pos)
    cleaned = bvh.load(out)
    assert arr.shape == (120, 31, 3)
    d = np.linalg.norm(arr[:, cmu6.body] - cleaned.positions()[:, cmu6.body], axis=-1) * cmu6.scale * 1000
    assert d.max() == pytest.approx(s["reconstruction_mm"]["max"], rel=1e-6, abs=1e-6)
    # CSV: a header naming every joint's x, y, z, then the same numbers.
    csv = tmp_path / "c.csv"
    assert main(["denoise", str(cmu6.noisy_path), "-m", "linear-fill+ik", "-o", str(tmp_path / "d.bvh"),
                 "--missing-zero", "--positions", str(csv), "-q"]) == 0
    header, *rows = csv.read_text().splitlines()
    assert header.split(",")[:4] == ["Hips_x", "Hips_y", "Hips_z", "LHipJoint_x"]
    np.testing.assert_allclose(np.loadtxt(rows, delimiter=",").reshape(arr.shape), arr, atol=1e-6)


def test_cli_text_summary(cmu6, tmp_path, capsys):
    assert main(["denoise", str(cmu6.noisy_path), "-m", "kalman", "-o", str(tmp_path / "k.bvh"),
                 "--missing-zero"]) == 0
    text = capsys.readouterr().out
    assert "method      kalman" in text and "not fitted" in text
    assert "at the origin: 372 in" in text and "IK reconstruction error" in text


def test_never_overwrites_without_force_and_never_the_input(cmu6, tmp_path, capsys):
    out = tmp_path / "c.bvh"
    args = ["denoise", str(cmu6.noisy_path), "-m", "linear-fill+ik", "-o", str(out), "-q"]
    assert main(args) == 0
    before = out.read_bytes()
    os.utime(out, (1, 1))
    assert main(args) == 2
    assert "already exists" in capsys.readouterr().err
    assert out.read_bytes() == before and out.stat().st_mtime == 1
    # a sidecar left from another run blocks too
    other = tmp_path / "d.bvh"
    sidecar_path(other).write_text("{}")
    assert main(["denoise", str(cmu6.noisy_path), "-m", "identity", "-o", str(other), "-q"]) == 2
    assert not other.exists()
    assert main(args + ["--force", "--missing-zero"]) == 0 and out.read_bytes() != before
    # the input, never, even with --force; nor as the --positions file
    noisy = cmu6.noisy_path.read_bytes()
    assert main(["denoise", str(cmu6.noisy_path), "-m", "identity", "-o", str(cmu6.noisy_path), "--force"]) == 2
    assert "is an input" in capsys.readouterr().err
    assert main(["denoise", str(cmu6.noisy_path), "-m", "identity", "-o", str(tmp_path / "e.bvh"),
                 "--positions", str(cmu6.noisy_path.with_suffix(".csv")), "-q"]) == 0
    with pytest.raises(MocapbenchError, match="input"):
        dn.write_outputs({cmu6.noisy_path: "x"}, force=True, protect=[cmu6.noisy_path])
    assert cmu6.noisy_path.read_bytes() == noisy


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir())


def test_a_failure_while_writing_leaves_nothing(cmu6, tmp_path, monkeypatch):
    folder = tmp_path / "out"
    folder.mkdir()

    def broken_fsync(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(MocapbenchError, match="No space left"):
        run_file(cmu6, folder / "c.bvh", positions=folder / "c.npy")
    assert _leftovers(folder) == []


def test_ctrl_c_after_some_outputs_removes_them(cmu6, tmp_path, monkeypatch):
    folder = tmp_path / "out"
    folder.mkdir()
    real = outio._stage
    calls = []

    def interrupted(path, data, *rest):
        calls.append(path)
        if str(path).endswith(".bvh"):  # the BVH goes last: the sidecar and positions are staged
            raise KeyboardInterrupt
        return real(path, data, *rest)

    monkeypatch.setattr(outio, "_stage", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_file(cmu6, folder / "c.bvh", positions=folder / "c.npy")
    assert len(calls) == 3 and _leftovers(folder) == []
    # and through the CLI: exit status 130, nothing left
    assert main(["denoise", str(cmu6.noisy_path), "-m", "identity", "-o", str(folder / "c.bvh"), "-q"]) == 130
    assert _leftovers(folder) == []


def test_directory_run_carries_on_past_a_bad_file(cmu6, tmp_path, capsys):
    src = tmp_path / "in"
    (src / "sub").mkdir(parents=True)
    (src / "a.bvh").write_bytes(cmu6.noisy_path.read_bytes())
    (src / "sub" / "c.bvh").write_bytes(cmu6.noisy_path.read_bytes())
    (src / "bad.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n")
    out = tmp_path / "out"
    rc = main(["denoise", str(src), "-m", "linear-fill+ik", "-o", str(out), "--missing-zero",
               "--positions", "npy"])
    captured = capsys.readouterr()
    assert rc == 1
    assert "bad.bvh: error:" in captured.err and "2 of 3 files denoised, 1 failed" in captured.out
    for name in ("a", "sub/c"):
        assert (out / f"{name}.bvh").is_file() and (out / f"{name}.npy").is_file()
        assert sidecar_path(out / f"{name}.bvh").is_file()
    assert not (out / "bad.bvh").exists()
    # JSON: one entry per file, the bad one with its error
    rc = main(["denoise", str(src), "-m", "identity", "-o", str(tmp_path / "out2"), "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert rc == 1 and doc["failed"] == 1 and len(doc["files"]) == 3
    assert [("error" in f) for f in doc["files"]] == [False, True, False]



def _without_times(doc):
    """A --json summary less what differs from run to run (wall times, the output folder)."""
    if isinstance(doc, dict):
        return {k: _without_times(v) for k, v in doc.items() if k not in ("wall_time_s", "seconds", "output", "sidecar",
                                                                           "positions")}
    if isinstance(doc, list):
        return [_without_times(v) for v in doc]
    return doc


def test_jobs_give_the_files_and_summaries_of_a_serial_run(cmu6, tmp_path, capsys):
    src = tmp_path / "in"
    (src / "sub").mkdir(parents=True)
    for name in ("a", "b", "sub/c"):
        (src / f"{name}.bvh").write_bytes(cmu6.noisy_path.read_bytes())
    (src / "bad.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n")
    docs = {}
    for jobs in (1, 2):
        out = tmp_path / f"out{jobs}"
        rc = main(["denoise", str(src), "-m", "kalman+ik", "-o", str(out), "--missing-zero", "--json",
                   "--jobs", str(jobs), "--positions", "npy"])
        docs[jobs] = json.loads(capsys.readouterr().out)
        assert rc == 1 and docs[jobs]["failed"] == 1
    assert [f["input"] for f in docs[2]["files"]] == [f["input"] for f in docs[1]["files"]]  # input order
    assert "error" in docs[2]["files"][2] and "bad.bvh" in docs[2]["files"][2]["input"]
    assert _without_times(docs[2]) == _without_times(docs[1])
    for name in ("a", "b", "sub/c"):
        assert (tmp_path / "out2" / f"{name}.bvh").read_bytes() == (tmp_path / "out1" / f"{name}.bvh").read_bytes()
        np.testing.assert_array_equal(np.load(tmp_path / "out2" / f"{name}.npy"),
                                      np.load(tmp_path / "out1" / f"{name}.npy"))
    with pytest.raises(SystemExit) as exc:
        main(["denoise", str(src), "-m", "identity", "-o", str(tmp_path / "o3"), "--jobs", "0"])
    assert exc.value.code == 2 and "--jobs/-j: 0 is too small: at least 1" in capsys.readouterr().err

def test_several_files_go_to_a_folder(cmu6, tmp_path):
    a, b = tmp_path / "x.bvh", tmp_path / "y.bvh"
    a.write_bytes(cmu6.noisy_path.read_bytes())
    b.write_bytes(cmu6.noisy_path.read_bytes())
    assert main(["denoise", str(a), str(b), "-m", "identity", "-o", str(tmp_path / "o"), "-q"]) == 0
    assert (tmp_path / "o" / "x.bvh").is_file() and (tmp_path / "o" / "y.bvh").is_file()
    assert main(["denoise", str(a), str(b), "-m", "identity", "-o", str(tmp_path / "o2.bvh"), "-q"]) == 2
    # an output that would land on another input of the run is refused (that file only)
    d = tmp_path / "d"
    (d / "sub").mkdir(parents=True)
    (d / "a.bvh").write_bytes(cmu6.noisy_path.read_bytes())
    (d / "sub" / "a.bvh").write_bytes(cmu6.noisy_path.read_bytes())
    before = (d / "sub" / "a.bvh").read_bytes()
    # d/a.bvh would go to d/sub/a.bvh, an input; d/sub/a.bvh goes to d/sub/sub/a.bvh
    assert main(["denoise", str(d), "-m", "identity", "-o", str(d / "sub"), "-q", "--force"]) == 1
    assert (d / "sub" / "a.bvh").read_bytes() == before and (d / "sub" / "sub" / "a.bvh").is_file()


# -- methods and fitting ------------------------------------------------------------------------
def test_a_method_that_learns_needs_data_or_a_checkpoint(cmu6, tmp_path, capsys):
    assert main(["denoise", str(cmu6.noisy_path), "-m", "pca", "-o", str(tmp_path / "c.bvh")]) == 2
    err = capsys.readouterr().err
    assert "learns from data" in err and "--dataset" in err and "--checkpoint" in err
    assert not (tmp_path / "c.bvh").exists()
    # a checkpoint for a method that takes none is a clear parameter error
    assert main(["denoise", str(cmu6.noisy_path), "-m", "kalman", "--checkpoint", "x.pt",
                 "-o", str(tmp_path / "c.bvh")]) == 2
    assert "checkpoint" in capsys.readouterr().err


@pytest.fixture(scope="module")
def cmu_dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cmu_set")
    for seed in range(4):
        clean = with_position_channels(bvh.loads(cmu_style_bvh(n_frames=60, fps=120, seed=10 + seed)))
        bvh.save(clean, folder / f"walk{seed}.bvh")
    return folder


def test_fitted_on_a_data_set(cmu6, cmu_dataset, tmp_path, capsys):
    out = tmp_path / "c.bvh"
    assert main(["denoise", str(cmu6.noisy_path), "-m", "kalman", "--dataset", str(cmu_dataset), "--units", "cm",
                 "-o", str(out), "--missing-zero", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["fit"].startswith(f"fitted on {cmu_dataset}") and "validation" in s["fit"]
    assert set(s["fitted"]) == set(create_method("kalman").search_space)  # what the tuner chose
    assert "train-mix" in s["fit"]  # tuned blind: the capture's noise is unknown
    # the same through the API gives the same figures
    m, fit = dn.prepare_method("kalman", dataset=str(cmu_dataset), dataset_options={"units": "cm"})
    assert fit["how"] == "dataset" and fit["train_clips"] >= 1
    assert m.measurement_noise == s["fitted"]["measurement_noise"]


def test_a_data_set_of_another_skeleton_is_refused(cmu6, tmp_path, capsys):
    other = tmp_path / "other"
    other.mkdir()
    for seed in range(3):
        text = cmu_style_bvh(n_frames=30, fps=120, seed=seed).replace("LeftHandIndex1", "LeftIndex")
        (other / f"w{seed}.bvh").write_text(text)
    out = tmp_path / "c.bvh"
    assert main(["denoise", str(cmu6.noisy_path), "-m", "kalman", "--dataset", str(other), "--units", "cm",
                 "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "does not match data set" in err and "'LeftHandIndex1'" in err and "'LeftIndex'" in err
    assert not out.exists()


def test_chains_and_params_reach_the_method(cmu6, tmp_path, capsys):
    assert main(["denoise", str(cmu6.noisy_path), "-m", "butterworth", "-p", "cutoff=4.0", "-o",
                 str(tmp_path / "c.bvh"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["params"] == {"cutoff": 4.0}
    assert main(["denoise", str(cmu6.noisy_path), "-m", "butterworth", "-p", "nope=1", "-o",
                 str(tmp_path / "d.bvh")]) == 2
    assert "nope" in capsys.readouterr().err


# -- the viewer on the output ------------------------------------------------------------------
def test_view_noisy_and_cleaned(cmu6, tmp_path, capsys):
    out = tmp_path / "cleaned.bvh"
    assert main(["denoise", str(cmu6.noisy_path), "-m", "linear-fill+ik", "-o", str(out), "--missing-zero",
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["missing"]["total"]["joint_frames"] > 372  # the zeros and what the detector found
    page, clips = write_viewer([cmu6.noisy_path, out], tmp_path / "view.html")
    data = extract_data(page.read_text(encoding="utf-8"))
    assert [c["label"] for c in data["clips"]] == ["noisy", "cleaned"]
    assert data["clips"][0]["nMissing"] == 0
    assert data["clips"][1]["nMissing"] == s["missing"]["total"]["joint_frames"]
    assert data["clips"][1]["nFrames"] == 120 and data["clips"][1]["fps"] == 120
    # and the command itself
    assert main(["view", str(cmu6.noisy_path), str(out), "-o", str(tmp_path / "v2.html"), "-q"]) == 0


@pytest.mark.slow  # trains a tiny GRU (torch): about 8 s here
def test_a_checkpoint_is_loaded_by_the_stage_that_takes_it(cmu6, cmu_dataset, tmp_path, capsys):
    from mocapbench.datasets.registry import load_dataset
    from mocapbench.methods import create_method
    from mocapbench.methods.gru import GRUMethod

    tiny = GRUMethod.conformance_params()
    ds = load_dataset(str(cmu_dataset), units="cm")
    gru = create_method("gru-1x512", **tiny).fit(ds.clips("train"), ds.clips("validation"))
    ckpt = gru.save(tmp_path / "tiny.pt")
    out = tmp_path / "c.bvh"
    args = ["denoise", str(cmu6.noisy_path), "-m", "gru-1x512+ik", "-p", "hidden=8", "-p", "device=cpu",
            "--checkpoint", str(ckpt), "-o", str(out), "--missing-zero", "--json"]
    assert main(args) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["fit"] == f"loaded from {ckpt}" and s["params"]["checkpoint"] == str(ckpt)
    assert s["reconstruction_mm"]["mean"] < 0.01  # ik last: the file reproduces it
    # the checkpoint's network, not a fresh one: the same as denoising with it directly
    capture = dn.load_capture(cmu6.noisy_path)
    direct = create_method("gru-1x512+ik", hidden=8, device="cpu", checkpoint=str(ckpt))
    direct.stages[0].load(ckpt)
    want = dn.denoise_capture(capture, direct, missing_zero=True).positions
    got = bvh.load(out).positions()[:, cmu6.body]
    assert np.linalg.norm(got - want, axis=-1).max() * cmu6.scale * 1000 < 1.0
