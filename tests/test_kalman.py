"""The Kalman denoisers: equality with filterpy, known answers, gating, fitting, conformance."""

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter, rts_smoother

from mocapbench.datasets.skeleton import Skeleton
from mocapbench.errors import InputError
from mocapbench.methods import _kalman_core as core
from mocapbench.methods import create_method
from mocapbench.methods import kalman as kalman_mod
from mocapbench.tuning import tune
from mocapbench.methods.conformance import FPS, parametrize_with_checks, toy_clip, toy_sample, toy_skeleton
from mocapbench.metrics import mse

DT = 1.0 / 30.0


def random_tracks(rng, T, J, scale=0.05):
    """Smooth random tracks (integrated random walks) plus noise: (T, J, 3)."""
    acc = rng.normal(0.0, scale, (T, J, 3))
    return np.cumsum(np.cumsum(acc, 0), 0) * DT + rng.normal(0.0, 0.01, (T, J, 3))


def filterpy_track(z, m, model, q, r, x0=None, P0=None):
    """filterpy's KalmanFilter predict/update (update(None) where unobserved) and
    rts_smoother on one coordinate: (filtered positions, smoothed positions)."""
    n = core.state_dim(model)
    px0, pP0 = core.prior(model)
    kf = KalmanFilter(dim_x=n, dim_z=1)
    kf.F = core.transition(model, DT)
    kf.Q = core.process_cov(model, DT, q)
    kf.H = np.eye(1, n)
    kf.R = np.array([[r * r]])
    kf.x = (px0 if x0 is None else x0).reshape(n, 1).copy()
    kf.P = (pP0 if P0 is None else P0).copy()
    xs, Ps = [], []
    for t in range(len(z)):
        kf.predict()
        kf.update(z[t] if m[t] else None)
        xs.append(kf.x.copy())
        Ps.append(kf.P.copy())
    xs, Ps = np.array(xs), np.array(Ps)
    smoothed, _, _, _ = rts_smoother(xs, Ps, [kf.F] * len(z), [kf.Q] * len(z))
    return xs[:, 0, 0], smoothed[:, 0, 0]


# -- the model ------------------------------------------------------------------------------
@pytest.mark.parametrize("model", ["cv", "ca"])
def test_process_noise_matches_filterpy(model):
    from filterpy.common import Q_continuous_white_noise

    n = core.state_dim(model)
    np.testing.assert_allclose(core.process_cov(model, 0.04, 2.5), Q_continuous_white_noise(n, 0.04, 2.5), rtol=1e-14)
    F = core.transition(model, 0.04)
    np.testing.assert_allclose(F[0], [1, 0.04, 0.0008][:n], rtol=1e-14)


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_difference_autocovariance_follows_from_the_model(model):
    """The n-th difference of the sampled model has autocovariance q dt^(2n-1) DIFF_AUTOCOV,
    computed here exactly from F and Q (positions driven by noise from a known state)."""
    n, dt, q = core.state_dim(model), 0.05, 3.0
    F, Q = core.transition(model, dt), core.process_cov(model, dt, q)
    N = 4 * n + 4
    # joint covariance of the states at frames 0..N-1 from a deterministic state at frame 0
    cov = np.zeros((N, N, n, n))
    P = np.zeros((n, n))
    for t in range(N):
        if t:
            P = F @ P @ F.T + Q
        cov[t, t] = P
        for s in range(t + 1, N):
            cov[s, t] = F @ cov[s - 1, t]
            cov[t, s] = cov[s, t].T
    pos = cov[:, :, 0, 0]
    D = np.diff(np.eye(N), n, axis=0)  # n-th difference operator
    dcov = D @ pos @ D.T
    expected = list(core.DIFF_AUTOCOV[model]) + [0.0]
    for lag, value in enumerate(expected):
        np.testing.assert_allclose(np.diag(dcov, lag), value * q * dt ** (2 * n - 1), rtol=1e-6,
                                   atol=1e-9 * q * dt ** (2 * n - 1))  # differencing cancels digits


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_ml_process_noise_recovers_the_simulated_density(model):
    rng = np.random.default_rng(3)
    n, q_true = core.state_dim(model), 2.0
    F = core.transition(model, DT)
    Lq = np.linalg.cholesky(core.process_cov(model, DT, q_true))
    T, K = 4000, 6
    x = np.zeros((K, n))
    out = np.empty((T, K))
    for t in range(T):
        x = x @ F.T + rng.standard_normal((K, n)) @ Lq.T
        out[t] = x[:, 0]
    num, cnt = core.ml_process_noise([out], model, DT)
    q_hat = num.sum() / cnt.sum()
    # the estimate of a variance from 24000 (dependent) samples: well within 3%
    assert abs(q_hat / q_true - 1) < 0.03


