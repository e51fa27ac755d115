import os
from dataclasses import replace

import numpy as np
import pytest

from mocapbench import gate, leaderboard, tables
from mocapbench.cli import main
from mocapbench.leaderboard import Config
from mocapbench.results import SCHEMA, dumps, load_results

REF = "butterworth[cutoff=6.0]"  # the headline's fixed reference row, added to every run

SMALL = {"synthetic": {"n_clips": 6, "seconds": 2.0}}


def _half(noisy, mask, skeleton, fps):
    """A method registered only by one test (module level, so the cache can pickle it)."""
    return np.where(mask[..., None], noisy, 0.0) * 0.5


def small_config(**kw):
    base = dict(datasets=["synthetic"], noise=["paper"], methods=["linear-fill"], seeds=2,
                dataset_options=SMALL)
    base.update(kw)
    return Config(**base)


def test_bootstrap_known_answers():
    assert tables.bootstrap_ci(np.full((3, 4), 2.5)) == (2.5, 2.5, 2.5)
    mean, lo, hi = tables.bootstrap_ci(np.array([[0.0, 1.0]]))
    assert mean == 0.5 and lo == 0.0 and hi == 1.0  # resampling two clips: means 0, 0.5 or 1
    rng = np.random.default_rng(0)
    values = rng.normal(10.0, 1.0, size=(5, 200))
    mean, lo, hi = tables.bootstrap_ci(values)
    # the standard error of a mean of 1000 unit-variance values is ~0.032: a 95% half-width ~0.06
    assert lo < mean < hi and 0.03 < (hi - lo) / 2 < 0.12


def _bootstrap_by_gather(values, n_boot=tables.N_BOOT, level=tables.LEVEL, seed=0):
    """The definition: every resample's drawn (seed, clip) pairs gathered and averaged."""
    rng = np.random.default_rng(seed)
    s, c = values.shape
    si, ci = rng.integers(0, s, size=(n_boot, s)), rng.integers(0, c, size=(n_boot, c))
    means = values[si[:, :, None], ci[:, None, :]].mean(axis=(1, 2))
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return values.mean(), lo, hi


@pytest.mark.parametrize("shape", [(3, 35), (1, 7), (5, 200), (2, 1)])
def test_bootstrap_by_draw_counts_is_the_gathered_mean(shape):
    values = np.random.default_rng(sum(shape)).lognormal(0.0, 2.0, size=shape)
    np.testing.assert_allclose(tables.bootstrap_ci(values), _bootstrap_by_gather(values), rtol=1e-13, atol=0)
    if shape[1] > 1:
        assert tables.bootstrap_ci(values, seed=3) != tables.bootstrap_ci(values)  # the seed draws anew


def test_bootstrap_with_a_nan_reads_only_the_drawn_pairs():
    values = np.random.default_rng(1).normal(size=(3, 40))
    values[0, 5] = np.nan  # 0 draws x NaN would be NaN in the products
    np.testing.assert_equal(tables.bootstrap_ci(values), _bootstrap_by_gather(values))
    values = np.array([[1.0, np.nan]])  # clip 1 missed by a quarter of the resamples
    np.testing.assert_equal(tables.bootstrap_ci(values, n_boot=8), _bootstrap_by_gather(values, n_boot=8))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("lb")


@pytest.fixture(scope="module")
def first_run(run_dir):
    return leaderboard.run(small_config(), str(run_dir / "cache"), executor="serial", progress=False)


