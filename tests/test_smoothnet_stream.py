"""A causal SmoothNet frame by frame (its ring-buffer stepper) equals its whole-clip denoise,
from the first frame (edge padding) through gaps longer than the window (held centres)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the learned methods need the 'learned' extra")

from mocapbench import live  # noqa: E402
from mocapbench.errors import MocapbenchError  # noqa: E402
from mocapbench.methods import create_method  # noqa: E402
from mocapbench.methods.conformance import FPS, toy_sample, toy_skeleton  # noqa: E402

SK = toy_skeleton()
SMALL = {"hidden": 16, "res_hidden": 8, "blocks": 1, "device": "cpu"}


def _method(name="smoothnet-causal-8", **params):
    method = create_method(name, **{**SMALL, **params}).initialise(SK, FPS)
    rng = np.random.default_rng(1)
    d = 3 * SK.n_joints
    # a normalisation of its own: a held centre and the training mean then differ from zero
    method.net_.set_normalisation(rng.normal(0, 0.3, d), rng.uniform(0.02, 0.2, d))
    return method


def _inputs(n=150):
    _, noisy, mask = toy_sample(2, n)
    mask = mask.copy()
    mask[:3, 1] = False  # unseen from the start: the training mean stands in
    mask[40:75, 3] = False  # lost for longer than any window here: its last value is held
    mask[90] = False  # a frame with nothing observed
    return noisy, mask


@pytest.mark.parametrize("name,params", [("smoothnet-causal-8", {}), ("smoothnet-causal-16", {"mask_input": False})])
def test_stepped_equals_whole_clip_denoise(name, params):
    method = _method(name, **params)
    noisy, mask = _inputs()
    whole = method.denoise(noisy, mask, SK, FPS)
    st = live.StreamDenoiser(method, SK, FPS)
    stepped = np.stack([st.step(noisy[t], mask[t]) for t in range(len(noisy))])
    assert np.abs(whole - np.where(mask[..., None], noisy, 0)).max() > 1e-2  # the network does change frames
    np.testing.assert_allclose(stepped, whole, rtol=0, atol=1e-5)
    # and the first frames, before the window fills, are those of a clip that short
    np.testing.assert_allclose(stepped[:5], method.denoise(noisy[:5], mask[:5], SK, FPS), rtol=0, atol=1e-5)


def test_reset_starts_a_new_clip():
    method = _method()
    noisy, mask = _inputs(100)
    st = method.stream(SK, FPS)
    for t in range(30):
        st.step(noisy[-1 - t], mask[-1 - t])
    st.reset()
    again = np.stack([st.step(noisy[t], mask[t]) for t in range(len(noisy))])
    np.testing.assert_allclose(again, method.denoise(noisy, mask, SK, FPS), rtol=0, atol=1e-5)


def test_a_centred_smoothnet_does_not_stream():
    method = create_method("smoothnet-8", **SMALL).initialise(SK, FPS)
    with pytest.raises(MocapbenchError, match="centred"):
        method.stream(SK, FPS)
    with pytest.raises(live.NotStreamableError, match="offline"):
        live.StreamDenoiser(method, SK, FPS)


def test_a_frame_runs_on_one_torch_thread_and_leaves_torch_as_it_was(monkeypatch):
    method = _method()
    st = method.stream(SK, FPS)
    seen = []
    forward = type(method.net_).forward

    def spy(self, *args, **kwargs):
        seen.append(torch.get_num_threads())
        return forward(self, *args, **kwargs)

    monkeypatch.setattr(type(method.net_), "forward", spy)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        noisy, mask = _inputs(100)
        for t in range(5):
            st.step(noisy[t], mask[t])
        assert seen == [1] * 5 and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
