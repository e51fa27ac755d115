"""The filtering denoisers (methods/filters.py) and the gap fillers (methods/_gapfill.py):
known answers of the filters, invariances, the 1-euro filter against a float64 loop of the
paper's equations, conformance, and beating the identity on toy data."""

import math

import numpy as np
import pytest
from scipy import signal
from scipy.interpolate import PchipInterpolator

from mocapbench.errors import InputError
from mocapbench.methods import create_method
from mocapbench.methods.baselines import fill_linear
from mocapbench.methods._gapfill import (
    BANDED_KERNELS,
    fill_hold,
    fill_pchip,
    fill_smooth,
    fill_track,
    pad_edges,
    rest_pose,
    smooth_weighted,
    smoothing_lambda,
)
from mocapbench.testing.kernels import kernels_or_skip
from mocapbench.tuning import Budget, tune
from mocapbench.noise import corrupt
from mocapbench.metrics import mse
from mocapbench.methods.conformance import FPS, parametrize_with_checks, toy_clip, toy_sample, toy_skeleton
from mocapbench.methods.filters import (
    CUTOFF_GRID,
    Butterworth,
    ButterworthCausal,
    OneEuro,
    butterworth_sos,
    dual_pass_cutoff,
    filtfilt_butterworth,
    one_euro,
    winter_cutoff,
)

NAMES = ["butterworth", "butterworth-causal", "savgol", "gaussian", "one-euro", "spline-fill"]
OFFLINE = ["butterworth", "savgol", "gaussian", "spline-fill"]
CAUSAL = ["butterworth-causal", "one-euro"]


def amplitude(y, fps, freq):
    """Least-squares amplitude of the sinusoid of ``freq`` Hz in ``y``."""
    t = np.arange(y.size) / fps
    basis = np.stack([np.sin(2 * np.pi * freq * t), np.cos(2 * np.pi * freq * t), np.ones_like(t)], axis=1)
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return float(np.hypot(coef[0], coef[1]))


# -- Butterworth known answers -------------------------------------------------------------
@pytest.mark.parametrize("fps, cutoff, order", [(30.0, 6.0, 4), (120.0, 10.0, 2), (30.0, 12.0, 4)])
def test_single_pass_gain_at_cutoff_is_minus_3_db(fps, cutoff, order):
    sos = butterworth_sos(cutoff, fps, order)
    _, h = signal.sosfreqz(sos, worN=[cutoff], fs=fps)
    assert abs(h[0]) == pytest.approx(1 / math.sqrt(2), abs=1e-9)
    # ... and measured on a sinusoid at the cutoff, after the start-up transient.
    t = np.arange(4000) / fps
    y = signal.sosfilt(sos, np.sin(2 * np.pi * cutoff * t))
    assert amplitude(y[2000:], fps, cutoff) == pytest.approx(1 / math.sqrt(2), abs=1e-3)


@pytest.mark.parametrize("fps, cutoff, order", [(30.0, 6.0, 4), (120.0, 10.0, 2), (30.0, 12.0, 4), (100.0, 3.0, 4)])
def test_dual_pass_combined_gain_at_requested_cutoff(fps, cutoff, order):
    t = np.arange(3000) / fps
    x = np.sin(2 * np.pi * cutoff * t)[:, None, None]
    mid = slice(500, 2500)
    y = filtfilt_butterworth(x, fps, cutoff, order, dual_pass=True)[:, 0, 0]
    assert amplitude(y[mid], fps, cutoff) == pytest.approx(1 / math.sqrt(2), abs=1e-3)
    # Without the correction the combined gain there is the single pass's squared: 1/2.
    y = filtfilt_butterworth(x, fps, cutoff, order, dual_pass=False)[:, 0, 0]
    assert amplitude(y[mid], fps, cutoff) == pytest.approx(0.5, abs=1e-3)


