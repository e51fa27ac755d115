import json
import subprocess
import sys

import numpy as np
import pytest

from mocapbench.metrics import metric_info

from mocapbench.cli import build_parser, main

SMALL = ["--dataset", "synthetic"]


def _subcommands():
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)


@pytest.mark.parametrize("command", _subcommands())
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert "usage: mocapbench " + command in capsys.readouterr().out


def _choices(parser):
    return next(a for a in parser._actions if a.dest == "command").choices


@pytest.mark.parametrize("command", _subcommands())
def test_a_command_parses_alike_from_its_own_module(command):
    """Where the command names its module, the parser built from that module alone gives
    the command the options the full parser gives it; otherwise every command is there."""
    full, own = _choices(build_parser()), _choices(build_parser(command))
    assert command in own and set(own) <= set(full)

    def options(p):
        return sorted((tuple(a.option_strings), a.dest, repr(a.default), getattr(a.type, "__qualname__", str(a.type)),
                       str(a.choices), a.help) for a in p._actions)

    assert options(own[command]) == options(full[command])


def test_a_command_imports_only_its_own_module():
    """``mocapbench denoise`` does not import the live-stream or leaderboard code."""
    code = ("import sys; from mocapbench.cli import build_parser; build_parser('denoise'); "
            "print(sorted(m for m in ('mocapbench.live', 'mocapbench.leaderboard', 'mocapbench.cli.stream') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    assert len(_choices(build_parser("nosuch"))) == len(_subcommands())


def test_list_with_wildcards(capsys):
    assert main(["list", "methods", "linear-*"]) == 0
    assert capsys.readouterr().out.split() == ["linear-fill"]
    assert main(["list", "noise", "paper"]) == 0
    assert main(["list", "metrics", "mse"]) == 0
    assert main(["list", "methods", "no-such-*"]) == 1


def test_corrupt_then_score_roundtrip(tmp_path, capsys):
    bench = tmp_path / "bench"
    assert main(["corrupt", *SMALL, "--noise", "paper", "--seed", "3", "--out", str(bench), "--limit", "2"]) == 0
    files = sorted(bench.glob("*.npz"))
    assert len(files) == 2
    with np.load(files[0]) as z:
        assert {"clean", "noisy", "mask", "parents", "root", "fps", "joint_names"} <= set(z.files)
        clean, noisy, mask = z["clean"], z["noisy"], z["mask"]
        assert clean.shape == noisy.shape and mask.shape == clean.shape[:2] and mask.dtype == bool
        assert np.all(noisy[~mask] == 0.0) and 0.05 < (~mask).mean() < 0.15
    # A perfect prediction scores zero; the noisy input scores what identity would.
    perfect, noisy_dir = tmp_path / "perfect", tmp_path / "noisy"
    perfect.mkdir(), noisy_dir.mkdir()
    for f in files:
        with np.load(f) as z:
            np.save(perfect / f"{f.stem}.npy", z["clean"])
            np.save(noisy_dir / f"{f.stem}.npy", z["noisy"])
    capsys.readouterr()
    assert main(["score", str(bench), "--pred", str(perfect)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["clips"]) == {f.stem for f in files}
    ratios = {m for m in out["mean"] if metric_info(m)["better"] == "one"}  # 1 is perfect for a ratio
    assert {"grad_ratio", "peak_speed"} <= ratios
    assert all(v == pytest.approx(1.0 if m in ratios else 0.0, abs=1e-12) for m, v in out["mean"].items())
    assert main(["score", str(bench), "--pred", str(noisy_dir)]) == 0
    out = json.loads(capsys.readouterr().out)
    per_clip = [c["mse"] for c in out["clips"].values()]
    assert out["mean"]["mse"] == pytest.approx(np.mean(per_clip)) and out["mean"]["mse"] > 0.1
    # refuses to overwrite without --force
    assert main(["corrupt", *SMALL, "--out", str(bench), "--limit", "1"]) == 2


def test_score_reports_missing_or_bad_predictions(tmp_path, capsys):
    bench = tmp_path / "bench"
    main(["corrupt", *SMALL, "--out", str(bench), "--limit", "1"])
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["score", str(bench), "--pred", str(empty)]) == 2
    assert "no prediction for clip" in capsys.readouterr().err
    f = next(bench.glob("*.npz"))
    np.save(empty / f"{f.stem}.npy", np.zeros((3, 2, 3)))
    assert main(["score", str(bench), "--pred", str(empty)]) == 2
    assert f"{f.stem}.npy: prediction has shape (3, 2, 3)" in capsys.readouterr().err


def test_evaluate_prints_score_json(capsys):
    assert main(["evaluate", "--method", "linear-fill", *SMALL, "--noise", "paper", "--seeds", "2", "--limit", "2",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"mean", "clips"} and len(out["clips"]) == 2
    assert out["mean"]["mse"] == pytest.approx(np.mean([c["mse"] for c in out["clips"].values()]))


def test_evaluate_across_data_sets_needs_one_skeleton(capsys):
    from mocapbench.datasets.registry import DATASETS, Dataset
    from mocapbench.methods.conformance import toy_clip

    class Toy(Dataset):
        name = "toy"

        def clip_names(self):
            return [f"toy{i}" for i in range(4)]

        def load_clip(self, name):
            return toy_clip(int(name[3:]), name=name)

    DATASETS.register("test-toy", Toy)
    try:
        assert main(["evaluate", "--method", "identity", "--dataset", "synthetic", "--train-dataset", "test-toy"]) == 2
        assert "skeletons do not match" in capsys.readouterr().err
    finally:
        DATASETS._items.pop("test-toy")


def test_unknown_method_is_one_line(capsys):
    assert main(["evaluate", "--method", "nope", *SMALL]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mocapbench evaluate: error: unknown method 'nope'") and "Traceback" not in err


def test_the_command_keeps_freed_memory_on_glibc_and_changes_nothing_elsewhere(monkeypatch):
    """glibc's mallopt takes both thresholds (it returns 1 for each); where the C library has
    no mallopt, or the platform is not Linux, nothing is called and False comes back."""
    import ctypes
    import platform

    import mocapbench.cli as cli

    if sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc":
        assert cli._keep_freed_memory() is True
    calls = []

    class NoMallopt:
        def __init__(self, name):
            calls.append(name)

    monkeypatch.setattr(ctypes, "CDLL", NoMallopt)
    assert cli._keep_freed_memory() is False  # the object has no mallopt
    monkeypatch.setattr(sys, "platform", "darwin")
    calls.clear()
    assert cli._keep_freed_memory() is False and calls == []
