"""The fair protocol: blind vs oracle planning, the headline score, severities, the config
schema, registry metadata and conformance over the whole registry."""

from __future__ import annotations

import importlib.util
import os
import sys

import numpy as np
import pytest

from mocapbench import leaderboard
from mocapbench.cli import main
from mocapbench.errors import InputError, MocapbenchError
from mocapbench.headline import corruption_errors, headline
from mocapbench.leaderboard import Config
from mocapbench.methods import METHODS, Method, register_method
from mocapbench.methods.conformance import CHECKS, check_method, parametrize_with_checks
from mocapbench.noise import corrupt, create_noise
from mocapbench.noise.severity import SEVERITIES, TrainingMix, conditions, parse
from mocapbench.results import Record

SMALL = {"synthetic": {"n_clips": 6, "seconds": 2.0}}


# -- severities -------------------------------------------------------------------------------
def test_severity_specs():
    assert parse("gaps@3") == ("gaps", 3) and parse("paper") == ("paper", None) and parse("swap@0") == ("swap", 0)
    for bad in ("gaps@6", "paper@2", "gaps@x", "gaps@٣"):
        with pytest.raises(InputError):
            parse(bad)
    m = create_noise("gaps@4")
    assert (m.rate, m.median) == (SEVERITIES["gaps"][3]["rate"], SEVERITIES["gaps"][3]["median"])
    assert type(create_noise("jitter@0")).__name__ == "Clean"
    assert conditions(["gaps"], [1, 5]) == ["gaps@1", "gaps@5"]


def test_levels_grow_in_severity_on_synthetic_data():
    from mocapbench.evaluation import get_dataset
    from mocapbench.metrics import mpjpe

    clips = get_dataset("synthetic", {"n_clips": 6, "seconds": 30.0}).clips("train")
    for scenario in SEVERITIES:
        errs = []
        for level in range(1, 6):
            vals = []
            for c in clips:
                for seed in range(2):
                    s = corrupt(c, f"{scenario}@{level}", seed)
                    vals.append(mpjpe(s.clean, np.where(s.mask[..., None], s.noisy, 0.0), c.skeleton.root))
            errs.append(np.mean(vals))
        assert all(b > a for a, b in zip(errs, errs[1:])), (scenario, errs)


@pytest.mark.data
def test_level_three_corrupts_at_least_ten_millimetres_on_real_data():
    """The calibration the severity docstring states, on bandai-namco-1's test split."""
    if not os.environ.get("MOCAPBENCH_DATA"):
        pytest.skip("MOCAPBENCH_DATA is not set: the real data set is absent")
    from mocapbench.evaluation import get_dataset
    from mocapbench.metrics import mpjpe

    try:
        clips = get_dataset("bandai-namco-1").clips("test", limit=12)
    except MocapbenchError as exc:
        pytest.skip(f"bandai-namco-1 unavailable: {exc}")
    for scenario in SEVERITIES:
        vals = [mpjpe(s.clean, np.where(s.mask[..., None], s.noisy, 0.0), c.skeleton.root)
                for c in clips for s in [corrupt(c, f"{scenario}@3", 0)]]
        assert np.mean(vals) >= 10.0, (scenario, np.mean(vals))


def test_clean_and_train_mix():
    from mocapbench.evaluation import get_dataset

    clip = get_dataset("synthetic", SMALL["synthetic"]).clips("train")[0]
    s = corrupt(clip, "clean", 0)
    assert np.array_equal(s.noisy, clip.positions) and s.mask.all()
    # The mixture draws each window's condition; each window equals that condition's own batch call.
    windows = np.stack([clip.positions[i:i + 20] for i in range(0, 40, 5)])
    mix = TrainingMix(scenarios=("jitter", "gaps"), levels=(2, 4))
    out = mix.batch(windows, clip.skeleton, clip.fps, np.random.default_rng(3))
    assert out.noisy.shape == windows.shape
    drawn = set()
    for w, noisy, mask in zip(windows, out.noisy, out.mask):
        if not mask.all():
            drawn.add("gaps")
        elif not np.array_equal(noisy, w):
            drawn.add("jitter")
    assert drawn == {"jitter", "gaps"}  # eight windows, both scenarios drawn with this seed


