"""Optional dependencies: the core runs without torch, and the learned methods say which extra
installs it. "Without torch" is simulated in a subprocess by an import hook that refuses it,
as an uninstalled package is refused."""

import json
import subprocess
import sys
import textwrap

import pytest

from mocapbench._optional import MissingDependencyError, available, install_hint, require
from mocapbench.errors import MocapbenchError

HINT = 'pip install "mocapbench[learned]"'

BLOCK_TORCH = textwrap.dedent("""
    import sys, importlib.abc

    class _NoTorch(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)

    sys.meta_path.insert(0, _NoTorch())
""")


def run_without_torch(code: str, tmp_path):
    script = tmp_path / "no_torch.py"
    script.write_text(BLOCK_TORCH + textwrap.dedent(code))
    return subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path,
                          env={**__import__("os").environ, "MOCAPBENCH_CACHE": str(tmp_path / "cache"),
                               "MPLBACKEND": "Agg"})


def test_require_names_the_extra_of_a_missing_module():
    with pytest.raises(MissingDependencyError) as err:
        require("mocapbench_no_such_module", extra="learned", purpose="the learned methods")
    assert str(err.value) == ('mocapbench_no_such_module is not installed (needed by the learned methods): '
                              + HINT)
    assert isinstance(err.value, MocapbenchError) and isinstance(err.value, ImportError)
    assert require("json") is json and install_hint("live") == 'pip install "mocapbench[live]"'
    assert available("json") and not available("mocapbench_no_such_module")


def test_a_broken_install_keeps_its_own_error(tmp_path, monkeypatch):
    # The module is there but one of its own imports is not: that is not "install the extra".
    (tmp_path / "half_installed.py").write_text("import mocapbench_missing_inner\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ModuleNotFoundError) as err:
        require("half_installed", extra="learned")
    assert not isinstance(err.value, MissingDependencyError) and err.value.name == "mocapbench_missing_inner"


def test_classical_methods_run_without_torch_and_the_learned_methods_say_what_to_install(tmp_path):
    out = run_without_torch("""
        import json, sys
        from mocapbench.cli import main

        main(["list", "methods", "gru-1x512", "smoothnet-causal-32", "kalman"])
        # the classical core end to end: fit, corrupt, denoise, score
        for name in ("linear-fill", "kalman+ik"):
            print(name, main(["evaluate", "--method", name, "--dataset", "synthetic", "--limit", "1", "--json"]))
        print("gru", main(["evaluate", "--method", "gru-1x512", "--dataset", "synthetic", "--limit", "1"]))
        print("torch loaded", "torch" in sys.modules)
    """, tmp_path)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert sorted(lines[:3]) == [f"gru-1x512            (needs the 'learned' extra: {HINT})", "kalman",
                                 f"smoothnet-causal-32  (needs the 'learned' extra: {HINT})"]
    scores = json.loads("\n".join(lines[3:lines.index("linear-fill 0")]))
    assert scores["mean"]["mse"] > 0 and "kalman+ik 0" in lines
    assert "gru 2" in lines and lines[-1] == "torch loaded False"
    # the GRU's failure is one line naming the extra, no traceback
    err = [line for line in out.stderr.splitlines() if "torch" in line]
    assert len(err) == 1 and err[0].endswith(HINT) and "Traceback" not in out.stderr
