"""The realistic noise models: their statistics hold in seconds at 30 and 120 fps, masks are
right, everything is reproducible by seed."""

import numpy as np
import pytest
from scipy import stats

from mocapbench.datasets.representation import root_trajectory
from mocapbench.datasets.skeleton import Skeleton
from mocapbench.errors import InputError
from mocapbench.methods.conformance import toy_clip, toy_skeleton
from mocapbench.noise import NOISE, NoisySample, corrupt, create_noise
from mocapbench.noise import realistic
from mocapbench.noise.realistic import Gaps, Jitter, Mixed, Spikes, Swap, event_spans
from mocapbench.testing.kernels import kernels_or_skip

REALISTIC = ["gaps", "swap", "spikes", "jitter", "mixed"]

# Six joints: the root, joint 1 five centimetres from it (close, but the root's row is never
# swapped), joints 3 and 4 five centimetres apart (the one close pair), the rest far apart.
LINE = Skeleton(("root", "a", "b", "c", "d", "e"), np.array([-1, 0, 0, 2, 3, 0]),
                np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.5, 0], [0, 1.0, 0], [0.05, 0, 0], [0, -0.5, 0]], float))
NON_ROOT = 5


def line_clip(seconds, fps, seed=0):
    """Slow sway about the rest layout, in the benchmark representation (root walks along X)."""
    t = np.arange(int(round(seconds * fps))) / fps
    rest = np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.5, 0], [0, 1.0, 0], [0.05, 1.0, 0], [0, -0.5, 0]], float)
    phase = np.random.default_rng(seed).uniform(0, 2 * np.pi, (6, 3))
    x = rest + 0.01 * np.sin(2 * np.pi * 0.5 * t[:, None, None] + phase)
    x[:, 0] = 0.0
    x[1:, 0, 0] = 1.0 / fps  # 1 m/s
    return x


def runs(flags):
    """(start, length) of every maximal run of True in a 1-D bool array."""
    padded = np.r_[False, flags, False].astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return [(a, b - a) for a, b in zip(edges[::2], edges[1::2])]


def lognormal_mean(median, sigma):
    return median * np.exp(sigma ** 2 / 2)


# -- every model --------------------------------------------------------------------------
def test_registered():
    assert set(REALISTIC) <= set(NOISE.list())
    assert isinstance(create_noise("gaps"), Gaps) and isinstance(create_noise("mixed"), Mixed)
    assert create_noise("jitter").get_params() == {"std": 0.003, "root": True}


@pytest.mark.parametrize("name", REALISTIC)
def test_interface_mask_and_input_untouched(name):
    clip = toy_clip(0, 300)
    x = clip.positions
    before = x.copy()
    s = create_noise(name)(x, clip.skeleton, clip.fps, np.random.default_rng(0))
    np.testing.assert_array_equal(x, before)
    assert isinstance(s, NoisySample)
    assert s.noisy.shape == x.shape and s.mask.shape == x.shape[:2] and s.mask.dtype == bool
    assert all(a.flags.c_contiguous for a in (s.clean, s.noisy, s.mask))
    np.testing.assert_array_equal(s.clean, x)  # no augmentation
    assert np.all(s.noisy[~s.mask] == 0.0)


@pytest.mark.parametrize("name", REALISTIC)
def test_same_seed_same_sample(name):
    clip = toy_clip(1, 200, name="walk")
    a, b = corrupt(clip, name, seed=4), corrupt(clip, name, seed=4)
    np.testing.assert_array_equal(a.noisy, b.noisy)
    np.testing.assert_array_equal(a.mask, b.mask)


@pytest.mark.parametrize("name", REALISTIC)
def test_call_equals_batch_of_one(name):
    x = line_clip(20, 30.0)
    a = create_noise(name)(x, LINE, 30.0, np.random.default_rng(9))
    b = create_noise(name).batch(x[None], LINE, 30.0, np.random.default_rng(9))
    np.testing.assert_array_equal(a.noisy, b.noisy[0])
    np.testing.assert_array_equal(a.mask, b.mask[0])


