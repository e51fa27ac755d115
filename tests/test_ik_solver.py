"""The IK solver's Gauss-Newton step (tree recursion) against dense references, the compiled
fit (methods/_ik_kernels.py) against the numpy one, and its resource use on deep skeletons
(linear in the number of joints)."""

import subprocess
import sys
import time
import tracemalloc

import numpy as np
import pytest

from mocapbench import compiled
from mocapbench.datasets.skeleton import Skeleton
from mocapbench.datasets.synthetic import SyntheticDataset
from mocapbench.methods import _ik_solver as solver
from mocapbench.methods._rotations import exp_so3, kabsch, rotation_between
from mocapbench.methods.conformance import toy_skeleton
from mocapbench.methods.ik import solve_ik
from mocapbench.testing.kernels import kernels_or_skip


def chain_skeleton(n_joints: int, bone: float = 0.05) -> Skeleton:
    """A single chain of ``n_joints`` joints, each ``bone`` metres above its parent."""
    offsets = np.zeros((n_joints, 3))
    offsets[1:, 1] = bone
    return Skeleton(tuple(f"j{k}" for k in range(n_joints)), np.arange(n_joints) - 1, offsets, root=0)


def random_tree(n_joints: int, seed: int) -> Skeleton:
    """A random tree (parents before children) with random bone offsets."""
    rng = np.random.default_rng(seed)
    parents = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, n_joints)])
    offsets = rng.normal(0, 0.2, (n_joints, 3))
    offsets[0] = 0.0
    return Skeleton(tuple(f"j{k}" for k in range(n_joints)), parents, offsets, root=0)


SKELETONS = {
    "toy": toy_skeleton(),
    "synthetic21": SyntheticDataset(n_clips=1, seconds=1.0).clips()[0].skeleton,
    "tree15": random_tree(15, 4),
    "chain12": chain_skeleton(12, 0.2),
}


@pytest.fixture(params=["numpy", "compiled"])
def path(request, monkeypatch):
    """Runs a test on the numpy solver and on the compiled one (whatever the size of the work)."""
    if request.param == "numpy":
        monkeypatch.setenv("MOCAPBENCH_NUMBA", "0")
    else:
        kernels_or_skip(solver.KERNELS)
        monkeypatch.setattr(solver, "MIN_ROUNDING_WORK", 0)
    return request.param


def warm_kernels():
    """Compiles (or loads) the kernels outside a measurement of time or memory."""
    topo = solver.Topology.of(toy_skeleton())
    local = np.broadcast_to(np.eye(3), (2, topo.n_joints, 3, 3))
    kernels = compiled.load(solver.KERNELS)
    if kernels is not None:
        kernels.fit_frames_compiled(local.copy(), np.zeros((2, topo.n_joints, 3)), np.ones((2, topo.n_joints)),
                                    topo, 1, local, 1e-3, 1e-6, np.ones(2), 1e-5, 1e-10)
        kernels.solve_step_compiled(np.zeros((3, topo.n_joints, 2)), np.ones((topo.n_joints, 2)),
                                    np.zeros((3, topo.n_joints, 2)), np.ones(2), None, topo)


def _soa(pos, w, res):
    return (np.ascontiguousarray(pos.transpose(2, 1, 0)), np.ascontiguousarray(w.T),
            np.ascontiguousarray(res.transpose(2, 1, 0)))


