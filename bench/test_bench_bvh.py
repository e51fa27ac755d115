"""BVH load + world joint positions: ours against the peers that install (bvhio,
bvhtoolbox, bvh), on a few shared clips and on a long synthetic file.

Run: ``MOCAPBENCH_DATA=... python -m pytest bench/test_bench_bvh.py --benchmark-only -q -s``
(on a busy shared machine add ``--benchmark-timer=time.process_time``: CPU time is far less
disturbed by other processes than wall time). Every case reports ``frames_per_s`` (from the
median round) in ``extra_info``; the last case prints the ratios of ours to each peer on the
same files, measured in the same run. The peers are slow, so the suite takes a few minutes.

What each peer does for "world positions":

* bvhio: ``readAsHierarchy`` then, per frame, ``loadPose`` and every joint's ``PositionWorld``.
* bvhtoolbox: what its own ``bvh2csv`` does per joint (``get_affines`` and a matmul with the
  parent); note it ignores non-root position channels, so it is wrong on the shared data.
* bvh: parses only (``Bvh(text)`` and the frames as a float array); no kinematics.

``test_motion_text_to_floats`` times the number conversion alone by several exact routes: ours
(``datasets.bvh_numbers.parse_block``, which ``bvh.loads`` takes: the compiled pass of
``datasets/_kernels.py`` where numba loads), the vectorised numpy reader it replaces there
(``numpy-passes``), numpy's ``loadtxt`` (the exact slow path both fall back to), ``fromstring``,
``split`` + array; ``test_ratios`` prints each route's rate over ours. ``test_shared_clips`` has
a ``numpy`` case (the same loader with the compiled kernels off, ``MOCAPBENCH_NUMBA=0``) and a
``slow-path`` case (the vectorised reader switched off too), so all three are compared in one
run. ``test_save`` times
``bvh.dumps`` + writing on the shared clips against one ``%`` per value (the text is the same).
"""

from __future__ import annotations

import os
import sys
import types
import warnings
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

from mocapbench.config import data_dir
from mocapbench.datasets import bvh as ours
from mocapbench.datasets import bvh_numbers
from mocapbench.testing.bvh_samples import cmu_style_bvh

#: Shared clips used (a spread of lengths); the suite skips them without MOCAPBENCH_DATA.
SHARED = ["dataset-1_walk_normal_002", "dataset-1_bow_active_001", "dataset-1_run_normal_001",
          "dataset-1_slash_normal_002", "dataset-1_walk_not-confident_001", "dataset-1_dance-short_normal_001"]
LONG_FRAMES = 20_000
BVHIO_LONG_FRAMES = 5_000  # bvhio slows down quadratically on long files; keep its case short
SLOW_PEER_FRAMES = 500  # bvhtoolbox runs at tens to a hundred frames per second

RESULTS: dict = {}


def _shared_files():
    root = data_dir()
    folder = root / "bandai-namco-1" / "data" if root else None
    if folder is None or not folder.is_dir():
        pytest.skip("shared data not configured: set MOCAPBENCH_DATA")
    files = [folder / f"{n}.bvh" for n in SHARED if (folder / f"{n}.bvh").is_file()]
    if not files:
        pytest.skip(f"none of the benchmark clips under {folder}")
    return files


@pytest.fixture(scope="module")
def shared_files():
    return _shared_files()


@pytest.fixture(scope="module")
def long_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("long")
    out = {}
    for n in (LONG_FRAMES, BVHIO_LONG_FRAMES, SLOW_PEER_FRAMES, 2):
        f = folder / f"cmu_{n}.bvh"
        f.write_text(cmu_style_bvh(n_frames=n, fps=120, seed=0))
        out[n] = f
    return out


def _count_frames(path: Path) -> int:
    with open(path) as fh:
        for line in fh:
            if line.strip().startswith("Frames:"):
                return int(line.split(":")[1])
    raise ValueError(path)


# -- the implementations -------------------------------------------------------------
def ours_positions(path):
    return ours.load(path).positions()


def bvhio_positions(path):
    bvhio = pytest.importorskip("bvhio")
    root = bvhio.readAsHierarchy(str(path))
    layout = [j for j, _, _ in root.layout()]
    n = len(root.Keyframes)
    out = np.empty((n, len(layout), 3))
    for f in range(n):
        root.loadPose(f)
        for k, joint in enumerate(layout):
            p = joint.PositionWorld
            out[f, k] = (p.x, p.y, p.z)
    return out


def _import_bvhtoolbox():
    try:
        import bvhtoolbox
    except ModuleNotFoundError as exc:
        if exc.name != "pkg_resources":
            pytest.skip(f"bvhtoolbox does not import: {exc}")
        # bvhtoolbox 0.1.3 imports pkg_resources only to read its own version, and recent
        # setuptools no longer ships it: stand in for that one call, in this process only.
        shim = types.ModuleType("pkg_resources")
        shim.get_distribution = lambda name: types.SimpleNamespace(version=metadata.version(name))
        sys.modules["pkg_resources"] = shim
        import bvhtoolbox
    return bvhtoolbox