# -- equality with filterpy -----------------------------------------------------------------
@pytest.mark.parametrize("model", ["cv", "ca"])
@pytest.mark.parametrize("chunk", [None, 16])
def test_filter_and_smoother_match_filterpy_with_missing_entries(model, chunk):
    rng = np.random.default_rng(0)
    T, J = 240, 3
    z = random_tracks(rng, T, J)
    mask = rng.random((T, J)) > 0.2
    mask[100:130, 1] = False  # a long gap too
    q = np.array([0.5, 2.0, 8.0])
    r = 0.01
    filt = core.kalman(z, mask, 30, q, r, model, smoother=False, chunk=chunk)
    smooth = core.kalman(z, mask, 30, q, r, model, smoother=True, chunk=chunk)
    z_unobserved = np.where(mask[..., None], z, 1e3)  # unobserved values are never read
    np.testing.assert_array_equal(core.kalman(z_unobserved, mask, 30, q, r, model, chunk=chunk), smooth)
    for j, c in [(0, 0), (1, 1), (2, 2), (1, 0)]:  # a few coordinates against filterpy
        f_ref, s_ref = filterpy_track(z[:, j, c], mask[:, j], model, q[j], r)
        np.testing.assert_allclose(filt[:, j, c], f_ref, rtol=0, atol=1e-8)
        np.testing.assert_allclose(smooth[:, j, c], s_ref, rtol=0, atol=1e-8)


@pytest.mark.parametrize("name", ["kalman", "kalman-causal"])
def test_methods_match_filterpy(name):
    """The registered methods with the same model and noise, no gate and no detector, are
    filterpy's filter (kalman-causal) and RTS smoother (kalman); the root's frame 0 is the
    representation's placeholder, skipped as a missing measurement (output zero)."""
    clean, noisy, mask = toy_sample(0)
    q = np.linspace(0.5, 2.0, noisy.shape[1])
    m = create_method(name, model="cv", process_noise=q, measurement_noise=0.01, gate=None, robust=False,
                      outlier_noise=None)
    out = m.denoise(noisy, mask, toy_skeleton(), FPS)
    assert np.all(out[0, 0] == 0.0)
    for j, c in [(0, 1), (3, 0), (8, 2)]:
        m_j = mask[:, j].copy()
        if j == toy_skeleton().root:
            m_j[0] = False
        f_ref, s_ref = filterpy_track(noisy[:, j, c], m_j, "cv", q[j], 0.01)
        ref = s_ref if name == "kalman" else f_ref
        np.testing.assert_allclose(out[1:, j, c], ref[1:], rtol=0, atol=1e-8)


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_fixed_filter_path_matches_filterpy_on_a_fully_observed_clip(model):
    """A long fully observed clip takes the steady-state IIR path; it is still the exact
    filter and smoother, the start transient and the end included."""
    rng = np.random.default_rng(1)
    T, J, q, r = 2000, 2, np.array([1.0, 4.0]) * (1 if model == "cv" else 300), 0.01
    z = random_tracks(rng, T, J)
    mask = np.ones((T, J), bool)
    for smoother in (False, True):
        assert core._steady_fixed_filter(z, mask, model, DT, q, r, None, None, smoother) is not None
    filt = core.kalman(z, mask, 30, q, r, model, smoother=False)
    smooth = core.kalman(z, mask, 30, q, r, model, smoother=True)
    for j, c in [(0, 0), (1, 2)]:
        f_ref, s_ref = filterpy_track(z[:, j, c], mask[:, j], model, q[j], r)
        np.testing.assert_allclose(filt[:, j, c], f_ref, rtol=0, atol=1e-8)
        np.testing.assert_allclose(smooth[:, j, c], s_ref, rtol=0, atol=1e-8)