@pytest.mark.parametrize("name", list(SKELETONS))
def test_solve_step_equals_the_dense_damped_gauss_newton_solve(name, path):
    """``(J^T a J + d I) w = e - J^T a r`` with J a central-difference Jacobian of the solver's
    own rotation update, solved densely, equals the tree recursion's step."""
    skeleton = SKELETONS[name]
    topo = solver.Topology.of(skeleton)
    n, t = skeleton.n_joints, 4
    rng = np.random.default_rng(2)
    local = exp_so3(rng.normal(size=(t, n, 3)) * 0.5)
    glob, pos = solver.forward_kinematics(local, topo)
    w = rng.uniform(size=(t, n))
    w[:, topo.root] = 0.0
    target = pos + rng.normal(0, 0.1, pos.shape)
    s = topo.solvable

    def moved(omega):  # the solver's increment: R_j <- R_j exp(G_j^T w_j)
        loc = local.copy()
        loc[:, s] = local[:, s] @ exp_so3(np.einsum("tsba,tsb->tsa", glob[:, s], omega))
        return solver.forward_kinematics(loc, topo)[1]

    jac = np.zeros((t, n, 3, len(s), 3))
    eps = 1e-6
    for a in range(len(s)):
        for c in range(3):
            d = np.zeros((t, len(s), 3))
            d[:, a, c] = eps
            jac[:, :, :, a, c] = (moved(d) - moved(-d)) / (2 * eps)
    jac = jac.reshape(t, 3 * n, -1)
    wr = np.repeat(w, 3, axis=1)
    normal = np.einsum("tri,tr,trj->tij", jac, wr, jac)
    grad = np.einsum("tri,tr,tr->ti", jac, wr, (pos - target).reshape(t, -1))
    diag = np.array([0.01, 0.1, 1e-3, 0.5])
    extra = rng.normal(size=(3, len(s), t))
    rhs = extra.transpose(2, 1, 0).reshape(t, -1) - grad
    ref = np.linalg.solve(normal + diag[:, None, None] * np.eye(3 * len(s)), rhs[..., None])[..., 0]
    step = solver.solve_step(*_soa(pos, w, pos - target), diag, extra, topo)
    np.testing.assert_allclose(step.transpose(2, 1, 0).reshape(t, -1), ref, atol=1e-7)
    no_extra = solver.solve_step(*_soa(pos, w, pos - target), diag, None, topo)
    ref0 = np.linalg.solve(normal + diag[:, None, None] * np.eye(3 * len(s)), -grad[..., None])[..., 0]
    np.testing.assert_allclose(no_extra.transpose(2, 1, 0).reshape(t, -1), ref0, atol=1e-7)


def test_body_inertia_is_the_sum_of_its_points_rigid_motion_energy():
    """``T^T I T = sum_k a_k |v - x_k x omega|^2`` over each body's points, for any twist."""
    skeleton = SKELETONS["tree15"]
    topo = solver.Topology.of(skeleton)
    rng = np.random.default_rng(5)
    pos, w, res = rng.normal(size=(3, 15, 2)), rng.uniform(size=(15, 2)), rng.normal(size=(3, 15, 2))
    inertia, force = solver.body_inertias(pos, w, res, topo)
    twist = rng.normal(size=(6, 2))
    for slot, j in enumerate(topo.solvable):
        kids = topo.children[slot]
        moves = twist[3:, None] - np.cross(pos[:, kids], twist[:3, None], axis=0)  # (3, C, T)
        energy = (w[kids] * (moves * moves).sum(0)).sum(0)
        work = (w[kids] * (moves * res[:, kids]).sum(0)).sum(0)
        np.testing.assert_allclose(np.einsum("at,abt,bt->t", twist, inertia[:, :, slot], twist), energy, atol=1e-12)
        np.testing.assert_allclose(np.einsum("at,at->t", twist, force[:, slot]), work, atol=1e-12)


def test_topology_tables_of_a_branching_tree():
    topo = solver.Topology.of(toy_skeleton())  # parents -1 0 1 1 3 1 5 0 0
    np.testing.assert_array_equal(topo.solvable, [0, 1, 3, 5])
    assert [list(c) for c in topo.children] == [[1, 7, 8], [2, 3, 5], [4], [6]]
    assert [list(lv) for lv in topo.levels] == [[1, 7, 8], [2, 3, 5], [4, 6]]
    # Bodies deepest first: Arm_L and Arm_R (slots 2, 3) into Spine (slot 1), then Spine into Hips.
    assert [(list(lv.joints), list(lv.parents)) for lv in topo.body_levels] == [([2, 3], [1, 1]), ([1], [0])]
    assert topo.root_slot == 0 and topo.chunk == solver.CHUNK
    assert solver.Topology.of(chain_skeleton(2000)).chunk == solver.CHUNK_VALUES // 2000