def bvhtoolbox_positions(path):
    bvhtoolbox = _import_bvhtoolbox()
    tree = bvhtoolbox.BvhTree(Path(path).read_text())
    root = next(tree.root.filter("ROOT"))
    out = []

    def walk(joint):  # as bvhtoolbox.convert.bvh2csv.write_joint_positions does it
        channels = tree.joint_channels(joint.name)
        axes = "s" + "".join(c[:1] for c in channels if c[1:] == "rotation").lower()[::-1]
        joint.world_transforms = bvhtoolbox.get_affines(tree, joint.name, axes=axes)
        if joint != root:
            joint.world_transforms[:, :3, 3] = [float(o) for o in joint["OFFSET"]]
            joint.world_transforms = np.matmul(joint.parent.world_transforms, joint.world_transforms)
        out.append(joint.world_transforms[:, :3, 3])
        for child in joint.filter("JOINT"):
            walk(child)

    walk(root)
    return np.stack(out, axis=1)


def bvh_parse_only(path):
    bvh = pytest.importorskip("bvh")
    mocap = bvh.Bvh(Path(path).read_text())
    return np.array(mocap.frames, dtype=np.float64)


def numpy_positions(path):
    """Ours with the compiled kernels off (``MOCAPBENCH_NUMBA=0``): the numpy reader and FK."""
    before = os.environ.get("MOCAPBENCH_NUMBA")
    os.environ["MOCAPBENCH_NUMBA"] = "0"
    try:
        return ours.load(path).positions()
    finally:
        if before is None:
            del os.environ["MOCAPBENCH_NUMBA"]
        else:
            os.environ["MOCAPBENCH_NUMBA"] = before


def slow_path_positions(path):
    """Ours with the vectorised MOTION reader switched off: loadtxt, as before it."""
    fast = ours.parse_block
    ours.parse_block = lambda *args: None
    try:
        return ours.load(path).positions()
    finally:
        ours.parse_block = fast


IMPLS = {"ours": ours_positions, "numpy": numpy_positions, "slow-path": slow_path_positions, "bvhio": bvhio_positions,
         "bvhtoolbox": bvhtoolbox_positions, "bvh": bvh_parse_only}


@pytest.fixture(scope="module")
def tiny_file(long_files):
    return long_files[2]


def _run(benchmark, impl, files, case, rounds, warm):
    fn = IMPLS[impl]
    fn(warm)  # import and warm up on a 2-frame file, outside the timing (skips a missing peer)
    n_frames = sum(_count_frames(f) for f in files)
    benchmark.pedantic(lambda: [fn(f) for f in files], rounds=rounds, iterations=1, warmup_rounds=0)
    st = benchmark.stats.stats
    fps, best = n_frames / st.median, n_frames / st.min
    benchmark.extra_info.update(frames=n_frames, files=len(files), frames_per_s=round(fps), best_frames_per_s=round(best))
    RESULTS[(case, impl)] = (n_frames, fps, best)


# -- shared clips ---------------------------------------------------------------------
@pytest.mark.parametrize("impl, subset, rounds", [
    ("ours", "all", 15), ("numpy", "all", 15), ("slow-path", "all", 7), ("bvh", "all", 3), ("bvhio", "all", 2),
    # bvhtoolbox is slow: it gets the two shortest clips, measured against ours on the same.
    ("ours", "short", 15), ("bvhtoolbox", "short", 1)])
def test_shared_clips(benchmark, shared_files, tiny_file, impl, subset, rounds):
    benchmark.group = "shared clips: load + world positions"
    files = shared_files if subset == "all" else shared_files[:2]
    _run(benchmark, impl, files, "shared" if subset == "all" else "shared-short", rounds, tiny_file)


# -- one long file ------------------------------------------------------------------------
@pytest.mark.parametrize("impl, frames, rounds", [
    ("ours", LONG_FRAMES, 5), ("ours", BVHIO_LONG_FRAMES, 9), ("ours", SLOW_PEER_FRAMES, 15), ("bvh", LONG_FRAMES, 1),
    ("bvhio", BVHIO_LONG_FRAMES, 1), ("bvhtoolbox", SLOW_PEER_FRAMES, 1)])
def test_long_file(benchmark, long_files, tiny_file, impl, frames, rounds):
    benchmark.group = "long file: load + world positions"
    _run(benchmark, impl, [long_files[frames]], f"long-{frames}", rounds, tiny_file)


# -- where the load time goes: the MOTION text to floats --------------------------------
def _motion_block(path):
    text = Path(path).read_text()
    head = text.index("Frame Time")
    return text[text.index("\n", head) + 1:]


