"""The one helper behind every compiled kernel (mocapbench.compiled)."""

import os
import sys
import threading
import time

import pytest

from mocapbench import compiled
from mocapbench.datasets import bvh_numbers


@pytest.mark.parametrize("value", ["0", "false", "OFF", " no "])
def test_mocapbench_numba_0_turns_the_kernels_off(monkeypatch, value):
    monkeypatch.setenv("MOCAPBENCH_NUMBA", value)
    assert not compiled.enabled() and compiled.load(bvh_numbers.KERNELS) is None
    # and the readers fall back to numpy, with the same values
    data = ("\n".join(" ".join(["1.25"] * 64) for _ in range(80))).encode()
    assert 80 * 64 >= compiled.MIN_WORK
    assert bvh_numbers.parse_block(data, 80, 64).tolist() == [[1.25] * 64] * 80


def test_kernels_are_on_by_default(monkeypatch):
    monkeypatch.delenv("MOCAPBENCH_NUMBA", raising=False)
    assert compiled.enabled()


def test_a_missing_numba_gives_no_kernels_and_other_import_errors_surface(monkeypatch, tmp_path):
    monkeypatch.setattr(compiled, "_ABSENT", set())
    (tmp_path / "needs_numba_kernels.py").write_text("import numba.no_such_module\n")
    (tmp_path / "broken_kernels.py").write_text("import no_such_package_at_all\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert compiled.load("needs_numba_kernels") is None
    assert "needs_numba_kernels" in compiled._ABSENT  # not tried again
    with pytest.raises(ImportError):
        compiled.load("broken_kernels")
    for name in ("needs_numba_kernels", "broken_kernels"):
        sys.modules.pop(name, None)


def test_loaded_gives_a_kernel_module_only_once_it_is_imported(monkeypatch):
    monkeypatch.delenv("MOCAPBENCH_NUMBA", raising=False)
    assert compiled.loaded("mocapbench.no_such_kernels") is None  # never imported: not imported now
    assert "mocapbench.no_such_kernels" not in sys.modules
    k = compiled.load(bvh_numbers.KERNELS)
    if k is None:
        pytest.skip("numba is not installed")
    assert compiled.loaded(bvh_numbers.KERNELS) is k
    # a small block takes the loaded kernel, with the same values as numpy
    calls = []
    real = k.parse_block_compiled
    monkeypatch.setattr(k, "parse_block_compiled", lambda *a: calls.append(a[1:]) or real(*a))
    data = b"1.5 -2\n0.25 3e2\n"
    assert bvh_numbers.parse_block(data, 2, 2).tolist() == [[1.5, -2.0], [0.25, 300.0]] and calls == [(2, 2)]
    assert bvh_numbers.parse_block_numpy(data, 2, 2).tolist() == [[1.5, -2.0], [0.25, 300.0]]
    monkeypatch.setenv("MOCAPBENCH_NUMBA", "0")
    assert compiled.loaded(bvh_numbers.KERNELS) is None
    bvh_numbers.parse_block(data, 2, 2)
    assert calls == [(2, 2)]


# -- threads: long kernel calls split into parts ---------------------------------------------
def test_threads_follow_the_environment_and_refuse_a_bad_value(monkeypatch):
    monkeypatch.setenv("MOCAPBENCH_THREADS", "3")
    assert compiled.threads() == 3
    monkeypatch.delenv("MOCAPBENCH_THREADS")
    assert compiled.threads() == len(os.sched_getaffinity(0))
    for bad in ("0", "-2", "two"):
        monkeypatch.setenv("MOCAPBENCH_THREADS", bad)
        with pytest.raises(ValueError, match="MOCAPBENCH_THREADS"):
            compiled.threads()


@pytest.mark.parametrize("threads, n, min_part, parts", [
    ("1", 10_000, 100, 1), ("4", 10_000, 100, 4), ("4", 250, 100, 2), ("4", 99, 100, 1), ("3", 0, 1, 0),
])
def test_split_covers_every_item_once_in_at_most_threads_parts(monkeypatch, threads, n, min_part, parts):
    """Contiguous parts that tile range(n): as many as the threads allow with at least
    ``min_part`` items each (none for no items), run on threads when several."""
    monkeypatch.setenv("MOCAPBENCH_THREADS", threads)
    seen, names = [], set()

    def run(lo, hi):
        seen.append((lo, hi))
        names.add(threading.current_thread().name)

    compiled.split(run, n, min_part)
    seen.sort()
    assert len(seen) == parts
    assert [i for lo, hi in seen for i in range(lo, hi)] == list(range(n))
    assert all(hi - lo >= min_part for lo, hi in seen) or parts <= 1
    assert (threading.main_thread().name in names) == (parts == 1)  # several parts: on the pool's threads


def test_a_failing_part_raises_after_every_part_has_run(monkeypatch):
    monkeypatch.setenv("MOCAPBENCH_THREADS", "2")
    done = []

    def run(lo, hi):
        if lo == 0:
            raise RuntimeError("part 0 failed")
        time.sleep(0.05)
        done.append(lo)

    with pytest.raises(RuntimeError, match="part 0 failed"):
        compiled.split(run, 10, 1)
    assert done == [5]


@pytest.mark.parametrize("threads", ["1", "2"])
def test_concurrently_gives_each_result_in_order_and_raises_the_first_error(monkeypatch, threads):
    monkeypatch.setenv("MOCAPBENCH_THREADS", threads)
    where = []

    def call(value):
        def run():
            where.append(threading.current_thread().name)
            return value
        return run

    assert compiled.concurrently(call(1), call("two"), call(None)) == [1, "two", None]
    assert (threading.main_thread().name in where) == (threads == "1")  # in turn, or on threads
    done = []

    def late():
        time.sleep(0.05)
        done.append(True)

    def fail():
        raise KeyError("first")

    with pytest.raises(KeyError, match="first"):
        compiled.concurrently(fail, late)
    assert done == ([] if threads == "1" else [True])  # in turn the first error stops the rest