# Golden values: (parameters, mask.sum(), noisy[150, 3], sum of |noisy - clean|) on
# toy_clip(0, 300) with seed 7 (numpy's PCG64 and its distributions; a numpy release that
# changed a Generator stream would show here). The toy body has no joints closer than
# 0.2 m, so the swap case widens the threshold.
GOLDEN = {
    "gaps": ({}, 2609, [0.17446131926785124, 0.15993896906960547, 0.09923892142984597], 64.68468268016444),
    "swap": ({"threshold": 0.26, "rate": 0.5}, 2700,
             [0.17446131926785124, 0.15993896906960547, 0.09923892142984597], 107.62397949819348),
    "spikes": ({}, 2700, [0.17446131926785124, 0.15993896906960547, 0.09923892142984597], 0.5672615832028213),
    "jitter": ({}, 2700, [0.17320705806020706, 0.1545491981051171, 0.09656760928780989], 20.142390821410935),
    "mixed": ({}, 2680, [0.17320705806020706, 0.1545491981051171, 0.09656760928780989], 32.230272804075184),
}


@pytest.mark.parametrize("name", REALISTIC)
def test_golden_values(name):
    params, mask_sum, entry, total = GOLDEN[name]
    s = corrupt(toy_clip(0, 300, name="golden"), name, seed=7, **params)
    assert int(s.mask.sum()) == mask_sum
    np.testing.assert_allclose(s.noisy[150, 3], entry, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.abs(s.noisy - s.clean).sum(), total, rtol=1e-12)


@pytest.mark.parametrize("name", REALISTIC)
def test_bad_input(name):
    model = create_noise(name)
    with pytest.raises(InputError, match="joints"):
        model(np.zeros((30, 7, 3)), LINE, 30.0, np.random.default_rng(0))
    with pytest.raises(InputError, match="fps"):
        model(line_clip(1, 30.0), LINE, 0.0, np.random.default_rng(0))


def test_negative_parameter_is_an_input_error():
    with pytest.raises(InputError, match="rate"):
        Gaps(rate=-1.0)(line_clip(1, 30.0), LINE, 30.0, np.random.default_rng(0))
    with pytest.raises(InputError, match="exceeds one per frame"):
        Spikes(rate=100.0)(line_clip(1, 30.0), LINE, 30.0, np.random.default_rng(0))


# -- the event process ----------------------------------------------------------------------
def test_event_spans_by_hand():
    """One cell, rate high enough to see spans; every span lies in [0, T) and fills whole frames."""
    cover = event_spans(np.random.default_rng(0), np.array([0.0, 2.0]), 300, 30.0, 0.2, 0.5, 1.0)
    assert cover.shape == (2, 300) and not cover[0].any() and cover[1].any()
    lengths = [n for _, n in runs(cover[1])]
    assert min(lengths) >= 1


# -- gaps ------------------------------------------------------------------------------------
@pytest.mark.parametrize("fps", [30.0, 120.0])
def test_gap_rate_and_missing_fraction_hold_in_seconds(fps):
    seconds, rate, median, sigma = 2000.0, 0.2, 0.1, 0.5
    x = line_clip(seconds, fps)
    s = Gaps(rate=rate, median=median, sigma=sigma, max_duration=1.0)(x, LINE, fps, np.random.default_rng(1))
    missing = ~s.mask
    assert not missing[:, LINE.root].any()  # root row observed by default
    onsets = sum(sum(1 for a, _ in runs(missing[:, j]) if a > 0) for j in range(1, 6))
    # Separate gaps begin at rate * P(joint observed) (merging), P(observed) = exp(-rate * E[d]).
    busy = rate * lognormal_mean(median, sigma)
    expected = rate * seconds * NON_ROOT * np.exp(-busy)
    assert abs(onsets - expected) < 4 * np.sqrt(expected)
    assert abs(missing[:, 1:].mean() - (1 - np.exp(-busy))) < 0.003
    np.testing.assert_array_equal(s.noisy[missing], 0.0)
    np.testing.assert_array_equal(s.noisy[~missing], x[~missing])