# -- config schema ----------------------------------------------------------------------------------
@pytest.mark.parametrize("text, needle", [
    ('seeds = "5"', "key 'seeds'"),
    ('methods = "kalman"', "key 'methods'"),
    ("seeds = 0", "key 'seeds'"),
    ("seeds = 100000000000", "key 'seeds'"),
    ("limit = -1", "key 'limit'"),
    ('protocols = ["psychic"]', "key 'protocols"),
    ("levels = [7]", "key 'levels'"),
    ("[leaderboard.budget]\nrounds = 0", "key 'budget.rounds'"),
    ("surprise = 1", "key 'surprise': unknown key"),
])
def test_config_errors_name_the_key_and_file(tmp_path, text, needle):
    path = tmp_path / "bad.toml"
    path.write_text("[leaderboard]\n" + text + "\n")
    with pytest.raises(MocapbenchError) as err:
        Config.from_toml(path)
    assert needle in str(err.value) and str(path) in str(err.value)


def test_empty_config_and_stray_tables_are_refused(tmp_path):
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    with pytest.raises(MocapbenchError, match="empty"):
        Config.from_toml(empty)
    stray = tmp_path / "stray.toml"
    stray.write_text("[leaderboard]\nseeds = 1\n[leaderbord]\nseeds = 2\n")
    with pytest.raises(MocapbenchError, match="leaderbord"):
        Config.from_toml(stray)
    assert main(["leaderboard", "--config", str(empty), "--out", str(tmp_path / "o")]) == 2


# -- planning: blind and oracle ---------------------------------------------------------------------------
def test_blind_fits_once_on_the_training_noise_and_oracle_per_condition(tmp_path):
    cfg = Config(datasets=["synthetic"], noise=["paper"], scenarios=["gaps"], levels=[1, 3],
                 protocols=["blind", "oracle"], methods=["butterworth", "gru-1x512"], seeds=2,
                 dataset_options=SMALL)
    fits, cells = leaderboard.plan(cfg, str(tmp_path))
    by = {}
    for f in fits:
        by.setdefault(f["method"], set()).add(f["noise"])
    assert by["identity"] == {"train-mix", "paper", "gaps@1", "gaps@3"}
    assert by["butterworth"] == {"train-mix", "paper", "gaps@1", "gaps@3"}
    assert by["gru-1x512"] == {"train-mix"}  # a learned method is trained once, in both protocols
    blind = [c for c in cells if c["protocol"] == "blind"]
    assert {c["fit_noise"] for c in blind} == {"train-mix"}
    assert {c["noise"] for c in blind} == {"paper", "gaps@1", "gaps@3"}
    oracle = [c for c in cells if c["protocol"] == "oracle" and c["method"] == "butterworth"]
    assert all(c["fit_noise"] == c["noise"] for c in oracle)
    assert {c["label"] for c in cells} >= {"butterworth[cutoff=6.0]"}  # the fixed reference row


# -- the headline ----------------------------------------------------------------------------------------------
def _record(label, noise, value, causal=False, protocol="blind"):
    return Record(protocol=protocol, dataset="d", noise=noise, label=label, method=label.split("[")[0],
                  seed=0, causal=causal, metrics={"wmpjpe": value})


def test_mce_hand_worked():
    records = []
    ref = {"paper": 10.0, "gaps@1": 1.0, "gaps@2": 3.0, "clean": 0.0}
    mine = {"paper": 5.0, "gaps@1": 2.0, "gaps@2": 2.0, "clean": 0.5}
    for c, v in ref.items():
        records.append(_record("ref", c, v))
    for c, v in mine.items():
        records.append(_record("mine", c, v, causal=True))
    assert corruption_errors(mine, ref) == {"paper": 0.5, "gaps": 1.0}  # (2 + 2) / (1 + 3)
    rows = {r["label"]: r for r in headline(records, "wmpjpe", "ref", {"mine": True, "ref": False})}
    assert rows["mine"]["mce"] == pytest.approx(75.0)  # mean of 50 % and 100 %
    assert rows["ref"]["mce"] == pytest.approx(100.0)
    assert rows["mine"]["clean"] == 0.5 and rows["mine"]["causal"]


def _slide(noisy, mask, skeleton, fps):
    """Perfect on the pose, but the root slides 1 cm per frame (module level: the cache stores it by name)."""
    from mocapbench.methods.baselines import fill_linear

    out = fill_linear(np.asarray(noisy, dtype=float), np.asarray(mask, bool))
    out[1:, skeleton.root, 0] += 0.01
    return out