@pytest.mark.parametrize("name", ["synthetic21", "tree15", "random60"])
def test_the_compiled_step_and_fit_are_the_numpy_ones(name, monkeypatch):
    """The same arithmetic in the same order: equal to rounding (bit for bit where the two
    machines' sin, cos and atan2 agree), on a body, a random tree and one whose levels have
    more parents than the numpy code sums by slices (its other summation route); with and
    without a prior, frames leaving the fit at different steps."""
    kernels = kernels_or_skip(solver.KERNELS)
    skeleton = random_tree(60, 9) if name == "random60" else SKELETONS[name]
    topo = solver.Topology.of(skeleton)
    rng = np.random.default_rng(11)
    t, n = 50, skeleton.n_joints
    local = exp_so3(rng.normal(size=(t, n, 3)) * 0.4)
    glob, pos = solver.forward_kinematics(local, topo)
    w = rng.uniform(size=(t, n))
    res = rng.normal(0, 0.05, pos.shape)
    diag, extra = rng.uniform(1e-4, 1e-1, t), rng.normal(size=(3, len(topo.solvable), t))
    for ex in (extra, None):
        a = solver.solve_step_numpy(*_soa(pos, w, res), diag, ex, topo)
        b = kernels.solve_step_compiled(*_soa(pos, w, res), diag, ex, topo)
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * np.abs(a).max())
    target = pos + rng.normal(0, 0.03, pos.shape)
    start = solver.analytic_init(target, np.ones((t, n)), topo)
    prior = exp_so3(rng.normal(size=(t, n, 3)) * 0.05) @ local
    turn = rng.normal(size=(5, n, 3))
    prior[:5] = local[:5] @ exp_so3(2.9 * turn / np.linalg.norm(turn, axis=-1, keepdims=True))  # log near pi
    for kwargs in ({}, {"prior": prior, "alpha": 1e-3}):
        monkeypatch.setattr(solver, "MIN_ROUNDING_WORK", 0)
        got = solver.fit_frames(start, target, w, topo, iterations=6, with_positions=True, **kwargs)
        monkeypatch.setenv("MOCAPBENCH_NUMBA", "0")
        ref = solver.fit_frames(start, target, w, topo, iterations=6, with_positions=True, **kwargs)
        monkeypatch.delenv("MOCAPBENCH_NUMBA")
        for g, r in zip(got, ref):
            np.testing.assert_allclose(g, r, rtol=1e-12, atol=1e-12)
            if _same_transcendentals():  # then the same operations give the same bits
                np.testing.assert_array_equal(g, r)
        assert len(set(ref[1].round(12))) > 1  # the frames' damping differ: they left at different steps


def _same_transcendentals() -> bool:
    """Whether numba's sin, cos and atan2 give numpy's bits here (numpy may use its own SIMD
    versions on some processors)."""
    numba = pytest.importorskip("numba")

    @numba.njit
    def probe(x):
        out = np.empty((3, x.size))
        for i in range(x.size):
            out[0, i], out[1, i], out[2, i] = np.sin(x[i]), np.cos(x[i]), np.arctan2(x[i], 1.3)
        return out

    x = np.random.default_rng(0).uniform(-4.0, 4.0, 10_000)
    return np.array_equal(probe(x), np.stack([np.sin(x), np.cos(x), np.arctan2(x, 1.3)]))


def test_fit_frames_does_not_depend_on_the_chunk_size(monkeypatch):
    skeleton = SKELETONS["synthetic21"]
    topo = solver.Topology.of(skeleton)
    rng = np.random.default_rng(7)
    t, n = 37, skeleton.n_joints
    local = exp_so3(rng.normal(size=(t, n, 3)) * 0.3)
    target = solver.forward_kinematics(local, topo)[1] + rng.normal(0, 0.02, (t, n, 3))
    start = solver.analytic_init(target, np.ones((t, n)), topo)
    whole, mu = solver.fit_frames(start, target, np.ones((t, n)), topo, iterations=3)
    monkeypatch.setattr(solver, "CHUNK", 8)
    pieces, mu8 = solver.fit_frames(start, target, np.ones((t, n)), topo, iterations=3)
    np.testing.assert_array_equal(whole, pieces)
    np.testing.assert_array_equal(mu, mu8)


@pytest.mark.parametrize("t", [37, 400])  # the numpy batches and the compiled loop
def test_fit_frames_overwrite_updates_its_input_and_gives_the_same_fit(t):
    skeleton = SKELETONS["synthetic21"]
    topo = solver.Topology.of(skeleton)
    rng = np.random.default_rng(9)
    n = skeleton.n_joints
    target = solver.forward_kinematics(exp_so3(rng.normal(size=(t, n, 3)) * 0.3), topo)[1]
    start = solver.analytic_init(target + rng.normal(0, 0.02, (t, n, 3)), np.ones((t, n)), topo)
    kept = start.copy()
    fit, mu = solver.fit_frames(start, target, np.ones((t, n)), topo, iterations=3)
    np.testing.assert_array_equal(start, kept)  # by default the input is left as it was
    mine = start.copy()
    fit2, mu2 = solver.fit_frames(mine, target, np.ones((t, n)), topo, iterations=3, overwrite=True)
    assert fit2 is mine and not np.array_equal(mine, kept)
    np.testing.assert_array_equal(fit2, fit)
    np.testing.assert_array_equal(mu2, mu)
    odd = np.asfortranarray(kept)  # not C-ordered: copied whatever overwrite says
    fit3, _ = solver.fit_frames(odd, target, np.ones((t, n)), topo, iterations=3, overwrite=True)
    assert fit3 is not odd and np.array_equal(odd, kept)
    np.testing.assert_array_equal(fit3, fit)