@pytest.mark.parametrize("gate", [None, 0.999])
def test_chunked_recursion_equals_the_sequential_loop(gate):
    rng = np.random.default_rng(2)
    T, J = 700, 4
    z = random_tracks(rng, T, J)
    z[200:215, 2] += rng.normal(0, 0.1, (15, 3))
    mask = rng.random((T, J)) > 0.1
    kw = dict(gate=gate, outlier_noise=0.1 if gate else None)
    for smoother in (False, True):
        seq = core.kalman(z, mask, 30, 1.0, 0.005, "cv", smoother=smoother, chunk=T, **kw)
        for chunk in (32, 100):
            par = core.kalman(z, mask, 30, 1.0, 0.005, "cv", smoother=smoother, chunk=chunk, **kw)
            np.testing.assert_allclose(par, seq, rtol=0, atol=1e-10)


def test_chunked_filter_is_causal():
    rng = np.random.default_rng(4)
    T, J = 600, 3
    z = random_tracks(rng, T, J)
    mask = rng.random((T, J)) > 0.1
    a = core.kalman(z, mask, 30, 1.0, 0.005, "cv", gate=0.999, smoother=False, chunk=40)
    z2, m2 = z.copy(), mask.copy()
    z2[350:] += rng.normal(0, 0.3, z2[350:].shape)
    m2[350:] = ~m2[350:]
    b = core.kalman(z2, m2, 30, 1.0, 0.005, "cv", gate=0.999, smoother=False, chunk=40)
    np.testing.assert_allclose(b[:350], a[:350], rtol=0, atol=1e-9)


# -- known answers ----------------------------------------------------------------------------
def constant_velocity_track(T=150, J=2):
    t = np.arange(T)[:, None, None] * DT
    p0 = np.array([[0.3, 1.0, -0.2], [0.0, -0.5, 0.7]])[:J]
    v = np.array([[0.8, -0.1, 0.4], [-1.5, 0.2, 0.0]])[:J]
    return p0 + v * t, p0, v


def test_filter_returns_a_noiseless_constant_velocity_track():
    track, p0, v = constant_velocity_track()
    mask = np.ones(track.shape[:2], bool)
    mask[40:50, 0] = False  # a gap changes nothing on a straight line
    # exact initial state and no initial uncertainty: exact from the first frame
    x0 = np.stack([p0 - v * DT, v], -1)  # the state one frame before frame 0
    P0 = np.zeros((2, 2))
    for smoother in (False, True):
        out = core.kalman(track, mask, 30, 1.0, 0.01, "cv", smoother=smoother, x0=x0, P0=P0)
        np.testing.assert_allclose(out, track, rtol=0, atol=1e-12)
    # the default wide prior: exact after the start transient
    filt = core.kalman(track, mask, 30, 1.0, 0.01, "cv", smoother=False)
    assert np.abs(filt[:3] - track[:3]).max() > 1e-6  # there is a transient
    np.testing.assert_allclose(filt[60:], track[60:], rtol=0, atol=1e-9)
    smooth = core.kalman(track, mask, 30, 1.0, 0.01, "cv", smoother=True)
    np.testing.assert_allclose(smooth[20:], track[20:], rtol=0, atol=1e-8)


def test_constant_acceleration_model_returns_a_noiseless_parabola():
    T = 200
    t = np.arange(T)[:, None, None] * DT
    track = 0.2 + 0.5 * t - 2.0 * t**2 + np.zeros((1, 2, 3))
    mask = np.ones((T, 2), bool)
    filt = core.kalman(track, mask, 30, 10.0, 0.01, "ca", smoother=False)
    np.testing.assert_allclose(filt[100:], track[100:], rtol=0, atol=1e-8)
    cv = core.kalman(track, mask, 30, 10.0, 0.01, "cv", smoother=False)
    assert np.abs(cv[100:] - track[100:]).max() > 1e-4  # a constant-velocity model lags a parabola