def test_results_schema(first_run):
    assert first_run.header.schema == SCHEMA and first_run.header.run["cells"] == 6
    recs = first_run.records
    assert {(r.label, r.seed) for r in recs} == {(m, s) for m in ("identity", "linear-fill", REF) for s in (0, 1)}
    for r in recs:
        assert list(r.to_dict()) == ["protocol", "method", "label", "params", "dataset", "train_dataset", "noise",
                                     "scenario", "severity", "fit_noise", "seed", "causal", "fps", "frames",
                                     "fit_seconds", "fit_key", "tuned", "metrics", "clips"]
        assert (r.scenario, r.severity) == ("paper", None) and r.frames > 0 and r.fit_seconds >= 0
        assert {"mse", "ble", "grad"} <= set(r.metrics)
        # the record's mean is the mean over its clips, each counting once
        assert r.metrics["mse"] == pytest.approx(np.mean([c["mse"] for c in r.clips.values()]))
    ident = {r.seed: r for r in recs if r.method == "identity"}
    fill = {r.seed: r for r in recs if r.method == "linear-fill"}
    assert ident[0].causal and not fill[0].causal
    assert fill[0].metrics["mse"] < ident[0].metrics["mse"]  # filling zeros beats leaving them
    ref = [r for r in recs if r.label == REF][0]
    assert ref.params == {"cutoff": 6.0} and ref.tuned == {}  # the reference is never tuned
    assert {r.protocol for r in recs} == {"blind"} and {r.fit_noise for r in recs} == {"train-mix"}
    # The frames/s column comes from a timing pass of its own, one row at a time.
    timing = first_run.header.timing
    timed = timing["rows"]["synthetic"]
    assert set(timed) == {"identity", "linear-fill", REF} and all(v > 0 for v in timed.values())
    assert "median of 3 passes after a warm-up" in timing["how"]
    assert timing["how"] in tables.markdown(first_run)
    if os.path.exists("/proc/stat"):  # how busy the machine was is part of the figure's description
        load = timing["load"]
        assert load["cpus"] == os.cpu_count() and 0 <= load["others_busy"] <= load["cpus"] + 0.5
        assert f"other processes kept {load['others_busy']:.2f} of the {load['cpus']} CPUs busy" in timing["how"]


@pytest.mark.parametrize("busy, own, others", [(30.0, 10.0, 2.0), (12.0, 10.0, 0.2), (3.0, 10.0, 0.0)])
def test_the_timing_pass_counts_other_processes_cpu_not_its_own(monkeypatch, busy, own, others):
    """Over a 10 s pass the machine's busy CPU time (/proc/stat) grew by ``busy`` seconds and
    the pass's own by ``own``: the rest, per second, is what other processes used (never
    below zero: the two clocks tick differently)."""
    busy_at = iter([100.0, 100.0 + busy])
    own_at = iter([5.0, 5.0 + own])
    clock = iter([0.0, 10.0])
    monkeypatch.setattr(leaderboard, "_busy_seconds", lambda: next(busy_at))
    monkeypatch.setattr(leaderboard, "_own_seconds", lambda: next(own_at))
    monkeypatch.setattr(leaderboard.time, "perf_counter", lambda: next(clock))
    out = leaderboard.timing_pass(Config(datasets=["synthetic"], methods=["identity"]), [], cache=None)
    assert out["load"]["others_busy"] == pytest.approx(others)
    assert f"other processes kept {others:.2f} of the" in out["how"]


def test_results_round_trip_as_json_lines(first_run, tmp_path):
    path = tmp_path / "results.jsonl"
    path.write_text(dumps(first_run))
    lines = path.read_text().splitlines()
    assert len(lines) == 1 + len(first_run.records)  # a header, then one record per line
    back = load_results(path)
    assert back == first_run
    assert dumps(back) == path.read_text()


def test_second_run_comes_from_cache_and_new_method_runs_alone(first_run, run_dir):
    again = leaderboard.run(small_config(), str(run_dir / "cache"), executor="serial", progress=False)
    assert again.header.run["cells_run"] == 0 and again.header.run["fits_run"] == 0
    assert again.records == first_run.records
    from mocapbench.methods import METHODS, register_method

    register_method("test-hold", causal=True)(_half)
    try:
        more = leaderboard.run(small_config(methods=["linear-fill", "test-hold"]), str(run_dir / "cache"),
                               executor="serial", progress=False)
    finally:
        METHODS._items.pop("test-hold")
    assert more.header.run["fits_run"] == 1 and more.header.run["cells_run"] == 2


