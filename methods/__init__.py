"""Denoisers behind one interface (see :mod:`mocapbench.methods.base`).

Every module in this package registers its methods when imported; the registry imports them
all on first use (:class:`mocapbench.registry.Registry`, ``builtins``), and outside packages
add theirs through the ``mocapbench.methods`` entry-point group.
"""

from .base import (
    METHODS,
    Chain,
    FunctionMethod,
    Method,
    RegistryError,
    create_method,
    is_causal,
    list_methods,
    register_method,
)

__all__ = [
    "METHODS",
    "Chain",
    "FunctionMethod",
    "Method",
    "RegistryError",
    "create_method",
    "is_causal",
    "list_methods",
    "register_method",
]
