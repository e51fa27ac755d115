"""The viewer's side-by-side camera: one orthographic projection, so equal poses draw equal in
both lanes, and ``follow`` (or, with it off, the fixed home view) keeps every clip in frame.

The page's own script runs in Node.js with a stub DOM (a canvas that draws nothing); the
test reads what the page projects through its ``window.viewer`` API. Skips without ``node``.
"""

import json
import shutil
import subprocess
from dataclasses import replace

import numpy as np
import pytest

from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.viewer import build_html, load_clip

NODE = shutil.which("node")
pytestmark = pytest.mark.skipif(NODE is None, reason="needs node to run the page's script")
W, H = 1000, 600

HARNESS = r"""
const fs = require("fs"), vm = require("vm");
const html = fs.readFileSync(process.argv[2], "utf8");
const data = html.match(/<script type="application\/json" id="mocap-data">([\s\S]*?)<\/script>/)[1];
const player = html.match(/<script>\n([\s\S]*?)<\/script>\s*<\/body>/)[1];
const noop = () => {};
function elem(id) {
  return { id, style: {}, classList: { add: noop, remove: noop }, addEventListener: noop, appendChild: noop,
           setPointerCapture: noop, textContent: id === "mocap-data" ? data : "", clientWidth: %(W)d,
           clientHeight: %(H)d, checked: id === "follow", value: "1", width: 0, height: 0,
           getContext: () => new Proxy({}, { get: (t, k) => (k in t ? t[k] : noop), set: (t, k, v) => { t[k] = v; return true; } }) };
}
const els = {};
global.document = { getElementById: (id) => els[id] || (els[id] = elem(id)), createElement: () => elem("x") };
global.window = { devicePixelRatio: 1, addEventListener: noop };
global.requestAnimationFrame = noop;
vm.runInThisContext(player);
const v = window.viewer, out = {};
const frames = JSON.parse(process.argv[3]);
function shot(tag) {
  out[tag] = frames.map((f) => { v.setFrame(f); return v.clips.map((c, k) => v.projected(k)); });
}
out.ortho_default = v.orthographic;
shot("ortho_follow");
v.orthographic = false; shot("persp_follow");
v.orthographic = true; v.follow = false; shot("ortho_fixed");
v.orthographic = false; shot("persp_fixed");
const C = MocapCamera;
out.fit = C.fitDistance([1, 0, 0, -1, 0, 0, 0, 2, 0], [0, 0, 0], Math.PI / 2, 2, 1);
process.stdout.write(JSON.stringify(out));
""" % {"W": W, "H": H}


def _run(tmp_path, clips, frames):
    page = tmp_path / "view.html"
    page.write_text(build_html(clips))
    harness = tmp_path / "harness.js"
    harness.write_text(HARNESS)
    done = subprocess.run([NODE, str(harness), str(page), json.dumps(frames)], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.fixture()
def clips(tmp_path):
    path = tmp_path / "walk.bvh"
    path.write_text(cmu_style_bvh(n_frames=120, fps=60, seed=3))
    a = load_clip(path, units="cm", label="input")
    b = replace(a, label="copy")
    drift = a.positions.copy()
    drift[:, :, 0] += np.linspace(0.0, 6.0, len(drift))[:, None]  # walks 6 m sideways
    c = replace(a, label="drifting", positions=drift)
    return a, b, c


def _offsets(shot):
    a, b = np.array(shot[0], dtype=float), np.array(shot[1], dtype=float)
    return b - a


def test_side_by_side_is_orthographic_and_equal_poses_draw_equal(tmp_path, clips):
    a, b, _ = clips
    out = _run(tmp_path, [a, b], [0, 40, 119])
    assert out["ortho_default"] is True
    for shot in out["ortho_follow"]:
        d = _offsets(shot)
        assert np.abs(d - d[0]).max() < 1e-6  # a pure shift: the same drawing in both lanes
        assert abs(d[0, 0]) > 50  # in two lanes, not on top of each other
    spread = [np.abs(_offsets(s) - _offsets(s)[0]).max() for s in out["persp_follow"]]
    assert max(spread) > 1.0  # perspective draws the two lanes' equal poses differently


@pytest.mark.parametrize("mode", ["ortho_follow", "persp_follow", "ortho_fixed", "persp_fixed"])
def test_every_clip_stays_in_frame(tmp_path, clips, mode):
    a, _, c = clips
    out = _run(tmp_path, [a, c], [0, 30, 60, 90, 119])
    for shot in out[mode]:
        pts = np.array([p for clip in shot for p in clip], dtype=float)
        assert not np.isnan(pts).any()  # nothing behind the camera
        assert (pts[:, 0] >= 0).all() and (pts[:, 0] <= W).all(), (mode, pts[:, 0].min(), pts[:, 0].max())
        assert (pts[:, 1] >= 0).all() and (pts[:, 1] <= H).all(), (mode, pts[:, 1].min(), pts[:, 1].max())


def test_fit_distance_hand_worked(tmp_path, clips):
    out = _run(tmp_path, [clips[0]], [0])
    # Farthest point 2 m from the target; a 90-degree vertical field on a 2:1 canvas: the
    # vertical half-angle (45 degrees) is the narrower, so the distance is 2 / sin(45).
    assert out["fit"] == pytest.approx(2 / np.sin(np.pi / 4))
    assert out["ortho_default"] is False  # a single clip keeps the perspective view
