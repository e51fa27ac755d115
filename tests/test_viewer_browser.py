"""The ``mocapbench view`` page in a real headless browser (Chromium through Playwright).

Needs the ``playwright`` Python package (its own driver; no ``playwright install``: the
system browser is used) and Debian's ``chromium`` at /usr/bin/chromium; skips otherwise.
"""

import io
import math
import os

import numpy as np
import pytest

from mocapbench.datasets import bvh
from mocapbench.testing.bvh_samples import cmu_style_bvh
from mocapbench.viewer import write_viewer

CHROMIUM = "/usr/bin/chromium"
sync_api = pytest.importorskip("playwright.sync_api", reason="needs the playwright package (pip install playwright)")
Image = pytest.importorskip("PIL.Image", reason="needs Pillow to decode screenshots")
pytestmark = pytest.mark.skipif(not os.access(CHROMIUM, os.X_OK),
                                reason=f"needs Chromium at {CHROMIUM} (apt-get install chromium)")

ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run"]
BLUE = (0x1F, 0x77, 0xB4)  # the first clip's colour
RED = (0xE3, 0x00, 0x1B)   # joints treated as missing
N_BODY = 31


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("viewer")
    a, b = d / "a.bvh", d / "b.bvh"
    a.write_text(cmu_style_bvh(n_frames=240, fps=120, seed=0))  # 1.99 s
    b.write_text(cmu_style_bvh(n_frames=90, fps=60, seed=1))    # 1.48 s: shorter, half the rate
    mask = np.zeros((90, N_BODY), dtype=bool)
    mask[:, [3, 4]] = True  # a leg, all through
    np.save(d / "b_missing.npy", mask)
    out, _ = write_viewer([a, b], d / "view.html", missing=[None, d / "b_missing.npy"])
    return {"a": a, "b": b, "mask": mask, "page": out}


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        br = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        yield br
        br.close()


@pytest.fixture(scope="module")
def loaded(browser, files):
    pg = browser.new_page(viewport={"width": 1000, "height": 640})
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    pg.goto(files["page"].resolve().as_uri())
    pg.wait_for_function("window.viewer && window.viewer.ready === true", timeout=10_000)
    yield pg, errors
    pg.close()


@pytest.fixture
def page(loaded):
    # One page for the module (opening it costs about a second); each test starts paused at
    # frame 0 with the home camera, and no script error may have happened.
    pg, errors = loaded
    pg.evaluate("viewer.pause(); viewer.setSpeed(1); viewer.setFrame(0)")
    pg.click("#reset")
    pg.wait_for_timeout(50)  # the next animation frame redraws with the home camera
    yield pg
    assert errors == []


def _canvas(pg) -> np.ndarray:
    png = pg.locator("#view").screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)


def _near(img, rgb, tol=40):
    return int((np.abs(img - np.array(rgb)).sum(axis=-1) < tol).sum())


def _slide_to(pg, value):
    # as a user would: the input's value changes, then an input event
    pg.eval_on_selector("#slider", "(s, v) => { s.value = String(v); s.dispatchEvent(new Event('input', {bubbles: true})); }",
                        value)


def test_the_page_draws_both_skeletons(page):
    img = _canvas(page)
    assert img.shape[0] > 300 and img.shape[1] > 600
    colours = (img[..., 0].astype(np.int64) << 16) | (img[..., 1].astype(np.int64) << 8) | img[..., 2]
    assert len(np.unique(colours)) > 100
    assert img.std() > 5
    assert _near(img, BLUE) > 300          # the first clip's bones
    assert _near(img, RED) > 50            # the second clip's missing joints
    meta = page.evaluate("viewer.clips")
    assert [(c["nFrames"], c["nJoints"], c["fps"]) for c in meta] == [(240, 38, 120), (90, 38, 60)]
    pts = page.evaluate("viewer.projected(0)")
    assert len(pts) == 38 and all(p is not None for p in pts)
    w, h = page.evaluate("[document.getElementById('view').clientWidth, document.getElementById('view').clientHeight]")
    assert all(0 <= x <= w and 0 <= y <= h for x, y in pts)  # the whole body is in view


def test_decoded_positions_and_masks_match_the_files(page, files):
    for k, f, frame in ((0, files["a"], 200), (1, files["b"], 45)):
        got = np.array(page.evaluate(f"viewer.positions({k}, {frame})"))
        want = bvh.load(f).positions(end_sites=True)[frame] * 0.01
        assert np.abs(got - want).max() <= 0.0005 + 1e-9
    assert page.evaluate("viewer.missing(0, 10)") == [False] * 38
    got = page.evaluate("viewer.missing(1, 10)")
    assert got == files["mask"][10].tolist() + [False] * 7


def test_the_slider_moves_the_frame_and_the_pose(page):
    assert page.evaluate("viewer.frame") == 0
    before_pts = page.evaluate("viewer.projected(0)")
    before_img = _canvas(page)
    _slide_to(page, 150)  # the slider runs on the finest frame rate (120 fps): t = 1.25 s
    assert page.evaluate("viewer.frame") == 150
    assert page.evaluate("viewer.frames") == [150, 75]
    assert page.input_value("#slider") == "150"
    after_pts = page.evaluate("viewer.projected(0)")
    moved = max(math.dist(p, q) for p, q in zip(before_pts, after_pts))
    assert moved > 5  # pixels
    after_img = _canvas(page)
    assert np.abs(after_img - before_img).sum(axis=-1).astype(bool).sum() > 500
    clock = page.inner_text("#clock")
    assert clock.startswith("1.250 s / 1.992 s")


def test_clips_play_in_sync_by_time(page):
    page.evaluate("viewer.setFrame(100)")
    assert page.evaluate("viewer.frames") == [100, 50]
    page.evaluate("viewer.setFrame(239)")   # past the shorter clip's end: it holds its last frame
    assert page.evaluate("viewer.frames") == [239, 89]
    assert page.input_value("#slider") == "239"
    page.evaluate("viewer.setFrame(10000)")  # clamped
    assert page.evaluate("viewer.frame") == 239


def test_play_advances_and_pause_stops(page):
    page.evaluate("viewer.setFrame(0)")
    assert page.evaluate("viewer.isPlaying") is False
    page.click("#play")
    assert page.evaluate("viewer.isPlaying") is True
    page.wait_for_function("viewer.frame >= 12", timeout=5_000)
    assert int(page.input_value("#slider")) > 0
    page.click("#play")
    assert page.evaluate("viewer.isPlaying") is False
    stopped = page.evaluate("viewer.frame")
    page.wait_for_timeout(200)
    assert page.evaluate("viewer.frame") == stopped
    # speed: the select sets it
    page.select_option("#speed", "4")
    assert page.evaluate("viewer.speed") == 4


def test_dragging_orbits_and_the_wheel_zooms(page):
    page.evaluate("viewer.setFrame(30)")
    before = np.array(page.evaluate("viewer.projected(0)"))
    box = page.locator("#view").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx + 120, cy, steps=4)
    page.mouse.up()
    page.wait_for_timeout(100)      # the next animation frame redraws
    orbited = np.array(page.evaluate("viewer.projected(0)"))
    assert page.evaluate("viewer.frame") == 30
    assert np.abs(orbited - before).max() > 10
    spread = np.ptp(orbited, axis=0).max()
    page.mouse.wheel(0, 400)  # zoom out
    page.wait_for_timeout(100)
    zoomed = np.array(page.evaluate("viewer.projected(0)"))
    assert np.ptp(zoomed, axis=0).max() < 0.9 * spread
