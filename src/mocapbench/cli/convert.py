"""``mocapbench convert IN.bvh OUT.npy|OUT.csv [--end-sites] [--force]``: world joint positions.

Positions are in the file's own units (no scaling, no re-rooting), or in metres with
``--units`` (the file's unit, checked against a person's size). ``.npy`` holds a (T, J, 3)
float64 array; ``.csv`` one row per frame with a header naming every joint's x, y and z
(``Hips_x,Hips_y,Hips_z,...``). End Sites, with ``--end-sites``, come after the joints as
``<parent>_End``. The output is written through a temporary file and a rename, and an
existing file is only replaced with ``--force``.
"""

from __future__ import annotations

import warnings
from pathlib import Path


from mocapbench import io as outio
from mocapbench.arrays import csv_text, npy_bytes
from mocapbench.datasets import bvh
from mocapbench.datasets.bvh_dataset import units_to_scale
from mocapbench.errors import MocapbenchError
from mocapbench.units import check_units, parse_units

FORMATS = (".npy", ".csv")


def run(args) -> int:
    out = Path(args.output)
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise MocapbenchError(f"output {out} must end in .npy or .csv")
    if out.exists() and not args.force:
        raise MocapbenchError(f"{out} already exists; pass --force to replace it")
    b = bvh.load(args.input)
    positions = b.positions(end_sites=args.end_sites)
    units = parse_units(args.units)
    if units is not None:
        note = check_units(b.skeleton, b.skeleton.offsets, units, where=str(args.input))
        if note:
            warnings.warn(note)
        positions = positions * units_to_scale(units)
    data = npy_bytes(positions) if suffix == ".npy" else csv_text(positions, b.position_names(args.end_sites))
    outio.write_atomic(out, data, overwrite=args.force)
    if not args.quiet:
        print(f"{out}: {positions.shape[0]} frames x {positions.shape[1]} joints "
              f"({'metres' if units is not None else 'file units'})")
    return 0


def register(sub) -> None:
    p = sub.add_parser("convert", help="BVH file to world joint positions (.npy or .csv)",
                       description=__doc__.split("\n\n", 1)[1] if __doc__ else None)
    p.add_argument("input", help="a .bvh file")
    p.add_argument("output", help="OUT.npy (a (T, J, 3) array) or OUT.csv")
    p.add_argument("--end-sites", action="store_true", help="append the End Sites after the joints")
    p.add_argument("--units", "--scale", default=None, metavar="U",
                   help="the file's units (m, cm, mm, in or metres per file unit): write metres")
    p.add_argument("--force", action="store_true", help="replace OUTPUT if it exists")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(func=run)