@pytest.mark.parametrize("fps", [30.0, 120.0])
def test_gap_durations_hold_in_seconds(fps):
    median, sigma, cap = 0.3, 0.8, 3.0
    x = line_clip(3000, fps)
    s = Gaps(rate=0.05, median=median, sigma=sigma, max_duration=cap)(x, LINE, fps, np.random.default_rng(2))
    lengths = np.array([n for j in range(1, 6) for a, n in runs(~s.mask[:, j]) if a > 0]) / fps
    assert len(lengths) > 500
    assert lengths.min() >= 1 / fps and lengths.max() <= cap + 1 / fps + 1e-9
    assert abs(np.median(lengths) - median) < 0.03 + 1 / fps
    # The long tail: the share over 1 s is the log-normal's (6.6%), within sampling error.
    tail = stats.norm.sf(np.log(1.0 / median) / sigma)
    assert abs(np.mean(lengths > 1.0) - tail) < 4 * np.sqrt(tail * (1 - tail) / len(lengths)) + 0.005


def test_same_seed_same_gaps_in_seconds_at_30_and_120_fps():
    """Events are drawn in continuous time: one seed gives the same gaps at either rate."""
    model = Gaps(rate=0.5, median=0.3)
    low = model(line_clip(300, 30.0), LINE, 30.0, np.random.default_rng(4))
    high = model(line_clip(300, 120.0), LINE, 120.0, np.random.default_rng(4))
    n_gaps = sum(len(runs(~low.mask[:, j])) for j in range(1, 6))
    assert n_gaps > 300
    # Each gap's two ends round to whole frames at each rate: at most a frame apart at 30 fps.
    assert (low.mask != high.mask[::4]).sum() <= 2 * n_gaps


def test_gaps_under_way_at_the_first_frame_and_root_option():
    windows = np.stack([line_clip(1, 30.0, seed) for seed in range(400)])
    s = Gaps(rate=1.0, median=0.3, sigma=0.5).batch(windows, LINE, 30.0, np.random.default_rng(3))
    missing = ~s.mask[:, :, 1:]
    # Stationary: the first frame is missing as often as the last.
    assert abs(missing[:, 0].mean() - missing[:, -1].mean()) < 0.03
    assert missing[:, 0].mean() > 0.15
    r = Gaps(rate=1.0, root=True).batch(windows, LINE, 30.0, np.random.default_rng(3))
    assert (~r.mask[:, :, LINE.root]).any()


def test_gap_short_clip_one_frame_minimum():
    s = Gaps(rate=5.0, median=0.001, sigma=0.0, max_duration=0.5)(line_clip(100, 30.0), LINE, 30.0,
                                                                  np.random.default_rng(0))
    lengths = {n for j in range(1, 6) for a, n in runs(~s.mask[:, j]) if a > 0}
    assert 1 in lengths  # a 1 ms gap still takes a frame


# -- swap --------------------------------------------------------------------------------------
def test_swap_pairs_are_the_close_ones_without_the_root():
    x = line_clip(5, 30.0)
    pairs, close = Swap(threshold=0.13).pairs(x[None], LINE)
    assert pairs.tolist() == [[3, 4]] and close.tolist() == [[True]]
    pairs, _ = Swap(threshold=0.52).pairs(x[None], LINE)
    assert [3, 4] in pairs.tolist() and not (pairs == 0).any()


@pytest.mark.parametrize("fps", [30.0, 120.0])
def test_swap_rate_and_durations_hold_in_seconds(fps):
    seconds, rate, median, sigma = 2000.0, 1.0, 0.1, 0.5
    x = line_clip(seconds, fps)
    s = Swap(rate=rate, median=median, sigma=sigma, max_duration=1.0)(x, LINE, fps, np.random.default_rng(5))
    assert s.mask.all()
    swapped = np.all(s.noisy[:, 3] == x[:, 4], axis=-1)
    np.testing.assert_array_equal(swapped, np.all(s.noisy[:, 4] == x[:, 3], axis=-1))
    np.testing.assert_array_equal(s.noisy[:, [0, 1, 2, 5]], x[:, [0, 1, 2, 5]])
    np.testing.assert_array_equal(s.noisy[~swapped], x[~swapped])
    found = [(a, n) for a, n in runs(swapped) if a > 0]
    busy = rate * lognormal_mean(median, sigma)
    expected = rate * seconds * np.exp(-busy)
    assert abs(len(found) - expected) < 4 * np.sqrt(expected)
    # Merging lengthens a few swaps; the median stays within a frame and 10 ms.
    assert abs(np.median([n for _, n in found]) / fps - median) < 0.01 + 1 / fps


