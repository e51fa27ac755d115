"""Is the unit a user chose for a BVH file plausible? A person's body size (the longest path
through the skeleton: about the height, or hand to opposite foot) in metres under that unit
is compared with what people measure, so ``--units mm`` on a centimetre file is caught."""

from __future__ import annotations

import os
import warnings
from typing import Any, Dict, Optional, Union

from mocapbench.datasets import bvh as bvhfile
from mocapbench.datasets.bvh_dataset import _body_size, detect_scale, reference_joint, units_to_scale
from mocapbench.datasets.registry import DATASETS
from mocapbench.errors import MocapbenchError
from mocapbench.evaluation import get_dataset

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


def dataset_options(units, *datasets: Optional[str]) -> Optional[Dict[str, Any]]:
    """The data-set options for a command's ``--units`` (None when not given). Every data set
    given must then be a folder of BVH files (a registered one knows its units); the unit is
    checked on each with :func:`check_units` (a wrong unit name is refused, a doubtful number
    warned about)."""
    if units is None:
        return None
    units = parse_units(units)
    given = [d for d in datasets if d]
    named = [d for d in given if d in DATASETS or not os.path.isdir(d)]
    if named:
        raise MocapbenchError(f"--units applies to a folder of BVH files; {named[0]!r} is not one "
                              "(a registered data set knows its own units)")
    options = {"units": units}
    for folder in given:
        ds = get_dataset(folder, options)
        note = check_units(ds.bvh_skeleton, ds.canonical_offsets, units, where=folder)
        if note:
            warnings.warn(note)
    return options


__all__ = ["PLAUSIBLE", "body_size_m", "check_units", "dataset_options", "parse_units"]