def _fromstring(block):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy warns (and stops) at a token it cannot read
        return np.fromstring(block, dtype=np.float64, sep=" ")


def _block_reader(read):
    def run(block):
        lines = [ln for ln in block.split("\n") if ln.strip()]
        return read(block.encode("ascii"), len(lines), len(lines[0].split()))
    return run


#: Routes from the MOTION text to floats, all exact; "ours" is the one ``bvh.loads`` takes
#: (the compiled pass where numba loads), "numpy-passes" the vectorised numpy reader.
MOTION_ROUTES = {
    "ours": _block_reader(bvh_numbers.parse_block),
    "numpy-passes": _block_reader(bvh_numbers.parse_block_numpy),
    "loadtxt": lambda block: np.loadtxt(block.split("\n"), dtype=np.float64, comments=None, ndmin=2),
    "fromstring": _fromstring,
    "split-array": lambda block: np.array(block.split(), dtype=np.float64),
    "split-map-float": lambda block: np.fromiter(map(float, block.split()), dtype=np.float64),
}


@pytest.mark.parametrize("route", list(MOTION_ROUTES))
def test_motion_text_to_floats(benchmark, shared_files, route):
    """The number conversion alone (60-70 % of a load), per route, on the shared clips."""
    benchmark.group = "shared clips: MOTION text to floats"
    blocks = [_motion_block(f) for f in shared_files]
    fn = MOTION_ROUTES[route]
    for b, f in zip(blocks, shared_files):  # every route reads the same numbers, bit for bit
        np.testing.assert_array_equal(np.ravel(fn(b)).view(np.uint64), ours.load(f).motion.ravel().view(np.uint64))
    n_frames = sum(_count_frames(f) for f in shared_files)
    benchmark.pedantic(lambda: [fn(b) for b in blocks], rounds=7, iterations=1)
    st = benchmark.stats.stats
    benchmark.extra_info.update(frames=n_frames, frames_per_s=round(n_frames / st.median))
    RESULTS[("motion-text", route)] = (n_frames, n_frames / st.median, n_frames / st.min)


# -- writing ------------------------------------------------------------------------------------
def _one_format_per_value(b):
    T, C = b.motion.shape
    return ((" ".join(["%.10g"] * C) + "\n") * T) % tuple(b.motion.ravel().tolist())


SAVES = {
    "ours": lambda b, path: ours.save(b, path, overwrite=True),
    "one-format-per-value": lambda b, path: path.write_text(_one_format_per_value(b)),
}


@pytest.mark.parametrize("impl", list(SAVES))
def test_save(benchmark, shared_files, tmp_path, impl):
    """BVH save (``bvh.save``: text and an atomic write) on the shared clips."""
    benchmark.group = "shared clips: save"
    clips = [ours.load(f) for f in shared_files]
    outs = [tmp_path / f"out{i}.bvh" for i in range(len(clips))]
    fn = SAVES[impl]
    n_frames = sum(b.n_frames for b in clips)
    benchmark.pedantic(lambda: [fn(b, o) for b, o in zip(clips, outs)], rounds=7, iterations=1, warmup_rounds=1)
    if impl == "ours":
        for b, o in zip(clips, outs):  # what was written reads back to the same numbers
            np.testing.assert_array_equal(ours.load(o).motion, ours.loads(ours.dumps(b)).motion)
    st = benchmark.stats.stats
    benchmark.extra_info.update(frames=n_frames, frames_per_s=round(n_frames / st.median))
    RESULTS[("save", impl)] = (n_frames, n_frames / st.median, n_frames / st.min)


def test_ratios(benchmark):
    """Not a timing: reports the measured rates and, per case, ours over each peer."""
    benchmark.group = "summary"
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    lines = []
    for (case, impl), (n, fps, best) in sorted(RESULTS.items()):
        mine = RESULTS.get((case, "ours"))
        ratio = mine[1] / fps if mine else float("nan")
        lines.append(f"{case:>11} {impl:>10}: {n:6d} frames {fps:9.0f} frames/s (best {best:9.0f})"
                     + (f"  ours/it {ratio:6.1f}x" if impl != "ours" else ""))
        benchmark.extra_info[f"{case}/{impl}"] = {"frames_per_s": round(fps), "ours_over_it": round(ratio, 1)}
    long_, medium = RESULTS.get((f"long-{LONG_FRAMES}", "ours")), RESULTS.get((f"long-{BVHIO_LONG_FRAMES}", "ours"))
    if long_ and medium:
        lines.append(f"ours frames/s, {LONG_FRAMES}-frame over {BVHIO_LONG_FRAMES}-frame file: {long_[1] / medium[1]:.2f}")
        benchmark.extra_info["ours_long_over_medium"] = round(long_[1] / medium[1], 2)
    print("\n" + "\n".join(lines))
