"""The package's layout: every module imports on its own, the library never imports the CLI,
and an import inside a function says why it is there (an optional dependency, a cycle)."""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: Folder -> the subpackage it installs as (pyproject's package-dir).
FOLDERS = {"src/mocapbench": "mocapbench", "methods": "mocapbench.methods",
           "datasets": "mocapbench.datasets", "metrics": "mocapbench.metrics"}
#: Top-level packages that may load inside a function: optional extras, test-time and
#: platform-only modules, and matplotlib (slow to import, only plotting paths need it).
LAZY_OK = {"torch", "dask", "pylsl", "playwright", "matplotlib", "pytest", "tomllib", "tomli", "fcntl"}
#: Modules whose function-level imports are not yet moved to the top or explained.
NOT_YET_CONVERTED: set = set()


def _modules():
    """(dotted name, path) of every module file of the package."""
    out = []
    for folder, package in FOLDERS.items():
        base = ROOT / folder
        for path in sorted(base.rglob("*.py")):
            rel = path.relative_to(base).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            name = ".".join([package] + parts)
            if folder == "src/mocapbench" and rel.parts[0] in ("methods", "datasets", "metrics"):
                continue  # never there, but a stray copy must not be mistaken for the real one
            out.append((name, path))
    return out


MODULES = _modules()


def test_the_module_list_is_the_package():
    names = {n for n, _ in MODULES}
    assert {"mocapbench", "mocapbench.cli", "mocapbench.denoise", "mocapbench.retarget",
            "mocapbench.datasets.capture", "mocapbench.testing.noisy_bvh", "mocapbench.metrics.core"} <= names
    assert len(names) == len(MODULES)


def test_every_module_imports_in_a_fresh_interpreter():
    """Each module alone, in a fresh interpreter (an import order hiding a cycle would show)."""
    names = [n for n, _ in MODULES if n != "mocapbench.cli.__main__"]  # that one runs the command
    script = (
        "import importlib, json, subprocess, sys\n"
        "bad = {}\n"
        "for name in json.loads(sys.argv[1]):\n"
        "    r = subprocess.run([sys.executable, '-c', 'import ' + name], capture_output=True, text=True)\n"
        "    if r.returncode:\n"
        "        bad[name] = (r.stderr.strip().splitlines() or [''])[-1]\n"
        "print(json.dumps(bad))\n"
    )
    r = subprocess.run([sys.executable, "-c", script, json.dumps(names)], capture_output=True, text=True,
                       cwd=ROOT, timeout=900)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == {}


def test_the_library_does_not_load_the_cli():
    """Importing every library module (all but mocapbench.cli.*) loads no CLI module."""
    names = [n for n, _ in MODULES if not n.startswith("mocapbench.cli")]
    script = ("import importlib, json, sys\n"
              "for name in json.loads(sys.argv[1]):\n"
              "    importlib.import_module(name)\n"
              "print(json.dumps(sorted(m for m in sys.modules if m.startswith('mocapbench.cli'))))\n")
    r = subprocess.run([sys.executable, "-c", script, json.dumps(names)], capture_output=True, text=True,
                       cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == []


def _absolute(name: str, path: Path, module: str) -> str:
    """``module`` as imported by module ``name`` (relative imports resolved)."""
    if not module.startswith("."):
        return module
    level = len(module) - len(module.lstrip("."))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    base = package.split(".")[: len(package.split(".")) - (level - 1)]
    rest = module.lstrip(".")
    return ".".join(base + ([rest] if rest else []))


def _imports(path: Path):
    """(node, top-level package imported, at module level?) for every import in a file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top = set()
    for node in tree.body:
        top.add(id(node))
        if isinstance(node, (ast.Try, ast.If)):  # try: import x / except ImportError
            for sub in ast.walk(node):
                top.add(id(sub))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node, alias.name, id(node) in top
        elif isinstance(node, ast.ImportFrom):
            yield node, ("." * node.level) + (node.module or ""), id(node) in top


@pytest.mark.parametrize("name,path", [m for m in MODULES if not m[0].startswith("mocapbench.cli")],
                         ids=[n for n, _ in MODULES if not n.startswith("mocapbench.cli")])
def test_no_library_module_imports_the_cli(name, path):
    for node, module, _ in _imports(path):
        target = _absolute(name, path, module)
        assert target != "mocapbench.cli" and not target.startswith("mocapbench.cli."), \
            f"{name} line {node.lineno} imports {target}"


@pytest.mark.parametrize("name,path", [m for m in MODULES if m[0] not in NOT_YET_CONVERTED],
                         ids=[n for n, _ in MODULES if n not in NOT_YET_CONVERTED])
def test_function_level_imports_say_why(name, path):
    """An import inside a function is an optional dependency or carries a comment (a cycle,
    or what loading it would cost)."""
    lines = path.read_text(encoding="utf-8").splitlines()
    for node, module, at_top in _imports(path):
        if at_top or module.split(".")[0] in LAZY_OK:
            continue
        assert "#" in lines[node.lineno - 1], f"{name} line {node.lineno}: `{lines[node.lineno - 1].strip()}`"


def test_relative_imports_resolve():
    here = ROOT / "src/mocapbench/noise/paper.py"
    assert _absolute("mocapbench.noise.paper", here, ".severity") == "mocapbench.noise.severity"
    assert _absolute("mocapbench.noise.paper", here, "..cli") == "mocapbench.cli"
    assert _absolute("mocapbench.noise", ROOT / "src/mocapbench/noise/__init__.py", ".") == "mocapbench.noise"


def test_the_checker_sees_a_bare_lazy_import(tmp_path):
    """The check above fails on a function-level import with no reason, passes with one."""
    bare = tmp_path / "bare.py"
    bare.write_text("def f():\n    import json\n    return json\n")
    explained = tmp_path / "explained.py"
    explained.write_text("def f():\n    import json  # a cycle: json imports this module\n    return json\n")
    with pytest.raises(AssertionError, match="bare line 2"):
        test_function_level_imports_say_why("bare", bare)
    test_function_level_imports_say_why("explained", explained)


def test_cited_bench_files_exist():
    """A docstring or comment that cites ``bench/FILE.py`` (``::test_name``) names a file and a
    test that exist, so a figure's pointer does not go stale."""
    import re

    cited = 0
    for name, path in MODULES:
        text = path.read_text(encoding="utf-8")
        for m in re.finditer(r"(?<![\w/])bench/([\w/]+\.py)(?:::(\w+))?", text):
            target = ROOT / "bench" / m.group(1)
            assert target.is_file(), f"{name} cites {m.group(0)}, which does not exist"
            if m.group(2):
                assert f"def {m.group(2)}(" in target.read_text(encoding="utf-8"), f"{name} cites {m.group(0)}"
            cited += 1
    assert cited >= 5  # filters, kalman, ik (twice), retarget, denoise


#: The layers, bottom first; a module imports only from its own layer or the ones below.
LAYERS = ("base", "datasets", "noise+metrics", "methods", "pipeline", "apps", "cli", "testing")
BASE = {"mocapbench", "mocapbench.errors", "mocapbench._optional", "mocapbench.io", "mocapbench.arrays",
        "mocapbench.config", "mocapbench.registry", "mocapbench.validation", "mocapbench.hints",
        "mocapbench.executors", "mocapbench.datafetch", "mocapbench.compiled"}
PIPELINE = {"mocapbench.tuning", "mocapbench.methods.conformance", "mocapbench.fitstate", "mocapbench.evaluation",
            "mocapbench.missing", "mocapbench.retarget", "mocapbench.diagnostics"}


def layer(name: str) -> int:
    if name in BASE:
        return LAYERS.index("base")
    if name in PIPELINE:
        return LAYERS.index("pipeline")
    part = name.split(".")[1]
    table = {"datasets": "datasets", "noise": "noise+metrics", "metrics": "noise+metrics", "methods": "methods",
             "cli": "cli", "testing": "testing"}
    return LAYERS.index(table.get(part, "apps"))


def test_imports_point_down_the_layers():
    """Every import of a mocapbench module, at any depth in a file, goes to the importer's
    own layer or one below it (the package docstring draws the same map)."""
    names = {n for n, _ in MODULES}
    up, down = [], 0
    for name, path in MODULES:
        for node, module, _ in _imports(path):
            target = _absolute(name, path, module)
            if not target.startswith("mocapbench"):
                continue
            while target not in names:  # an attribute of a module: its module
                target = target.rpartition(".")[0]
            if isinstance(node, ast.ImportFrom):  # `from pkg import submodule` imports the submodule
                targets = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in names] or [target]
            else:
                targets = [target]
            for t in targets:
                if t == "mocapbench" and name != "mocapbench":  # the package itself: lazy names only
                    continue
                if layer(t) > layer(name):
                    up.append(f"{name} ({LAYERS[layer(name)]}) line {node.lineno} -> {t} ({LAYERS[layer(t)]})")
                down += layer(t) < layer(name)
    assert up == []
    assert down > 100  # the check saw the graph: e.g. denoise -> datasets.capture, retarget -> methods.ik


def test_layer_assignments():
    assert [layer(n) for n in ("mocapbench.io", "mocapbench.datasets.capture", "mocapbench.noise.paper",
                               "mocapbench.metrics.core", "mocapbench.methods.ik", "mocapbench.retarget",
                               "mocapbench.denoise", "mocapbench.cli.denoise", "mocapbench.testing.noisy_bvh")] \
        == [0, 1, 2, 2, 3, 4, 5, 6, 7]