def test_dual_pass_cutoff_formula():
    # Far below Nyquist the warping vanishes: f_d = f_c / C, C = (sqrt 2 - 1)^(1/(2n));
    # C = 0.802 for a second-order filter (Winter's figure).
    assert (math.sqrt(2) - 1) ** 0.25 == pytest.approx(0.802, abs=5e-4)
    assert dual_pass_cutoff(1.0, 1000.0, 2) == pytest.approx(1.0 / (math.sqrt(2) - 1) ** 0.25, rel=1e-4)
    # Near Nyquist it stays below it.
    assert dual_pass_cutoff(14.0, 30.0, 4) < 15.0


def test_cutoffs_are_clamped_below_nyquist():
    sos = butterworth_sos(40.0, 30.0, 4)  # requested above Nyquist: clamped, still a valid filter
    assert np.all(np.isfinite(sos))
    _, h = signal.sosfreqz(sos, worN=[1.0], fs=30.0)
    assert abs(h[0]) == pytest.approx(1.0, abs=1e-6)


def test_winter_residual_analysis():
    fps, n = 100.0, 3000
    t = np.arange(n) / fps
    rng = np.random.default_rng(0)
    motion = 0.1 * np.sin(2 * np.pi * 1.0 * t) + 0.05 * np.sin(2 * np.pi * 2.5 * t + 1.0)
    chosen = []
    for sigma in (0.002, 0.01):
        x = np.repeat(motion[:, None, None], 3, axis=2) + rng.normal(0, sigma, (n, 1, 3))
        cutoff, (freqs, resid, intercept) = winter_cutoff(x, fps, return_details=True)
        # The noise line's intercept estimates the noise RMS.
        assert intercept[0] == pytest.approx(sigma, rel=0.2)
        # The cutoff is the first trial frequency where the residual falls to the intercept,
        # above the motion's 2.5 Hz and well below Nyquist.
        i = int(np.flatnonzero(freqs == cutoff[0])[0])
        assert resid[i, 0] <= intercept[0] and (i == 0 or resid[i - 1, 0] > intercept[0])
        assert 2.5 < cutoff[0] < 20.0
        chosen.append(cutoff[0])
    assert chosen[1] < chosen[0]  # more noise, lower cutoff


def test_butterworth_winter_runs_per_joint():
    clean, noisy, mask = toy_sample(0)
    out = Butterworth(cutoff="winter").denoise(noisy, mask, toy_skeleton(), FPS)
    assert out.shape == noisy.shape and np.all(np.isfinite(out))


