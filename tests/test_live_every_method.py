"""Every registered causal method streams: live mode builds its frame-by-frame stepper and
the stepped frames equal the method's whole-clip denoise. A new causal method without a
stepper fails here."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from mocapbench import live
from mocapbench.methods import create_method, is_causal, list_methods
from mocapbench.methods.base import FunctionMethod
from mocapbench.methods.conformance import FPS, toy_clip, toy_sample, toy_skeleton

SK = toy_skeleton()
CAUSAL = [name for name in list_methods() if is_causal(name)]
HAVE_TORCH = importlib.util.find_spec("torch") is not None


def _ready(name):
    """The method, trained or initialised the cheapest way its family allows."""
    probe = create_method(name)
    params = type(probe).conformance_params() if hasattr(type(probe), "conformance_params") else {}
    method = create_method(name, **params) if params else probe
    if hasattr(method, "initialise"):  # checkpoint or torch-trained families: untrained weights
        if not HAVE_TORCH:
            pytest.skip(f"{name} needs torch (the 'learned' extra)")
        return method.initialise(SK, FPS)
    if method.needs_fit:
        return method.fit([toy_clip(s, name=f"t{s}") for s in range(3)], noise="paper", seed=0)
    return method


def test_the_registry_has_causal_methods_of_every_family():
    assert {"identity", "kalman-causal", "one-euro", "gru-1x512", "smoothnet-causal-32"} <= set(CAUSAL)


@pytest.mark.parametrize("name", CAUSAL)
def test_every_causal_method_streams_and_equals_denoise(name):
    method = _ready(name)
    assert method.causal
    _, noisy, mask = toy_sample(4, 90)
    st = live.StreamDenoiser(method, SK, FPS)  # NotStreamableError for a causal method without a stepper
    stepped = np.stack([st.step(noisy[t], mask[t]) for t in range(len(noisy))])
    np.testing.assert_allclose(stepped, method.denoise(noisy, mask, SK, FPS), rtol=0, atol=1e-5)


def test_a_causal_method_without_a_stepper_is_refused_by_name():
    def raw(noisy, mask, skeleton, fps):
        return noisy

    with pytest.raises(live.NotStreamableError, match="raw is causal but has no frame-by-frame stepper"):
        live.StreamDenoiser(FunctionMethod(raw, causal=True), SK, FPS)
