"""Local worker processes: results in job order, and no orphans when the parent is killed."""

import os
import select
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from mocapbench.executors import ProcessExecutor, SerialExecutor, make_executor
from mocapbench.errors import MocapbenchError

posix_only = pytest.mark.skipif(not hasattr(signal, "SIGKILL") or sys.platform == "win32",
                                reason="kill -9 and re-parenting are POSIX")

# Jobs live in a module the workers can import (written into tmp_path, put on sys.path).
JOBS = '''
import os, time
from pathlib import Path

def hold(folder):
    """Say which worker runs this job, then stay busy long past the test."""
    Path(folder, f"{os.getpid()}.pid").write_text("")
    time.sleep(120)
'''

PARENT = '''
import sys
from mocapbench.executors import ProcessExecutor
import jobs

with ProcessExecutor(workers=2) as ex:
    print("pool", flush=True)
    ex.map_progress(jobs.hold, [sys.argv[1]] * 2, progress=False)
'''


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for a reaper has exited)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state not in ("Z", "X")


def _wait_for(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


@posix_only
def test_workers_exit_when_the_parent_is_killed(tmp_path):
    (tmp_path / "jobs.py").write_text(JOBS)
    marks = tmp_path / "running"
    marks.mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    parent = subprocess.Popen([sys.executable, "-c", textwrap.dedent(PARENT), str(marks)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    pids = []
    try:
        ready, _, _ = select.select([parent.stdout], [], [], 60)
        assert ready and parent.stdout.readline().strip() == "pool"
        # both workers are in the middle of a job (so past their initializer) before the kill
        assert _wait_for(lambda: len(list(marks.glob("*.pid"))) == 2, 60), "the workers never started"
        pids = [int(p.stem) for p in marks.glob("*.pid")]
        assert all(_alive(p) for p in pids)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10)
        gone = _wait_for(lambda: not any(_alive(p) for p in pids), 5.0)
        left = [p for p in pids if _alive(p)]
        assert gone, f"workers {left} outlived their killed parent"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        for p in pids:  # never leave a process behind, whatever failed
            if _alive(p):
                os.kill(p, signal.SIGKILL)


def test_process_executor_returns_results_in_job_order():
    jobs = [9, 2, 7, 4]
    with ProcessExecutor(workers=2) as ex:
        assert ex.map_progress(abs, [-j for j in jobs], progress=False) == jobs
    with SerialExecutor() as ex:
        assert ex.map_progress(abs, [-j for j in jobs], progress=False) == jobs


POOLS = '''
import os

def pools(_):
    """The thread pools this worker's numpy BLAS runs, and the variables that set them."""
    import numpy  # noqa: F401 - loads the BLAS threadpoolctl inspects
    from threadpoolctl import threadpool_info

    blas = sorted({p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"})
    return blas, {k: os.environ.get(k) for k in ("MOCAPBENCH_THREADS", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
'''


def test_workers_run_blas_and_kernels_on_one_thread_unless_told(tmp_path, monkeypatch):
    """One worker per CPU, each on one thread: BLAS pools of a thread per CPU in every worker
    oversubscribe the cores. A variable the user set is kept."""
    (tmp_path / "pools_job.py").write_text(POOLS)
    monkeypatch.syspath_prepend(str(tmp_path))
    for name in ("MOCAPBENCH_THREADS", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.delenv(name, raising=False)
    import pools_job

    with ProcessExecutor(workers=1) as ex:
        [(blas, env)] = ex.map_progress(pools_job.pools, [0], progress=False)
    assert blas == [1]
    assert env == {"MOCAPBENCH_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    monkeypatch.setenv("MOCAPBENCH_THREADS", "3")
    with ProcessExecutor(workers=1) as ex:
        [(blas, env)] = ex.map_progress(pools_job.pools, [0], progress=False)
    assert blas == [2]
    assert env == {"MOCAPBENCH_THREADS": "3", "OPENBLAS_NUM_THREADS": "2", "OMP_NUM_THREADS": "1"}


def test_unknown_executor_is_a_clear_error():
    with pytest.raises(MocapbenchError, match="unknown executor 'threads'; use serial, process or dask"):
        make_executor("threads")