# -- invariances ------------------------------------------------------------------------------
def _lines(n_frames=90, n_joints=9, seed=0, constant=False):
    """Every row a line (or a constant) in time; the root row's frame 0 is its zero."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames, dtype=float)[:, None, None] / FPS
    x = rng.normal(0, 0.5, (1, n_joints, 3)) + (0.0 if constant else rng.normal(0, 1.0, (1, n_joints, 3))) * t
    x[0, 0] = 0.0
    return x


@pytest.mark.parametrize("name", OFFLINE)
@pytest.mark.parametrize("constant", [True, False], ids=["constant", "linear"])
@pytest.mark.parametrize("gaps", [False, True], ids=["observed", "gaps"])
def test_offline_filters_pass_constant_and_linear_signals_everywhere(name, constant, gaps):
    x = _lines(constant=constant)
    mask = np.ones(x.shape[:2], dtype=bool)
    if gaps:
        mask = np.random.default_rng(1).random(mask.shape) > 0.15
        # Fills hold beyond a joint's first and last observation; the root's displacement
        # signal starts on frame 1.
        mask[:2] = mask[-1] = True
    noisy = np.where(mask[..., None], x, 0.0)
    m = create_method(name, cutoff=6.0) if name == "butterworth" else create_method(name)
    np.testing.assert_allclose(m.denoise(noisy, mask, toy_skeleton(), FPS), x, atol=1e-9)


@pytest.mark.parametrize("name", CAUSAL)
def test_causal_filters_pass_a_constant_from_the_first_frame(name):
    x = _lines(constant=True)
    mask = np.random.default_rng(2).random(x.shape[:2]) > 0.15
    mask[:2] = True
    m = create_method(name, cutoff=6.0) if name == "butterworth-causal" else create_method(name, min_cutoff=1.0, beta=1.0)
    np.testing.assert_allclose(m.denoise(np.where(mask[..., None], x, 0.0), mask, toy_skeleton(), FPS), x, atol=1e-12)


def test_causal_butterworth_lags_a_ramp_by_its_group_delay():
    # A causal filter cannot pass a ramp unchanged: in steady state it delays it by its group
    # delay at DC, computed here from the transfer function.
    fps, cutoff, slope = 30.0, 6.0, 0.8
    sos = butterworth_sos(cutoff, fps, 4)
    b, a = signal.sos2tf(sos)
    _, gd = signal.group_delay((b, a), w=[1e-4], fs=fps)  # samples
    x = np.zeros((300, 9, 3))
    x[:, 1:, 0] = slope * np.arange(300)[:, None] / fps + 0.3
    out = ButterworthCausal(cutoff=cutoff, reject_outliers=False).denoise(x, np.ones((300, 9), bool), toy_skeleton(), fps)
    expected = slope * (np.arange(300) - gd[0]) / fps + 0.3
    np.testing.assert_allclose(out[150:, 1:, 0], np.repeat(expected[150:, None], 8, axis=1), atol=1e-9)


def test_one_euro_lags_a_ramp_by_its_known_steady_state():
    # Steady state on a ramp of slope v (m/s): the derivative estimate is v + L fps and the
    # lag L solves L = v / (2 pi (min_cutoff + beta (v + L fps))).
    fps, v, mc, beta = 30.0, 0.5, 1.0, 0.7
    a, b, c = 2 * np.pi * beta * fps, 2 * np.pi * (mc + beta * v), -v
    lag = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    x = v * np.arange(400)[:, None] / fps
    out = one_euro(x, fps, mc, beta, d_cutoff=1.0)
    np.testing.assert_allclose(x[300:] - out[300:], lag, atol=1e-9)


def test_edges_continue_the_motion():
    # A clip far from the origin, noise-free: the first and last frames are no worse than the
    # interior (no step to zero, no start-up transient), and for the filters that can follow
    # this motion they are within a centimetre.
    clip = toy_clip(3, n_frames=150)
    mask = np.ones(clip.positions.shape[:2], dtype=bool)
    for name in OFFLINE + CAUSAL:
        out = create_method(name).denoise(clip.positions, mask, clip.skeleton, clip.fps)
        err = np.linalg.norm(out - clip.positions, axis=-1)
        edge, interior = err[[0, 1, -2, -1]].max(), err[10:-10].max()
        assert edge <= max(2.0 * interior, 0.01), f"{name}: edge error {edge:.3f} m, interior {interior:.3f} m"
        if name in ("butterworth", "spline-fill"):
            assert edge < 0.01


# -- the 1-euro filter against the paper's equations -------------------------------------------
def one_euro_reference(x, fps, min_cutoff, beta, d_cutoff):
    """Casiez et al. 2012, equations (1)-(5), one scalar signal, float64, plainly."""
    te = 1.0 / fps

    def alpha(cutoff):
        tau = 1.0 / (2.0 * math.pi * cutoff)
        return 1.0 / (1.0 + tau / te)

    out = [float(x[0])]
    x_hat, dx_hat = float(x[0]), 0.0
    for value in x[1:]:
        dx = (float(value) - x_hat) / te
        a_d = alpha(d_cutoff)
        dx_hat = a_d * dx + (1.0 - a_d) * dx_hat
        cutoff = min_cutoff + beta * abs(dx_hat)
        a = alpha(cutoff)
        x_hat = a * float(value) + (1.0 - a) * x_hat
        out.append(x_hat)
    return np.array(out)


@pytest.mark.parametrize("min_cutoff, beta, d_cutoff", [(1.0, 0.0, 1.0), (0.5, 2.0, 1.0), (2.0, 0.3, 3.0)])
def test_one_euro_equals_the_paper_equations(min_cutoff, beta, d_cutoff):
    clean, noisy, _ = toy_sample(5)
    mask = np.ones(noisy.shape[:2], dtype=bool)
    m = OneEuro(min_cutoff=min_cutoff, beta=beta, d_cutoff=d_cutoff, reject_outliers=False)
    out = m.denoise(noisy, mask, toy_skeleton(), FPS)
    for j in range(noisy.shape[1]):
        for c in range(3):
            if j == 0:  # the root row's frame 0 is its structural zero; the filter starts at 1
                ref = one_euro_reference(noisy[1:, j, c], FPS, min_cutoff, beta, d_cutoff)
                np.testing.assert_allclose(out[1:, j, c], ref, rtol=1e-12, atol=1e-14)
                assert out[0, j, c] == 0.0
            else:
                ref = one_euro_reference(noisy[:, j, c], FPS, min_cutoff, beta, d_cutoff)
                np.testing.assert_allclose(out[:, j, c], ref, rtol=1e-12, atol=1e-14)


def test_one_euro_starts_each_joint_at_its_first_observation():
    x = np.cumsum(np.random.default_rng(3).normal(0, 0.01, (50, 2, 3)), axis=0)
    first = np.array([0, 7])
    out = one_euro(x, FPS, 1.0, 0.5, 1.0, first=first)
    np.testing.assert_array_equal(out[:8, 1], x[:8, 1])  # the state is the sample up to its start
    np.testing.assert_allclose(out[7:, 1, 0], one_euro_reference(x[7:, 1, 0], FPS, 1.0, 0.5, 1.0), rtol=1e-12)


# -- gap fillers ----------------------------------------------------------------------------------
def _fill_linear_by_interp(x, mask):
    """The reference: ``np.interp`` per joint coordinate over its observed frames."""
    out = x.copy()
    t = np.arange(x.shape[0])
    for j in range(x.shape[1]):
        seen = mask[:, j]
        if seen.any():
            for c in range(x.shape[2]):
                out[~seen, j, c] = np.interp(t[~seen], t[seen], x[seen, j, c])
    return out


def test_linear_fill_equals_np_interp_per_coordinate_to_the_bit():
    rng = np.random.default_rng(4)
    for trial in range(300):
        n, n_joints, dims = rng.integers(0, 50), rng.integers(1, 5), rng.integers(1, 4)
        x = rng.normal(size=(n, n_joints, dims)) * 10.0 ** rng.uniform(-3, 3)
        mask = rng.random((n, n_joints)) < rng.uniform(0.0, 1.0)
        mask[:, 0] = rng.random() < 0.5 and mask[:, 0]  # now and then a joint never observed
        x[~mask] = np.nan if trial % 2 else 7.0  # unobserved values are never read
        np.testing.assert_array_equal(fill_linear(x, mask), _fill_linear_by_interp(x, mask), err_msg=str(trial))


def test_linear_fill_by_hand_holds_edges_and_leaves_a_blind_joint():
    x = np.full((6, 2, 1), np.nan)
    x[[1, 4], 0, 0] = [2.0, 8.0]
    mask = np.zeros((6, 2), dtype=bool)
    mask[[1, 4], 0] = True
    out = fill_linear(x, mask)
    np.testing.assert_array_equal(out[:, 0, 0], [2.0, 2.0, 4.0, 6.0, 8.0, 8.0])
    assert np.isnan(out[:, 1]).all()


def test_pchip_fill_of_a_monotone_ramp_returns_the_ramp():
    t = np.arange(40, dtype=float)
    x = np.zeros((40, 2, 3))
    x[:, 0] = np.stack([0.02 * t, -0.01 * t + 1.0, 0.5 + 0 * t], axis=1)  # a ramp
    x[:, 1] = np.sqrt(t + 1.0)[:, None] * [1.0, 2.0, -1.0]  # monotone, not a polynomial
    mask = np.ones((40, 2), dtype=bool)
    mask[10:25] = False
    noisy = np.where(mask[..., None], x, 7.0)
    out = fill_pchip(noisy, mask)
    np.testing.assert_allclose(out[:, 0], x[:, 0], atol=1e-12)
    # The curve: shape preserved (monotone, within its neighbours) and exactly scipy's PCHIP.
    gap = out[9:26, 1]
    assert np.all(np.diff(gap[:, 0]) > 0) and np.all(np.diff(gap[:, 2]) < 0)
    ref = PchipInterpolator(t[mask[:, 1]], x[mask[:, 1], 1], axis=0)(t[10:25])
    np.testing.assert_allclose(out[10:25, 1], ref, atol=1e-12)
    np.testing.assert_array_equal(out[mask], x[mask])


def test_pchip_fill_holds_the_edges_and_leaves_blind_joints():
    x = np.arange(30, dtype=float)[:, None, None] * np.ones((30, 3, 3))
    mask = np.ones((30, 3), dtype=bool)
    mask[:5, 0] = mask[-4:, 0] = False
    mask[:, 1] = False
    mask[:, 2] = False
    mask[12, 2] = True
    out = fill_pchip(x, mask)
    assert np.all(out[:5, 0] == 5.0) and np.all(out[-4:, 0] == 25.0)
    np.testing.assert_array_equal(out[:, 1], x[:, 1])
    assert np.all(out[:, 2] == 12.0)


def test_hold_fill_is_causal_and_starts_from_before():
    x = np.random.default_rng(4).normal(size=(20, 3, 3))
    mask = np.random.default_rng(5).random((20, 3)) > 0.3
    mask[:4, 1] = False
    rest = np.arange(9, dtype=float).reshape(3, 3)
    out = fill_hold(x, mask, before=rest)
    for j in range(3):
        last = None
        for t in range(20):
            if mask[t, j]:
                last = x[t, j]
            np.testing.assert_array_equal(out[t, j], rest[j] if last is None else last)


def test_track_fill_equals_its_recursion():
    rng = np.random.default_rng(6)
    x = rng.normal(size=(60, 3, 3))
    mask = rng.random((60, 3)) > 0.1
    trusted = mask & (rng.random((60, 3)) > 0.4)
    rest = rng.normal(size=(3, 3))
    fps, cutoff = 30.0, 1.5
    alpha = 1 / (1 + fps / (2 * math.pi * cutoff))
    out = fill_track(x, mask, trusted, fps, cutoff, before=rest)
    for j in range(3):
        est, started = rest[j].copy(), False
        for t in range(60):
            if trusted[t, j]:
                est, started = x[t, j].copy(), True
            elif mask[t, j] and started:
                est = est + alpha * (x[t, j] - est)
            np.testing.assert_allclose(out[t, j], est, atol=1e-13)
    np.testing.assert_array_equal(fill_track(x, mask, trusted, fps, 0.0, before=rest), fill_hold(x, trusted, before=rest))


def test_weighted_smoother_equals_the_dense_solve_and_keeps_lines():
    rng = np.random.default_rng(7)
    n = 80
    x = rng.normal(size=(n, 2, 3))
    w = rng.uniform(0.0, 1.0, (n, 2))
    w[20:30] = 0.0
    w[[0, -1]] = 1.0
    lam = smoothing_lambda(3.5, FPS)
    d2 = np.diff(np.eye(n), 2, axis=0)
    for j in range(2):
        ref = np.linalg.solve(np.diag(w[:, j]) + lam * d2.T @ d2, w[:, j, None] * x[:, j])
        np.testing.assert_allclose(smooth_weighted(x, w, 3.5, FPS)[:, j], ref, atol=1e-10)
    line = 0.4 * np.arange(n)[:, None, None] / FPS + rng.normal(size=(1, 2, 3))
    np.testing.assert_allclose(smooth_weighted(line, w, 3.5, FPS), line, atol=1e-10)
    # Unweighted entries are never read; trusted ones are kept by fill_smooth.
    mask = w > 0
    dirty = np.where(mask[..., None], x, np.nan)
    out = fill_smooth(dirty, mask, mask & (w > 0.5), FPS)
    assert np.all(np.isfinite(out))
    np.testing.assert_array_equal(out[w > 0.5], x[w > 0.5])


def test_the_compiled_weighted_smoother_is_the_scipy_one(monkeypatch):
    """From MIN_ROUNDING_WORK joint-frames one compiled banded Cholesky solves every joint; it agrees
    with solveh_banded per joint to rounding, the blind, single-frame and held-edge joints
    included."""
    kernels_or_skip(BANDED_KERNELS)
    rng = np.random.default_rng(8)
    n, n_joints = 3000, 6
    x = np.cumsum(rng.normal(size=(n, n_joints, 3)), axis=0) * 0.01
    w = rng.uniform(0.0, 1.0, (n, n_joints))
    w[rng.random((n, n_joints)) < 0.1] = 0.0
    w[:, 3] = 0.0  # never weighted: left as it is
    w[:, 4] = 0.0
    w[100, 4] = 1.0  # one weighted frame: held
    w[:50, 5] = w[-30:, 5] = 0.0  # edges held
    x[w == 0] = np.nan  # never read
    fast = smooth_weighted(x, w, 3.5, FPS)
    monkeypatch.setenv("MOCAPBENCH_NUMBA", "0")
    slow = smooth_weighted(x, w, 3.5, FPS)
    np.testing.assert_array_equal(np.isnan(fast), np.isnan(slow))
    assert np.isnan(fast[:, 3]).all() and np.all(fast[:, 4] == x[100, 4])
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-12 * np.nanmax(np.abs(slow)))
    np.testing.assert_array_equal(fast[:50, 5], np.broadcast_to(fast[50, 5], (50, 3)))


def test_smoother_cutoff_is_its_half_power_point():
    # With uniform weights the smoother is the filter 1 / (1 + lam (2 sin(pi f / fps))^4).
    lam = smoothing_lambda(4.0, FPS)
    assert 1 / (1 + lam * (2 * math.sin(math.pi * 4.0 / FPS)) ** 4) == pytest.approx(1 / math.sqrt(2))
    n = 3000
    t = np.arange(n) / FPS
    x = np.sin(2 * np.pi * 4.0 * t)[:, None, None] * np.ones((1, 1, 3))
    y = smooth_weighted(x, np.ones((n, 1)), 4.0, FPS)[:, 0, 0]
    assert amplitude(y[500:2500], FPS, 4.0) == pytest.approx(1 / math.sqrt(2), abs=1e-3)


def test_pad_edges_continues_lines_even_beyond_the_signal():
    x = (2.0 + 0.5 * np.arange(4.0))[:, None]
    padded = pad_edges(x, 10, "odd")
    np.testing.assert_allclose(padded[:, 0], 2.0 + 0.5 * np.arange(-10.0, 14.0))
    np.testing.assert_array_equal(pad_edges(x, 2, "edge")[:, 0], [2.0, 2.0, 2.0, 2.5, 3.0, 3.5, 3.5, 3.5])
    np.testing.assert_array_equal(pad_edges(x, 2, "even")[:, 0], [3.0, 2.5, 2.0, 2.5, 3.0, 3.5, 3.0, 2.5])
    np.testing.assert_array_equal(pad_edges(x[:1], 3, "odd")[:, 0], [2.0] * 7)


def test_rest_pose_is_root_relative():
    skel = toy_skeleton()
    pose = rest_pose(skel)
    assert np.all(pose[skel.root] == 0)
    np.testing.assert_allclose(pose[4], skel.offsets[1] + skel.offsets[3] + skel.offsets[4])


# -- behaviour of the methods ----------------------------------------------------------------------
def test_spline_fill_leaves_observed_entries_untouched():
    clean, noisy, mask = toy_sample(1)
    out = create_method("spline-fill").denoise(noisy, mask, toy_skeleton(), FPS)
    np.testing.assert_array_equal(out[mask], noisy[mask])
    use = mask.copy()
    use[0, 0] = False  # the root's frame-0 zero is no sample of its displacement
    ref = fill_pchip(noisy, use)
    ref[0, 0] = noisy[0, 0] if mask[0, 0] else 0.0
    np.testing.assert_array_equal(out, ref)


@pytest.mark.parametrize("name", NAMES)
def test_root_frame_zero_is_the_representations_zero(name):
    _, noisy, mask = toy_sample(2)
    noisy = noisy.copy()
    noisy[0, 0] = [0.2, -0.1, 0.3]
    mask = mask.copy()
    mask[0, 0] = False
    out = create_method(name).denoise(noisy, mask, toy_skeleton(), FPS)
    assert np.all(out[0, 0] == 0.0)


def test_tuner_picks_the_butterworth_cutoff_by_validation_mse():
    m = Butterworth()
    before = m.denoise(*toy_sample(3)[1:], toy_skeleton(), FPS)
    np.testing.assert_array_equal(before, Butterworth(cutoff=6.0).denoise(*toy_sample(3)[1:], toy_skeleton(), FPS))
    train = [toy_clip(s, name=f"train{s}") for s in range(2)]
    val = [toy_clip(20 + s, name=f"val{s}") for s in range(2)]
    budget = Budget(rounds=1, candidates=len(CUTOFF_GRID) + 1)
    tuned = tune(Butterworth(), train, val, noise="paper", seed=1, budget=budget)
    scores = {p["cutoff"]: v for p, v in tuned.tuning_["stages"][0]["scores"]}
    assert sorted(scores) == sorted(CUTOFF_GRID)  # 6 Hz (the start) is in the grid: scored once
    assert tuned.cutoff == min(scores, key=scores.get)
    # The scores are the registry's mse, each validation clip counting once.
    samples = [corrupt(c, "paper", 1) for c in val]
    expected = np.mean([mse(s.clean, Butterworth(cutoff=4.0).denoise(s.noisy, s.mask, toy_skeleton(), FPS))
                        for s in samples])
    assert scores[4.0] == pytest.approx(expected, rel=1e-12)
    # A given cutoff is used as it is: nothing to tune.
    fixed = tune(Butterworth(cutoff=4.0), train, val, noise="paper", seed=1)
    assert fixed.cutoff == 4.0 and fixed.tuning_["stages"][0]["tuned"] is False
    # Without validation clips the default is used, and the record says so.
    plain = tune(Butterworth(), train, [], noise="paper")
    assert plain.cutoff == 6.0 and "no validation" in plain.tuning_["stages"][0]["note"]


def test_causal_filters_are_tuned_over_their_spaces():
    train = [toy_clip(0)]
    val = [toy_clip(30, name="v")]
    bc = tune(ButterworthCausal(), train, val, noise="paper", seed=0)
    assert bc.cutoff in CUTOFF_GRID
    oe = tune(OneEuro(), train, val, noise="paper", seed=0, budget=Budget(rounds=2, candidates=100))
    record = oe.tuning_["stages"][0]
    best = min(record["scores"], key=lambda ps: ps[1])
    assert (oe.min_cutoff, oe.beta) == (best[0]["min_cutoff"], best[0]["beta"])
    half = tune(OneEuro(min_cutoff=2.0), train, val, noise="paper", seed=0)
    assert half.min_cutoff == 2.0 and {p["beta"] for p, _ in half.tuning_["stages"][0]["scores"]} <= set(
        OneEuro.search_space["beta"])
    assert all(set(p) == {"beta"} for p, _ in half.tuning_["stages"][0]["scores"])


def test_outlier_rejection_is_what_beats_smearing():
    # Bursts on toy clips: with rejection the filter's error is well below the plain
    # filter's, and the parameter turns it off.
    skel = toy_skeleton()
    on, off = [], []
    for seed in range(5):
        clean, noisy, mask = toy_sample(seed)
        on.append(np.sum((Butterworth(cutoff=6.0).denoise(noisy, mask, skel, FPS) - clean) ** 2, axis=(1, 2)).mean())
        plain = Butterworth(cutoff=6.0, reject_outliers=False).denoise(noisy, mask, skel, FPS)
        off.append(np.sum((plain - clean) ** 2, axis=(1, 2)).mean())
    assert np.mean(on) < 0.6 * np.mean(off)


@pytest.mark.parametrize("name", NAMES)
def test_every_method_beats_identity_on_toy_data(name):
    m = create_method(name)
    m.fit([toy_clip(s, name=f"train{s}") for s in range(2)], [toy_clip(40, name="val")], noise="paper", seed=0)
    for seed in range(4):
        clean, noisy, mask = toy_sample(seed)
        out = m.denoise(noisy, mask, toy_skeleton(), FPS)
        ident = create_method("identity").denoise(noisy, mask, toy_skeleton(), FPS)
        mse = np.mean(np.sum((out - clean) ** 2, axis=(1, 2)))
        mse_identity = np.mean(np.sum((ident - clean) ** 2, axis=(1, 2)))
        assert mse < mse_identity, f"{name} seed {seed}: mse {mse:.4f} >= identity {mse_identity:.4f}"


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("n_frames", [1, 2, 5, 40])
def test_short_clips(name, n_frames):
    clean, noisy, mask = toy_sample(0, n_frames=max(n_frames, 40))
    noisy, mask = noisy[:n_frames], mask[:n_frames]
    out = create_method(name).denoise(noisy, mask, toy_skeleton(), FPS)
    assert out.shape == noisy.shape and np.all(np.isfinite(out))


@pytest.mark.parametrize("name", NAMES)
def test_nan_at_unobserved_entries_is_fine(name):
    _, noisy, mask = toy_sample(3)
    a = create_method(name).denoise(noisy, mask, toy_skeleton(), FPS)
    b = create_method(name).denoise(np.where(mask[..., None], noisy, np.nan), mask, toy_skeleton(), FPS)
    np.testing.assert_array_equal(a, b)


def test_a_joint_never_observed_takes_the_rest_pose():
    _, noisy, mask = toy_sample(1)
    mask = mask.copy()
    mask[:, 4] = False
    skel = toy_skeleton()
    for name in ["butterworth", "spline-fill", "butterworth-causal", "one-euro"]:
        out = create_method(name).denoise(noisy, mask, skel, FPS)
        np.testing.assert_allclose(out[:, 4], np.repeat(rest_pose(skel)[None, 4], noisy.shape[0], axis=0), atol=1e-9)


def test_bad_input_and_parameters_raise_input_error():
    skel = toy_skeleton()
    _, noisy, mask = toy_sample(0)
    with pytest.raises(InputError, match="mask"):
        create_method("butterworth").denoise(noisy, mask[:, :3], skel, FPS)
    with pytest.raises(InputError, match="fps"):
        create_method("savgol").denoise(noisy, mask, skel, -1)
    bad = noisy.copy()
    bad[np.argwhere(mask)[0][0], np.argwhere(mask)[0][1]] = np.nan
    with pytest.raises(InputError, match="NaN"):
        create_method("gaussian").denoise(bad, mask, skel, FPS)
    with pytest.raises(InputError, match="cutoff"):
        create_method("butterworth", cutoff="fast").denoise(noisy, mask, skel, FPS)
    with pytest.raises(InputError, match="fill"):
        create_method("butterworth", fill="cubic").denoise(noisy, mask, skel, FPS)
    with pytest.raises(InputError, match="fill"):
        create_method("one-euro", fill="pchip").denoise(noisy, mask, skel, FPS)
    with pytest.raises(InputError, match="beta"):
        create_method("one-euro", beta=-1.0).denoise(noisy, mask, skel, FPS)


# -- conformance ----------------------------------------------------------------------------------
@parametrize_with_checks(NAMES)
def test_conformance(method, check):
    check(method)
