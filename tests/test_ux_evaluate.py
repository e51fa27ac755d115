"""``mocapbench evaluate`` prints a table with units and 95 % intervals; ``--json`` today's JSON."""

import io
import json

import numpy as np
import pytest

from mocapbench.cli import main
from mocapbench.cli._evaluation_view import _num, format_table, metric_rows, run_evaluation
from mocapbench.evaluation import evaluate
from mocapbench.metrics import metric_info
from mocapbench.tables import bootstrap_ci

ARGS = ["evaluate", "--method", "butterworth", "--dataset", "synthetic", "--noise", "jitter", "--limit", "3"]


@pytest.fixture(scope="module")
def reference():
    return evaluate("butterworth", "synthetic", noise="jitter", seeds=range(1), limit=3)


def test_json_is_the_evaluate_result(reference, capsys):
    assert main(ARGS + ["--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got == {"mean": reference["mean"], "clips": reference["clips"]}


def test_table_has_units_means_and_bootstrap_intervals(reference, capsys):
    assert main(ARGS) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("butterworth on synthetic (test split, 3 clips × 1 seed), noise jitter, offline, ")
    assert out[2].split() == ["metric", "unit", "better", "mean", "95%", "interval"]
    rows = {line.split()[0]: line for line in out[4:] if line and not line.startswith("Interval")}
    assert set(rows) == set(reference["mean"])
    clips = sorted(reference["clips"])
    for name, line in rows.items():
        cells = line.replace("→ ", "→").split()
        assert cells[1] == metric_info(name)["unit"]
        mean, lo, hi = bootstrap_ci(np.array([[reference["clips"][c][name] for c in clips]]))
        assert float(cells[3]) == pytest.approx(reference["mean"][name], rel=1e-3)
        assert mean == pytest.approx(reference["mean"][name])
        assert line.endswith(f"[{_num(lo)}, {_num(hi)}]")
        assert lo <= mean <= hi
    assert rows["mpjpe"].split()[1:3] == ["mm", "lower"]
    assert rows["grad_ratio"].split()[2:4] == ["→", "1"]
    assert _num(0.012345678) == "0.01235" and _num(1.5e-4) == "1.500e-04" and _num(0.0) == "0"


def test_metric_rows_intervals_are_the_tables_bootstrap(reference):
    rows = {r[0]: r for r in metric_rows(reference)}
    clips = sorted(reference["clips"])
    values = np.array([[reference["clips"][c]["mse"] for c in clips]])
    assert rows["mse"][3:] == bootstrap_ci(values)
    assert rows["mse"][1:3] == ("m^2", "lower")


def test_one_clip_has_no_interval():
    result = {"method": "m", "dataset": "d", "noise": "n", "seeds": [0], "causal": True, "fps": None,
              "mean": {"mpjpe": 2.0}, "clips": {"a": {"mpjpe": 2.0}}}
    text = format_table(result)
    assert "(test split, 1 clip × 1 seed), noise n, causal" in text
    assert text.splitlines()[4].split() == ["mpjpe", "mm", "lower", "2", "-", "(one", "clip)"]


def test_progress_goes_to_stderr_and_does_not_change_the_result(reference):
    err = io.StringIO()
    got = run_evaluation("butterworth", "synthetic", noise="jitter", seeds=range(1), params={}, limit=3,
                         progress=True, stream=err)
    assert got["clips"] == reference["clips"] and got["causal"] == reference["causal"]
    text = err.getvalue()
    assert "fitting butterworth on synthetic" in text and "| 0/3 [" in text
    quiet = io.StringIO()
    run_evaluation("identity", "synthetic", noise="jitter", seeds=range(1), params={}, limit=1, stream=quiet)
    assert quiet.getvalue() == ""  # not a terminal: no bar


def test_units_need_a_folder(capsys):
    assert main(ARGS + ["--units", "cm"]) == 2
    assert "--units applies to a folder of BVH files; 'synthetic' is not one" in capsys.readouterr().err