def test_same_parameter_means_the_same_at_another_frame_rate():
    """Continuous-time noise: at 120 fps with only every 4th frame observed, the filter and
    smoother at those frames are the 30 fps ones (four 1/120 s steps of the model compose to
    one 1/30 s step, process noise included), once the prior (set one frame before frame 0,
    so 1/120 s or 1/30 s before) has been forgotten."""
    rng = np.random.default_rng(5)
    T = 4 * 90
    z = random_tracks(rng, T, 2)
    mask = np.zeros((T, 2), bool)
    mask[::4] = True
    for model in ("cv", "ca"):
        q = 2.0 if model == "cv" else 200.0
        for smoother in (False, True):
            fast = core.kalman(z, mask, 120, q, 0.01, model, smoother=smoother)
            slow = core.kalman(z[::4], mask[::4], 30, q, 0.01, model, smoother=smoother)
            np.testing.assert_allclose(fast[::4][40:], slow[40:], rtol=0, atol=1e-9)
    # and q is not per frame: the same q at 4x the rate predicts 4 frames as one
    F30, Q30 = core.transition("cv", 1 / 30), core.process_cov("cv", 1 / 30, 2.0)
    F120, Q120 = core.transition("cv", 1 / 120), core.process_cov("cv", 1 / 120, 2.0)
    P = np.zeros((2, 2))
    for _ in range(4):
        P = F120 @ P @ F120.T + Q120
    np.testing.assert_allclose(np.linalg.matrix_power(F120, 4), F30, rtol=1e-14)
    np.testing.assert_allclose(P, Q30, rtol=1e-12)


# -- gating -------------------------------------------------------------------------------------
def burst_sample(seed=0, length=15, T=160):
    """Slow smooth tracks of 3 joints with 2 mm jitter, a burst of 0.1 m noise on joint 1."""
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None, None] / FPS
    phase = rng.uniform(0, 2 * np.pi, (1, 3, 3))
    clean = 0.15 * np.sin(2 * np.pi * 0.5 * t + phase) + rng.uniform(-0.5, 0.5, (1, 3, 3))
    noisy = clean + rng.normal(0, 0.002, clean.shape)
    j, t0 = 1, 60
    noisy[t0:t0 + length, j] += rng.normal(0, 0.1, (length, 3))
    return clean, noisy, np.ones(clean.shape[:2], bool), j, slice(t0, t0 + length)


def test_gating_keeps_a_burst_from_dragging_the_smoothed_track():
    clean, noisy, mask, j, burst = burst_sample()
    plain = core.kalman(noisy, mask, FPS, 1.0, 0.002, "cv")
    gated = core.kalman(noisy, mask, FPS, 1.0, 0.002, "cv", gate=0.999)
    err = lambda out: np.sqrt(np.mean((out[burst, j] - clean[burst, j]) ** 2))  # noqa: E731
    # without the gate the track follows the burst (about its 0.1 m); gated, the burst frames
    # are bridged from the clean frames around them
    assert err(plain) > 0.05
    assert err(gated) < 0.01
    others = [k for k in range(clean.shape[1]) if k != j]
    np.testing.assert_allclose(gated[:, others], plain[:, others], atol=1e-12)


def test_gating_keeps_a_burst_out_of_the_filter():
    """The causal filter cannot bridge a burst, only coast through it; with the gated samples
    down-weighted rather than dropped it stays well below the burst's error."""
    ratios = []
    for seed in range(5):
        clean, noisy, mask, j, burst = burst_sample(seed=seed)
        plain = core.kalman(noisy, mask, FPS, 1.0, 0.002, "cv", smoother=False)
        gated = core.kalman(noisy, mask, FPS, 1.0, 0.002, "cv", gate=0.999, outlier_noise=0.1, smoother=False)
        err = lambda out: np.sqrt(np.mean((out[burst, j] - clean[burst, j]) ** 2))  # noqa: E731
        assert err(plain) > 0.05
        ratios.append(err(gated) / err(plain))
    assert np.mean(ratios) < 0.7 and max(ratios) < 0.9