def test_swap_only_where_the_pair_is_close_in_that_window():
    near = line_clip(2, 30.0)
    far = near.copy()
    far[:, 4] += [0.5, 0, 0]
    s = Swap(rate=5.0).batch(np.stack([near, far]), LINE, 30.0, np.random.default_rng(0))
    assert not np.array_equal(s.noisy[0], near)
    np.testing.assert_array_equal(s.noisy[1], far)


def test_overlapping_swaps_are_a_permutation_of_the_rows():
    x = line_clip(60, 30.0)
    s = Swap(threshold=0.6, rate=2.0, median=0.5)(x, LINE, 30.0, np.random.default_rng(1))
    for t in range(0, x.shape[0], 7):
        assert sorted(map(tuple, s.noisy[t, 1:])) == sorted(map(tuple, x[t, 1:]))
    assert np.array_equal(s.noisy[:, 0], x[:, 0])


@pytest.mark.parametrize("path", ["numpy", "compiled"])
def test_swaps_compose_in_the_pairs_order(path, monkeypatch):
    """The layered numpy composition and the compiled one equal applying each pair's
    transposition in turn, in the pairs' order (a float-free reference), with many
    overlapping pairs sharing joints."""
    if path == "numpy":
        monkeypatch.setenv("MOCAPBENCH_NUMBA", "0")
    else:
        kernels_or_skip(realistic.KERNELS)
    rng = np.random.default_rng(3)
    skeleton = Skeleton(tuple(f"j{k}" for k in range(9)), np.arange(-1, 8), np.tile([0.0, 0.05, 0.0], (9, 1)),
                        root=0)
    x = np.cumsum(rng.normal(0, 0.01, (12, 50, 9, 3)), axis=1)  # 12 windows: pairs close in some only
    swap = Swap(threshold=0.3, rate=3.0, median=0.4)
    got = swap.swapped(x, skeleton, 30.0, np.random.default_rng(4))
    pairs, close = swap.pairs(x, skeleton)
    active = event_spans(np.random.default_rng(4), np.where(close, swap.rate, 0.0), 50, 30.0, swap.median,
                         swap.sigma, swap.max_duration)
    want = np.broadcast_to(np.arange(9), (12, 50, 9)).copy()
    for p, (i, k) in enumerate(pairs):
        for b, t in zip(*np.nonzero(active[:, p])):
            want[b, t, i], want[b, t, k] = want[b, t, k], want[b, t, i]
    np.testing.assert_array_equal(got, want)
    assert len(pairs) > 10 and ((want != np.arange(9)).sum(axis=-1) >= 3).any()  # cycles of 3+ joints


# -- spikes ------------------------------------------------------------------------------------
@pytest.mark.parametrize("fps", [30.0, 120.0])
def test_spike_rate_and_magnitude(fps):
    seconds, rate, magnitude = 1000.0, 0.5, 0.07
    x = line_clip(seconds, fps)
    s = Spikes(rate=rate, magnitude=magnitude)(x, LINE, fps, np.random.default_rng(6))
    size = np.linalg.norm(s.noisy - x, axis=-1)
    hit = size > 0
    assert not hit[:, LINE.root].any() and s.mask.all()
    np.testing.assert_allclose(size[hit], magnitude, rtol=1e-9)
    expected = rate * seconds * NON_ROOT
    assert abs(hit.sum() - expected) < 4 * np.sqrt(expected)
    # Directions uniform on the sphere: each coordinate of a unit vector is uniform in [-1, 1].
    z = (s.noisy - x)[hit][:, 2] / magnitude
    assert stats.kstest((z + 1) / 2, "uniform").pvalue > 1e-3


def test_root_spike_is_on_the_trajectory():
    x = line_clip(200, 30.0)
    s = Spikes(rate=0.2, magnitude=0.1, root=True)(x, LINE, 30.0, np.random.default_rng(0))
    error = root_trajectory(s.noisy, LINE.root) - root_trajectory(x, LINE.root)
    size = np.linalg.norm(error, axis=-1)
    assert (size > 1e-9).sum() > 10 and size[0] == 0.0
    np.testing.assert_allclose(size[size > 1e-9], 0.1, rtol=1e-6)  # one frame each, no drift


