"""Where leaderboard jobs run: this process, local worker processes, or a Dask cluster.

Each executor only submits independent jobs and collects them as they finish; scheduling is
left to ``concurrent.futures`` or Dask's distributed scheduler. A Dask cluster needs the cache
folder on storage every worker can reach.

Local worker processes watch their parent: when it is gone (killed, even with ``kill -9``,
which runs no clean-up) a worker exits within :data:`WATCH_INTERVAL` seconds instead of
living on as an orphan.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import as_completed as futures_completed
from typing import Any, Callable, Iterable, List, Optional

from tqdm.auto import tqdm

from mocapbench.errors import MocapbenchError

#: Seconds between a worker's checks that its parent process is still there.
WATCH_INTERVAL = 0.25


def _bar(total: int, desc: str, progress: bool):
    return tqdm(total=total, desc=desc, disable=not progress or total == 0, unit="job", leave=False)


class SerialExecutor:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def map_progress(self, fn: Callable, jobs: List[Any], desc: str = "", progress: bool = True) -> List[Any]:
        out = []
        with _bar(len(jobs), desc, progress) as bar:
            for job in jobs:
                out.append(fn(job))
                bar.update()
        return out


def _watch_parent(parent: int, interval: float = WATCH_INTERVAL) -> None:
    """Worker initializer: a daemon thread that ends this process once its parent ``parent``
    is gone. A killed parent's children are re-parented (to init or a subreaper), so a
    changed ``os.getppid()`` says the parent died; ``os._exit`` ends the worker at once,
    also in the middle of a job (its result has no one to go to)."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(interval)
        os._exit(70)

    threading.Thread(target=watch, name="mocapbench-parent-watch", daemon=True).start()


#: The variables the numerical libraries' own thread pools (OpenMP, OpenBLAS, MKL) read when
#: each loads.
POOL_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _start_worker(parent: int) -> None:
    """Worker initializer: the parent watch, and compiled kernels
    (:func:`mocapbench.compiled.threads`) and BLAS on one thread each unless
    ``MOCAPBENCH_THREADS`` (or :data:`POOL_VARIABLES`) say otherwise: the workers are one per
    CPU already, and two workers whose BLAS each ran a thread per CPU oversubscribed the cores
    (the README's leaderboard figures). A spawned worker has loaded no library yet, so the
    variables are read in time."""
    os.environ.setdefault("MOCAPBENCH_THREADS", "1")
    for name in POOL_VARIABLES:
        os.environ.setdefault(name, "1")
    _watch_parent(parent)


class ProcessExecutor(SerialExecutor):
    def __init__(self, workers: Optional[int] = None):
        self.workers = workers or os.cpu_count() or 1
        self.pool = None

    def __enter__(self):
        # spawn: workers never inherit a parent's torch or BLAS thread state
        self.pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"),
                                        initializer=_start_worker, initargs=(os.getpid(),))
        return self

    def __exit__(self, *exc):
        self.pool.shutdown(wait=True, cancel_futures=True)
        return False

    def map_progress(self, fn, jobs, desc="", progress=True):
        if not jobs:
            return []
        futures = [self.pool.submit(fn, job) for job in jobs]
        with _bar(len(jobs), desc, progress) as bar:
            for fut in futures_completed(futures):
                fut.result()  # re-raise a worker's error here
                bar.update()
        return [f.result() for f in futures]


class DaskExecutor(SerialExecutor):
    """Dask distributed: a scheduler address, or a local cluster on loopback."""

    def __init__(self, workers: Optional[int] = None, scheduler: Optional[str] = None):
        self.workers = workers or os.cpu_count() or 1
        self.scheduler = scheduler
        self.client = self.cluster = None

    def __enter__(self):
        from dask.distributed import Client, LocalCluster  # the optional `distributed` extra

        if self.scheduler:
            self.client = Client(self.scheduler)
        else:
            self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                        host="127.0.0.1", dashboard_address=None)
            self.client = Client(self.cluster)
        return self

    def __exit__(self, *exc):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        return False

    def map_progress(self, fn, jobs, desc="", progress=True):
        from dask.distributed import as_completed

        if not jobs:
            return []
        futures = self.client.map(fn, jobs, pure=False)
        with _bar(len(jobs), desc, progress) as bar:
            for fut in as_completed(futures):
                fut.result()
                bar.update()
        return [f.result() for f in futures]


def make_executor(kind: str = "process", workers: Optional[int] = None, scheduler: Optional[str] = None):
    if kind == "serial":
        return SerialExecutor()
    if kind == "process":
        return ProcessExecutor(workers)
    if kind == "dask":
        try:
            import dask.distributed  # noqa: F401 - the optional `distributed` extra
        except ImportError:
            raise MocapbenchError("the dask executor needs `pip install mocapbench[distributed]`") from None
        return DaskExecutor(workers, scheduler)
    raise MocapbenchError(f"unknown executor {kind!r}; use serial, process or dask")
