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
agrees with numpy to rounding only (the IK start, the PCA solve, the Kalman recursions)
chooses by the work's size alone, so that a result never depends on what the process ran
before.
"""

from __future__ import annotations

import importlib
import os
import sys
from types import ModuleType
from typing import Optional, Set

#: Elements of work (values parsed, joint-frames solved) from which a caller uses its
#: compiled kernel: numba's import and the load of cached kernels cost a few tenths of a
#: second once per process, more than numpy spends on a smaller job.
MIN_WORK = 4096

#: The options of every kernel: machine code cached on disk, the GIL released while it runs.
JIT = {"cache": True, "nogil": True}

_ABSENT: Set[str] = set()  # kernel modules that did not import (numba missing)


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
