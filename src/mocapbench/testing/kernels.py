"""The compiled kernel modules in tests: :func:`kernels_or_skip`."""

from __future__ import annotations

from types import ModuleType

from mocapbench import compiled


def kernels_or_skip(module: str) -> ModuleType:
    """The kernel module ``module`` (:func:`mocapbench.compiled.load`), or the calling test
    skipped, with the reason, where it does not load (numba missing, ``MOCAPBENCH_NUMBA=0``)."""
    import pytest  # only tests call this

    kernels = compiled.load(module)
    if kernels is None:
        pytest.skip("no compiled kernels here (numba missing or MOCAPBENCH_NUMBA=0)")
    return kernels
