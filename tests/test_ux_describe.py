"""``mocapbench describe NAME`` and ``list -v``: what an entry is, from its own code."""

import inspect
import json

import pytest

from mocapbench import describe as d
from mocapbench.cli import main
from mocapbench.methods import Method, register_method
from mocapbench.methods.base import METHODS


def _out(capsys, argv):
    assert main(argv) == 0
    return capsys.readouterr().out


class _Probe(Method):
    """A probe filter for the describe tests (Doe et al., Journal of Probes 2019).

    ``width`` (seconds) sets the window; ``gain`` (metres) the offset. See
    https://example.org/probe for more.
    """

    causal = True
    search_space = {"gain": (0.1, 0.2)}
    param_defaults = {"gain": 0.15}

    def __init__(self, width: float = 0.5, gain=None, mode: str = "a"):
        self.width, self.gain, self.mode = width, gain, mode

    def denoise(self, noisy, mask, skeleton, fps):
        return noisy


@pytest.fixture()
def probe():
    register_method("test-probe", mode="b")(_Probe)
    yield "test-probe"
    METHODS._items.pop("test-probe")


def test_describe_a_method_page(probe, capsys):
    text = _out(capsys, ["describe", probe])
    lines = text.splitlines()
    assert lines[0] == "test-probe  (method, causal: uses no future frames)"
    assert lines[2] == "A probe filter for the describe tests (Doe et al., Journal of Probes 2019)."
    assert "  width  = 0.5  [float, seconds]" in lines
    assert "  gain   = None  [metres]  tuned over [0.1, 0.2], else 0.15" in lines
    assert "  mode   = 'b'  [str]" in lines  # the registration's binding, not the class default
    refs = lines[lines.index("references:") + 1:]
    assert refs[:2] == ["  - Doe et al., Journal of Probes 2019", "  - https://example.org/probe"]
    assert f"source: {__name__}._Probe" in lines


def test_describe_json_has_the_same_facts(probe, capsys):
    info = json.loads(_out(capsys, ["describe", probe, "--json"]))
    assert info["kind"] == "method" and info["causal"] is True and info["needs_fit"] is False
    by_name = {p["name"]: p for p in info["parameters"]}
    assert by_name["gain"] == {"name": "gain", "default": None, "required": False, "type": "",
                               "unit": "metres", "search": [0.1, 0.2], "untuned": 0.15}
    assert by_name["mode"]["default"] == "b"


@pytest.mark.parametrize("name", ["butterworth", "kalman", "ik", "one-euro", "savgol"])
def test_every_parameter_of_a_builtin_is_described(name, capsys):
    info = json.loads(_out(capsys, ["describe", name, "--json"]))
    factory = METHODS.get(name)
    cls = getattr(factory, "func", factory)
    expected = [p for p in inspect.signature(cls.__init__).parameters if p != "self"]
    assert [p["name"] for p in info["parameters"]] == expected
    assert info["causal"] == METHODS.meta(name)["causal"]
    assert info["summary"] == d.summary(cls.__doc__)


def test_describe_metric_noise_and_dataset(capsys):
    text = _out(capsys, ["describe", "mpjpe"])
    assert text.startswith("mpjpe  (metric)\n") and "unit: mm; lower is better" in text
    text = _out(capsys, ["describe", "paper"])
    assert text.startswith("paper  (noise model)\n") and "  std            = 0.1  [float]" in text
    assert "units: metres and seconds (never frames)" in text
    text = _out(capsys, ["describe", "synthetic"])
    assert text.startswith("synthetic  (data set)\n") and "  n_clips  = 24  [int]" in text


def test_describe_a_chain_describes_each_stage(capsys):
    text = _out(capsys, ["describe", "kalman+ik"])
    assert text.startswith("kalman+ik: a chain")
    assert "\nkalman  (method, offline: uses the whole clip)\n" in text and "\nik  (method, offline" in text


def test_describe_full_prints_the_docstring(capsys):
    from mocapbench.methods.filters import SavitzkyGolay

    text = _out(capsys, ["describe", "savgol", "--full"])
    assert "documentation:" in text
    first = inspect.getdoc(SavitzkyGolay).splitlines()[0]
    assert "  " + first in text.splitlines()


def test_describe_wrong_kind_suggests(capsys):
    assert main(["describe", "mse", "--kind", "methods"]) == 2
    assert "unknown method 'mse'" in capsys.readouterr().err


def test_references_and_one_line():
    doc = "Fast filter (Casiez et al., CHI 2012). Second sentence.\n\nMore (Kalman 1960), (see eq. 4)."
    assert d.references(doc) == ["Casiez et al., CHI 2012"]
    assert d.references("as in Zeng et al. (ECCV 2022) and https://x.org/a.") == \
        ["Zeng et al. (ECCV 2022)", "https://x.org/a."]
    assert d.one_line(doc) == "Fast filter (Casiez et al., CHI 2012)."
    assert d.one_line("x" * 200, width=20) == "x" * 19 + "…"
    assert d.param_unit("``cutoff`` (Hz; None: tuned)", "cutoff") == "Hz"
    assert d.param_unit("``cutoff`` (the knob)", "cutoff") is None


@pytest.mark.parametrize("kind", ["methods", "metrics", "noise", "datasets"])
def test_list_verbose_gives_one_described_line_per_entry(kind, capsys):
    plain = _out(capsys, ["list", kind]).splitlines()
    verbose = _out(capsys, ["list", kind, "-v"]).splitlines()
    assert len(verbose) == len(plain)
    for name, line in zip(plain, verbose):
        assert line.startswith(name)
        if "(needs the" in line:  # a method whose optional extra is not installed
            continue
        assert line.endswith(d.one_liner(kind, name)) and len(d.one_liner(kind, name)) > 5
    if kind == "methods":
        assert any("[causal]" in v for v in verbose) and any("[offline]" in v for v in verbose)
    if kind == "metrics":
        assert any("[mm]" in v for v in verbose)


def test_list_no_match_suggests(capsys):
    assert main(["list", "methods", "kalmn"]) == 1
    assert "did you mean kalman" in capsys.readouterr().err


def test_describe_a_scenario_lists_its_severity_levels(capsys):
    from mocapbench.cli import main
    from mocapbench.noise.severity import SEVERITIES

    assert main(["describe", "gaps"]) == 0
    out = capsys.readouterr().out
    assert "severities (use as gaps@LEVEL; gaps@0 is clean input):" in out
    for level, params in enumerate(SEVERITIES["gaps"], start=1):
        assert f"  {level}: " + ", ".join(f"{k}={v}" for k, v in params.items()) in out