def test_interrupted_run_resumes_from_cache(first_run, run_dir):
    _, cells = leaderboard.plan(small_config(), str(run_dir / "cache"))
    (run_dir / "cache" / "cells" / f"{cells[-1]['key']}.json").unlink()  # as if stopped before it
    again = leaderboard.run(small_config(), str(run_dir / "cache"), executor="serial", progress=False)
    assert again.header.run["cells_run"] == 1


def test_dask_local_cluster_gives_the_same_numbers(first_run, tmp_path):
    pytest.importorskip("dask.distributed")
    out = leaderboard.run(small_config(), str(tmp_path / "cache"), executor="dask", workers=1, progress=False)
    by_key = lambda res: {(r.label, r.seed): r.metrics for r in res.records}  # noqa: E731
    assert by_key(out) == by_key(first_run)


def test_markdown_table(first_run):
    md = tables.markdown(first_run, command="mocapbench leaderboard --quick")
    assert "Regenerate with: `mocapbench leaderboard --quick`" in md
    assert md.index("## Headline: the blind protocol") < md.index("## Every condition")
    head = [l for l in md.split("## Every condition")[0].splitlines() if l.startswith("| ")]
    assert head[0] == "| rank | method | mCE % ↓ | paper % | clean (mm) ↓ |"
    assert any(l.startswith(f"| 1 | {REF} (reference) | ") and "| 100.0 |" in l for l in head)
    assert any(l.startswith("| - | identity (noisy input) | ") for l in head)  # shown, not ranked
    md = md.split("## Every condition")[1]
    lines = [l for l in md.splitlines() if l.startswith("| ")]
    assert lines[0].startswith("| method | kind | wmpjpe ↓ (mm) | mpjpe ↓ (mm) | drift_max ↓ (mm) | mse ↓ (m^2)")
    assert lines[1].startswith("| identity (noisy input) | causal |")  # the baseline row first
    assert lines[2].startswith("| *offline: the whole clip* |")  # then causal and offline sections
    cells = {l.split(" | ")[0][2:]: l.split(" | ")[5] for l in lines[2:] if "±" in l}  # method -> mse cell
    bold = [m for m, c in cells.items() if c.startswith("**")]
    means = {m: float(c.strip("*").split(" ±")[0]) for m, c in cells.items()}
    assert bold == [min(means, key=means.get)]  # the best mse, and only it, in bold
    assert "±" in lines[3]


def _worsen(results, method, metric, factor):
    def worse(r):
        return replace(r, metrics={**r.metrics, metric: r.metrics[metric] * factor}) if r.label == method else r

    return replace(results, records=[worse(r) for r in results.records])


def test_gate_passes_on_itself_and_fails_on_a_planted_regression(first_run):
    rows, failed = gate.compare(first_run, first_run, rtol=1e-9)
    assert not failed and all(r[-1] == "same" for r in rows)
    rows, failed = gate.compare(_worsen(first_run, "linear-fill", "mse", 1.10), first_run, rtol=0.05)
    assert failed
    key = ("blind", "synthetic", "paper", "linear-fill")
    assert [r for r in rows if r[-1] == "worse"] == [
        (*key, "mse", pytest.approx(gate.means(first_run)[key]["mse"]),
         pytest.approx(1.1 * gate.means(first_run)[key]["mse"]), "worse")]
    # a 3% move is inside a 5% tolerance; an improvement passes one-sided, fails two-sided
    assert not gate.compare(_worsen(first_run, "linear-fill", "mse", 1.03), first_run, rtol=0.05)[1]
    assert not gate.compare(_worsen(first_run, "linear-fill", "mse", 0.5), first_run, rtol=0.05)[1]
    assert gate.compare(_worsen(first_run, "linear-fill", "mse", 0.5), first_run, rtol=0.05, two_sided=True)[1]


