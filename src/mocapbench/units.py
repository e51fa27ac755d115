"""Is the unit a user chose for a BVH file plausible? A person's body size (the longest path
through the skeleton: about the height, or hand to opposite foot) in metres under that unit
is compared with what people measure, so ``--units mm`` on a centimetre file is caught."""

from __future__ import annotations

from typing import Optional, Union

from mocapbench.datasets import bvh as bvhfile
from mocapbench.datasets.bvh_dataset import _body_size, detect_scale, reference_joint, units_to_scale
from mocapbench.errors import MocapbenchError

#: Body sizes (metres) accepted without comment: a small child to a tall adult with arms up.
PLAUSIBLE = (0.5, 3.0)


def parse_units(text: Optional[str]) -> Union[None, str, float]:
    """A ``--units`` value as the loaders take it: a number (metres per file unit) or a name."""
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        return text


def body_size_m(bvh_skeleton: bvhfile.BVHSkeleton, offsets, scale: float) -> float:
    """The body's size in metres when a file unit is ``scale`` metres."""
    return _body_size(bvh_skeleton, offsets, reference_joint(bvh_skeleton)) * float(scale)


def check_units(bvh_skeleton: bvhfile.BVHSkeleton, offsets, units: Union[None, str, float],
                where: str = "") -> Optional[str]:
    """None when ``units`` (None: detected, never checked) gives a body size in
    :data:`PLAUSIBLE`. Otherwise a unit *name* is refused (:class:`MocapbenchError`) and a
    number (metres per file unit, taken as deliberate) returns a warning text; both say which
    unit the file looks like."""
    scale = units_to_scale(units)
    if scale is None:
        return None
    size = body_size_m(bvh_skeleton, offsets, scale)
    lo, hi = PLAUSIBLE
    if lo <= size <= hi or not size > 0:
        return None
    guess_scale, guess = detect_scale(bvh_skeleton, offsets, where)
    raw = size / scale
    text = (f"{where + ': ' if where else ''}with --units {units} the body is {size:.3g} m from end to end "
            f"({raw:.4g} file units), outside a person's {lo:g}-{hi:g} m; the file looks like "
            f"{guess} ({raw * guess_scale:.2f} m)")
    if isinstance(units, str):
        raise MocapbenchError(text + f": pass --units {guess}, or metres per file unit as a number to insist")
    return text


__all__ = ["PLAUSIBLE", "body_size_m", "check_units", "parse_units"]
