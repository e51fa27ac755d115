"""The stage profiler: exclusive times that add up, wrappers removed afterwards."""

import types

import numpy as np

from mocapbench.methods import _robust, create_method
from mocapbench.methods.conformance import toy_skeleton
from mocapbench.profiling import STAGE_TARGETS, StageTimer, profile_call


class FakeClock:
    """Time advances only when the code under test says so."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now

    def spend(self, seconds):
        self.now += seconds


def _fake_module(clock):
    mod = types.ModuleType("fake_stages")

    def fill(x):
        clock.spend(2.0)
        return x

    def detect(x):
        clock.spend(1.0)
        return mod.fill(x) + 1  # a stage called from inside another

    mod.fill, mod.detect = fill, detect
    return mod


def test_times_are_exclusive_and_add_up_to_the_total():
    clock = FakeClock()
    mod = _fake_module(clock)

    def method(x):
        clock.spend(0.5)
        y = mod.detect(x)
        clock.spend(0.25)
        return mod.fill(y)

    timer = StageTimer(clock)
    with timer.installed([("detector", mod, "detect"), ("fill", mod, "fill"), ("ik", mod, "absent")]) as wrapped:
        assert wrapped == ["fake_stages.detect", "fake_stages.fill"]
        start = clock()
        assert method(1) == 2
        total = clock() - start
    assert timer.times == {"detector": 1.0, "fill": 4.0}
    assert total == 5.75  # 0.75 of the method's own work
    assert mod.detect.__name__ == "detect" and not hasattr(mod.detect, "__wrapped_stage__")


def test_wrappers_are_removed_when_the_call_raises():
    clock = FakeClock()
    mod = _fake_module(clock)
    original = mod.fill
    timer = StageTimer(clock)
    try:
        with timer.installed([("fill", mod, "fill")]):
            raise RuntimeError("boom")
    except RuntimeError:
        pass
    assert mod.fill is original


def test_profile_of_a_registered_method_finds_its_detector():
    skel = toy_skeleton()
    rng = np.random.default_rng(0)
    t = np.arange(300)[:, None, None] / 30.0
    x = 0.1 * np.sin(2 * np.pi * rng.uniform(0.2, 1.0, (1, skel.n_joints, 3)) * t) + skel.offsets[None]
    x[:, skel.root] = 0.0
    mask = rng.random(x.shape[:2]) > 0.1
    x = np.where(mask[..., None], x, 0.0)
    model = create_method("butterworth", cutoff=6.0)
    prof = profile_call(model.denoise, x, mask, skel, 30.0)
    np.testing.assert_array_equal(prof["result"], model.denoise(x, mask, skel, 30.0))
    assert "mocapbench.methods.filters.detect_outliers" in prof["wrapped"]
    assert prof["stages"]["detector"] > 0 and prof["stages"]["fill"] > 0 and prof["stages"]["ik"] == 0.0
    assert abs(sum(prof["stages"].values()) - prof["total"]) < 1e-9
    assert not hasattr(_robust.detect_outliers, "__wrapped_stage__")
    assert all(len(t) == 3 for t in STAGE_TARGETS)