def test_gate_does_not_widen_into_a_long_burst():
    """Gated frames grow the predicted covariance; the guard still keeps every sample of a
    20-frame burst out, and the joint is tracked again a few frames after it."""
    clean, noisy, mask, j, burst = burst_sample(seed=1, length=20)
    res = core.kalman_forward(noisy, mask, "cv", 1 / FPS, 1.0, 0.002, gate=0.999)
    assert not res.used[burst, j].any()
    after = burst.stop + core.state_dim("cv") + 2  # the guard needs n + 2 clean frames
    assert res.used[after:, j].all()
    assert res.used[:, [0, 2]].all()
    # the guard is what does it: told that every frame is smooth, the widened gate lets the
    # burst's later samples in
    J = clean.shape[1]
    mod = core._Model("cv", 1 / FPS, 1.0, 0.002**2, J)
    step = core._forward_step(mod, core.gate_threshold(0.999), core.init_from_lags("cv", 1 / FPS), None, False)
    x0, P0 = core.prior("cv")
    state = (np.zeros((1, J, 3, 2)), np.broadcast_to(P0.ravel(), (1, J, 4)).copy(),
             np.zeros((1, J), bool), np.zeros((1, J), np.uint8), np.zeros((1, J, 3, 1)))
    used = []
    for t in range(len(noisy)):
        state, (good, _) = step(state, (noisy[t][None], mask[t][None], np.ones((1, J), bool)))
        used.append(good[0, j])
    assert np.any(np.array(used)[burst])


def test_a_lost_track_is_picked_up_again():
    """A real jump that the gate rejects: once the new measurements are smooth, the track is
    re-initialised from them instead of coasting away."""
    clean, noisy, mask, j, _ = burst_sample(seed=4, length=0)
    noisy[100:, j] += 0.5  # joint j jumps by half a metre and stays there
    res = core.kalman_forward(noisy, mask, "cv", 1 / FPS, 1.0, 0.002, gate=0.999)
    assert not res.used[100, j] and res.reset[100:110, j].any()
    np.testing.assert_allclose(res.x[115:, j, :, 0], clean[115:, j] + 0.5, atol=0.01)


def test_outliers_can_be_down_weighted_instead_of_dropped():
    """Flagged entries: dropped they are missing; measured with the burst's noise they still
    say where the joint is on average, which beats both dropping and trusting them on a
    track that moves faster than a gap can be bridged."""
    clean, noisy, mask, j, burst = burst_sample(seed=2)
    clean[:, j] += 0.3 * np.sin(2 * np.pi * 1.5 * np.arange(len(clean)) / FPS)[:, None]  # a fast joint
    noisy[:, j] += 0.3 * np.sin(2 * np.pi * 1.5 * np.arange(len(clean)) / FPS)[:, None]
    flagged = np.zeros_like(mask)
    flagged[burst, j] = True
    kw = dict(q=np.array([1.0, 40.0, 1.0]), r=0.002, model="cv")
    dropped = core.kalman(noisy, mask, FPS, flagged=flagged, **kw)
    weak = core.kalman(noisy, mask, FPS, flagged=flagged, outlier_noise=0.1, **kw)
    trusted = core.kalman(noisy, mask, FPS, **kw)
    missing = mask.copy()
    missing[burst, j] = False
    np.testing.assert_allclose(dropped, core.kalman(noisy, missing, FPS, **kw), atol=1e-12)
    err = lambda out: np.sqrt(np.mean((out[burst, j] - clean[burst, j]) ** 2))  # noqa: E731
    assert err(weak) < 0.25 * err(dropped) and err(weak) < err(trusted)


# -- the methods ------------------------------------------------------------------------------
@parametrize_with_checks(["kalman", "kalman-causal"])
def test_conformance(method, check):
    check(method)


def _fitted(name, **params):
    train = [toy_clip(s, name=f"train{s}") for s in range(3)]
    return create_method(name, **params).fit(train, [toy_clip(10, name="val0")], noise="paper", seed=0)


@pytest.mark.parametrize("name", ["kalman", "kalman-causal"])
def test_beats_identity_on_toy_data(name):
    m = _fitted(name)
    for seed in range(3):
        clean, noisy, mask = toy_sample(seed)
        out = m.denoise(noisy, mask, toy_skeleton(), FPS)
        identity = mse(clean, np.where(mask[..., None], noisy, 0.0))
        assert mse(clean, out) < 0.2 * identity


