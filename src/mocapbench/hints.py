"""Small helpers that make error messages point at the cause."""

from __future__ import annotations

from typing import Optional, Sequence


def joint_difference(expected_names: Sequence[str], expected_parents: Sequence[int],
                     names: Sequence[str], parents: Sequence[int], expected: str = "expected",
                     got: str = "got") -> Optional[str]:
    """The first joint (in file order) where two skeletons differ, in words, or None when names
    and parents agree. ``expected``/``got`` name the two sides in the message."""
    n = min(len(expected_names), len(names))
    for j in range(n):
        if expected_names[j] != names[j]:
            return f"joint {j} is {names[j]!r} in {got} but {expected_names[j]!r} in {expected}"
    for j in range(n):
        if int(expected_parents[j]) != int(parents[j]):
            def parent(ns, p):
                return ns[int(p)] if int(p) >= 0 else "none"
            return (f"joint {names[j]!r} has parent {parent(names, parents[j])!r} in {got} but "
                    f"{parent(expected_names, expected_parents[j])!r} in {expected}")
    if len(names) > n:
        return f"{got} has {len(names)} joints, {expected} {n}; the first extra one is {names[n]!r}"
    if len(expected_names) > n:
        return (f"{got} has {n} joints, {expected} {len(expected_names)}; the first missing one is "
                f"{expected_names[n]!r}")
    return None


def skeleton_difference(expected, got_skeleton, expected_label: str = "expected", got_label: str = "got") -> Optional[str]:
    """:func:`joint_difference` of two objects with ``names`` and ``parents``."""
    return joint_difference(expected.names, expected.parents, got_skeleton.names, got_skeleton.parents,
                            expected_label, got_label)
