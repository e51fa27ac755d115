"""Compiled kernels (numba): one helper that loads the modules holding them.

A kernel module (``mocapbench.datasets._kernels``, ``mocapbench.methods._ik_kernels``) imports
numba at its top and marks its loops ``@numba.njit(**JIT)``: compiled on first call and cached
on disk next to the module, so a later process loads the machine code instead of compiling it
again. Callers reach such a module only through :func:`load`, which returns ``None`` where numba
is not installed or ``MOCAPBENCH_NUMBA=0`` is set; every caller keeps its numpy code for that
case, and the tests compare the two. numba is imported on the first load only, so importing the
package costs nothing, and work too small to repay that import keeps to numpy
(:data:`MIN_WORK`) unless the kernels are loaded already (:func:`loaded`): then even a small
job takes them, the import being paid. That is for kernels that give numpy's bits; one that
agrees with numpy to rounding only (the IK fit and start, the PCA solve, the Kalman
recursions, the banded smoother) chooses by the work's size alone, so that a result never
depends on what the process ran before, and from a much smaller size
(:data:`MIN_ROUNDING_WORK`).

Kernels release the GIL, so a long call whose items (frames, joints) are independent is split
into contiguous parts run on threads (:func:`split`), one per CPU this process may use
(:func:`threads`; ``MOCAPBENCH_THREADS`` sets the number, and the leaderboard's worker
processes take 1, being one per CPU already). Each item is computed by the same operations
whatever part it falls in, so the result does not depend on the number of threads.
"""

from __future__ import annotations

import importlib
import os
import sys
from concurrent.futures import ThreadPoolExecutor
from types import ModuleType
from typing import Any, Callable, List, Optional, Set

#: Elements of work (values parsed, joint-frames solved) from which a caller uses its
#: compiled kernel: numba's import and the load of cached kernels cost a few tenths of a
#: second once per process, more than numpy spends on a smaller job.
MIN_WORK = 4096

#: Elements of work (joint-frames, normal-matrix entries) from which a kernel that agrees with
#: numpy to rounding only is taken, whatever the process loaded before: a dozen frames of a
#: body. A benchmark or a tuner denoises thousands of clips of a few seconds (a
#: Bandai-Namco test clip is 24 to 478 frames of 21 joints, mostly below :data:`MIN_WORK`),
#: where numpy's per-call overhead makes each solve several times slower than its kernel; the
#: import is paid once per process, and only jobs smaller than this keep to numpy.
MIN_ROUNDING_WORK = 256

#: The options of every kernel: machine code cached on disk, the GIL released while it runs.
JIT = {"cache": True, "nogil": True}

_ABSENT: Set[str] = set()  # kernel modules that did not import (numba missing)

#: Items (frames, joints) below which one part of a split call is not worth a thread.
MIN_PART = 2048


def enabled() -> bool:
    """False when ``MOCAPBENCH_NUMBA=0`` (or false, no, off) turns the compiled kernels off."""
    return os.environ.get("MOCAPBENCH_NUMBA", "1").strip().lower() not in ("0", "false", "no", "off")


def load(module: str) -> Optional[ModuleType]:
    """The kernel module ``module``, or None where the kernels are off or numba is missing."""
    if not enabled() or module in _ABSENT:
        return None
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        if (exc.name or "").split(".", 1)[0] != "numba":
            raise  # a defect in the module itself, not a missing numba
        _ABSENT.add(module)
        return None


def loaded(module: str) -> Optional[ModuleType]:
    """The kernel module ``module`` if this process has imported it already (and the kernels
    are on), else None: for work below :data:`MIN_WORK`, which should not pay numba's import
    but loses nothing by taking kernels that are there (they give numpy's values)."""
    return sys.modules.get(module) if enabled() and module not in _ABSENT else None


def threads() -> int:
    """Threads a kernel call may be split over: ``MOCAPBENCH_THREADS`` where set (a positive
    integer), else the CPUs this process may run on (its affinity: ``taskset -c 1`` gives 1)."""
    value = os.environ.get("MOCAPBENCH_THREADS", "").strip()
    if value:
        try:
            n = int(value)
        except ValueError:
            n = 0
        if n < 1:
            raise ValueError(f"MOCAPBENCH_THREADS must be a positive integer, got {value!r}")
        return n
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # no affinity on this platform
        return os.cpu_count() or 1


def joint_part(n_frames: int) -> int:
    """``min_part`` of :func:`split` for a kernel split over joints (or other columns) of
    ``n_frames`` frames each: parts of at least :data:`MIN_PART` frames' worth of 64 columns."""
    return max(1, -(-64 * MIN_PART // max(1, n_frames)))


def split(run: Callable[[int, int], None], n: int, min_part: Optional[int] = None) -> None:
    """``run(lo, hi)`` over contiguous parts of ``range(n)`` that cover it once: up to
    :func:`threads` parts of at least ``min_part`` items (:data:`MIN_PART` by default), on
    threads when more than one (the
    caller's kernel releases the GIL and writes each item's results in place). A part's
    error is raised here, after every part has finished."""
    parts = max(1, min(threads(), n // max(1, MIN_PART if min_part is None else min_part)))
    if parts == 1:
        if n:
            run(0, n)
        return
    bounds = [n * k // parts for k in range(parts + 1)]
    with ThreadPoolExecutor(max_workers=parts) as pool:
        futures = [pool.submit(run, bounds[k], bounds[k + 1]) for k in range(parts)]
        errors: List[BaseException] = []
        for f in futures:
            exc = f.exception()
            if exc is not None:
                errors.append(exc)
    if errors:
        raise errors[0]


def concurrently(*calls: Callable[[], Any]) -> List[Any]:
    """The results of ``calls``, run at the same time on up to :func:`threads` threads (in
    turn on one): for independent stages of numpy work, which releases the GIL in each
    operation. On threads the first error is raised once every call has finished; in turn,
    at once."""
    if threads() == 1 or len(calls) < 2:
        return [call() for call in calls]
    with ThreadPoolExecutor(max_workers=min(threads(), len(calls))) as pool:
        futures = [pool.submit(call) for call in calls]
        for f in futures:
            f.exception()  # wait for every call
    return [f.result() for f in futures]