def test_gate_grad_ratio_is_judged_by_distance_from_one():
    assert gate._judge("grad_ratio", 1.2, 0.9, 0.05, 0.0) == "better"
    assert gate._judge("grad_ratio", 0.9, 1.3, 0.05, 0.0) == "worse"
    assert gate._judge("lag", -2.0, 1.0, 0.05, 0.0) == "better"  # closest to zero


def test_gate_fails_on_missing_method_or_metric(first_run):
    no_method = replace(first_run, records=[r for r in first_run.records if r.method != "linear-fill"])
    rows, failed = gate.compare(no_method, first_run)
    assert failed and ("blind", "synthetic", "paper", "linear-fill", "*", None, None, "missing method") in rows
    no_metric = replace(first_run, records=[replace(r, metrics={m: v for m, v in r.metrics.items() if m != "ble"})
                                            for r in first_run.records])
    rows, failed = gate.compare(no_metric, first_run)
    assert failed and ("blind", "synthetic", "paper", "linear-fill", "ble", pytest.approx(
        gate.means(first_run)[("blind", "synthetic", "paper", "linear-fill")]["ble"]), None, "missing metric") in rows


def test_check_cli_exit_codes_and_update(first_run, tmp_path, capsys):
    res, base = tmp_path / "results.jsonl", tmp_path / "baseline.jsonl"
    res.write_text(dumps(first_run))
    assert main(["check", str(res), "--baseline", str(base), "--update"]) == 0
    assert main(["check", str(res), "--baseline", str(base), "--rtol", "1e-9"]) == 0
    res.write_text(dumps(_worsen(first_run, "identity", "grad", 1.5)))
    assert main(["check", str(res), "--baseline", str(base)]) == 1
    out = capsys.readouterr().out
    assert "blind | synthetic | paper | identity | grad" in out and "+50.00%" in out and "FAIL" in out


def test_leaderboard_cli_writes_and_refuses_to_overwrite(tmp_path, monkeypatch, capsys):
    cfg = tmp_path / "lb.toml"
    cfg.write_text('[leaderboard]\ndatasets = ["synthetic"]\nmethods = ["linear-fill"]\nseeds = 1\n'
                   '[leaderboard.dataset_options.synthetic]\nn_clips = 6\nseconds = 2.0\n')
    out = tmp_path / "out"
    args = ["leaderboard", "--config", str(cfg), "--out", str(out), "--cache", str(tmp_path / "c"),
            "--executor", "serial", "--no-progress"]
    assert main(args) == 0
    for name in ("results.jsonl", "leaderboard.md", "plots/bars_synthetic_paper.png"):
        assert (out / name).stat().st_size > 0
    assert any(p.name.startswith("skeletons_") for p in (out / "plots").iterdir())
    md = (out / "leaderboard.md").read_text()
    assert "linear-fill" in md and "![plots/bars_synthetic_paper.png]" in md
    assert main(args) == 2  # results exist: refused without --force
    assert "pass --force" in capsys.readouterr().err
    assert main(args + ["--force"]) == 0


def test_checkpoint_option_sets_the_method_parameter():
    from mocapbench.cli import build_parser
    from mocapbench.cli.leaderboard import _config

    args = build_parser().parse_args(["leaderboard", "--quick", "--checkpoint", "gru-1x512=model.pt"])
    cfg = _config(args)
    assert cfg.params["gru-1x512"] == {"checkpoint": "model.pt"} and "gru-1x512" in cfg.methods
    bad = build_parser().parse_args(["leaderboard", "--checkpoint", "model.pt"])
    with pytest.raises(Exception, match="METHOD=CKPT"):
        _config(bad)