# -- resources on deep skeletons ------------------------------------------------------------------
def _peak_and_cpu(fn):
    """(result, peak traced bytes, CPU seconds) of ``fn()``; numpy reports its buffers to
    tracemalloc, so the peak covers every array the solver allocates."""
    tracemalloc.start()
    cpu = time.process_time()
    try:
        out = fn()
        cpu = time.process_time() - cpu
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return out, peak, cpu


def test_a_1000_joint_chain_steps_in_linear_memory_and_time():
    """The old ancestor-pair tables needed ~J^2 / 2 blocks per frame (500,000 for 1,000
    joints: gigabytes); the recursion keeps a few 6x6 blocks per joint and frame."""
    sk = chain_skeleton(1000)
    rng = np.random.default_rng(0)
    t = 16
    warm_kernels()
    (topo, step), peak, cpu = _peak_and_cpu(lambda: _chain_step(sk, rng, t))
    assert step.shape == (3, 999, t)  # the last joint is a leaf and np.all(np.isfinite(step))
    assert peak < 40e6, f"peak {peak / 1e6:.0f} MB"
    assert cpu < 20.0, f"{cpu:.1f} s CPU"


def _chain_step(sk, rng, t):
    topo = solver.Topology.of(sk)
    local = exp_so3(rng.normal(size=(t, sk.n_joints, 3)) * 0.05)
    _, pos = solver.forward_kinematics(local, topo)
    target = pos + rng.normal(0, 0.01, pos.shape)
    w = np.ones((t, sk.n_joints))
    return topo, solver.solve_step(*_soa(pos, w, pos - target), np.full(t, 1e-3), None, topo)


def test_the_150_joint_chain_of_the_hardening_report_solves_in_bounded_memory_and_time():
    """The reported case (a 150-joint chain, 3 frames) took 22 GB and did not finish in 250 s;
    the whole IK solve (temporal track, reweighting, polish) now fits in tens of MB."""
    sk = chain_skeleton(150)
    rng = np.random.default_rng(1)
    topo = solver.Topology.of(sk)
    pose = np.repeat(exp_so3(rng.normal(size=(1, 150, 3)) * 0.1), 3, axis=0)  # held still
    truth = solver.forward_kinematics(pose, topo)[1]
    noisy = truth + rng.normal(0, 0.002, truth.shape)
    warm_kernels()
    (rot, pos), peak, cpu = _peak_and_cpu(lambda: solve_ik(noisy, np.ones((3, 150), bool), sk))
    lengths = np.linalg.norm(pos[:, 1:] - pos[:, :-1], axis=-1)
    np.testing.assert_allclose(lengths, 0.05, atol=1e-12)
    assert np.abs(pos - truth).max() < 0.02  # 2 mm noise on each of 150 joints, 7.5 m of chain
    assert peak < 20e6, f"peak {peak / 1e6:.0f} MB"
    assert cpu < 30.0, f"{cpu:.1f} s CPU"


