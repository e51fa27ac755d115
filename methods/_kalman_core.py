"""Kalman filter and Rauch-Tung-Striebel smoother for many independent tracks at once.

The model, per coordinate: a constant-velocity (``"cv"``, state: position, velocity) or
constant-acceleration (``"ca"``, state: position, velocity, acceleration) track driven by
continuous white noise on the next derivative (acceleration, resp. jerk) of spectral density
``q``, sampled at ``dt = 1 / fps`` (so ``q`` means the same at 30 and at 120 fps); the
position is measured with Gaussian noise of standard deviation ``r``. The discretised model
is exact: ``F = expm(A dt)`` and ``Q = q * integral of expm(A s) b b' expm(A s)' ds``, the
matrices of filterpy's ``Q_continuous_white_noise``.

Arrays: measurements ``z`` (T, J, 3) and ``mask`` (T, J). The three coordinates of a joint
share its mask, so they share one covariance: covariances are (J, n, n), stored flat as
(J, n*n), and states are (J, 3, n). Nothing loops over coordinates, and only the small
per-joint algebra of the fixed-filter path and the grouping of its filter calls loop over
joints.

Three ways to run the same filter:

* Fully observed, no outliers (the covariance recursion does not depend on the data, and
  converges): :func:`_steady_fixed_filter` runs the covariance recursion once for all joints
  until its fixed point, then the middle of the clip as fixed IIR filters
  (``scipy.signal.lfilter``, a C loop over time, one call per group of joints with equal
  coefficients) and the first and last frames, where the start and the end still matter,
  with the exact recursion on short pieces; the pieces must agree where they overlap.
* Without a gate (flagged outliers and missing entries allowed) the covariances still do not
  depend on the measurements: the Riccati recursion runs alone, frame after frame over all
  joints at once (:func:`_covariance_recursion`), and the states then follow a linear
  recursion with known coefficients, solved exactly by :func:`linear_scan` (chunks stepped
  at once from zero, then corrected by their true starts); the RTS smoother's backward pass
  is such a linear recursion too, whatever the forward pass.
* With the gate the time recursion is sequential. Where the compiled kernels load it runs
  so, frame after frame (:mod:`mocapbench.methods._kalman_kernels`, which also runs
  :func:`linear_scan`'s recursions and the smoother's backward pass); in numpy it runs
  through :func:`chunked_scan`, which cuts time into chunks and steps all chunks at once:
  each chunk starts from a guess, then from the end of the chunk before it, and stops where
  its state merges with the first round's (to :data:`RTOL`); a Kalman filter forgets its
  start exponentially, so that takes a few dozen frames. The result is the sequential
  recursion's up to that tolerance, and a chunk never depends on later chunks (the causal
  filter stays causal).

Outliers. A measurement is an *outlier* when the caller flags it (``flagged``: a robust
detector's verdict) or when the gate rejects it: the normalised innovation squared of its
joint's three coordinates, ``nu' S^-1 nu`` with the filter's predicted ``S``, exceeds a
chi-square quantile. An outlier is treated as missing, or, with ``outlier_noise``, measured
with that larger standard deviation (a burst of zero-mean noise still says where the joint is
on average; dropping it leaves a gap to coast over).

While a joint's measurements are gated its predicted covariance grows, the gate widens and a
long burst of noise would end up accepted. So once a joint's latest observed measurement was
an outlier, a new one is accepted only if, besides passing the gate, it lies on a smooth path
with the joint's previous measurements: frames ``t-n-1 .. t`` all observed and their two
latest n-th differences within the same chi-square quantile of their variance under the
model (:func:`smooth_ok`). That guard reads the measurements only, never the filter's state,
so it cannot widen: a noise burst fails it frame after frame, and it passes again ``n + 1``
frames after the burst ends. If the guard passes but the gate still rejects, the track is
lost (a velocity from before the gap, extrapolated too far): it is re-initialised from the
joint's last n measurements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional, Sequence, Tuple

import numpy as np
from scipy import linalg, signal, stats
from threadpoolctl import ThreadpoolController

from mocapbench.compiled import MIN_ROUNDING_WORK, load
from mocapbench.errors import InputError

#: state dimension of each model (position and its derivatives)
MODELS = {"cv": 2, "ca": 3}

#: Autocovariance of the n-th difference of the sampled track, in units of q dt^(2n-1), at
#: lags 0, 1, ...: the n-th difference of n-fold integrated white noise is white noise
#: smoothed by the B-spline of order n, so its autocovariance is the B-spline of order 2n at
#: integer lags (cubic: 2/3, 1/6; quintic: 11/20, 13/60, 1/120).
DIFF_AUTOCOV = {"cv": (2.0 / 3.0, 1.0 / 6.0), "ca": (11.0 / 20.0, 13.0 / 60.0, 1.0 / 120.0)}

#: Prior at frame 0 (before any measurement): zero state with these standard deviations of
#: position (m), velocity (m/s) and acceleration (m/s^2), wide next to any capture volume
#: and human motion, so the first n measurements set the state.
PRIOR_STD = (10.0, 10.0, 100.0)

RTOL = 1e-14  # chunk boundaries match when their states agree to this (relative)
# The recursions as compiled loops (numba), taken from MIN_ROUNDING_WORK joint-frames whatever
# the process loaded before: they agree with the numpy code to rounding, not to the bit, so the
# choice depends on the input's size alone and a result does not depend on what ran earlier.
KERNELS = "mocapbench.methods._kalman_kernels"


def state_dim(model: str) -> int:
    try:
        return MODELS[model]
    except KeyError:
        raise InputError(f"unknown Kalman model {model!r}; use one of {sorted(MODELS)}") from None


def transition(model: str, dt: float) -> np.ndarray:
    """(n, n) state transition: F[i, j] = dt^(j-i) / (j-i)! above the diagonal."""
    n = state_dim(model)
    F = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            F[i, j] = dt ** (j - i) / math.factorial(j - i)
    return F


def process_cov(model: str, dt: float, q: float = 1.0) -> np.ndarray:
    """(n, n) discretised process noise for white noise of spectral density ``q`` on the n-th
    derivative: Q[i, j] = q dt^k / (k (n-1-i)! (n-1-j)!), k = 2n - 1 - i - j."""
    n = state_dim(model)
    Q = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            k = 2 * n - 1 - i - j
            Q[i, j] = dt**k / (k * math.factorial(n - 1 - i) * math.factorial(n - 1 - j))
    return q * Q


def prior(model: str) -> Tuple[np.ndarray, np.ndarray]:
    """(x0, P0) of one coordinate: zero state, diagonal covariance of :data:`PRIOR_STD`."""
    n = state_dim(model)
    return np.zeros(n), np.diag(np.square(PRIOR_STD[:n]))


def gate_threshold(gate: Optional[float], dof: int = 3) -> Optional[float]:
    """The chi-square quantile ``gate`` (a probability) with ``dof`` degrees of freedom, or
    None (no gating) for None."""
    if gate is None:
        return None
    p = float(gate)
    if not 0.0 < p < 1.0:
        raise InputError(f"gate must be a probability in (0, 1) or None, got {gate!r}")
    return float(stats.chi2.ppf(p, dof))


# -- the chunked sequential recursion -------------------------------------------------------
Step = Callable[[tuple, tuple], Tuple[tuple, tuple]]


def default_chunk(n_steps: int) -> int:
    """Chunk length: a few dozen chunks for long inputs, none below 128 steps (the per-step
    overhead of numpy is then what a chunk saves, and a short input is one chunk)."""
    return max(128, -(-n_steps // 48))


def chunked_scan(step: Step, start: tuple, guess: Callable[[np.ndarray], tuple], inputs: Sequence[np.ndarray],
                 tails: Sequence[int], chunk: Optional[int] = None, check_every: int = 8,
                 weights: Optional[Sequence] = None):
    """Run ``state_t, extra_t = step(state_{t-1}, inputs[t])`` for t = 0 .. T-1.

    ``start``: the state before step 0, a tuple of arrays (one chunk's state, no batch axis);
    ``step`` receives and returns states and inputs with a leading batch axis (the chunks).
    ``guess(first_steps)`` returns a state tuple with a leading axis of len(first_steps): a
    start guess for the chunks beginning at those steps. ``tails[k]`` is 0 for a state
    component compared for equality (a flag or a count); others agree to :data:`RTOL` after
    multiplying by ``weights[k]`` (broadcast on the trailing axes, None for 1), which should
    bring the component's entries to one unit (a velocity times dt is a distance). Returns
    (states, extras), each a tuple of (T, ...) arrays.

    Three rounds: (1) every chunk from its guess (chunk 0 from ``start``), all at once;
    (2) every chunk again from the end of the one before, all at once, each stopping where its
    state merges with round 1's; (3) in time order, any chunk whose start still differs from
    its predecessor's (now exact) end is run again, alone, until it merges. Round 3 is what a
    plain sequential loop would do, so the worst case costs rounds 1 and 2 on top of it;
    ``chunk`` = None picks :func:`default_chunk`, ``chunk >= T`` is the sequential loop.
    """
    T = int(inputs[0].shape[0])
    weights = [None] * len(tails) if weights is None else list(weights)
    L = default_chunk(T) if chunk is None else max(1, int(chunk))
    L = min(L, T)
    C = -(-T // L)
    pad = C * L - T

    def chunked(a):  # (T, ...) -> (L, C, ...): row i holds step i of every chunk
        if pad:
            a = np.concatenate([a, np.repeat(a[-1:], pad, axis=0)], axis=0)
        return np.ascontiguousarray(a.reshape((C, L) + a.shape[1:]).swapaxes(0, 1))

    ins = [chunked(np.asarray(a)) for a in inputs]
    starts = [np.empty((C,) + np.shape(s), dtype=np.asarray(s).dtype) for s in start]
    for k, s in enumerate(start):
        starts[k][0] = s
    if C > 1:
        for k, g in enumerate(guess(np.arange(1, C) * L)):
            starts[k][1:] = g
    states: list = []
    extras: list = []
    scales: list = []

    def run_chunks(chunks: np.ndarray, first: bool) -> np.ndarray:
        """Step ``chunks`` from their starts; return those that did not merge (ran to the end)."""
        nonlocal states, extras
        run = chunks
        state = tuple(s[run] for s in starts)
        for i in range(L):
            every = run.size == C
            inp = tuple(a[i] if every else a[i][run] for a in ins)
            state, extra = step(state, inp)
            if first and i == 0:
                states = [np.empty((C, L) + s.shape[1:], s.dtype) for s in state]
                extras = [np.empty((C, L) + e.shape[1:], e.dtype) for e in extra]
            merged = None
            if not first and (i + 1) % check_every == 0 and i + 1 < L:
                merged = _agree(state, [s[run, i] for s in states], scales, weights)
            if every:
                for s, v in zip(states, state):
                    s[:, i] = v
                for e, v in zip(extras, extra):
                    e[:, i] = v
            else:
                for s, v in zip(states, state):
                    s[run, i] = v
                for e, v in zip(extras, extra):
                    e[run, i] = v
            if merged is not None and merged.any():  # the rest of these chunks stands
                run = run[~merged]
                if run.size == 0:
                    break
                state = tuple(v[~merged] for v in state)
        return run

    def handoff(ended: np.ndarray) -> np.ndarray:
        """Chunks after ``ended`` whose start differs from that chunk's end; their start is updated."""
        ended = ended[ended + 1 < C]
        if ended.size == 0:
            return ended
        new = [s[ended, L - 1] for s in states]
        moved = ~_agree(new, [s[ended + 1] for s in starts], scales, weights)
        for s, v in zip(starts, new):
            s[ended[moved] + 1] = v[moved]
        return ended[moved] + 1

    ended = run_chunks(np.arange(C), first=True)
    scales = [_scale(s, t, w, T - 1 - (C - 1) * L) for s, t, w in zip(states, tails, weights)]
    active = handoff(ended)
    if active.size:
        run_chunks(active, first=False)
        for c in range(1, C):  # round 3: time order, so every start handed over is exact
            if handoff(np.array([c - 1])).size:
                run_chunks(np.array([c]), first=False)
    flat = lambda a: a.reshape((C * L,) + a.shape[2:])[:T]  # noqa: E731
    return tuple(flat(s) for s in states), tuple(flat(e) for e in extras)


def _scale(a: np.ndarray, tail: int, weight, last: int) -> Optional[float]:
    """Tolerance scale of a (C, L, ...) state sequence: the largest weighted magnitude over
    the chunks' first and last steps (a cheap stand-in for the whole sequence; ``last`` is
    the last real step of the last chunk, the rest is padding)."""
    if tail == 0 or a.dtype == bool:
        return None
    ends = np.abs(np.concatenate([a[:, 0], a[:-1, -1], a[-1:, last]]))
    if weight is not None:
        ends = ends * weight
    return float(ends.max()) + np.finfo(float).tiny


def _agree(a: Sequence[np.ndarray], b: Sequence[np.ndarray], scales, weights) -> np.ndarray:
    """(batch,) True where every component of states ``a`` and ``b`` agrees: equal for flags,
    else within RTOL of the weighted magnitude plus RTOL of the component's scale."""
    out = np.ones(len(a[0]), dtype=bool)
    for u, v, s, w in zip(a, b, scales, weights):
        axes = tuple(range(1, u.ndim))
        if s is None:
            out &= np.all(u == v, axis=axes)
        else:
            d, m = np.abs(u - v), np.abs(v)
            if w is not None:
                d, m = d * w, m * w
            out &= np.all(d <= RTOL * (m + s), axis=axes)
    return out


# -- filter and smoother ----------------------------------------------------------------------
@dataclass
class FilterResult:
    """Forward pass: states (T, J, 3, n); covariances as a table (K, J, n*n) with the (T,)
    index of each frame's entry (one entry per frame, or few where the gain is steady)."""

    x: np.ndarray
    P_table: np.ndarray
    P_index: np.ndarray
    used: np.ndarray  # (T, J) measurements used (observed and not gated)
    reset: Optional[np.ndarray] = None  # (T, J) the track was reset to the prior before this frame

    @property
    def P(self) -> np.ndarray:
        """(T, J, n*n) filtered covariances, row-major."""
        return self.P_table[self.P_index]


class _Model:
    """The discretised model for J joints: F, F', kron(F, F)' and per-joint Q (J, n*n), R (J,)."""

    def __init__(self, model: str, dt: float, q, r2, J: int):
        self.n = n = state_dim(model)
        self.F = transition(model, dt)
        self.FT = self.F.T.copy()
        self.FF = np.kron(self.F, self.F).T.copy()  # vec(F P F') = vec(P) @ kron(F, F)', row-major vec
        q = np.broadcast_to(np.asarray(q, dtype=np.float64), (J,))
        r2 = np.broadcast_to(np.asarray(r2, dtype=np.float64), (J,))
        if np.any(~(q > 0)) or np.any(~np.isfinite(q)):
            raise InputError(f"process noise must be positive and finite, got {q}")
        if np.any(~(r2 >= 0)) or np.any(~np.isfinite(r2)):
            raise InputError(f"measurement noise must be non-negative and finite, got {np.sqrt(r2)}")
        self.q, self.R = q, r2
        self.Q = q[:, None] * process_cov(model, dt).reshape(1, n * n)
        # weights bringing states and covariances to position units, for chunk comparisons
        self.wx = dt ** np.arange(n)
        self.wP = np.outer(self.wx, self.wx).ravel()

    def predict_state(self, x):
        return (x.reshape(-1, self.n) @ self.FT).reshape(x.shape)

    def predict_cov(self, P):
        return (P.reshape(-1, self.n * self.n) @ self.FF).reshape(P.shape) + self.Q

    def update_cov(self, Pp, use, R=None):
        """(posterior covariance, gain) for predicted ``Pp`` (..., J, n*n); gain 0 where not
        ``use``; ``R`` (..., J) replaces the joints' measurement variances where given."""
        n = self.n
        p0 = Pp[..., :n]  # first row = first column: P H'
        w = use / (Pp[..., 0] + (self.R if R is None else R))  # 1/S where the measurement is used, else 0
        outer = (p0[..., :, None] * p0[..., None, :]).reshape(Pp.shape)
        return Pp - outer * w[..., None], p0 * w[..., None]


def smooth_ok(z: np.ndarray, mask: np.ndarray, model: str, dt: float, q: np.ndarray, r2: np.ndarray,
              thr: float) -> np.ndarray:
    """(T, J): frames ``t-n-1 .. t`` all observed and the chi-square statistics of their two
    n-th differences (ending at t-1 and t; the joint's three coordinates) both within
    ``thr``: the gating guard (module docstring). A difference's variance is ``r^2 C(2n, n)``
    from the measurements plus ``q dt^(2n-1) DIFF_AUTOCOV[0]`` from the motion. Two
    differences, because one passes by chance on about 2% of the frames of a 0.1 m burst."""
    n = state_dim(model)
    T, J = mask.shape
    ok = np.zeros((T, J), dtype=bool)
    if T <= n + 1:
        return ok
    d = np.diff(z, n, axis=0)  # (T-n, J, 3): the n-th difference ending at frame t = n .. T-1
    var = r2 * math.comb(2 * n, n) + q * DIFF_AUTOCOV[model][0] * dt ** (2 * n - 1)
    small = np.einsum("tjc,tjc->tj", d, d) <= thr * var
    win = np.lib.stride_tricks.sliding_window_view(mask, n + 2, axis=0).all(axis=-1)  # (T-n-1, J)
    ok[n + 1:] = win & small[1:] & small[:-1]
    return ok


def init_from_lags(model: str, dt: float) -> np.ndarray:
    """(n, n) L with state = L @ (z_t, z_{t-1}, .., z_{t-n+1}): the polynomial of degree n-1
    through the last n measurements (position, backward-difference velocity, ...)."""
    n = state_dim(model)
    V = np.array([[(-k * dt) ** i / math.factorial(i) for i in range(n)] for k in range(n)])
    return np.linalg.inv(V)


def _reinit_cov(mod: _Model, L: np.ndarray) -> np.ndarray:
    """(J, n*n) covariance of a track re-initialised from its last n measurements: the
    measurement noise through ``L`` (:func:`init_from_lags`) plus the motion over one step."""
    return (mod.R[:, None, None] * (L @ L.T)[None]).reshape(len(mod.R), mod.n * mod.n) + mod.Q


def _forward_step(mod: _Model, thr: Optional[float], L: Optional[np.ndarray], R_out: Optional[float],
                  flags: bool) -> Step:
    """One predict/update for all joints.

    An *outlier* (flagged in the input, or gated) is measured with variance ``R_out``
    instead of the joint's own, or skipped when ``R_out`` is None.

    With ``thr`` the state also carries ``run`` (the joint's latest observed measurement was
    an outlier), ``seen`` (measurements used since the start, up to n: the gate only judges
    a joint once n measurements have set its state) and the joint's previous n-1
    measurements. A joint in a run of outliers whose measurements are smooth again (the
    guard passes) but still fail the gate has lost its track (say a wrong velocity from a
    burst's first samples, extrapolated): it is re-initialised from its last n measurements
    (``L``; covariance: the measurement noise through L, plus the motion over one step, a
    rough stand-in for the polynomial's model error). The extra outputs are the measurements
    used at full weight and the re-initialisations.
    """
    n = mod.n
    if L is not None:
        P_init = _reinit_cov(mod, L)

    def update(xp, Pp, nu, good, outlier):
        if R_out is None:
            P, K = mod.update_cov(Pp, good)
        else:
            P, K = mod.update_cov(Pp, good | outlier, np.where(outlier, R_out, mod.R))
        return xp + K[:, :, None, :] * nu[..., None], P

    def plain(state, inp):
        x, P = state
        z, m = inp[:2]
        good = m & ~inp[2] if flags else m
        xp = mod.predict_state(x)
        nu = z - xp[..., 0]
        return update(xp, mod.predict_cov(P), nu, good, m & ~good), (good,)

    def gated(state, inp):
        x, P, run, seen, hist = state
        z, m, ok = inp[:3]
        xp = mod.predict_state(x)
        Pp = mod.predict_cov(P)
        nu = z - xp[..., 0]
        nis = np.einsum("bjc,bjc->bj", nu, nu) / (Pp[..., 0] + mod.R)
        ready = seen >= n
        passed = nis <= thr
        good = m & (~ready | (passed & (ok | ~run)))
        if flags:
            good &= ~inp[3]
        lost = m & ready & run & ok & ~passed
        x, P = update(xp, Pp, nu, good, m & ~good)
        if lost.any():  # the new state already holds z_t: no update on top
            lags = np.concatenate([z[..., None], hist], axis=-1)  # (B, J, 3, n)
            x = np.where(lost[..., None, None], lags @ L.T, x)
            P = np.where(lost[..., None], P_init, P)
            good = good | lost
        run = np.where(m, ~good, run)
        seen = np.minimum(seen + good, n).astype(np.uint8)
        hist = np.concatenate([z[..., None], hist[..., :-1]], axis=-1)
        return (x, P, run, seen, hist), (good, lost)

    return plain if thr is None else gated


def _steady_step(mod: _Model, K_table: np.ndarray) -> Step:
    """The update with gains precomputed (no covariance in the state): K_table[k] per frame."""

    def step(state, inp):
        (x,) = state
        z, k = inp
        xp = mod.predict_state(x)
        return (xp + K_table[k][:, :, None, :] * (z - xp[..., 0])[..., None],), ()

    return step


def _steady_gains(mod: _Model, mask: np.ndarray, P0: np.ndarray, max_steps: int):
    """Covariances and gains where they do not depend on the data after a transient.

    When every joint is observed at every frame from some frame on, the Riccati recursion
    converges there to its fixed point: run it (all joints at once, no states) until it has
    converged after that frame and return (K_table, P_table, index) with one entry per frame
    of the transient and the steady entry last; else (also when that takes more than
    ``max_steps`` frames: the loop is sequential) None.
    """
    T, J = mask.shape
    last_gap = np.flatnonzero(~mask.all(axis=1))
    since = int(last_gap[-1]) + 1 if last_gap.size else 0
    if since >= min(T, max_steps):
        return None
    Ps, Ks = [], []
    P = P0
    for t in range(min(T, max_steps)):  # sequential in time; vectorised over joints
        P_new, K = mod.update_cov(mod.predict_cov(P), mask[t])
        Ps.append(P_new)
        Ks.append(K)
        if t > since and np.all(np.abs(P_new - P) <= 1e-14 * np.abs(P_new)):
            steady = len(Ps) - 1
            index = np.minimum(np.arange(T), steady)
            return np.array(Ks), np.array(Ps), index
        P = P_new
    return None


def kalman_forward(z, mask, model: str, dt: float, q, r, gate: Optional[float] = None,
                   x0=None, P0=None, chunk: Optional[int] = None, flagged=None,
                   outlier_noise: Optional[float] = None) -> FilterResult:
    """The forward filter over (T, J, 3) measurements ``z`` with (T, J) ``mask``.

    ``q`` (spectral density) and ``r`` (measurement standard deviation, m) are scalars or
    (J,) arrays. ``x0`` (n,) / (J, 3, n) and ``P0`` (n, n) / (J, n, n) default to
    :func:`prior`. ``gate`` is a chi-square probability or None. ``flagged`` (T, J) marks
    observed measurements known to be outliers; outliers (flagged or gated) are measured
    with standard deviation ``outlier_noise`` (m), or skipped when it is None. Values of
    ``z`` where ``mask`` is False are never read. Without a gate the states come from
    :func:`linear_scan` (causal: frame t reads frames <= t only); with one, from the
    sequential recursion compiled (:mod:`mocapbench.methods._kalman_kernels`) where numba
    loads, else :func:`chunked_scan`; a ``chunk`` length forces the iterative
    :func:`chunked_scan` in both cases.
    """
    z = np.asarray(z, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if z.ndim != 3 or z.shape[2] != 3 or mask.shape != z.shape[:2] or z.shape[0] == 0:
        raise InputError(f"measurements must be (T, J, 3) with a (T, J) mask, got {z.shape} and {mask.shape}")
    T, J, _ = z.shape
    z = np.where(mask[..., None], z, 0.0)  # unobserved values carry no information
    mod = _Model(model, dt, q, np.square(np.asarray(r, dtype=np.float64)), J)
    n = mod.n
    if outlier_noise is not None and not (np.isfinite(outlier_noise) and outlier_noise >= 0):
        raise InputError(f"outlier noise must be None or a non-negative number of metres, got {outlier_noise!r}")
    R_out = None if outlier_noise is None else float(outlier_noise) ** 2
    flags = flagged is not None and bool(np.any(flagged & mask))
    px0, pP0 = prior(model)
    x0 = np.broadcast_to(px0 if x0 is None else np.asarray(x0, float), (J, 3, n)).copy()
    P0 = np.broadcast_to(pP0 if P0 is None else np.asarray(P0, float), (J, n, n)).reshape(J, n * n).copy()
    thr = gate_threshold(gate)

    def fresh(start):  # a chunk's first guess: a fresh filter
        return lambda first: tuple(np.broadcast_to(s, (len(first),) + s.shape) for s in start)

    steady = _steady_gains(mod, mask, P0, max(256, T // 8)) if thr is None and not flags else None
    if steady is not None:
        K_table, P_table, index = steady
        (x,), _ = chunked_scan(_steady_step(mod, K_table), (x0,), fresh((x0,)), (z, index), tails=(1,), chunk=chunk,
                               weights=(mod.wx,))
        return FilterResult(x, P_table, index, mask)
    if thr is None and chunk is None:
        good = mask & ~np.asarray(flagged, dtype=bool) if flags else mask
        outlier = mask & ~good
        use = good | outlier if R_out is not None else good
        R_t = np.where(outlier, R_out, mod.R[None, :]) if R_out is not None and flags else None
        P_all, K_all = _covariance_recursion(mod, P0, use, R_t)
        # x_t = (I - K_t H) F x_{t-1} + K_t z_t: linear in the state, with the gains known
        A = np.broadcast_to(mod.F.ravel(), P_all.shape).copy()
        for i in range(n):
            for j in range(n):
                A[..., i * n + j] -= K_all[..., i] * mod.F[0, j]
        x = linear_scan(A, K_all[:, :, None, :] * z[..., None], x0)
        return FilterResult(x, P_all, np.arange(T), good)
    if thr is not None and chunk is None:
        kernels = load(KERNELS) if T * J >= MIN_ROUNDING_WORK else None
        if kernels is not None:  # the sequential recursion itself, compiled
            L = init_from_lags(model, dt)
            ok = smooth_ok(z, mask, model, dt, mod.q, mod.R, thr)
            x, P, used, lost = kernels.gated_forward_compiled(
                z, mask, ok, np.asarray(flagged, dtype=bool) if flags else None, mod.FT, mod.FF, mod.Q, mod.R, thr,
                L, _reinit_cov(mod, L), R_out, x0, P0)
            return FilterResult(x, P, np.arange(T), used, lost)
    start: tuple = (x0, P0)
    inputs: tuple = (z, mask)
    tails: tuple = (1, 1)
    weights: tuple = (mod.wx, mod.wP)
    L = None
    if thr is not None:
        L = init_from_lags(model, dt)
        start += (np.zeros(J, bool), np.zeros(J, np.uint8), np.zeros((J, 3, n - 1)))
        inputs += (smooth_ok(z, mask, model, dt, mod.q, mod.R, thr),)
        tails += (0, 0, 1)
        weights += (None, None, None)
    if flags:
        inputs += (np.asarray(flagged, dtype=bool),)
    states, extra = chunked_scan(_forward_step(mod, thr, L, R_out, flags), start, fresh(start), inputs,
                                 tails=tails, chunk=chunk, weights=weights)
    return FilterResult(states[0], states[1], np.arange(T), *extra)


#: the covariance recursion of a long input runs in this many chunks (see _covariance_recursion)
COV_CHUNKS = 8
#: ... when each has at least this many frames; shorter inputs run the plain loop
COV_MIN_CHUNK = 4096
#: chunk covariances merge when every entry agrees to this, relative to sqrt(P_ii P_jj)
COV_RTOL = 1e-14


def _cov_loop(mod: _Model, P: np.ndarray, used: np.ndarray, R: np.ndarray, Ps: np.ndarray, Ks: np.ndarray,
              ref: Optional[np.ndarray] = None, check_every: int = 8) -> int:
    """The predict/update of :meth:`_Model.update_cov` for frames 0 .. len(used)-1 from ``P``
    ((..., J, n*n), any leading batch shape), written into ``Ps`` / ``Ks``, in place. With
    ``ref`` (a previous run's covariances of the same frames) it stops where the two agree
    to :data:`COV_RTOL` and returns the number of frames written."""
    n = mod.n
    FF, Q = mod.FF, mod.Q
    Pp = np.empty(P.shape)
    outer = np.empty(P.shape[:-1] + (n, n))
    S = np.empty(P.shape[:-1])
    ii = [i * n + i for i in range(n) for j in range(n)]  # entry (i, j)'s variances: P_ii, P_jj
    jj = [j * n + j for i in range(n) for j in range(n)]
    for t in range(used.shape[0]):
        np.matmul(P, FF, out=Pp)
        Pp += Q
        p0 = Pp[..., :n]
        np.add(Pp[..., 0], R[t], out=S)
        w = np.divide(used[t], S, out=S)
        np.multiply(p0[..., :, None], p0[..., None, :], out=outer)
        P = Ps[t]
        np.multiply(outer.reshape(P.shape), w[..., None], out=P)
        np.subtract(Pp, P, out=P)
        np.multiply(p0, w[..., None], out=Ks[t])
        if ref is not None and (t + 1) % check_every == 0:
            tol = COV_RTOL * np.sqrt(np.abs(P[..., ii] * P[..., jj]))
            if np.all(np.abs(P - ref[t]) <= tol):
                return t + 1
    return used.shape[0]


def _covariance_recursion(mod: _Model, P0: np.ndarray, use: np.ndarray, R_t: Optional[np.ndarray]):
    """(T, J, n*n) filtered covariances and (T, J, n) gains where they do not depend on the
    data (no gate): the predict/update of :meth:`_Model.update_cov` frame after frame,
    vectorised over joints; ``R_t`` (T, J) the measurement variances, None for the joints'
    own.

    The Riccati recursion forgets its start, so a long input is cut into :data:`COV_CHUNKS`
    chunks run at once (each from the prior); then, chunk after chunk, the true covariance
    from its predecessor's end is stepped until it agrees with that first run to
    :data:`COV_RTOL` (entry by entry, relative to the entry's variances), where the first
    run's values stand. A chunk that never agrees is thus simply run again in full: the
    sequential loop. Where the compiled kernels load
    (:data:`~mocapbench.compiled.MIN_ROUNDING_WORK` joint-frames and more) the sequential loop
    itself runs, compiled (:func:`mocapbench.methods._kalman_kernels.covariance_recursion_compiled`).
    """
    T, J = use.shape
    n = mod.n
    R = np.broadcast_to(mod.R, (T, J)) if R_t is None else R_t
    used = use.astype(np.float64)
    kernels = load(KERNELS) if T * J >= MIN_ROUNDING_WORK else None
    if kernels is not None:  # the sequential recursion itself, compiled: no chunks to merge
        return kernels.covariance_recursion_compiled(mod.FF, mod.Q, P0, used, R)
    Ps = np.empty((T, J, n * n))
    Ks = np.empty((T, J, n))
    L = -(-T // COV_CHUNKS)
    if L < COV_MIN_CHUNK:
        _cov_loop(mod, P0, used, R, Ps, Ks)
        return Ps, Ks
    C = -(-T // L)
    full = (C - 1) * L  # chunks 0 .. C-2 have L frames, the last the rest
    body = (slice(0, full),)

    def chunks(a):  # (T, ...) -> (L, C-1, ...) views of the full chunks, step-major
        return a[body].reshape((C - 1, L) + a.shape[1:]).swapaxes(0, 1)

    Pc = np.empty((L, C - 1, J, n * n))
    Kc = np.empty((L, C - 1, J, n))
    _cov_loop(mod, np.broadcast_to(P0, (C - 1, J, n * n)), chunks(used), chunks(R), Pc, Kc)
    Ps[body] = Pc.swapaxes(0, 1).reshape(full, J, n * n)
    Ks[body] = Kc.swapaxes(0, 1).reshape(full, J, n)
    for c in range(1, C):  # chunk 0 started from the true prior; the others from their predecessor
        lo, hi = c * L, min(T, (c + 1) * L)
        ref = Ps[lo:hi].copy() if c < C - 1 else None
        _cov_loop(mod, Ps[lo - 1], used[lo:hi], R[lo:hi], Ps[lo:hi], Ks[lo:hi], ref=ref)
    return Ps, Ks


def _apply_flat(A: np.ndarray, x: np.ndarray, n: int) -> np.ndarray:
    """(..., J, 3, n) states times (..., J, n*n) row-major matrices (one per joint)."""
    out = np.empty(np.broadcast_shapes(A.shape[:-1] + (1, n), x.shape))
    for i in range(n):
        acc = A[..., None, i * n] * x[..., 0]
        for k in range(1, n):
            acc += A[..., None, i * n + k] * x[..., k]
        out[..., i] = acc
    return out


def linear_scan(A: np.ndarray, b: np.ndarray, x0: np.ndarray, chunk: Optional[int] = None) -> np.ndarray:
    """(T, J, 3, n) states of the linear recursion ``x_t = A_t x_{t-1} + b_t`` from ``x0``
    (J, 3, n); ``A`` (T, J, n*n) row-major, one matrix per joint and frame, ``b`` (T, J, 3, n).

    Where the compiled kernels load (:mod:`mocapbench.methods._kalman_kernels`) and ``chunk``
    is None, the recursion runs frame after frame in a compiled loop. Otherwise, in numpy,
    exact and not iterative: time is cut into chunks of ``chunk`` frames (about sqrt(T) by
    default), stepped all at once twice. First from a zero state, keeping only each chunk's
    end and the product of its matrices, from which the chunks' true starts follow one after
    another (one step per chunk); then from those starts, which is the sequential recursion
    itself. The two agree to rounding. Causal: a state reads frames up to its own only.
    """
    T = b.shape[0]
    n = b.shape[-1]
    if T == 0:
        return np.empty_like(b)
    if chunk is None:
        kernels = load(KERNELS) if T * b.shape[1] >= MIN_ROUNDING_WORK else None
        if kernels is not None:
            return kernels.linear_recursion_compiled(A, b, x0)
    L = max(16, int(np.ceil(np.sqrt(T)))) if chunk is None else max(1, int(chunk))
    L = min(L, T)
    C = -(-T // L)
    last = T - (C - 1) * L  # steps of the last chunk

    def rows(i):  # chunks that have a step i, and their frames (strided views, no copies)
        m = C if i < last else C - 1
        return m, A[i::L][:m], b[i::L][:m]

    p = np.array(b[0::L][:C])  # zero-start state of each chunk (C, J, 3, n)
    prod = np.array(A[0::L][:C])  # product of its matrices so far (C, J, n*n)
    for i in range(1, L):
        m, Ai, bi = rows(i)
        p[:m] = _apply_flat(Ai, p[:m], n) + bi
        prod[:m] = _matmul_flat(Ai, prod[:m], n)
    state = np.empty((C,) + b.shape[1:])  # the true state before each chunk
    state[0] = x0
    for c in range(1, C):
        state[c] = p[c - 1] + _apply_flat(prod[c - 1], state[c - 1], n)
    x = np.empty(b.shape)
    for i in range(L):
        m, Ai, bi = rows(i)
        state[:m] = _apply_flat(Ai, state[:m], n) + bi
        x[i::L][:m] = state[:m]
    return x


class FilterStepper:
    """The forward filter of :func:`kalman_forward`, one frame at a time, for a live stream.

    ``step(z (J, 3), mask (J,), flagged (J,) or None)`` returns the filtered positions (J, 3)
    of that frame. It runs the same predict/update step (:func:`_forward_step`) as the
    whole-clip recursion, so it equals ``kalman(..., smoother=False)`` on the frames stepped
    so far (to the whole-clip path's own tolerances: :data:`RTOL`, :data:`SPLICE_RTOL`). The
    gate's smoothness guard reads the last ``n + 2`` measurements only (:func:`smooth_ok`),
    which the stepper keeps.
    """

    def __init__(self, model: str, fps: float, q, r, n_joints: int, gate: Optional[float] = None,
                 outlier_noise: Optional[float] = None):
        fps = float(fps)
        if not np.isfinite(fps) or fps <= 0:
            raise InputError(f"fps must be positive, got {fps!r}")
        self.model, self.dt, self.J = model, 1.0 / fps, int(n_joints)
        self.mod = _Model(model, self.dt, q, np.square(np.asarray(r, dtype=np.float64)), self.J)
        if outlier_noise is not None and not (np.isfinite(outlier_noise) and outlier_noise >= 0):
            raise InputError(f"outlier noise must be None or a non-negative number of metres, got {outlier_noise!r}")
        R_out = None if outlier_noise is None else float(outlier_noise) ** 2
        self.thr = gate_threshold(gate)
        L = init_from_lags(model, self.dt) if self.thr is not None else None
        self._step = _forward_step(self.mod, self.thr, L, R_out, flags=True)
        self.R_out = R_out
        n, J = self.mod.n, self.J
        # the ungated step's buffers, allocated once (a stream steps once per frame)
        self._xp, self._Pp = np.empty((J, 3, n)), np.empty((J, n * n))
        self._outer, self._gain = np.empty((J, n, n)), np.empty((J, 3, n))
        self.reset()

    def reset(self) -> None:
        n, J = self.mod.n, self.J
        px0, pP0 = prior(self.model)
        state = [np.broadcast_to(px0, (1, J, 3, n)).copy(), np.broadcast_to(pP0.ravel(), (1, J, n * n)).copy()]
        if self.thr is not None:
            state += [np.zeros((1, J), bool), np.zeros((1, J), np.uint8), np.zeros((1, J, 3, n - 1))]
        self.state = tuple(state)
        self.z_hist = np.zeros((n + 2, J, 3))  # the latest n + 2 measurements (zero where unobserved)
        self.m_hist = np.zeros((n + 2, J), bool)

    def _plain(self, z: np.ndarray, mask: np.ndarray, flagged: Optional[np.ndarray]) -> np.ndarray:
        """The ungated predict/update of :func:`_forward_step` for one frame, in place on the
        state and in the buffers of ``__init__``: the same products, in fewer numpy calls."""
        mod, n = self.mod, self.mod.n
        x, P = self.state[0][0], self.state[1][0]  # (J, 3, n), (J, n*n)
        xp = self._xp
        np.matmul(x.reshape(-1, n), mod.FT, out=xp.reshape(-1, n))
        Pp = np.matmul(P, mod.FF, out=self._Pp)
        Pp += mod.Q
        if flagged is None:
            use, R = mask, mod.R
        elif self.R_out is None:  # a flagged measurement is skipped
            use, R = np.greater(mask, flagged), mod.R
        else:  # a flagged measurement counts with the outlier noise
            use, R = mask, np.where(flagged & mask, self.R_out, mod.R)
        w = use / (Pp[:, 0] + R)  # 1/S where the measurement is used, else 0
        p0 = Pp[:, :n]  # first row = first column: P H'
        outer = np.multiply(p0[:, :, None], p0[:, None, :], out=self._outer).reshape(P.shape)
        outer *= w[:, None]
        np.subtract(Pp, outer, out=P)
        K = p0 * w[:, None]  # the gain (J, n)
        nu = z - xp[..., 0]
        np.add(xp, np.multiply(K[:, None, :], nu[..., None], out=self._gain), out=x)
        return x[..., 0].copy()

    def step(self, z: np.ndarray, mask: np.ndarray, flagged: Optional[np.ndarray] = None) -> np.ndarray:
        mask = np.asarray(mask, dtype=bool)
        z = np.where(mask[:, None], np.asarray(z, dtype=np.float64), 0.0)
        if self.thr is None:
            return self._plain(z, mask, None if flagged is None else np.asarray(flagged, dtype=bool))
        flagged = np.zeros_like(mask) if flagged is None else np.asarray(flagged, dtype=bool)
        inputs: tuple = (z[None], mask[None])
        if self.thr is not None:
            self.z_hist = np.concatenate([self.z_hist[1:], z[None]])
            self.m_hist = np.concatenate([self.m_hist[1:], mask[None]])
            ok = smooth_ok(self.z_hist, self.m_hist, self.model, self.dt, self.mod.q, self.mod.R, self.thr)[-1]
            inputs += (ok[None],)
        self.state, _ = self._step(self.state, inputs + (flagged[None],))  # products of inner size n: no BLAS threads
        return self.state[0][0, ..., 0].copy()


def _inv_flat(M: np.ndarray, n: int) -> np.ndarray:
    """Inverse of (..., n*n) row-major matrices, closed form for n <= 3."""
    m = [[M[..., i * n + j] for j in range(n)] for i in range(n)]
    if n == 1:
        return 1.0 / M
    if n == 2:
        det = m[0][0] * m[1][1] - m[0][1] * m[1][0]
        out = np.stack([m[1][1], -m[0][1], -m[1][0], m[0][0]], axis=-1)
        return out / det[..., None]
    if n == 3:  # adjugate: adj[i][j] is the cofactor of entry (j, i)
        c = [[m[(j + 1) % 3][(i + 1) % 3] * m[(j + 2) % 3][(i + 2) % 3]
              - m[(j + 1) % 3][(i + 2) % 3] * m[(j + 2) % 3][(i + 1) % 3] for j in range(3)] for i in range(3)]
        det = m[0][0] * c[0][0] + m[0][1] * c[1][0] + m[0][2] * c[2][0]
        out = np.stack([c[i][j] for i in range(3) for j in range(3)], axis=-1)
        return out / det[..., None]
    return np.linalg.inv(M.reshape(M.shape[:-1] + (n, n))).reshape(M.shape)


def _matmul_flat(A: np.ndarray, B: np.ndarray, n: int) -> np.ndarray:
    """Product of (..., n*n) row-major matrices, entry by entry (no (..., n, n, n) temporary)."""
    out = np.empty(np.broadcast_shapes(A.shape, B.shape))
    for i in range(n):
        for j in range(n):
            acc = A[..., i * n] * B[..., j]
            for k in range(1, n):
                acc += A[..., i * n + k] * B[..., k * n + j]
            out[..., i * n + j] = acc
    return out


def _backward_step(mod: _Model, G_table: np.ndarray) -> Step:
    """``xs_t = xf_t + G_t (xs_{t+1} - F xf_t)`` with G_t = G_table[k_t] (B, J, n*n)."""
    n = mod.n

    def step(state, inp):
        (xs_next,) = state
        xf, k = inp
        d = xs_next - mod.predict_state(xf)  # (B, J, 3, n)
        g = G_table[k].reshape(len(k), -1, 1, n, n)  # (B, J, 1, n, n)
        xs = xf + d[..., 0, None] * g[..., 0]
        for i in range(1, n):
            xs += d[..., i, None] * g[..., i]
        return (xs,), ()

    return step


def rts_smooth(res: FilterResult, model: str, dt: float, q, chunk: Optional[int] = None) -> np.ndarray:
    """(T, J, 3, n) smoothed states from a forward pass (Rauch-Tung-Striebel):
    ``xs_t = xf_t + G_t (xs_{t+1} - F xf_t)``, ``G_t = P_t F' (F P_t F' + Q)^-1``, computed once
    per covariance table entry (so once for all steady frames). Where the forward pass
    re-initialised a lost track, the smoother reaches the frames before from the smoothed
    state after through the model, as if the measurement had been accepted: a gap is
    interpolated, not cut. Where the compiled kernels load (and ``chunk`` is None) the gains
    and the backward pass run as one compiled loop; else the gains in numpy and the pass by
    :func:`linear_scan` (the same states to rounding)."""
    x = res.x
    T, J, _, n = x.shape
    mod = _Model(model, dt, q, 0.0, J)
    P = res.P_table
    if chunk is None:
        kernels = load(KERNELS) if T * J >= MIN_ROUNDING_WORK else None
        if kernels is not None:
            return kernels.rts_compiled(x, P, res.P_index, mod.FT, mod.FF, mod.Q)
    PFt = (P.reshape(-1, n) @ mod.FT).reshape(P.shape)  # P_t F'
    G = np.zeros((len(P) + 1,) + P.shape[1:])  # the extra last entry: no gain at the last frame
    G[:-1] = _matmul_flat(PFt, _inv_flat(mod.predict_cov(P), n), n)
    index = res.P_index.copy()
    index[-1] = len(P)
    if chunk is not None:  # the iterative chunked scan, kept for comparison
        (xs,), _ = chunked_scan(_backward_step(mod, G), (np.zeros((J, 3, n)),),
                                lambda first: (x[T - first],),  # chunk starting at reversed step s ends at frame T-s
                                (x[::-1], index[::-1]), tails=(1,), chunk=chunk, weights=(mod.wx,))
        return xs[::-1]
    # xs_t = G_t xs_{t+1} + (xf_t - G_t F xf_t): linear in reversed time, G = 0 at the last frame
    Gt = G[index[::-1]]
    xr = x[::-1]
    b = xr - _apply_flat(Gt, mod.predict_state(xr), n)
    return linear_scan(Gt, b, np.zeros((J, 3, n)))[::-1]


# -- the fully observed case: a fixed linear filter ------------------------------------------
EPS_DECAY = 1e-16  # a start or end effect is negligible once it has decayed by this factor
SPLICE_RTOL = 1e-11  # exact head/tail and the fixed filter must agree this well where they overlap


def _resolvent(A: np.ndarray):
    """Faddeev-LeVerrier for (J, n, n): the characteristic polynomial ``a`` (J, n+1) with
    a[0] = 1, and M (J, n, n, n) such that ``(I - A s)^-1 = sum_k M[k] s^k / sum_k a[k] s^k``."""
    J, n, _ = A.shape
    a = np.zeros((J, n + 1))
    a[:, 0] = 1.0
    M = np.empty((n, J, n, n))
    M[0] = np.eye(n)
    for k in range(1, n + 1):
        AM = A @ M[k - 1]
        a[:, k] = -np.trace(AM, axis1=1, axis2=2) / k
        if k < n:
            M[k] = AM + a[:, k, None, None] * np.eye(n)
    return a, M.transpose(1, 0, 2, 3)


def _steady_filters(mod: _Model, K: np.ndarray, P: np.ndarray):
    """Per joint transfer functions of the steady filter and smoother.

    Forward: ``x_t = A x_{t-1} + K z_t``, A = (I - K H) F, so x = (I - A/z)^-1 K z: state
    component i is ``b[i](1/z) / a_f(1/z)`` applied to the measurements. Backward, in
    reversed time: ``xs_t = G xs_{t+1} + (I - G F) x_t``, so the smoothed position is
    ``sum_k c[k](z) x_k / a_b(z)``. Hence the smoothed position is the measurements through
    ``N(z) / (a_f(1/z) a_b(z))`` with the two-sided FIR ``N = sum_k c[k](z) b[k](1/z)`` (lags
    1-n .. n-1). Returns (a_f (J, n+1), b (J, n, n) [component, delay], a_b, N (J, 2n-1)
    [lag + n - 1], spectral radius of A and G per joint).
    """
    n = mod.n
    F = mod.F
    A = F[None] - K[:, :, None] * F[None, :1, :]  # (I - K H) F
    Pm = P.reshape(-1, n, n)
    G = Pm @ mod.FT[None] @ np.linalg.inv(F[None] @ Pm @ mod.FT[None] + mod.Q.reshape(-1, n, n))
    W = np.eye(n)[None] - G @ F[None]
    a_f, MA = _resolvent(A)
    a_b, MG = _resolvent(G)
    b = np.einsum("jkil,jl->jik", MA, K)  # b[j, i, d]: delay d of component i
    c = np.einsum("jpl,jlk->jkp", MG[:, :, 0, :], W)  # c[j, k, p]: advance p, from component k
    N = np.zeros((len(K), 2 * n - 1))
    for d in range(n):
        for p in range(n):
            N[:, d - p + n - 1] += np.einsum("jk,jk->j", b[:, :, d], c[:, :, p])
    radius = np.maximum(np.abs(np.linalg.eigvals(A)).max(axis=1), np.abs(np.linalg.eigvals(G)).max(axis=1))
    return a_f, b, a_b, N, radius


def _by_group(coef: np.ndarray):
    """Joint indices grouped by identical filter coefficients (one group per distinct ``q``)."""
    _, inverse = np.unique(coef.round(15), axis=0, return_inverse=True)
    return [np.flatnonzero(inverse.ravel() == g) for g in range(inverse.max() + 1)]


def _steady_fixed_filter(z, mask, model: str, dt: float, q, r, x0, P0, smoother: bool):
    """Positions from the steady filter/smoother run as fixed IIR filters, or None.

    Applies when no gating is asked and every joint is observed at every frame after a
    short start: after the covariance transient the filter is linear time-invariant, and the
    RTS smoother is too, away from the clip's end. Then the middle of the clip is computed
    with scipy.signal.lfilter (a C loop over time, one call per group of joints with equal
    coefficients, all three coordinates at once) and a two-sided FIR; the first and last
    frames, where the start transient and the end condition still matter, are computed by
    the exact recursion on short pieces, and the two must agree where they overlap (else
    None, and the caller runs the exact recursion on everything).
    """
    T, J, _ = z.shape
    mod = _Model(model, dt, q, np.square(np.asarray(r, dtype=np.float64)), J)
    n = mod.n
    px0, pP0 = prior(model)
    P0f = np.broadcast_to(pP0 if P0 is None else np.asarray(P0, float), (J, n, n)).reshape(J, n * n)
    steady = _steady_gains(mod, mask, P0f, max_steps=T // 8)
    if steady is None:
        return None
    K_table, P_table, _ = steady
    a_f, b, a_b, N, radius = _steady_filters(mod, K_table[-1], P_table[-1])
    rho = float(radius.max())
    if not rho < 0.999:
        return None
    m = int(math.ceil(math.log(EPS_DECAY) / math.log(max(rho, 1e-3)))) + 2 * n + 8
    h = len(P_table) + m  # from here on the exact filter has forgotten its start and transient
    if T < 2 * (h + 2 * m) + m:
        return None
    zt = np.ascontiguousarray(np.where(mask[..., None], z, 0.0).transpose(1, 2, 0))  # (J, 3, T)
    out = np.empty_like(zt)
    groups = _by_group(np.concatenate([a_f, a_b, N] if smoother else [a_f, b[:, 0]], axis=1))
    for g in groups:
        zg = zt if len(g) == J else zt[g]
        j = g[0]
        if smoother:
            # causal part: v_t = sum_l N[l] u_{t-l} delayed by n-1 frames, u = z / a_f (one call);
            # then the anti-causal all-pole in reversed time
            pad = np.concatenate([zg, np.zeros(zg.shape[:-1] + (n - 1,))], axis=-1)
            v = signal.lfilter(N[j], a_f[j], pad, axis=-1)[..., n - 1:]
            res = signal.lfilter([1.0], a_b[j], v[..., ::-1], axis=-1)[..., ::-1]
        else:
            res = signal.lfilter(b[j, 0], a_f[j], zg, axis=-1)
        if len(g) == J:
            out = res
        else:
            out[g] = res
    mid = out.transpose(2, 0, 1)  # (T, J, 3) view
    tol = SPLICE_RTOL * max(1.0, float(np.abs(zt).max()))
    head_len = h + 2 * m if smoother else h + m
    head = kalman(z[:head_len], mask[:head_len], 1.0 / dt, q, r, model, None, smoother, x0, P0, fixed=False)
    if np.abs(head[h:h + m] - mid[h:h + m]).max() > tol:
        return None
    result = np.array(mid)
    result[: h + m] = head[: h + m]
    if smoother:  # a fresh start h + 2m frames before the end is exact over the last 2m
        tail = kalman(z[T - head_len:], mask[T - head_len:], 1.0 / dt, q, r, model, None, True,
                      None, None, fixed=False)
        if np.abs(tail[-2 * m:-m] - mid[T - 2 * m:T - m]).max() > tol:
            return None
        result[T - 2 * m:] = tail[-2 * m:]
    return result


_CONTROLLER = []


def _blas_single_thread():
    """A context limiting BLAS to one thread; the controller (slow to build: it inspects the
    loaded libraries) is built once."""
    if not _CONTROLLER:
        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0].limit(limits=1, user_api="blas")


def kalman(z, mask, fps: float, q, r, model: str = "cv", gate: Optional[float] = None, smoother: bool = True,
           x0=None, P0=None, chunk: Optional[int] = None, fixed: bool = True, flagged=None,
           outlier_noise: Optional[float] = None) -> np.ndarray:
    """(T, J, 3) positions: the RTS smoother (``smoother``) or the forward filter's estimate.

    Parameters as :func:`kalman_forward`. Without gating or flagged outliers, on a fully
    observed clip (``fixed``), the steady part runs as fixed IIR filters
    (:func:`_steady_fixed_filter`); otherwise the exact recursion runs through
    :func:`chunked_scan`. BLAS runs single-threaded here: its products have inner size n
    (2 or 3), where threads only contend for memory.
    """
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0:
        raise InputError(f"fps must be positive, got {fps!r}")
    dt = 1.0 / fps
    z = np.asarray(z, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if flagged is not None:
        flagged = np.asarray(flagged, dtype=bool)
        if flagged.shape != mask.shape:
            raise InputError(f"flagged must have the mask's shape {mask.shape}, got {flagged.shape}")
        if not np.any(flagged & mask):
            flagged = None
    with _blas_single_thread():
        if fixed and gate is None and flagged is None and z.ndim == 3 and mask.shape == z.shape[:2]:
            out = _steady_fixed_filter(z, mask, model, dt, q, r, x0, P0, smoother)
            if out is not None:
                return out
        res = kalman_forward(z, mask, model, dt, q, r, gate, x0, P0, chunk, flagged, outlier_noise)
        if not smoother:
            return res.x[..., 0].copy()
        return rts_smooth(res, model, dt, q, chunk)[..., 0].copy()


# -- fitting ---------------------------------------------------------------------------------
def diff_band(model: str, length: int) -> np.ndarray:
    """Upper banded form (for scipy.linalg.solveh_banded) of the (length, length) Toeplitz
    autocovariance of the n-th difference, in units of q dt^(2n-1)."""
    acov = DIFF_AUTOCOV[model]
    u = len(acov) - 1
    ab = np.zeros((u + 1, length))
    for lag, value in enumerate(acov):
        ab[u - lag, lag:] = value
    return ab


def ml_process_noise(series: Sequence[np.ndarray], model: str, dt: float) -> Tuple[np.ndarray, np.ndarray]:
    """Maximum-likelihood spectral density per track from clean (T_i, K) series.

    Under the model the n-th difference ``d`` of a sampled track is a zero-mean Gaussian
    moving average with covariance ``q dt^(2n-1) Sigma`` (``Sigma``: :data:`DIFF_AUTOCOV`,
    whatever the unknown initial state), so the likelihood of all of a track's differences is
    maximised by ``q = sum_i d_i' Sigma^-1 d_i / (dt^(2n-1) sum_i len(d_i))``. Returns the
    (K,) numerator sums and counts, to pool as the caller likes.
    """
    n = state_dim(model)
    num = None
    cnt = 0
    for s in series:
        s = np.asarray(s, dtype=np.float64)
        if num is None:
            num = np.zeros(s.shape[1])
        if s.shape[0] <= n:
            continue
        d = np.diff(s, n, axis=0)
        sol = linalg.solveh_banded(diff_band(model, d.shape[0]), d)
        num += np.einsum("tk,tk->k", d, sol) / dt ** (2 * n - 1)
        cnt += d.shape[0]
    if num is None:
        raise InputError("no training series to fit the process noise on")
    return num, np.full(num.shape, cnt)