def test_a_sliding_root_ranks_last_in_the_headline(tmp_path):
    register_method("test-slide")(_slide)
    try:
        cfg = Config(datasets=["synthetic"], noise=["paper"], scenarios=["gaps"], levels=[2],
                     methods=["linear-fill", "test-slide"], seeds=1, dataset_options=SMALL)
        res = leaderboard.run(cfg, str(tmp_path / "c"), executor="serial", progress=False)
    finally:
        METHODS._items.pop("test-slide")
    rows = [h for h in headline(res.records, "wmpjpe", cfg.reference_label(),
                                {r.label: r.causal for r in res.records}) if not h["causal"]]
    assert max(rows, key=lambda r: r["mce"])["label"] == "test-slide"
    slide = [r for r in res.records if r.label == "test-slide" and r.noise == "gaps@2"][0]
    fill = [r for r in res.records if r.label == "linear-fill" and r.noise == "gaps@2"][0]
    assert slide.metrics["mpjpe"] == pytest.approx(fill.metrics["mpjpe"])  # blind to the slide
    assert slide.metrics["drift_final"] > 100 * max(fill.metrics["drift_final"], 1.0)


# -- registry metadata and conformance over the registry ----------------------------------------------
class Directional(Method):
    def __init__(self, bidirectional=False):
        self.bidirectional = bidirectional

    @property
    def causal(self):  # a property: bool() of it on the class would always be True
        return not self.bidirectional

    def denoise(self, noisy, mask, skeleton, fps):
        return np.where(mask[..., None], noisy, 0.0)


def test_metadata_comes_from_the_configured_instance():
    register_method("test-uni")(Directional)
    register_method("test-bi", bidirectional=True)(Directional)
    try:
        assert METHODS.meta("test-uni")["causal"] is True
        assert METHODS.meta("test-bi")["causal"] is False
        with pytest.raises(TypeError, match="causal"):
            register_method("test-liar", causal=True, bidirectional=True)(Directional)
    finally:
        for n in ("test-uni", "test-bi", "test-liar"):
            METHODS._items.pop(n, None)
    assert METHODS.meta("bigru-2x512")["causal"] is False and METHODS.meta("gru-1x512")["trainable"] is True


PLUGIN = '''
import numpy as np
from mocapbench.methods import Method, register_method

@register_method("test-plugin-mean")
class PluginMean(Method):
    causal = True
    search_space = {"weight": (0.5, 1.0)}
    param_defaults = {"weight": 1.0}

    def __init__(self, weight=None):
        self.weight = weight

    def denoise(self, noisy, mask, skeleton, fps):
        return self.resolved("weight") * np.where(mask[..., None], noisy, 0.0)

@register_method("test-plugin-broken")
class Broken(PluginMean):
    search_space = {"wieght": (1.0,)}
'''


def test_a_method_in_a_file_no_list_names_gets_every_check(tmp_path):
    path = tmp_path / "my_methods_plugin.py"
    path.write_text(PLUGIN)
    spec = importlib.util.spec_from_file_location("my_methods_plugin", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["my_methods_plugin"] = module
    try:
        spec.loader.exec_module(module)
        mark = parametrize_with_checks()  # over the registry: the new file's methods are in it
        cases = mark.args[1]
        names = {m for m, _ in cases}
        assert {"test-plugin-mean", "test-plugin-broken", "kalman", "gru-1x512"} <= names
        assert sum(1 for m, _ in cases if m == "test-plugin-mean") == len(CHECKS)
        assert check_method("test-plugin-mean") == []  # causal, so every check applies
        with pytest.raises(AssertionError, match="check_search_space.*wieght"):
            check_method("test-plugin-broken")
    finally:
        for n in ("test-plugin-mean", "test-plugin-broken"):
            METHODS._items.pop(n, None)
        sys.modules.pop("my_methods_plugin", None)


def test_cross_noise_cells_score_every_fit_noise_on_every_oracle_condition(tmp_path):
    cfg = Config(datasets=["synthetic"], noise=["paper", "jitter@2"], protocols=["blind", "oracle"],
                 oracle_noise=["paper", "jitter@2"], cross_methods=["butterworth"], methods=["butterworth"],
                 seeds=1, dataset_options=SMALL)
    fits, cells = leaderboard.plan(cfg, str(tmp_path))
    cross = [c for c in cells if c["protocol"] == "cross"]
    assert {(c["fit_noise"], c["noise"]) for c in cross} == {
        (f, t) for f in ("train-mix", "paper", "jitter@2") for t in ("paper", "jitter@2")}
    # The cross cells reuse the blind and oracle fits: no fit of their own.
    assert {c["fit_key"] for c in cross} <= {c["fit_key"] for c in cells if c["protocol"] != "cross"}
    with pytest.raises(MocapbenchError, match="cross_methods"):
        leaderboard.plan(Config(datasets=["synthetic"], cross_methods=["nope"], methods=["linear-fill"],
                                dataset_options=SMALL), str(tmp_path))