def test_bad_config_is_a_clear_error(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[leaderboard]\nmethod = ["x"]\n')
    assert main(["leaderboard", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert "key 'method': unknown key" in capsys.readouterr().err


def test_two_runs_on_one_output_folder_do_not_interleave(tmp_path, capsys):
    from mocapbench.io import folder_lock

    out = tmp_path / "out"
    with folder_lock(out):  # as if another run were writing there
        code = main(["leaderboard", "--quick", "--out", str(out), "--cache", str(tmp_path / "c"), "--no-progress"])
    assert code == 2 and "in use by another mocapbench run" in capsys.readouterr().err
    assert not (out / "results.jsonl").exists()


def test_an_existing_markdown_is_refused_before_any_work(tmp_path, capsys):
    md = tmp_path / "board.md"
    md.write_text("mine")
    code = main(["leaderboard", "--quick", "--out", str(tmp_path / "o"), "--markdown", str(md),
                 "--cache", str(tmp_path / "c"), "--no-progress"])
    assert code == 2 and f"{md} exists" in capsys.readouterr().err
    assert md.read_text() == "mine" and not (tmp_path / "c").exists()  # nothing was computed


def test_without_out_a_rerun_writes_a_fresh_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    cfg = tmp_path / "lb.toml"
    cfg.write_text('[leaderboard]\ndatasets = ["synthetic"]\nmethods = ["linear-fill"]\nseeds = 1\n'
                   '[leaderboard.dataset_options.synthetic]\nn_clips = 6\nseconds = 2.0\n')
    args = ["leaderboard", "--config", str(cfg), "--cache", str(tmp_path / "c"), "--executor", "serial",
            "--no-progress", "--no-plots"]
    assert main(args) == 0 and main(args) == 0
    assert (tmp_path / "mocapbench-results" / "results.jsonl").exists()
    assert (tmp_path / "mocapbench-results-2" / "results.jsonl").exists()
    out = capsys.readouterr().out
    assert "mocapbench-results-2/results.jsonl" in out and "mCE" in out  # the headline is printed


def test_condition_of_names_scenario_and_severity():
    assert leaderboard.condition_of("gaps@3") == ("gaps", 3)
    assert leaderboard.condition_of("mixed@0") == ("clean", 0)
    assert leaderboard.condition_of("clean") == ("clean", 0)
    assert leaderboard.condition_of("paper") == ("paper", None)


def test_a_cell_score_reports_its_throughput():
    from mocapbench.evaluation import CellScore

    assert CellScore(clips={}, frames=300, seconds=1.5).fps == 200.0
    assert CellScore(clips={}, frames=300, seconds=0.0).fps == float("inf")


def test_render_draws_an_earlier_runs_table_and_figures_without_computing(tmp_path, capsys):
    cfg = tmp_path / "lb.toml"
    cfg.write_text('[leaderboard]\ndatasets = ["synthetic"]\nmethods = ["linear-fill", "butterworth"]\nseeds = 1\n'
                   'scenarios = ["gaps"]\nlevels = [1, 2]\n'
                   '[leaderboard.dataset_options.synthetic]\nn_clips = 6\nseconds = 2.0\n')
    run = ["leaderboard", "--config", str(cfg), "--cache", str(tmp_path / "c"), "--executor", "serial",
           "--no-progress", "--out", str(tmp_path / "run")]
    assert main(run) == 0
    results = tmp_path / "run" / "results.jsonl"
    before = results.read_bytes()
    board = (tmp_path / "run" / "leaderboard.md").read_text()
    # another cache: nothing may be computed (figures 8 and 9 then draw the input alone)
    render = ["leaderboard", "--config", str(cfg), "--cache", str(tmp_path / "empty"), "--no-progress",
              "--out", str(tmp_path / "again"), "--render", str(results)]
    capsys.readouterr()
    assert main(render) == 0
    assert "(0 computed" in capsys.readouterr().out
    again = (tmp_path / "again" / "leaderboard.md").read_text()
    assert again.replace("again/", "run/") == board  # the same table, naming the run's own command
    assert sorted(p.name for p in (tmp_path / "again" / "plots").iterdir()) == \
        sorted(p.name for p in (tmp_path / "run" / "plots").iterdir())
    # drawn here (the serial run) and by worker processes (the render): the same figures
    for name in ("bars_synthetic_paper.png", "robustness_synthetic.png"):
        assert (tmp_path / "again" / "plots" / name).read_bytes() == (tmp_path / "run" / "plots" / name).read_bytes()
    assert results.read_bytes() == before and not (tmp_path / "again" / "results.jsonl").exists()
    assert main(render) == 2 and "exists; pass --force" in capsys.readouterr().err  # never overwrites
    assert main(render[:-1] + [str(tmp_path / "nope.jsonl"), "--force"]) == 2
    assert "nope.jsonl" in capsys.readouterr().err


def test_the_classical_config_is_the_committed_leaderboard_without_its_learned_rows():
    """bench/leaderboard_classical.toml (the speed goal's run) keeps every setting of
    bench/leaderboard.toml and every method that is not trained."""
    from pathlib import Path

    from mocapbench.methods import METHODS

    bench = Path(__file__).resolve().parents[1] / "bench"
    full, classical = Config.from_toml(bench / "leaderboard.toml"), Config.from_toml(bench / "leaderboard_classical.toml")
    trained = [n for n in full.method_names() if any(METHODS.meta(s).get("trainable") for s in n.split("+"))]
    assert trained and classical.method_names() == [n for n in full.method_names() if n not in trained]
    assert classical.test_conditions() == full.test_conditions()
    assert classical.oracle_conditions() == full.oracle_conditions()
    same = ("seeds", "datasets", "protocols", "cross_methods", "budget", "reference", "training_noise", "limit")
    assert [getattr(classical, k) for k in same] == [getattr(full, k) for k in same]
    assert not classical.params


class _WritesIntoItsInput:
    """A careless method: it overwrites the noisy array it is given."""

    causal = False

    def denoise(self, noisy, mask, skeleton, fps):
        noisy[:] = 0.0
        return noisy


def test_cells_of_a_condition_share_its_samples_and_score_as_alone(monkeypatch):
    from mocapbench.evaluation import get_dataset, run_cell
    from mocapbench.methods import create_method
    from mocapbench.noise import corrupt

    monkeypatch.setattr(leaderboard, "_SAMPLES", type(leaderboard._SAMPLES)())
    options = SMALL["synthetic"]
    job = {"dataset": "synthetic", "dataset_options": options, "limit": 3, "noise": "gaps@3", "seed": 1}
    clips = get_dataset("synthetic", options).clips("test", limit=3)
    kept = leaderboard.condition_samples(job, clips)
    assert leaderboard.condition_samples(dict(job), clips) is kept  # drawn once
    for clip, sample in zip(clips, kept):
        fresh = corrupt(clip, "gaps@3", 1)
        assert np.array_equal(sample.noisy, fresh.noisy) and np.array_equal(sample.mask, fresh.mask)
    before = [s.noisy.copy() for s in kept]
    run_cell(_WritesIntoItsInput(), clips, "gaps@3", 1, samples=kept)
    assert all(np.array_equal(s.noisy, b) for s, b in zip(kept, before))  # the method had copies
    model = create_method("linear-fill")
    assert run_cell(model, clips, "gaps@3", 1, samples=kept).clips == run_cell(model, clips, "gaps@3", 1).clips
    for seed in (2, 3):  # two other conditions push the first one out
        leaderboard.condition_samples(dict(job, seed=seed), clips)
    assert len(leaderboard._SAMPLES) == leaderboard.SAMPLES_KEPT
    assert leaderboard.condition_samples(job, clips) is not kept
    monkeypatch.setattr(leaderboard, "SAMPLES_MAX_VALUES", sum(s.noisy.size for s in kept) - 1)
    big = dict(job, seed=9)  # a split above the cap is drawn for each cell, not kept
    assert leaderboard.condition_samples(big, clips) is not leaderboard.condition_samples(big, clips)
