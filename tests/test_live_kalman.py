"""kalman-causal frame by frame on a 31-joint capture under the paper noise equals its
whole-clip denoise, to well within the live tolerance, for both motion models and both
ways of treating flagged samples."""

from __future__ import annotations

import numpy as np
import pytest

from mocapbench import denoise as dn
from mocapbench import live
from mocapbench.datasets.representation import to_representation
from mocapbench.datasets.skeleton import Clip
from mocapbench.methods import create_method
from mocapbench.methods._kalman_core import FilterStepper
from mocapbench.noise import corrupt
from mocapbench.testing.bvh_samples import cmu_style_bvh

FPS = 120.0


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    path = tmp_path_factory.mktemp("cmu") / "capture.bvh"
    path.write_text(cmu_style_bvh(1200, FPS, 0))
    cap = dn.load_capture(path)
    world = cap.world * cap.scale
    clip = Clip("capture", to_representation(world, 0), cap.skeleton, FPS, origin=world[0, 0])
    return corrupt(clip, "paper", 1), cap.skeleton


@pytest.mark.parametrize("params", [{}, {"model": "ca"}, {"outlier_noise": "drop"}, {"model": "ca", "robust": False}])
def test_stream_equals_denoise_on_a_full_skeleton(sample, params):
    s, skeleton = sample
    method = create_method("kalman-causal", **params)
    st = live.StreamDenoiser(method, skeleton, FPS)
    stepped = np.stack([st.step(s.noisy[t], s.mask[t]) for t in range(len(s.noisy))])
    # the constant-acceleration covariance is ill-conditioned: a reordered product shows here
    np.testing.assert_allclose(stepped, method.denoise(s.noisy, s.mask, skeleton, FPS), rtol=0, atol=1e-10)


def test_the_ungated_step_equals_the_shared_recursion_bit_for_bit():
    J, rng = 7, np.random.default_rng(3)
    z = rng.normal(0, 0.05, (300, J, 3))
    mask, flagged = rng.random((300, J)) > 0.1, rng.random((300, J)) > 0.8
    for model in ("cv", "ca"):
        for outlier in (None, 0.05):
            fast = FilterStepper(model, FPS, np.linspace(0.1, 2.0, J), 0.01, J, None, outlier)
            ref = FilterStepper(model, FPS, np.linspace(0.1, 2.0, J), 0.01, J, None, outlier)
            for t in range(300):
                got = fast.step(z[t], mask[t], flagged[t])
                zt = np.where(mask[t][:, None], z[t], 0.0)
                ref.state, _ = ref._step(ref.state, (zt[None], mask[t][None], flagged[t][None]))
                np.testing.assert_array_equal(got, ref.state[0][0, ..., 0])
