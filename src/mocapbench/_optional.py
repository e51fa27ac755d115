"""Optional dependencies, imported lazily behind one helper that names the extra to install.

The core (BVH, noise, metrics, the classical methods, ``leaderboard --quick``) runs without
them; a method that needs one imports it through :func:`require` when it first does real work,
so that listing or creating it never does::

    torch = require("torch", extra="learned", purpose="the learned methods")

A missing module raises :class:`MissingDependencyError`, a :class:`MocapbenchError` (the CLI
prints it as one line) that says which extra to install.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from types import ModuleType
from typing import Optional

from mocapbench.errors import MocapbenchError

#: The extra of ``pyproject.toml`` that installs each optional module.
EXTRAS = {"torch": "learned", "dask": "distributed", "distributed": "distributed",
          "playwright": "test", "pylsl": "live"}


class MissingDependencyError(MocapbenchError, ImportError):
    """An optional dependency is not installed; the message names the extra that installs it."""


def install_hint(extra: str) -> str:
    return f'pip install "mocapbench[{extra}]"'


def require(module: str, *, extra: Optional[str] = None, purpose: Optional[str] = None) -> ModuleType:
    """``module`` imported, or MissingDependencyError naming ``extra`` (default: the one
    :data:`EXTRAS` lists for the module's top-level package) and what needs it."""
    top = module.split(".", 1)[0]
    extra = extra or EXTRAS.get(top)
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        # Only the package itself being absent is "not installed"; a broken install of it
        # (one of its own dependencies missing) keeps its own message.
        if exc.name is not None and exc.name.split(".", 1)[0] != top:
            raise
        needed = f" (needed by {purpose})" if purpose else ""
        how = f": {install_hint(extra)}" if extra else ""
        raise MissingDependencyError(f"{top} is not installed{needed}{how}") from None


def available(module: str) -> bool:
    """True when ``module`` can be imported (without importing it when it is not loaded yet)."""
    if module in sys.modules:
        return sys.modules[module] is not None
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False