def chain_bvh(n_joints: int, n_frames: int = 3, seed: int = 0) -> str:
    """BVH text of a ``n_joints`` chain (the shape of the hardening report's 13 KB file)."""
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0",
             "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    for j in range(1, n_joints):
        lines += [f"JOINT j{j}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * n_joints
    motion = np.random.default_rng(seed).uniform(-3, 3, (n_frames, 3 + 3 * n_joints))
    lines += ["MOTION", f"Frames: {n_frames}", "Frame Time: 0.0333333"]
    lines += [" ".join(f"{v:.4f}" for v in row) for row in motion]
    return "\n".join(lines) + "\n"


@pytest.mark.skipif(sys.platform == "win32", reason="RLIMIT_AS is POSIX")
def test_denoise_of_the_150_joint_chain_file_runs_in_2_gb_of_address_space(tmp_path):
    """The report's case end to end: ``mocapbench denoise`` (IK for the output's rotations
    included) under a 2 GB address-space limit and a time limit (it took 22 GB and > 250 s)."""
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (2 * 1024**3, 2 * 1024**3))

    src = tmp_path / "chain150.bvh"
    src.write_text(chain_bvh(150))
    out = tmp_path / "out.bvh"
    cli = "import sys; from mocapbench.cli import main; sys.exit(main(sys.argv[1:]))"
    run = subprocess.run([sys.executable, "-c", cli, "denoise", "--method", "linear-fill", str(src), "-o", str(out), "-q"],
                         preexec_fn=limit, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    from mocapbench.datasets import bvh

    result = bvh.load(out)
    assert result.skeleton.n_joints == 150 and result.n_frames == 3


def test_a_frame_the_start_already_fits_takes_no_step(path):
    """Targets the skeleton reaches exactly, far from the origin so that rounding leaves a
    residual of about 1e-15 m: each such frame takes no step (its rotations and its damping
    are the start's, bit for bit), the frames that need the steps take them, and the fit is
    exact."""
    skeleton = SKELETONS["synthetic21"]
    topo = solver.Topology.of(skeleton)
    rng = np.random.default_rng(3)
    t, n = 12, skeleton.n_joints
    local = exp_so3(rng.normal(size=(t, n, 3)) * 0.3)
    target = solver.forward_kinematics(local, topo)[1]
    target = (target + 25.0) - 25.0  # the rounding of a root 25 m away
    start = local.copy()
    start[6:] = exp_so3(rng.normal(size=(t - 6, n, 3)) * 0.05)  # the second half must move
    out, mu, pos = solver.fit_frames(start, target, np.ones((t, n)), topo, iterations=10, with_positions=True)
    assert np.all(mu[:6] == solver.MIN_DAMPING)
    assert np.array_equal(out[:6], start[:6])
    assert np.abs(pos - target).max() < 1e-6
    assert not np.array_equal(out[6:], start[6:])


# -- the swing start (analytic_init, retarget.swing_towards) compiled -------------------------
def _kernels_or_skip():
    return kernels_or_skip(solver.KERNELS)


def test_the_compiled_kabsch_is_lapacks_where_the_data_determine_it():
    """Random cross-covariances (rank 3, some with det < 0: the reflection fix), rank 2 (the
    missing left vector made up), a rotation times a diagonal (the answer known), and zero."""
    kernels = _kernels_or_skip()
    rng = np.random.default_rng(3)
    scratch = [np.empty((3, 3)) for _ in range(4)]
    out = np.empty((3, 3))
    src = rng.normal(size=(400, 4, 3))
    dst = rng.normal(size=(400, 4, 3))
    src[200:, 3] = 0.0  # three vectors in 200 cases, coplanar in 100 of them: rank 2
    src[300:, :, 2] = 0.0
    w = rng.uniform(0.1, 1.0, (400, 4))
    ref = kabsch(src, dst, w)
    h = np.einsum("...n,...ni,...nj->...ij", w, dst, src)
    assert (np.linalg.det(h) < 0).sum() > 100 and np.all(np.linalg.svd(h[300:])[1][:, 2] < 1e-12)
    for k in range(400):
        kernels.kabsch_into(h[k], *scratch, out)
        np.testing.assert_allclose(out, ref[k], rtol=0, atol=1e-12)
    truth = exp_so3(np.array([0.3, -1.2, 2.0]))
    kernels.kabsch_into(truth @ np.diag([3.0, 2.0, 1.0]), *scratch, out)
    np.testing.assert_allclose(out, truth, rtol=0, atol=1e-14)
    kernels.kabsch_into(np.zeros((3, 3)), *scratch, out)
    np.testing.assert_array_equal(out, np.eye(3))


def test_the_compiled_rotation_between_is_the_numpy_one():
    """Random pairs, parallel, opposite (the half turn about a perpendicular axis) and zero."""
    kernels = _kernels_or_skip()
    rng = np.random.default_rng(4)
    a = rng.normal(size=(300, 3))
    b = rng.normal(size=(300, 3))
    b[100:150] = 2.0 * a[100:150]
    b[150:200] = -0.5 * a[150:200]
    a[200:210] = 0.0
    b[210:220] = 0.0
    a[220:230] = np.eye(3)[rng.integers(0, 3, 10)]
    b[220:230] = -a[220:230]
    ref = rotation_between(a, b)
    out = np.empty((3, 3))
    for k in range(300):
        kernels._rotation_between_into(*a[k], *b[k], out)
        np.testing.assert_allclose(out, ref[k], rtol=0, atol=1e-14)
    assert np.allclose(ref[150:200] @ a[150:200, :, None], -a[150:200, :, None])


def _fit_case(skeleton, seed, t, *, spread, noise, low, turn):
    """A fit to check on ``skeleton``: (topology, targets near random poses of ``spread`` radians,
    weights from ``low`` to 1, a start ``turn`` radians off at random)."""
    topo = solver.Topology.of(skeleton)
    rng = np.random.default_rng(seed)
    n = skeleton.n_joints
    local = exp_so3(rng.normal(size=(t, n, 3)) * spread)
    target = solver.forward_kinematics(local, topo)[1] + rng.normal(0, noise, (t, n, 3))
    weights = rng.uniform(low, 1.0, (t, n))
    return topo, target, weights, exp_so3(rng.normal(size=(t, n, 3)) * turn)


def _compiled_at_any_size(monkeypatch):
    """The IK kernels taken however small the test's fit (the solver's and the writer's swing)."""
    monkeypatch.setattr(solver, "MIN_ROUNDING_WORK", 0)
    monkeypatch.setattr("mocapbench.retarget.MIN_ROUNDING_WORK", 0)


@pytest.mark.parametrize("name", ["synthetic21", "tree15", "chain12", "random60"])
def test_the_compiled_swing_starts_are_the_numpy_ones(name, monkeypatch):
    """analytic_init and the writer's swing_towards, compiled and in numpy, on well-determined
    targets (every kid weighted): the same rotations to rounding; zero-length bones (tree15's
    random offsets, chain12's root) and joints with one or several kids among them."""
    from mocapbench.retarget import swing_towards

    _kernels_or_skip()
    skeleton = random_tree(60, 9) if name == "random60" else SKELETONS[name]
    offsets = np.array(skeleton.offsets)
    if name == "tree15":
        offsets[5] = 0.0  # a bone of zero length: it points nowhere
        skeleton = Skeleton(skeleton.names, skeleton.parents, offsets, root=0)
    topo, target, weights, start = _fit_case(skeleton, 12, 40, spread=0.5, noise=0.01, low=0.5, turn=0.3)
    _compiled_at_any_size(monkeypatch)
    got = solver.analytic_init(target, weights, topo), swing_towards(start, target, skeleton)
    monkeypatch.setenv("MOCAPBENCH_NUMBA", "0")
    ref = solver.analytic_init(target, weights, topo), swing_towards(start, target, skeleton)
    for g, r in zip(got, ref):
        np.testing.assert_allclose(g, r, rtol=0, atol=1e-11)
        np.testing.assert_allclose(np.swapaxes(g, -1, -2) @ g, np.broadcast_to(np.eye(3), g.shape), atol=1e-12)
    # The start points single bones exactly at their targets (the swing's defining property).
    glob, pos = solver.forward_kinematics(got[0], topo)
    single = [j for s, j in enumerate(topo.solvable) if len(topo.children[s]) == 1
              and np.linalg.norm(offsets[topo.children[s][0]]) > 0]
    for j in single:
        k = topo.children[list(topo.solvable).index(j)][0]
        want = target[:, k] - target[:, j]
        got_dir = np.einsum("tab,b->ta", glob[:, j], offsets[k])
        cos = np.einsum("ta,ta->t", want, got_dir) / np.linalg.norm(want, axis=1) / np.linalg.norm(got_dir, axis=1)
        np.testing.assert_allclose(cos, 1.0, atol=1e-12)


def test_the_compiled_fit_and_swing_give_the_same_bits_on_any_number_of_threads(monkeypatch):
    """Frames are independent: split over 1, 2 or 3 threads (parts of 7 frames and more) the
    fit (its rotations, damping and positions) and the writer's swing are the same bits."""
    from mocapbench.retarget import swing_towards

    _kernels_or_skip()
    skeleton = SKELETONS["synthetic21"]
    topo, target, weights, start = _fit_case(skeleton, 21, 50, spread=0.4, noise=0.02, low=0.0, turn=0.2)
    _compiled_at_any_size(monkeypatch)
    monkeypatch.setattr(compiled, "MIN_PART", 7)
    results = []
    for threads in ("1", "2", "3"):
        monkeypatch.setenv("MOCAPBENCH_THREADS", threads)
        fit = solver.fit_frames(start, target, weights, topo, iterations=6, prior=start, alpha=1e-3,
                                with_positions=True)
        results.append(fit + (swing_towards(start, target, skeleton),))
    for other in results[1:]:
        for a, b in zip(results[0], other):
            assert np.array_equal(a, b)