# -- jitter ------------------------------------------------------------------------------------
@pytest.mark.parametrize("fps", [30.0, 120.0])
def test_jitter_std_and_whiteness(fps):
    x = line_clip(200, fps)
    s = Jitter()(x, LINE, fps, np.random.default_rng(7))
    d = (s.noisy - x)[:, 1:]
    assert s.mask.all()
    assert abs(d.std() - 0.003) < 0.003 * 0.02 and abs(d.mean()) < 1e-4
    lag1 = np.corrcoef(d[1:].ravel(), d[:-1].ravel())[0, 1]
    assert abs(lag1) < 0.02
    # The root's trajectory jitters by the same amount and does not drift.
    error = root_trajectory(s.noisy, LINE.root) - root_trajectory(x, LINE.root)
    assert error[0].tolist() == [0.0, 0.0, 0.0]
    assert abs(error[1:].std() - 0.003) < 0.003 * 0.05
    assert abs(error[-1000:].std() - 0.003) < 0.003 * 0.15


def test_jitter_without_root_leaves_the_root_row_exact():
    x = line_clip(10, 30.0)
    s = Jitter(root=False)(x, LINE, 30.0, np.random.default_rng(0))
    np.testing.assert_array_equal(s.noisy[:, 0], x[:, 0])
    assert np.all(s.noisy[:, 1:] != x[:, 1:])


# -- mixed -------------------------------------------------------------------------------------
def test_mixed_all_off_is_clean():
    x = line_clip(30, 30.0)
    s = Mixed(jitter_std=0.0, gap_rate=0.0, swap_rate=0.0, spike_rate=0.0)(x, LINE, 30.0, np.random.default_rng(0))
    np.testing.assert_array_equal(s.noisy, x)
    assert s.mask.all()


@pytest.mark.parametrize("fps", [30.0, 120.0])
def test_mixed_has_each_part(fps):
    seconds = 600.0
    x = line_clip(seconds, fps)
    s = Mixed()(x, LINE, fps, np.random.default_rng(8))
    missing = ~s.mask
    busy = 0.05 * lognormal_mean(0.15, 1.0)
    assert abs(missing[:, 1:].mean() - (1 - np.exp(-busy))) < 0.004
    assert not missing[:, 0].any()
    d = np.linalg.norm(s.noisy - x, axis=-1)[:, 1:][s.mask[:, 1:]]
    assert abs(np.median(d) - 0.003 * 1.538) < 0.0002  # median length of a 3-D Gaussian: 1.538 sigma
    assert (d > 0.08).sum() > 10  # spikes: 0.01 per joint per second, 30 expected
    swapped = np.all(np.abs(s.noisy[:, 3] - x[:, 4]) < 0.02, axis=-1) & s.mask[:, 3]
    assert swapped.sum() > 0


# -- real data ---------------------------------------------------------------------------------
@pytest.mark.data
def test_on_bandai_clips(data_root):
    import warnings

    from mocapbench.datasets.registry import load_dataset

    ds = load_dataset("bandai-namco-1", data_dir=str(data_root))
    clips = [ds.clip(n) for n in ds.clip_names()[:2]]
    skel = clips[0].skeleton
    pairs, _ = Swap().pairs(clips[0].positions[None], skel)
    named = {(skel.names[i], skel.names[k]) for i, k in pairs}
    assert named == {("Spine", "Chest"), ("Neck", "Head"), ("Neck", "Shoulder_L"), ("Neck", "Shoulder_R"),
                     ("Shoulder_L", "UpperArm_L"), ("Shoulder_R", "UpperArm_R")}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every sided joint has its counterpart: mirroring never warns
        for clip in clips:
            for name in ["paper"] + REALISTIC:
                s = corrupt(clip, name, seed=0)
                assert np.all(np.isfinite(s.noisy)) and np.all(s.noisy[~s.mask] == 0.0)
                if name == "paper":
                    n_full = clip.n_frames // 30
                    per_block = (~s.mask[: n_full * 30]).reshape(n_full, -1).sum(axis=1)
                    np.testing.assert_array_equal(per_block, round(0.1 * 30 * skel.n_joints))