def test_fit_learns_the_process_noise_and_the_tuner_keeps_given_values():
    m = create_method("kalman")
    assert not hasattr(m, "process_noise_")
    clean, noisy, mask = toy_sample(0)
    before = m.denoise(noisy, mask, toy_skeleton(), FPS)  # documented defaults before a fit
    assert before.shape == noisy.shape
    train = [toy_clip(s, name=f"train{s}") for s in range(2)]
    val = [toy_clip(10, name="val0")]
    m = tune(create_method("kalman", gate=0.99, outlier_noise="drop"), train, val, noise="paper", seed=0)
    assert m.process_noise_.shape == (toy_skeleton().n_joints,) and np.all(m.process_noise_ > 0)
    assert m.measurement_noise in kalman_mod.SEARCH_SPACE["measurement_noise"] and m.robust in (True, False)
    record = m.tuning_["stages"][0]
    assert all(set(p) == {"robust", "measurement_noise"} for p, _ in record["scores"])
    best = min(record["scores"], key=lambda ps: ps[1])[0]
    assert (m.robust, m.measurement_noise) == (best["robust"], best["measurement_noise"])
    assert m.get_params()["gate"] == 0.99 and m.get_params()["outlier_noise"] == "drop"


def test_process_noise_fit_is_per_joint_and_uses_the_root_displacement():
    clips = [toy_clip(s, name=f"c{s}") for s in range(2)]
    q = kalman_mod.fit_process_noise(clips, "cv")
    rows = []
    for c in clips:
        x = c.positions.copy()
        rows.append(x)
    num, cnt = core.ml_process_noise([r[:, 3] for r in rows], "cv", 1 / FPS)
    assert q[3] == pytest.approx(num.sum() / cnt.sum(), rel=1e-12)
    num, cnt = core.ml_process_noise([r[1:, 0] for r in rows], "cv", 1 / FPS)
    assert q[0] == pytest.approx(max(num.sum() / cnt.sum(), 1e-6 * q.max()), rel=1e-12)


def test_root_placeholder_frame_is_zero_and_unread():
    m = create_method("kalman", process_noise=1.0, measurement_noise=0.005, gate=None, robust=False,
                      outlier_noise=None)
    clean, noisy, mask = toy_sample(0)
    a = m.denoise(noisy, mask, toy_skeleton(), FPS)
    noisy2 = noisy.copy()
    noisy2[0, 0] = [5.0, -5.0, 5.0]
    b = m.denoise(noisy2, mask, toy_skeleton(), FPS)
    assert np.all(a[0, 0] == 0.0)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("params", [dict(model="cv3"), dict(measurement_noise=-1.0), dict(gate=1.5),
                                    dict(process_noise=0.0), dict(outlier_noise="big"), dict(robust="yes")])
def test_bad_parameters_raise_input_error(params):
    m = create_method("kalman", **params)
    clean, noisy, mask = toy_sample(0)
    with pytest.raises(InputError):
        m.denoise(noisy, mask, toy_skeleton(), FPS)


@pytest.mark.parametrize("robust", [False, True])
def test_non_finite_observed_values_raise_but_unobserved_ones_are_ignored(robust):
    m = create_method("kalman", robust=robust)
    clean, noisy, mask = toy_sample(0)
    bad = noisy.copy()
    bad[~mask] = np.nan
    np.testing.assert_array_equal(m.denoise(bad, mask, toy_skeleton(), FPS), m.denoise(noisy, mask, toy_skeleton(), FPS))
    bad[np.argwhere(mask)[0][0], np.argwhere(mask)[0][1]] = np.inf
    with pytest.raises(InputError, match="NaN or inf"):
        m.denoise(bad, mask, toy_skeleton(), FPS)


def test_wrong_skeleton_after_fit_raises():
    m = _fitted("kalman-causal", robust=False)
    skel = Skeleton(("a", "b", "c", "d"), np.array([-1, 0, 1, 2]), np.eye(4, 3) * 0.2, root=0)
    with pytest.raises(InputError, match="fitted on a skeleton of 9 joints"):
        m.denoise(np.zeros((10, 4, 3)), np.ones((10, 4), bool), skel, FPS)
