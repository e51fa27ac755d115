"""Mixed-precision training of the learned methods: what ``precision`` means per device, that
float32 is the plain loop bit for bit, that bfloat16 and float16 really run the forward pass
in low precision, and that a float16 run's gradient scaler survives a resume.

CUDA is not needed: the CPU's autocast runs the same code path (``auto`` picks float32 there,
so these tests name the precision).
"""

import os
import signal

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the learned methods need the 'learned' extra")

from mocapbench.errors import InputError, MocapbenchError
from mocapbench.methods import create_method
from mocapbench.methods import _gru_train as tr
from mocapbench.methods.conformance import toy_clip
from mocapbench.methods.gru import GRUMethod, from_checkpoint

TINY = GRUMethod.conformance_params()
TRAIN = [toy_clip(s, name=f"train{s}") for s in range(3)]
VAL = [toy_clip(10, name="val0")]
CPU = torch.device("cpu")


def tiny(name="gru-1x512", **params):
    return create_method(name, **{**TINY, "iterations": 20, **params})


def weights(method):
    return {k: v.clone() for k, v in method.net_.state_dict().items()}


def same(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_what_each_precision_means_on_the_cpu():
    assert tr.resolve_precision("auto", CPU) == "fp32"  # mixed precision is a GPU default only
    assert [tr.resolve_precision(p, CPU) for p in ("fp32", "bf16", "fp16")] == ["fp32", "bf16", "fp16"]
    with pytest.raises(MocapbenchError, match="unknown precision 'fp8'"):
        tr.resolve_precision("fp8", CPU)
    with pytest.raises(InputError, match="precision"):
        tiny(precision="half").fit(TRAIN, VAL)


def test_autocast_runs_the_layers_in_the_asked_dtype_and_float32_not_at_all():
    layer, x = torch.nn.Linear(3, 2), torch.ones(4, 3)
    for name, dtype in (("bf16", torch.bfloat16), ("fp16", torch.float16), ("fp32", torch.float32)):
        amp = tr.MixedPrecision(name, CPU)
        with amp.autocast():
            assert layer(x).dtype == dtype
        assert amp.scaler.is_enabled() == (name == "fp16")  # only float16 needs loss scaling
        assert (amp.state() is None) == (name != "fp16")


def test_float32_is_the_plain_loop_bit_for_bit():
    auto = tiny().fit(TRAIN, VAL, seed=3)
    fp32 = tiny(precision="fp32").fit(TRAIN, VAL, seed=3)
    assert same(weights(auto), weights(fp32))
    assert auto.meta_["precision"] == "fp32" and auto.training_info()["precision"] == "fp32"
    # "auto" is the default and enters no hash: checkpoints trained before the parameter keep theirs
    default, bf16 = tiny().identity(TRAIN, VAL), tiny(precision="bf16").identity(TRAIN, VAL)
    assert "precision" not in default["training"] and bf16["training"]["precision"] == "bf16"
    assert default["config_hash"] != bf16["config_hash"]


@pytest.mark.parametrize("name", ["gru-1x512", "smoothnet-8", "hybrid-causal"])
@pytest.mark.parametrize("precision", ["bf16", "fp16"])
def test_mixed_precision_trains_float32_weights_that_differ_from_the_float32_run(name, precision):
    base = tiny(name, precision="fp32").fit(TRAIN, VAL, seed=2)
    mixed = tiny(name, precision=precision).fit(TRAIN, VAL, seed=2)
    w = weights(mixed)
    assert all(v.dtype == torch.float32 for v in w.values() if v.is_floating_point())
    assert not same(w, weights(base))  # the forward pass really ran in low precision
    losses = [h["val_loss"] for h in mixed.meta_["training"]["history"]]
    assert all(np.isfinite(losses))
    # bfloat16 keeps about 3 significant digits: the validation loss lands near float32's
    ref = [h["val_loss"] for h in base.meta_["training"]["history"]]
    np.testing.assert_allclose(losses, ref, rtol=0.1)
    info = mixed.training_info()
    assert info["precision"] == precision and f"{precision} mixed precision" in info["note"]


def test_a_float16_run_resumes_exactly_with_its_gradient_scaler(tmp_path):
    straight = tiny(precision="fp16").fit(TRAIN, VAL, seed=1)

    def interrupt(iteration):
        if iteration == 11:
            os.kill(os.getpid(), signal.SIGINT)

    out = tmp_path / "run.pt"
    with pytest.raises(KeyboardInterrupt):
        tiny(precision="fp16").train_model(TRAIN, VAL, seed=1, out=out, on_step=interrupt)
    saved = from_checkpoint(out).meta_
    assert saved["training"]["iterations_done"] == 11 and saved["scaler"]["scale"] > 0
    resumed = tiny(precision="fp16").train_model(TRAIN, VAL, seed=1, out=out, resume=True)
    assert same(weights(resumed), weights(straight))
    assert resumed.meta_["scaler"] == straight.meta_["scaler"]
